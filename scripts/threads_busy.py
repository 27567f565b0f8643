"""torch threads on a shared machine: one batch-100 toy policy chunk with 1 and 2 intra-op threads, alternated.

    python scripts/threads_busy.py > results/bench/threads_busy.txt   # run it while other jobs hold the cores

Prints the median and the worst of six alternating rounds (3 chunks each) per thread count, and the load average.
"""

import os
import time

import numpy as np
import torch

from dynaguide.envs.touchcubes import TouchCubesVecEnv
from dynaguide.experiments.touchcubes.runs import ToyModels, ToyRun, make_runner

models = ToyModels.load("src/dynaguide/assets/touchcubes")
obs = TouchCubesVecEnv(100).reset(list(range(100)))
history = {k: np.stack([v, v], 1) for k, v in obs.items()}
seconds = {1: [], 2: []}
for _ in range(6):
    for n in (1, 2):
        torch.set_num_threads(n)
        runner = make_runner(models, ToyRun("base", "base"))
        runner.reset(100)
        t0 = time.perf_counter()
        for _ in range(3):
            runner.predict_chunk(history)
        seconds[n].append((time.perf_counter() - t0) / 3)
print(
    "seconds per chunk (median, worst):",
    {n: (round(float(np.median(v)), 3), round(float(max(v)), 3)) for n, v in seconds.items()},
)
print("load average (1, 5, 15 min):", os.getloadavg(), "cores:", os.cpu_count())
