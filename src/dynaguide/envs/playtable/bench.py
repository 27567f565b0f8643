"""Speed of the play table: env steps per second (with and without rendering), the vectorised
env, and scripted demo generation including writing to the episode store."""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from .config import PlayTableConfig
from .env import PlayTableEnv
from .vec_env import PlayTableVecEnv


def _steps_per_second(env: PlayTableEnv, steps: int, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    actions = rng.uniform(-1, 1, (steps, 4))
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset(seed=int(rng.integers(1 << 30)))
    return steps / (time.perf_counter() - t0)


def run_bench(
    image_size: int = 96, steps: int = 500, demos: int = 40, num_envs: int = 8, one_core: bool = True
) -> dict:
    """Measure; returns a dict of figures (steps/s, demo rates, bytes per stored episode)."""
    if one_core and hasattr(os, "sched_setaffinity"):
        # Pin the process (and llvmpipe's render threads) to one core: the "one core" figure.
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    results: dict = {"image_size": image_size, "one_core": one_core}
    no_stop = dict(stop_at_first_behaviour=False, max_steps=10**9)
    env = PlayTableEnv(PlayTableConfig(image_size=image_size, render=False, **no_stop))
    results["steps_per_s_physics_only"] = _steps_per_second(env, steps)
    env.close()
    env = PlayTableEnv(PlayTableConfig(image_size=image_size, render=True, **no_stop))
    results["steps_per_s_with_render"] = _steps_per_second(env, steps)
    env.close()

    venv = PlayTableVecEnv(num_envs, PlayTableConfig(image_size=image_size, **no_stop))
    venv.reset(list(range(num_envs)))
    rng = np.random.default_rng(0)
    n_batches = max(1, steps // num_envs)
    t0 = time.perf_counter()
    for _ in range(n_batches):
        venv.step(rng.uniform(-1, 1, (num_envs, 4)).astype(np.float32))
    results[f"vec_env_{num_envs}_env_steps_per_s_with_render"] = n_batches * num_envs / (time.perf_counter() - t0)
    venv.close()

    from .collect import collect_episodes

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.hdf5"
        t0 = time.perf_counter()
        collect_episodes(path, demos, seed=12345, config=PlayTableConfig(image_size=image_size), progress=False)
        elapsed = time.perf_counter() - t0
        size = path.stat().st_size
        from dynaguide.data.store import EpisodeReader

        reader = EpisodeReader(path)
        frames = sum(len(reader.episode(i)) for i in range(len(reader)))
    results["demos_per_s_with_store"] = demos / elapsed
    results["minutes_per_1000_demos"] = 1000 / results["demos_per_s_with_store"] / 60
    results["mean_demo_length"] = frames / demos
    results["stored_bytes_per_demo"] = size / demos
    results["gb_per_1000_demos"] = size / demos * 1000 / 1e9
    return results
