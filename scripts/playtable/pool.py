"""Does pooling the latent help lift retrieval? Gain retrieval of true outcome frames under spatial poolings of the 8x8 grid.

Output: results/playtable/analysis/pool.txt."""

import torch
import torch.nn.functional as F
from dynaguide.experiments.playtable.config import PlayTablePipelineConfig
from dynaguide.experiments.playtable import pipeline as P
from dynaguide.dynamics.diagnostics import goal_retrieval
from dynaguide.envs.playtable.config import BEHAVIOURS

cfg = PlayTablePipelineConfig(root="runs/playtable")
enc = P.load_encoder(cfg)
tok = P.frame_tokens(cfg, enc, "heldout.hdf5", progress=False)
w = P.windows(cfg, "heldout.hdf5")
split = P.split_heldout(cfg)
last = w.starts + w.lengths - 1


def grid(z):  # (n,64,8) -> (n,8,8,8)
    return z.transpose(1, 2).reshape(-1, 8, 8, 8)


def T(z, kind):
    g = grid(z)
    if kind == "raw":
        return z
    if kind == "pool2":
        return F.avg_pool2d(g, 2).flatten(1)
    if kind == "pool4":
        return F.avg_pool2d(g, 4).flatten(1)
    if kind == "max4":
        return F.max_pool2d(g, 4).flatten(1)
    if kind == "maxglobal":
        return g.amax((2, 3))
    if kind == "pyramid":
        return torch.cat([z.flatten(1), 2 * F.avg_pool2d(g, 2).flatten(1), 4 * F.avg_pool2d(g, 4).flatten(1)], 1)


eps = [(b, e) for b in BEHAVIOURS for e in split[b]["diagnostic"]]
labels = [b for b, _ in eps]
final = tok[[last[e] for _, e in eps]]
first = tok[[w.starts[e] for _, e in eps]]
for kind in ["raw", "pool2", "pool4", "max4", "maxglobal", "pyramid"]:
    goals = {b: T(tok[last[split[b]["goals"]]], kind) for b in BEHAVIOURS}
    r = goal_retrieval(T(final, kind), labels, goals, 1.0, current=T(first, kind))
    print(
        kind,
        round(r["mean_accuracy"], 2),
        "art min",
        min(r["accuracy"][b] for b in BEHAVIOURS[:8]),
        "lifts",
        [r["accuracy"][b] for b in BEHAVIOURS[8:]],
    )
