"""Checks of the play-table dynamics model before it steers anything, per behaviour.

- action sensitivity: prediction error with the demo's own chunk vs a chunk from another window;
- error by progress: the error should fall as the behaviour unfolds;
- goal retrieval: for held-out demos (disjoint from the goal sets), does the predicted outcome lie
  nearest (Eq. 2 soft-min) to its own behaviour's goal set? Reported as an 11×11 confusion matrix,
  both on the raw score d_b(ẑ) and on the gain d_b(ẑ) − d_b(z_t) that guidance follows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ...data.windows import WindowIndex
from ...dynamics.diagnostics import action_sensitivity, error_by_progress, goal_retrieval
from ...dynamics.training import DynamicsData
from ...envs.playtable.config import BEHAVIOURS
from .config import PlayTablePipelineConfig
from .pipeline import PlayTableModels, dynamics_data, frame_tokens, split_heldout, windows


@dataclass
class HeldoutDemos:
    """The held-out collection as the diagnostics read it: the dynamics windows, and per behaviour the
    demo-final goal set and the disjoint diagnostic demos (``split_heldout``)."""

    data: DynamicsData  # the windows: (φ(o_t), agent_pos, chunk) -> φ(final frame)
    windows: WindowIndex
    goal_sets: dict[str, torch.Tensor]  # behaviour -> φ of its goal demos' last frames
    diagnostic: dict[str, list[int]]  # behaviour -> its held-out demos outside the goal set

    def points(self, progress: float, behaviours=None) -> tuple[torch.Tensor, list[str]]:
        """The window at ``progress`` through each diagnostic demo (of ``behaviours``; default all), and the
        behaviour of each."""
        demos = self.diagnostic if behaviours is None else {b: self.diagnostic[b] for b in behaviours}
        return demo_points(self.windows, demos, progress)


def heldout_demos(models: PlayTableModels, progress: bool = False) -> HeldoutDemos:
    cfg: PlayTablePipelineConfig = models.config
    tokens = frame_tokens(cfg, models.encoder, "heldout.hdf5", progress)
    split, w = split_heldout(cfg), windows(cfg, "heldout.hdf5")
    last = w.starts + w.lengths - 1
    return HeldoutDemos(
        data=dynamics_data(cfg, models.policy, tokens, "heldout.hdf5"),
        windows=w,
        goal_sets={b: tokens[last[split[b]["goals"]]] for b in BEHAVIOURS},
        diagnostic={b: split[b]["diagnostic"] for b in BEHAVIOURS},
    )


@torch.no_grad()
def dynamics_report(
    models: PlayTableModels,
    sigma: float,
    progress_points: tuple[float, ...] = (0.0, 0.5),
    progress: bool = False,
    distance: str = "euclidean",
    grid: tuple[tuple[str, float, int], ...] = (),
    stage: str = "dynamics",
) -> dict:
    """Per-behaviour checks and retrieval at ``sigma``; ``grid`` adds the mean gain-retrieval accuracy at
    progress 0 for each (distance, σ, goals per behaviour) — the measurement behind the metric's settings.
    ``stage``: which dynamics model (``pipeline.DYNAMICS_VARIANTS``: the main one or an ablation's)."""
    dynamics = models.dynamics_of(stage)
    demos = heldout_demos(models, progress)
    data, goal_sets, diagnostic = demos.data, demos.goal_sets, demos.diagnostic

    report: dict = {"sigma": sigma, "distance": distance, "per_behaviour": {}, "retrieval": {}, "grid": []}
    if stage != "dynamics":
        report["dynamics"] = stage
    for b, eps in diagnostic.items():
        sub = data.subset(torch.isin(data.episode, torch.as_tensor(eps)))
        report["per_behaviour"][b] = {
            "episodes": len(eps),
            "action_sensitivity": action_sensitivity(dynamics, sub),
            "error_by_progress": error_by_progress(dynamics, sub),
        }
    for p in progress_points:
        idx, labels = demos.points(p)
        batch = data.batch(idx)
        predicted = dynamics(batch["tokens"], batch["proprio"], batch["actions"])
        key = f"progress_{p:.2f}"
        kw = {"sigma": sigma, "distance": distance}
        report["retrieval"][key] = {
            "score": goal_retrieval(predicted, labels, goal_sets, **kw),
            "gain": goal_retrieval(predicted, labels, goal_sets, current=batch["tokens"], **kw),
            # the same retrieval with the true outcome frame: the ceiling set by the latent space itself
            "true_outcome": goal_retrieval(batch["target"], labels, goal_sets, **kw),
            "true_outcome_gain": goal_retrieval(batch["target"], labels, goal_sets, current=batch["tokens"], **kw),
        }
        if p == progress_points[0]:
            for dist, s, k in grid:
                small = {b: g[:k] for b, g in goal_sets.items()}
                r = goal_retrieval(predicted, labels, small, s, current=batch["tokens"], distance=dist)
                report["grid"].append(
                    {
                        "distance": dist,
                        "sigma": s,
                        "goals": k,
                        "mean_accuracy": r["mean_accuracy"],
                        "min_articulated": min(r["accuracy"][b] for b in BEHAVIOURS[:8]),
                        "accuracy": r["accuracy"],
                    }
                )
    return report


def demo_points(w, demos: dict[str, list[int]], progress: float) -> tuple[torch.Tensor, list[str]]:
    """The window index at ``progress`` through each demo (0: its first frame, 1: its last) of ``demos``
    (behaviour -> held-out episode indices), and the behaviour of each."""
    idx, labels = [], []
    for b, eps in demos.items():
        for e in eps:
            t = int(round(progress * (w.lengths[e] - 1)))
            idx.append(int(w.indices_of_episodes([e])[t]))
            labels.append(b)
    return torch.as_tensor(idx), labels


def confusion_markdown(retrieval: dict) -> str:
    names = retrieval["behaviours"]
    short = [n.replace("button_", "btn_").replace("drawer_", "drw_").replace("switch_", "sw_") for n in names]
    lines = ["| true \\ retrieved | " + " | ".join(short) + " | accuracy |", "|---|" + "--:|" * (len(names) + 1)]
    for i, n in enumerate(names):
        row = retrieval["confusion"][i]
        cells = [f"**{c}**" if j == i else str(c) for j, c in enumerate(row)]
        lines.append(f"| {n} | " + " | ".join(cells) + f" | {retrieval['accuracy'][n]:.2f} |")
    return "\n".join(lines) + "\n"


def report_markdown(report: dict) -> str:
    out = [f"# Play-table dynamics diagnostics ({report['distance']} distance, σ = {report['sigma']})\n"]
    out.append(
        "| behaviour | demos | error (own chunk) | error (other chunk) | sensitivity ratio | error at start → end |"
    )
    out.append("|---|--:|--:|--:|--:|---|")
    for b, r in report["per_behaviour"].items():
        s = r["action_sensitivity"]
        prog = " → ".join(f"{row['error']:.2f}" for row in r["error_by_progress"] if not np.isnan(row["error"]))
        out.append(
            f"| {b} | {r['episodes']} | {s['real_error']:.2f} | {s['shuffled_error']:.2f} | {s['ratio']:.2f} | {prog} |"
        )
    if report["grid"]:
        out.append("\n## Gain retrieval at progress 0 by metric setting\n")
        out.append("| distance | σ | goals per behaviour | mean accuracy | worst articulated |")
        out.append("|---|--:|--:|--:|--:|")
        for g in report["grid"]:
            out.append(
                f"| {g['distance']} | {g['sigma']:g} | {g['goals']} | {g['mean_accuracy']:.2f} | {g['min_articulated']:.2f} |"
            )
    for key, r in report["retrieval"].items():
        for kind in ("gain", "score", "true_outcome_gain", "true_outcome"):
            out.append(
                f"\n## Goal retrieval at {key.replace('_', ' ')}, {kind} "
                f"(mean accuracy {r[kind]['mean_accuracy']:.2f})\n"
            )
            out.append(confusion_markdown(r[kind]))
    return "\n".join(out) + "\n"
