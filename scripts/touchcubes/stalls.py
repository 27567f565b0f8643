"""Why the toy's base policy ends some episodes touching nothing: knobs tried at run time, and where it goes.

    python scripts/touchcubes/stalls.py results/touchcubes_ceiling > results/touchcubes_ceiling/stalls.txt
    python scripts/touchcubes/stalls.py OUT --root runs/touchcubes-straight --trails-only   # another policy's paths

The shipped base policy on the 200 validation scenes (200000+) at the validated 160-step horizon:
first-touch distributions when it executes 8 (its own), 12 or 15 (the whole window after the
observation step) actions per chunk, and when it denoises in K = 10 (its own), 25 or 50 DDIM levels.
Then OUT/stall_trails.png: the path of the first four "none" rollouts (blue → red over time) on
their last frame, 4× enlarged.
"""

import sys
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from dynaguide.envs.touchcubes import BEHAVIOURS, TouchCubesConfig, TouchCubesVecEnv
from dynaguide.eval import rollout, summarize
from dynaguide.experiments.touchcubes.runs import ToyModels, ToyRun, make_runner
from dynaguide.experiments.touchcubes.validation import VALIDATION_SEEDS

torch.set_num_threads(1)
args = sys.argv[1:]
out = Path(args[0])
root = args[args.index("--root") + 1] if "--root" in args else "src/dynaguide/assets/touchcubes"
trails_only = "--trails-only" in args
models = ToyModels.load(root)
n, max_steps = 200, 160
seeds = list(range(VALIDATION_SEEDS, VALIDATION_SEEDS + n))


def run(executed: int = 8, levels: int | None = None, record: int = 0):
    runner = make_runner(models, ToyRun("base", "base", num_inference_steps=levels))
    runner.n_action_steps = executed
    env = TouchCubesVecEnv(100, TouchCubesConfig(max_steps=max_steps))
    return rollout(env, runner, seeds, record_video=record, progress=False)


def line(name: str, result) -> str:
    shares = summarize([result.labels], BEHAVIOURS)[0]
    return f"{name}: " + ", ".join(f"{k} {v:.3f}" for k, v in shares.items())


print(f"# base policy of {root}, {n} validation scenes, {max_steps} steps, full batches of 100 envs")
if not trails_only:
    for executed in (8, 12, 15):
        print(line(f"executed {executed:2d} actions per chunk", run(executed)), flush=True)
    for levels in (25, 50):
        print(line(f"K = {levels} denoising levels", run(levels=levels)), flush=True)
videos = [v for v in run(record=n).videos if v.label == "none"][:4]
panels = []
for video in videos:
    panel = video.frames[-1].copy()
    for i in range(0, len(video.frames), 2):  # the agent is the only dark disc
        share = i / len(video.frames)
        panel[video.frames[i].astype(int).sum(-1) < 150] = [int(255 * share), 0, 255 - int(255 * share)]
    panels.append(np.kron(panel, np.ones((4, 4, 1), dtype=np.uint8)))
Image.fromarray(np.concatenate(panels, 1)).save(out / "stall_trails.png")
print(f"{len(videos)} 'none' paths drawn in {out / 'stall_trails.png'}")
