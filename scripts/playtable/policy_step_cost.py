"""Seconds per optimiser step of the play-table base policy at a few UNet widths and batch sizes.

    python scripts/playtable/policy_step_cost.py runs/playtable/exp5/<budget>/switch_on-1

ROOT is any play-table root with collected training data and its encoder (features are cached on first
use). One torch thread; each figure is (time of 40 steps - time of 10 steps) / 30, so start-up and the
first steps' allocations drop out. Used to size Exp 5's per-level policy budget (exp5.POLICY_STEPS).
"""

import dataclasses
import sys
import tempfile
import time

from dynaguide.experiments.playtable import pipeline as P
from dynaguide.experiments.playtable.config import PlayTablePipelineConfig
from dynaguide.policy import train_policy
from dynaguide.threads import set_threads

set_threads(1)
root = sys.argv[1]
cfg = PlayTablePipelineConfig.load(root)
cfg.root = root
tokens = P.frame_tokens(cfg, P.load_encoder(cfg), "train.hdf5", False)
windows = P.feature_windows(cfg, tokens)
for dims, batch in [((64, 128, 256), 128), ((32, 64, 128), 128), ((64, 128, 256), 64)]:
    config = P.policy_config(dataclasses.replace(cfg, policy_down_dims=dims), tokens.shape[1] * tokens.shape[2])
    seconds = []
    for steps in (10, 40):
        train = dataclasses.replace(cfg.policy, steps=steps, batch_size=batch, checkpoint_every=10**6, warmup_steps=5)
        with tempfile.TemporaryDirectory() as d:
            t0 = time.time()
            train_policy(config, windows, train, d, window_transform=P.drop_pixels, progress=False)
            seconds.append(time.time() - t0)
    print(dims, batch, "s/step", (seconds[1] - seconds[0]) / 30, flush=True)
