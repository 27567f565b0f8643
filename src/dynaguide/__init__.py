"""dynaguide: steer pretrained diffusion policies at inference time with a latent dynamics model."""

import os

# Headless MuJoCo rendering. mujoco reads MUJOCO_GL once, when it is first imported, so this must
# run before any dynaguide module imports it (every one does so through this package). A script
# that imports mujoco itself first gets a clear error from the play table's renderer instead.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"

try:  # gymnasium is optional (the `envs` extra): steering a policy does not need it
    import gymnasium as _gymnasium  # noqa: F401
except ImportError:
    pass
else:
    from dynaguide.envs.registration import register_envs as _register_envs

    _register_envs()  # gymnasium.make("dynaguide/PlayTable-v0") and ("dynaguide/TouchCubes-v0")
