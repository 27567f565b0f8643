"""``dynaguide lerobot-eval``: evaluate a (steered) LeRobot policy on a gymnasium env by name, with LeRobot's loop.

The rollouts are LeRobot's own ``lerobot.scripts.lerobot_eval.eval_policy`` (its batched rollout,
seeding, ``preprocess_observation``, processors and metrics), on a ``SyncVectorEnv`` built the way
LeRobot's ``make_env`` builds one (``autoreset_mode=SAME_STEP``) from ``gymnasium.make(env_id)``.
Two things are added around it, nothing inside it:

- :class:`LeRobotEnvView` presents an env in LeRobot's observation convention (``pixels``,
  ``agent_pos``), sets ``_max_episode_steps``, and turns the env's own outcome (an ``info`` key such
  as touch-cubes' ``label``) into LeRobot's ``info["is_success"]`` when a target outcome is given;
  it also records every evaluated episode's outcome.
- with ``--dynamics`` and ``--goals`` the policy is steered (:func:`dynaguide.adapters.lerobot.attach`
  with the preprocessor capture step and :func:`~dynaguide.adapters.lerobot.make_dynamics_guide`).

``eval_policy`` calls ``select_action`` under ``torch.inference_mode()``; the adapter's loop steps
out of it for the guide's gradients (see :mod:`dynaguide.adapters.lerobot`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from collections import Counter
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from .lerobot_compat import lerobot_importing


class LeRobotEnvView(gym.Wrapper):
    """An env whose observations are LeRobot's ``{"pixels": uint8 HWC, "agent_pos": float}``.

    Args:
        env: the env (``gymnasium.make(env_id)``).
        image_obs / state_obs: the env's observation keys for the camera and the state (None: none).
        max_steps: the episode limit LeRobot's rollout reads as ``_max_episode_steps``.
        outcome_key: the ``info`` key holding an episode's outcome at its end (e.g. ``"label"``).
        success_value: the outcome that counts as success (LeRobot's ``is_success``); None: never.
    """

    def __init__(
        self,
        env: gym.Env,
        image_obs: str = "image",
        state_obs: str | None = "agent_pos",
        max_steps: int = 100,
        outcome_key: str | None = None,
        success_value: str | None = None,
    ) -> None:
        super().__init__(env)
        spaces = env.observation_space.spaces if isinstance(env.observation_space, gym.spaces.Dict) else {}
        missing = [k for k in (image_obs, state_obs) if k is not None and k not in spaces]
        if missing:
            raise ValueError(
                f"the env has no observation {missing}; its observations are {sorted(spaces)} "
                "(choose them with --image-obs / --state-obs)."
            )
        view = {"pixels": spaces[image_obs]}
        if state_obs is not None:
            view["agent_pos"] = spaces[state_obs]
        self.observation_space = gym.spaces.Dict(view)
        self.image_obs, self.state_obs = image_obs, state_obs
        self._max_episode_steps = int(max_steps)
        self.outcome_key, self.success_value = outcome_key, success_value
        self.outcomes: list[Any] = []  # one per episode that began with a seeded reset (an evaluated one)
        self._evaluated = False

    def _view(self, obs: dict[str, Any]) -> dict[str, Any]:
        out = {"pixels": obs[self.image_obs]}
        if self.state_obs is not None:
            out["agent_pos"] = np.asarray(obs[self.state_obs], dtype=np.float32)
        return out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._evaluated = seed is not None  # LeRobot seeds the first episode of each env; autoresets are not
        return self._view(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            outcome = info.get(self.outcome_key) if self.outcome_key else None
            info = {**info, "is_success": self.success_value is not None and outcome == self.success_value}
            if self._evaluated:
                self.outcomes.append(outcome)
                self._evaluated = False
        return self._view(obs), float(reward), terminated, truncated, info


def make_vector_env(env_id: str, n_envs: int, make_kwargs: dict[str, Any], **view: Any) -> gym.vector.SyncVectorEnv:
    """``n_envs`` copies of ``gym.make(env_id, **make_kwargs)`` in LeRobot's view, vectorised as LeRobot does."""
    check_env_id(env_id)

    def make_one() -> gym.Env:
        return LeRobotEnvView(gym.make(env_id, disable_env_checker=True, **make_kwargs), **view)

    return gym.vector.SyncVectorEnv(
        [make_one for _ in range(n_envs)], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )


def check_env_id(env_id: str) -> None:
    import dynaguide  # noqa: F401  (registers dynaguide/TouchCubes-v0 and dynaguide/PlayTable-v0)

    if env_id not in gym.registry:
        known = sorted(k for k in gym.registry if k.startswith("dynaguide/"))
        raise ValueError(f"--env '{env_id}' is not a registered gymnasium id (dynaguide registers {known}).")


def dynaguide_env_kwargs(env_id: str, config: dict[str, Any] | None) -> tuple[dict[str, Any], int]:
    """``gym.make`` kwargs for a dynaguide env from a JSON config dict, and its episode limit."""
    from ..artifact import config_from_dict

    if env_id == "dynaguide/TouchCubes-v0":
        from ..envs.touchcubes import TouchCubesConfig as config_cls
    elif env_id == "dynaguide/PlayTable-v0":
        from ..envs.playtable.config import PlayTableConfig as config_cls
    else:
        if config:
            raise ValueError(f"--env-config is for dynaguide envs; pass --env-kwargs for '{env_id}'.")
        return {}, 0
    cfg = config_from_dict(config_cls, config or {})
    return {"config": cfg}, int(getattr(cfg, "max_steps", 0))


def load_lerobot_policy(directory: str | Path, device: str = "cpu") -> tuple[Any, Any, Any]:
    """(policy, preprocessor, postprocessor) from a LeRobot policy directory (safetensors + JSON)."""
    path = Path(directory)
    if not (path / "config.json").is_file():
        raise FileNotFoundError(f"--policy '{path}' holds no LeRobot policy (no config.json).")
    with lerobot_importing():
        import lerobot.policies  # noqa: F401  (registers the config types)
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        config = PreTrainedConfig.from_pretrained(str(path))
        config.device = device
        policy = get_policy_class(config.type).from_pretrained(str(path), config=config).eval()
        pre, post = make_pre_post_processors(
            config, pretrained_path=str(path), preprocessor_overrides={"device_processor": {"device": device}}
        )
    return policy, pre, post


def load_goal_images(directory: str | Path) -> np.ndarray:
    """Every .png/.jpg in ``directory`` (sorted by name) as uint8 (K, H, W, 3)."""
    from PIL import Image

    path = Path(directory)
    files = sorted(p for p in path.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg")) if path.is_dir() else []
    if not files:
        raise FileNotFoundError(
            f"--goals '{path}' holds no .png/.jpg goal images: pass a directory of images of the outcome to seek."
        )
    return np.stack([np.asarray(Image.open(p).convert("RGB")) for p in files])


def evaluate(
    policy_dir: str | Path,
    env_id: str,
    episodes: int,
    *,
    batch_size: int = 1,
    seed: int = 0,
    env_config: dict[str, Any] | None = None,
    env_kwargs: dict[str, Any] | None = None,
    image_obs: str = "image",
    state_obs: str | None = "agent_pos",
    max_steps: int | None = None,
    outcome_key: str | None = None,
    success_value: str | None = None,
    dynamics: str | None = None,
    goals: str | None = None,
    scale: float | None = None,
    sigma: float | None = None,
    repeats: int | None = None,
    device: str = "cpu",
    return_actions: bool = False,
) -> dict[str, Any]:
    """Run LeRobot's ``eval_policy``; returns its info dict plus ``outcomes`` (and ``steering`` when steered).

    ``scale`` / ``sigma`` / ``repeats``: DynaGuide's s, σ and M; None takes ``GuidanceConfig``'s default
    (σ: the goal set's)."""
    import torch

    from ..guidance import GoalSet, GuidanceConfig
    from . import lerobot as steering

    with lerobot_importing():
        from lerobot.processor import PolicyProcessorPipeline
        from lerobot.scripts.lerobot_eval import eval_policy
        from lerobot.utils.random_utils import set_seed

    check_env_id(env_id)
    make_kwargs, env_steps = dynaguide_env_kwargs(env_id, env_config)
    make_kwargs.update(env_kwargs or {})
    limit = max_steps or env_steps
    if not limit:
        raise ValueError(f"--max-steps is needed for '{env_id}' (its episode limit is unknown).")
    policy, pre, post = load_lerobot_policy(policy_dir, device)
    env = make_vector_env(
        env_id,
        batch_size,
        make_kwargs,
        image_obs=image_obs,
        state_obs=state_obs,
        max_steps=limit,
        outcome_key=outcome_key,
        success_value=success_value,
    )
    handle = None
    try:
        if dynamics is not None:
            if goals is None:
                raise ValueError("--dynamics needs --goals (a directory of goal images).")
            from ..dynamics.encoded import EncodedDynamics
            from ..encoders.images import to_model_images

            model = EncodedDynamics.from_pretrained(dynamics)
            goal_set = GoalSet(positives=model.embed_goals(to_model_images(load_goal_images(goals))))
            dynaguide = steering.make_dynamics_guide(
                policy, model, goal_set, GuidanceConfig.from_options(scale=scale, sigma=sigma, repeats=repeats)
            )
            handle = steering.attach(policy, dynaguide, preprocessor=pre)  # K from the policy, M from the config
        identity = PolicyProcessorPipeline(steps=[]), PolicyProcessorPipeline(steps=[])
        set_seed(seed)  # as lerobot-eval does: the policy's noise comes from the global RNGs
        info = eval_policy(
            env,
            policy,
            identity[0],
            identity[1],
            pre,
            post,
            n_episodes=episodes,
            start_seed=seed,
            return_episode_data=return_actions,
        )
        outcomes = [o for sub in env.envs for o in sub.outcomes]
        info["outcomes"] = {
            "per_episode": _per_episode_outcomes(env, episodes),
            "counts": dict(Counter(str(o) for o in outcomes[:episodes])),
        }
        if handle is not None:
            info["steering"] = {
                "dynamics": str(dynamics),
                "goals": str(goals),
                **dataclasses.asdict(dynaguide.config),
                "chunks_steered": handle.chunks_sampled,
            }
        if return_actions:
            info["actions"] = torch.as_tensor(info.pop("episodes")["action"]).numpy()
        return info
    finally:
        if handle is not None:
            steering.detach(handle)
        env.close()


def _per_episode_outcomes(env: gym.vector.SyncVectorEnv, episodes: int) -> list[Any]:
    """Outcomes in LeRobot's episode order: batch by batch, env by env within a batch."""
    per_env = [list(sub.outcomes) for sub in env.envs]
    ordered = []
    for batch in range(max((len(o) for o in per_env), default=0)):
        ordered += [o[batch] for o in per_env if batch < len(o)]
    return ordered[:episodes]


def add_command(subparsers: argparse._SubParsersAction) -> None:
    from ..argtypes import nonneg_float, nonneg_int, positive_float, positive_int

    p = subparsers.add_parser(
        "lerobot-eval",
        help="evaluate a LeRobot policy, optionally steered by a dynamics model, on a gymnasium env by name",
        description=(
            "Run LeRobot's own eval loop (lerobot.scripts.lerobot_eval.eval_policy) for a LeRobot policy "
            "directory on a registered gymnasium env (e.g. dynaguide/TouchCubes-v0, dynaguide/PlayTable-v0). "
            "With --dynamics and --goals the policy is steered towards the goal images. Writes eval_info.json "
            "to --out."
        ),
    )
    p.add_argument("--policy", required=True, help="LeRobot policy directory")
    p.add_argument("--env", required=True, help="gymnasium id, e.g. dynaguide/TouchCubes-v0")
    p.add_argument("--episodes", type=positive_int, default=10)
    p.add_argument("--batch-size", type=positive_int, default=1, help="envs run together")
    p.add_argument("--seed", type=nonneg_int, default=0, help="seed of the first episode (then +1 each)")
    p.add_argument(
        "--env-config",
        type=json.loads,
        default=None,
        help="JSON fields of a dynaguide env config, e.g. '{\"max_steps\": 40}'",
    )
    p.add_argument("--env-kwargs", type=json.loads, default=None, help="JSON kwargs for gymnasium.make (other envs)")
    p.add_argument("--image-obs", default="image", help="the env's camera observation key (default: image)")
    p.add_argument("--state-obs", default="agent_pos", help="the env's state observation key, or 'none'")
    p.add_argument("--max-steps", type=positive_int, default=None, help="episode limit (default: the env config's)")
    p.add_argument("--outcome-key", default="label", help="info key with the episode's outcome (default: label)")
    p.add_argument("--success", default=None, help="the outcome that counts as success, e.g. red")
    p.add_argument("--dynamics", default=None, help="dynamics model (train-dynamics --out, or a Hub repo id)")
    p.add_argument("--goals", default=None, help="directory of goal images (.png/.jpg)")
    p.add_argument("--scale", type=nonneg_float, help="DynaGuide's s (default: GuidanceConfig's)")
    p.add_argument(
        "--sigma", type=positive_float, help="σ of Eq. 2; scale it with sqrt(latent size), e.g. 30 for DINOv2"
    )
    p.add_argument("--repeats", type=positive_int, help="M, guided repeats per step (default: GuidanceConfig's)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", required=True, help="output directory (refused if it holds files, unless --overwrite)")
    p.add_argument("--overwrite", action="store_true", help="replace eval_info.json in --out")
    p.set_defaults(func=cmd_lerobot_eval)


def cmd_lerobot_eval(args: argparse.Namespace) -> int:
    from ..atomic import atomic_write_json
    from ..outdir import check_out_dir

    out = check_out_dir(args.out, overwrite=args.overwrite)
    info = evaluate(
        args.policy,
        args.env,
        args.episodes,
        batch_size=args.batch_size,
        seed=args.seed,
        env_config=args.env_config,
        env_kwargs=args.env_kwargs,
        image_obs=args.image_obs,
        state_obs=None if args.state_obs.lower() == "none" else args.state_obs,
        max_steps=args.max_steps,
        outcome_key=args.outcome_key,
        success_value=args.success,
        dynamics=args.dynamics,
        goals=args.goals,
        scale=args.scale,
        sigma=args.sigma,
        repeats=args.repeats,
        device=args.device,
    )
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "eval_info.json", info)
    agg = info["aggregated"]
    print(
        f"lerobot-eval: {args.episodes} episodes of {args.env}: success {agg['pc_success']:.1f}% "
        f"({args.success or 'no success outcome given'}); outcomes {info['outcomes']['counts']}; {out / 'eval_info.json'}"
    )
    return 0
