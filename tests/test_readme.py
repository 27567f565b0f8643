"""The README's "Steering your own policy" snippet runs as written (tiny models stand in for the user's)."""

import re
from pathlib import Path

import numpy as np
import torch
from diffusers import DDIMScheduler

from dynaguide.dynamics import DynamicsConfig, EncodedDynamics, LatentDynamicsModel
from dynaguide.encoders import build_encoder

README = Path(__file__).resolve().parents[1] / "README.md"


def steering_snippet() -> str:
    section = README.read_text().split("## Steering your own policy", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_readme_steering_snippet_runs_and_steers(tmp_path):
    torch.manual_seed(0)
    encoder = build_encoder("autoencoder")
    n, d = encoder.latent_shape
    dynamics = LatentDynamicsModel(
        DynamicsConfig(
            num_tokens=n, token_dim=d, proprio_dim=2, action_dim=2, horizon=16, d_model=32, num_heads=2, num_layers=1
        )
    )
    EncodedDynamics(encoder, dynamics).save(tmp_path / "dyn")
    rng = np.random.default_rng(0)
    names = {
        "good_images": rng.integers(0, 256, (3, 64, 64, 3), dtype=np.uint8),
        "bad_images": rng.integers(0, 256, (2, 64, 64, 3), dtype=np.uint8),
        "images": rng.integers(0, 256, (2, 2, 64, 64, 3), dtype=np.uint8),
        "proprio": np.zeros((2, 2, 2), np.float32),
        "denoiser": lambda x, t, cond: torch.zeros_like(x),
        "scheduler": DDIMScheduler(num_train_timesteps=100),
        "noise": torch.randn(2, 16, 2),
        "cond": None,
    }
    code = steering_snippet().replace('"runs/my_dynamics"', repr(str(tmp_path / "dyn")))
    exec(compile(code, "README.md", "exec"), names)
    chunk, dynaguide = names["chunk"], names["dynaguide"]
    assert chunk.shape == (2, 16, 2) and torch.isfinite(chunk).all()
    assert dynaguide.sampler_config(10).repeats == 4
    plain = names["guided_sample"](
        names["denoiser"], names["scheduler"], names["noise"], None, None, dynaguide.sampler_config(10)
    )
    assert not torch.allclose(chunk, plain)  # the guide moved the chunk
