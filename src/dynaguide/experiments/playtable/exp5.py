"""Exp 5, an under-represented behaviour: base policies retrained with one behaviour kept at p % of the data.

    dynaguide experiment exp5 --root runs/playtable [--levels 1 2 5 10 20] [--rollouts 100]

For each level p a root ``<root>/exp5/<behaviour>-<p>/`` holds that level's play data (the main
collection's schedule with the behaviour in p % of the rounds, ``collect.behaviour_schedule``) and a
base policy trained on it with the main pipeline's settings. Only the base policy is deprived, as in
the paper: the frozen encoder (copied into the level's root, so its features are the same φ), the
dynamics model and the goal sets are the main root's. Each level is evaluated — base, sampling and
ranking (N = 4), DynaGuide at its validated s, σ, M — on the evaluation resets where the behaviour is
possible, into ``<out>/<behaviour>-<p>/results.json`` (one results file per level, so levels can run
in separate processes); ``<out>/results.md`` and ``plot.png`` put success against p.

Cost per level on the 2-core CPU: the policy stage is the main pipeline's (about 45 min alone), the
rest a few minutes; run levels in two processes (``--levels 1 5 20`` beside ``--levels 2 10``).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

from .runs import EVALUATION_SEEDS, PlayTableRun

LEVELS = (1.0, 2.0, 5.0, 10.0, 20.0)  # % of the behaviour's share kept (the paper also has 40, 60, 80)
BEHAVIOUR = "switch_on"
COLUMNS = ("base", "rank4", "dynaguide")
VIDEO_COLUMNS = ("dynaguide",)  # each level's GIF: what steering makes of the deprived policy (≈ 1.2 MB each)


def level_name(behaviour: str, percent: float) -> str:
    return f"{behaviour}-{percent:g}"


def train_level(models, behaviour: str, percent: float, progress: bool = True) -> Path:
    """The level's root: its data and base policy (resumable); the main root's encoder copied in."""
    from .pipeline import run_pipeline

    main = models.config
    root = Path(main.root) / "exp5" / level_name(behaviour, percent)
    cfg = dataclasses.replace(main, root=str(root), underrepresent={behaviour: float(percent)})
    if cfg.differs_from_saved():
        raise ValueError(f"{root} was built with other settings (pipeline.json); move it away or pass another --root.")
    if not (root / "encoder" / "config.json").exists():
        shutil.copytree(Path(main.root) / "encoder", root / "encoder", ignore=shutil.ignore_patterns("*.train"))
    run_pipeline(cfg, progress=progress, stages=("collect", "features", "policy"))
    return root


def level_models(models, root: Path):
    """The main stack with the level's base policy in place of the main one."""
    from ...policy import load_policy
    from .config import PlayTablePipelineConfig

    cfg = PlayTablePipelineConfig.load(root)
    cfg.root = str(root)
    return dataclasses.replace(models, config=cfg, policy=load_policy(root / "policy" / "model"))


def level_runs(settings: dict, behaviour: str, percent: float) -> list[PlayTableRun]:
    tag = level_name(behaviour, percent)
    return [
        PlayTableRun(f"base-{tag}", reset_target=behaviour),
        PlayTableRun.validated(f"rank4-{tag}", "rank", behaviour, settings),
        PlayTableRun.validated(f"dynaguide-{tag}", "dynaguide", behaviour, settings),
    ]


def run_exp5(
    models,
    out: Path,
    settings: dict,
    levels: tuple[float, ...] = LEVELS,
    behaviour: str = BEHAVIOUR,
    rollouts: int = 100,
    num_envs: int = 100,
    command: str = "",
    progress: bool = True,
    compact: bool = False,
) -> Path:
    """Train (resumable) and evaluate every level; the report covers every level finished under ``out``."""
    from .runs import evaluate

    out = Path(out)
    for percent in levels:
        if not 0 < percent <= 100:
            raise ValueError(f"levels are percentages in (0, 100], got {percent!r}.")
        root = train_level(models, behaviour, percent, progress)
        evaluate(
            level_models(models, root),
            level_runs(settings, behaviour, percent),
            out / level_name(behaviour, percent),
            rollouts,
            EVALUATION_SEEDS,
            num_envs,
            video_runs={f"{c}-{level_name(behaviour, percent)}" for c in VIDEO_COLUMNS},
            command=command,
            progress=progress,
            compact=compact,
        )
    write_report(out, behaviour, settings)
    return out / "results.md"


def write_report(out: Path, behaviour: str, settings: dict) -> None:
    """results.md (success per level and method ± s.e.) and plot.png (success against p) of every level run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ...atomic import atomic_write_bytes
    from ...eval import ResultsFile

    found = {}
    for path in sorted(out.glob(f"{behaviour}-*/results.json")):
        percent = float(path.parent.name.rsplit("-", 1)[1])
        rows = ResultsFile(path).rows
        found[percent] = {c: rows.get(f"{c}-{path.parent.name}") for c in COLUMNS}
    lines = [
        f"# Exp 5 — {behaviour} under-represented in the base policy's data",
        "",
        f"Success (the first behaviour is {behaviour}) ± standard error; resets make {behaviour} possible "
        f"(evaluation resets {EVALUATION_SEEDS}+). Paper (CALVIN): DynaGuide 0.40 at 1 %.",
        "",
        "| % kept | " + " | ".join(COLUMNS) + " | DynaGuide / rank |",
        "|--:|" + "|".join("--:" for _ in COLUMNS) + "|--:|",
    ]
    curves: dict[str, list[tuple[float, float, float]]] = {c: [] for c in COLUMNS}
    for percent in sorted(found):
        cells = []
        for c in COLUMNS:
            row = found[percent][c]
            if row is None:
                cells.append("–")
                continue
            p, n = row["distribution"].get(behaviour, 0.0), row["n_rollouts"]
            se = (p * (1 - p) / n) ** 0.5
            curves[c].append((percent, p, se))
            cells.append(f"{p:.2f} ± {se:.2f}")
        dg, rank = (found[percent][c] for c in ("dynaguide", "rank4"))
        ratio = "–"
        if dg is not None and rank is not None:
            r = rank["distribution"].get(behaviour, 0.0)
            ratio = f"{dg['distribution'].get(behaviour, 0.0) / r:.2f}×" if r > 0 else "∞"
        lines.append(f"| {percent:g} | " + " | ".join(cells) + f" | {ratio} |")
    lines += ["", "Settings: " + json.dumps({k: settings[k] for k in ("scale", "sigma", "repeats")})]
    gifs = [g for p in sorted(found) for g in sorted((out / level_name(behaviour, p) / "videos").glob("*.gif"))]
    if gifs:
        lines += [
            "",
            "Videos (DynaGuide on the first four evaluation resets of each level; a row computed before its GIF was asked for keeps its numbers, and the GIF shows those resets rolled out again):",
            "",
        ]
        lines += [f"- [{g.stem}]({g.relative_to(out).as_posix()})" for g in gifs]
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "results.md", ("\n".join(lines) + "\n").encode())
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for c, points in curves.items():
        if points:
            x, y, e = zip(*points)
            ax.errorbar(x, y, yerr=e, marker="o", capsize=3, label=c)
    ax.set_xscale("log")
    ax.set_xlabel(f"% of {behaviour} kept")
    ax.set_ylabel("success")
    ax.set_ylim(0, 1)
    ax.legend()
    ax.set_title(f"Exp 5: {behaviour} under-represented")
    fig.tight_layout()
    fig.savefig(out / "plot.png", dpi=120)
    plt.close(fig)
