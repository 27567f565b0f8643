"""Pictures for docs/playtable.md: the scene, and each behaviour's first and final demo frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .collect import HELD_OUT_SEED_OFFSET, record_demo
from .config import BEHAVIOURS, PlayTableConfig
from .env import PlayTableEnv


def _save_png(path: Path, image: np.ndarray) -> None:
    from PIL import Image

    Image.fromarray(image).save(path, optimize=True)


def write_pictures(out_dir: str | Path, image_size: int = 128, seed: int = 0) -> list[Path]:
    """Write ``scene.png``, ``wrist.png`` and ``<behaviour>_start.png`` / ``<behaviour>_final.png``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    env = PlayTableEnv(PlayTableConfig(image_size=image_size, render=False))
    written = []
    env.reset(seed=seed)
    for name, image in (("scene", env.render()), ("wrist", env.render("wrist"))):
        _save_png(out_dir / f"{name}.png", image)
        written.append(out_dir / f"{name}.png")
    for i, behaviour in enumerate(BEHAVIOURS):
        for attempt in range(10):  # show a successful demo
            demo = record_demo(env, behaviour, HELD_OUT_SEED_OFFSET + 777 * (seed + 1) + 100 * i + attempt)
            if demo["detected"] == behaviour:
                break
        env.set_sim_state(demo["final_state"])  # the outcome frame (outcome.py)
        final = env.render()
        env.reset(seed=HELD_OUT_SEED_OFFSET + 777 * (seed + 1) + 100 * i + attempt, options={"target": behaviour})
        start = env.render()
        for tag, image in (("start", start), ("final", final)):
            path = out_dir / f"{behaviour}_{tag}.png"
            _save_png(path, image)
            written.append(path)
    env.close()
    return written
