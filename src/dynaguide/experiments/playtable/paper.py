"""The paper's experiments on the play table: every method on the same resets, the paper's numbers beside ours.

    dynaguide experiment exp1 [--rollouts 100] [--validation-rollouts 40] [--reuse results.json ...]

One experiment is a list of targets (what is sought / avoided, which part the resets make possible)
and a list of methods (columns). Running it:

1. **validation** — every method with a free knob (λ of ``itps``, w of ``cfg``) is run over its
   grid on ``validation_targets`` at the validation resets (``VALIDATION_SEEDS``); the best mean
   success wins (ties: the gentler value). DynaGuide's σ and M — and its scale, unless the
   experiment tunes it too (Exp 4) — are the ones ``playtable-validate`` chose on the same resets
   (the shipped ``settings.json``).
2. **evaluation** — every (target, method) cell at the evaluation resets (``EVALUATION_SEEDS``,
   disjoint from every validation reset), ``--rollouts`` each, written to ``results.json`` row by
   row (an interrupted run resumes without repeating finished cells; ``--reuse`` takes rows of
   earlier results files whose provenance — settings, resets, models — equals the request's).
3. **report** — ``results.md`` (success per target and method ± s.e., the paper's number beside
   ours), ``plot.png``, GIFs of the first rollouts of a few cells under ``videos/``.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

from ...envs.playtable.config import BEHAVIOURS
from .config import DYNAMICS_STAGES
from .pipeline import SCENE_GOALS
from .runs import EVALUATION_SEEDS, VALIDATION_SEEDS, PlayTableRun

ARTICULATED = BEHAVIOURS[:8]
LIFTS = tuple(b for b in BEHAVIOURS if b.startswith("lift_"))


@dataclass(frozen=True)
class Target:
    """What a cell seeks / avoids; ``reset_target``: the behaviour the resets make possible (None: unconstrained);
    ``goal_kind``: which goal images show it (``pipeline.GOAL_KINDS``)."""

    name: str
    seek: tuple[str, ...] = ()
    avoid: tuple[str, ...] = ()
    reset_target: str | None = None
    goal_kind: str = "demo_final"


@dataclass(frozen=True)
class Column:
    """A method column: the run's method and fixed knobs; ``tuned`` names the knob chosen on validation.

    ``scale`` / ``sigma`` / ``repeats`` / ``goals_per_behaviour`` / ``num_inference_steps``: fixed values
    that replace the validated ones (the ablations' variants); None keeps the validated setting.
    ``scale_of``: steer with the scale validated for another column (a sampling-mode variant of a tuned
    column runs at that column's s, as the authors' ``repeat`` runs at DynaGuide's).
    ``dynamics``: the stage whose dynamics model steers (``pipeline.DYNAMICS_VARIANTS``); ``directions``:
    both goal sets of a part whose two directions are sought, or per episode the one to change
    (``runs.to_change_goals``); ``goal_kind``: other goal images than the target's (``runs.scene_goals``)."""

    key: str  # run-name prefix, e.g. "rank4"
    label: str  # the column's title in results.md
    method: str
    mode: str = "renoise"
    num_samples: int = 4
    tuned: str | None = None  # "scale" for itps / cfg
    scale_of: str | None = None  # the key of the column whose validated scale this one uses
    scale: float | None = None
    sigma: float | None = None
    repeats: int | None = None
    goals_per_behaviour: int | None = None
    num_inference_steps: int | None = None
    dynamics: str = "dynamics"
    directions: str = "both"
    goal_kind: str | None = None  # replaces the target's goal images (``"scene"``: rendered per reset)

    def applies_to(self, target: Target) -> bool:
        """Whether the column has a cell for ``target``: a goal set of the change only needs something sought
        (an avoid-only target has no direction to change; its cell is "–" in results.md)."""
        return self.directions != "to_change" or bool(target.seek)


@dataclass
class Experiment:
    name: str
    title: str
    targets: list[Target]
    columns: list[Column]
    validation_targets: list[Target]
    grids: dict[str, tuple[float, ...]] = field(default_factory=dict)  # column key -> values of its tuned knob
    paper: dict[tuple[str, str], str] = field(default_factory=dict)  # (target, column key) -> the paper's number
    videos: tuple[str, ...] = ()  # run names that get a GIF
    by_column: bool = False  # results.md: one line per column (the ablations' variants), targets across
    stacked: bool = False  # also stacked.png: each cell's whole first-behaviour distribution (Exp 4's plots)

    def cell_name(self, column: Column, target: Target) -> str:
        if column.method == "base":
            return f"base-{target.reset_target}" if target.reset_target else "base"
        return f"{column.key}-{target.name}"

    def runs(
        self, columns: list[Column], targets: list[Target], settings: dict, seeds: str = "evaluation"
    ) -> list[PlayTableRun]:
        """The runs of every cell the columns have on the targets, column by column (so each column finishes
        early); a column skips the targets it does not apply to (``Column.applies_to``)."""
        return [self.run(c, t, settings, seeds) for c in columns for t in targets if c.applies_to(t)]

    def run(self, column: Column, target: Target, settings: dict, seeds: str = "evaluation") -> PlayTableRun:
        """The PlayTableRun of one cell, named ``<column key>-<target>`` (validation runs add the knob).

        The base policy ignores what is sought, so its run depends only on the resets: one row per
        ``reset_target`` (``base-<reset_target>``, or ``base`` on unconstrained resets), shared by targets."""
        if column.method == "base":
            return PlayTableRun(self.cell_name(column, target), reset_target=target.reset_target)
        scale, sigma, repeats = 0.0, settings["sigma"], 1
        if column.method in ("dynaguide", "itps"):  # gradient guidance: M of Algorithm 1 as DynaGuide's
            repeats = settings["repeats"]
        if column.tuned:
            scale = settings[column.key]
        elif column.scale_of:
            scale = settings[column.scale_of]
        elif column.method == "dynaguide":
            scale = settings["scale"]
        pick = lambda fixed, validated: validated if fixed is None else fixed
        scale, sigma, repeats = pick(column.scale, scale), pick(column.sigma, sigma), pick(column.repeats, repeats)
        name = self.cell_name(column, target) + (f"-s{scale:g}" if seeds == "validation" else "")
        return PlayTableRun(
            name,
            column.method,
            target.seek,
            target.avoid,
            scale=scale,
            sigma=sigma,
            repeats=repeats,
            mode=column.mode,
            reset_target=target.reset_target,
            num_samples=column.num_samples,
            goal_kind=column.goal_kind or target.goal_kind,
            goals_per_behaviour=column.goals_per_behaviour,
            num_inference_steps=column.num_inference_steps,
            dynamics=column.dynamics,
            directions=column.directions,
        )


BASE = Column("base", "base", "base")
DYNAGUIDE = Column("dynaguide", "DynaGuide", "dynaguide")
REPEAT = Column("dynaguide-repeat", "DynaGuide (authors' repeat)", "dynaguide", mode="repeat")
# the authors' `repeat` with an s of its own, chosen on validation (REPEAT borrows `renoise`'s, and at one s
# `repeat` guides about M times harder: M guided steps at each noise level, none re-noised)
REPEAT_TUNED = Column(
    "dynaguide-repeat-tuned", "DynaGuide (authors' repeat), its own s", "dynaguide", mode="repeat", tuned="scale"
)
RANK = Column("rank4", "sampling + ranking (N=4)", "rank", num_samples=4)
GC = Column("gc", "GC", "gc")
ITPS = Column("itps", "position guidance (ITPS)", "itps", tuned="scale")
GC_HER = Column("gc-her", "GC + HER", "gc-her")
CFG = Column("cfg", "CFG", "cfg", tuned="scale")
DYNAGUIDE_TUNED = Column(
    "dynaguide", "DynaGuide", "dynaguide", tuned="scale"
)  # s chosen on this experiment's validation
# Exp 4's seek-any-of targets with, per reset, only the direction of each part its first frame does not show
DYNAGUIDE_TO_CHANGE = Column(
    "dynaguide-to-change", "DynaGuide, the change only", "dynaguide", tuned="scale", directions="to_change"
)
RANK_TO_CHANGE = Column("rank4-to-change", "rank N=4, the change only", "rank", num_samples=4, directions="to_change")
# Exp 2's lifts with goal images of each reset's own scene (privileged: rendered by the simulator)
DYNAGUIDE_SCENE = Column("dynaguide-scene", "DynaGuide, scene goals", "dynaguide", tuned="scale", goal_kind=SCENE_GOALS)
RANK_SCENE = Column("rank4-scene", "rank N=4, scene goals", "rank", num_samples=4, goal_kind=SCENE_GOALS)
REPEAT_SCENE = Column(
    "dynaguide-scene-repeat",
    "DynaGuide (authors' repeat), scene goals",
    "dynaguide",
    mode="repeat",
    scale_of=DYNAGUIDE_SCENE.key,
    goal_kind=SCENE_GOALS,
)
# the same with an s of its own, chosen on validation: the like-for-like comparison of the two modes
REPEAT_SCENE_TUNED = Column(
    "dynaguide-scene-repeat-tuned",
    "DynaGuide (authors' repeat), scene goals, its own s",
    "dynaguide",
    mode="repeat",
    tuned="scale",
    goal_kind=SCENE_GOALS,
)

_exp1_paper = {
    ("button_on", "dynaguide"): "0.70",
    ("button_off", "dynaguide"): "0.70",
    ("switch_on", "dynaguide"): "0.74",
    ("switch_off", "dynaguide"): "0.76",
    ("drawer_open", "dynaguide"): "0.60",
    ("drawer_close", "dynaguide"): "0.66",
    ("door_left", "dynaguide"): "0.74",
    ("door_right", "dynaguide"): "0.68",
}
_exp1_paper.update({(b, "gc"): "≈0.95" for b in ARTICULATED})
_exp1_paper.update({(b, "base"): "≈0.08" for b in ARTICULATED})


_exp3_paper = {  # Table 3 of the paper (CALVIN, underspecified goals)
    **{
        (b, "dynaguide"): v
        for b, v in zip(ARTICULATED, ("0.33", "0.36", "0.24", "0.26", "0.26", "0.27", "0.25", "0.19"))
    },
    **{(b, "gc"): v for b, v in zip(ARTICULATED, ("0.02", "0.05", "0.07", "0.05", "0.00", "0.00", "0.12", "0.08"))},
    **{(b, "gc-her"): v for b, v in zip(ARTICULATED, ("0.01", "0.09", "0.03", "0.02", "0.00", "0.00", "0.21", "0.13"))},
}


def _ablation_columns() -> list[Column]:
    """DynaGuide with one knob moved off its validated value per column (the first two: the references)."""
    dg = lambda key, label, **knobs: Column(f"dynaguide-{key}", label, "dynaguide", **knobs)
    return [  # in the order they run (a partial run reports the first ones)
        BASE,
        Column("dynaguide", "DynaGuide (validated: s, σ, M = 4, renoise, K = 10, 20 goals)", "dynaguide"),
        *(dg(f"M{m}", f"M = {m}", repeats=m) for m in (1, 2, 8)),
        *(dg(f"s{v:g}", f"s = {v:g}", scale=v) for v in (16.0, 64.0)),
        *(dg(f"sigma{v:g}", f"σ = {v:g}", sigma=v) for v in (0.3, 3.0)),
        *(dg(f"goals{n}", f"{n} goal image{'s' * (n > 1)}", goals_per_behaviour=n) for n in (1, 5)),
        dg("langevin", "mode = langevin", mode="langevin"),
        dg("K5", "K = 5", num_inference_steps=5),
        dg("repeat", "mode = repeat (the authors')", mode="repeat"),
        *(dg(f"s{v:g}", f"s = {v:g}", scale=v) for v in (8.0, 128.0)),
        # the dynamics model trained differently (`playtable-train --stages dynamics_no_noise ... dynamics_light`)
        dg("no-noise", "dynamics trained without noise augmentation", dynamics="dynamics_no_noise"),
        dg("full", "dynamics: the paper's full architecture", dynamics="dynamics_full"),
        dg(
            "narrow",
            "dynamics: a decoder 32 wide (1/16 of the arithmetic per guidance call)",
            dynamics="dynamics_narrow",
        ),
        dg(
            "light",
            "dynamics: one decoder block, 32 wide, MLP 2× (fewer operations per call)",
            dynamics="dynamics_light",
        ),
    ]


def _part(name: str) -> tuple[str, ...]:
    return tuple(b for b in ARTICULATED if b.startswith(name + "_"))


EXPERIMENTS: dict[str, Experiment] = {
    "exp1": Experiment(
        "exp1",
        "Exp 1 — articulated targets (goal set: 20 held-out demo finals of the target)",
        [Target(b, (b,), reset_target=b) for b in ARTICULATED],
        [BASE, DYNAGUIDE, REPEAT, REPEAT_TUNED, RANK, GC, ITPS],
        [Target(b, (b,), reset_target=b) for b in ("drawer_open", "button_on")],  # DynaGuide's validation targets
        grids={
            "itps": (10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0),
            "dynaguide-repeat-tuned": (4.0, 8.0, 16.0, 32.0, 64.0),
        },
        paper=_exp1_paper,
        videos=("dynaguide-switch_on", "itps-switch_on", "rank4-switch_on"),
    ),
    "exp2": Experiment(
        "exp2",
        "Exp 2 — movable objects: lift a block (goal set: 20 held-out demo finals of the lift; scene goals: 20 "
        "renders of the lift in the reset's own scene)",
        [Target(b, (b,), reset_target=b) for b in LIFTS],
        [BASE, DYNAGUIDE, REPEAT, RANK, GC, ITPS, DYNAGUIDE_SCENE, REPEAT_SCENE, REPEAT_SCENE_TUNED, RANK_SCENE],
        [Target("lift_red", ("lift_red",), reset_target="lift_red")],  # λ of ITPS, s of scene goals: on lifts
        grids={
            "itps": (10.0, 30.0, 100.0, 300.0, 1000.0, 3000.0),
            "dynaguide-scene": (4.0, 8.0, 16.0, 32.0, 64.0, 128.0),  # widened below 16: 16 won on 16 … 128
            "dynaguide-scene-repeat-tuned": (4.0, 8.0, 16.0, 32.0, 64.0, 128.0),  # renoise's grid: like for like
        },
        videos=("dynaguide-lift_red", "rank4-lift_red", "dynaguide-scene-lift_red"),
    ),
    "exp3": Experiment(
        "exp3",
        "Exp 3 — underspecified goals (goal set: 20 renders of the target's outcome, everything else random)",
        [Target(b, (b,), reset_target=b, goal_kind="underspecified") for b in ARTICULATED],
        [BASE, DYNAGUIDE_TUNED, RANK, GC, GC_HER],
        [Target(b, (b,), reset_target=b, goal_kind="underspecified") for b in ("drawer_open", "button_on")],
        grids={"dynaguide": (4.0, 8.0, 16.0, 32.0, 64.0, 128.0)},  # widened below 16: the smaller policies chose 16
        paper=_exp3_paper,
        videos=("dynaguide-switch_on", "gc-switch_on"),
    ),
    "exp4": Experiment(
        "exp4",
        "Exp 4 — several objectives (seek any of; avoid), unconstrained resets",
        [
            Target("button-or-switch", _part("button") + _part("switch")),
            Target("button-or-door", _part("button") + _part("door")),
            Target("switch-or-button-or-door", _part("switch") + _part("button") + _part("door")),
            Target("no-drawer", avoid=_part("drawer")),
            Target("no-door", avoid=_part("door")),
            Target("no-drawer-no-door", avoid=_part("drawer") + _part("door")),
        ],
        [BASE, DYNAGUIDE_TUNED, RANK, CFG, DYNAGUIDE_TO_CHANGE, RANK_TO_CHANGE],
        [Target("button-or-switch", _part("button") + _part("switch"))],
        grids={
            "dynaguide": (16.0, 32.0, 64.0, 128.0),
            "cfg": (1.0, 2.0, 4.0),
            "dynaguide-to-change": (4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0),  # widened: policies chose 16 and 128
        },
        paper={
            ("button-or-switch", "dynaguide"): "≈0.80",
            ("button-or-door", "dynaguide"): "≈0.80",
            ("switch-or-button-or-door", "dynaguide"): "≈0.80",
            ("button-or-switch", "cfg"): "0.55",
            ("button-or-door", "cfg"): "0.65",
            ("switch-or-button-or-door", "cfg"): "0.69",
        },
        videos=("dynaguide-button-or-switch", "dynaguide-no-drawer"),
        stacked=True,
    ),
    "ablations": Experiment(
        "ablations",
        "Ablations — DynaGuide's knobs one at a time on two Exp 1 targets (the others at their validated values)",
        [Target(b, (b,), reset_target=b) for b in ("switch_on", "door_left")],
        _ablation_columns(),
        [],  # nothing is chosen here: every variant is a fixed setting, the reference is the validated one
        by_column=True,
    ),
}


def success(row: dict, target: Target) -> float:
    """A cell's success: a sought behaviour came first; for avoid-only targets, a behaviour other than the
    avoided ones came first (doing nothing is no success). Computed from the row's distribution."""
    d = row["distribution"]
    if target.seek:
        return float(sum(d.get(b, 0.0) for b in target.seek))
    return float(1.0 - sum(d.get(b, 0.0) for b in target.avoid) - d.get("none", 0.0) - d.get("invalid", 0.0))


def invalid_rollouts(rows) -> int:
    """How many of the rows' rollouts were invalid (the validity flag), summed over the rows."""
    return sum(round(r["distribution"].get("invalid", 0.0) * r["n_rollouts"]) for r in rows)


BASELINES = ("rank", "gc", "gc-her", "itps", "cfg")  # methods DynaGuide is compared against (not base, not itself)


def _ratio(scores: dict[str, float], columns: list[Column]) -> str:
    """DynaGuide's success over the strongest baseline's in the same row ("–" if either is missing)."""
    method = {c.key: c.method for c in columns}
    rivals = [v for k, v in scores.items() if method[k] in BASELINES]
    if "dynaguide" not in scores or not rivals:
        return "–"
    best = max(rivals)
    return f"{scores['dynaguide'] / best:.2f}×" if best > 0 else "∞"


def grid_runs(exp: Experiment, column: Column, settings: dict) -> tuple[list[Target], dict[float, list[PlayTableRun]]]:
    """A tuned column's validation cells: the validation targets it applies to, and per value of its grid
    the runs on those targets."""
    targets = [t for t in exp.validation_targets if column.applies_to(t)]
    if not targets:
        raise ValueError(
            f"{exp.name}: the tuned column {column.key!r} applies to none of the validation targets "
            f"{[t.name for t in exp.validation_targets]}; give the experiment a validation target it applies to."
        )
    grid = exp.grids[column.key]
    return targets, {v: [exp.run(column, t, {**settings, column.key: v}, "validation") for t in targets] for v in grid}


def validate(
    exp: Experiment,
    models,
    out: Path,
    settings: dict,
    rollouts: int,
    num_envs: int,
    command: str,
    progress: bool = True,
    reuse: list[Path] = (),
    compact: bool = False,
    workers: int = 1,
) -> dict:
    """Grid of each tuned column on the validation targets and resets; returns settings + the choices."""
    from ...atomic import atomic_write_json
    from ...eval import ResultsFile
    from .runs import evaluate

    path = out / "validation" / "settings.json"
    earlier = json.loads(path.read_text()) if path.exists() else {"settings": {}, "grids": {}}
    chosen = {**settings, **{k: v for k, v in earlier["settings"].items() if k in earlier["grids"]}}
    report = dict(earlier["grids"])  # knobs chosen by an earlier call on other columns are kept
    for column in exp.columns:
        if not column.tuned:
            continue
        targets, runs = grid_runs(exp, column, settings)
        evaluate(
            models,
            [r for rs in runs.values() for r in rs],
            out / "validation",
            rollouts,
            VALIDATION_SEEDS,
            num_envs,
            video_runs=set(),
            command=command,
            progress=progress,
            reuse=list(reuse),
            compact=compact,
            workers=workers,
        )
        rows = ResultsFile(out / "validation" / "results.json").rows
        mean = {v: sum(success(rows[r.name], t) for r, t in zip(rs, targets)) / len(rs) for v, rs in runs.items()}
        chosen[column.key] = max(runs, key=lambda v: (mean[v], -v))  # runs: keyed by the grid's values
        report[column.key] = {"chosen": chosen[column.key], "mean_success": {f"{v:g}": m for v, m in mean.items()}}
    atomic_write_json(
        path,
        {
            "settings": chosen,
            "grids": report,
            "validation_seeds": VALIDATION_SEEDS,
            "rollouts": rollouts,
            "targets": [t.name for t in exp.validation_targets],
        },
    )
    return chosen


def run_experiment(
    exp: Experiment,
    models,
    out: Path,
    settings: dict,
    rollouts: int = 100,
    validation_rollouts: int = 40,
    num_envs: int = 100,
    reuse: list[Path] = (),
    command: str = "",
    progress: bool = True,
    columns: list[str] | None = None,
    targets: list[str] | None = None,
    compact: bool = False,
    workers: int = 1,
) -> Path:
    """Validation, evaluation and report of ``exp`` under ``out``; resumable at every cell.

    ``columns`` / ``targets``: only these method columns / targets now (the report shows every finished
    cell; run again for the rest). ``compact``: plan only for running envs; ``workers``: cells in that
    many one-thread processes (both ``runs.evaluate``). Each call's wall time, by phase, is appended to
    ``out/wall_time.json`` (``wall_time.recorded``) and its sum is reported in results.md.
    """
    from .runs import evaluate
    from .wall_time import recorded

    out = Path(out)
    todo, cells = select(exp, columns, targets)
    with recorded(out, command, lambda: _cells_finished(out), workers=workers, compact=compact) as phase:
        with phase("validation"):
            chosen = validate(
                dataclasses.replace(exp, columns=todo),
                models,
                out,
                settings,
                validation_rollouts,
                min(num_envs, validation_rollouts),
                command,
                progress,
                reuse,
                compact,
                workers,
            )
        runs = exp.runs(todo, cells, chosen)
        with phase("evaluation"):
            evaluate(
                models,
                runs,
                out,
                rollouts,
                EVALUATION_SEEDS,
                num_envs,
                video_runs=set(exp.videos),
                command=command,
                progress=progress,
                reuse=list(reuse),
                compact=compact,
                workers=workers,
            )
    write_report(exp, out, chosen)
    return out / "results.json"


def select(exp: Experiment, columns: list[str] | None, targets: list[str] | None) -> tuple[list[Column], list[Target]]:
    """The columns and targets asked for (None: all), in the experiment's order; unknown names are refused."""
    if columns is not None:
        unknown = sorted(set(columns) - {c.key for c in exp.columns})
        if unknown:
            raise ValueError(f"unknown columns {unknown} for {exp.name}; choose from {[c.key for c in exp.columns]}.")
    if targets is not None:
        unknown = sorted(set(targets) - {t.name for t in exp.targets})
        if unknown:
            raise ValueError(f"unknown targets {unknown} for {exp.name}; choose from {[t.name for t in exp.targets]}.")
    todo = [c for c in exp.columns if columns is None or c.key in columns]
    return todo, [t for t in exp.targets if targets is None or t.name in targets]


def _cells_finished(out: Path) -> int:
    """Rows in the experiment's results files (evaluation and validation)."""
    from ...eval import ResultsFile

    return sum(len(ResultsFile(p).rows) for p in (out / "results.json", out / "validation" / "results.json"))


def write_report(exp: Experiment, out: Path, settings: dict) -> None:
    """results.md (one line per target, one column per method, the paper's number in brackets; one line
    per column for ``by_column`` experiments) and plot.png."""
    from ...atomic import atomic_write_bytes
    from ...eval import ResultsFile, binomial_stderr, grouped_bars, stacked_distribution
    from .wall_time import total_line

    rows = ResultsFile(out / "results.json").rows
    cells = {(t.name, c.key): rows.get(exp.cell_name(c, t)) for t in exp.targets for c in exp.columns}
    scores = {k: success(r, t) for t in exp.targets for k, r in cells.items() if k[0] == t.name and r is not None}
    stderr = {k: binomial_stderr(p, cells[k]["n_rollouts"]) for k, p in scores.items()}
    lines = [
        f"# {exp.title}",
        "",
        "Success ± standard error (the paper's CALVIN number in brackets where it "
        "reports one); bold: the best in the row.",
        "",
    ]
    lines += _variant_table(exp, cells, scores, stderr) if exp.by_column else _method_table(exp, scores, stderr)
    n = sorted({r["n_rollouts"] for r in rows.values()})
    invalid = invalid_rollouts(rows.values())
    lines += [
        "",
        f"{', '.join(map(str, n))} rollouts per cell at the evaluation resets ({EVALUATION_SEEDS}+); "
        f"invalid rollouts in the whole table: {invalid} (never counted as success). Avoid-only targets: success "
        "= a behaviour other than the avoided ones came first (doing nothing is a failure).",
        "",
        "Settings: "
        + json.dumps({k: v for k, v in settings.items() if k != "demo_targets"})
        + " (baselines' knobs chosen on validation resets: validation/settings.json).",
        "",
        "Full distributions per cell: results.json (`dynaguide eval-report results.json`).",
    ]
    timing = total_line(out)
    lines += ["", timing] if timing else []
    atomic_write_bytes(out / "results.md", ("\n".join(lines) + "\n").encode())
    values = {(t, label[c]): (p, stderr[(t, c)]) for (t, c), p in scores.items() for label in [_labels(exp)]}
    grouped_bars([t.name for t in exp.targets], [c.label for c in exp.columns], values, out / "plot.png", exp.title)
    if exp.by_column:
        _frontier_plot(exp, cells, scores, out / "frontier.png")
    if exp.stacked:
        panels = {
            t.name: {c.key: cells[(t.name, c.key)] for c in exp.columns if cells[(t.name, c.key)]} for t in exp.targets
        }
        stacked_distribution(panels, out / "stacked.png", exp.title)


def _labels(exp: Experiment) -> dict[str, str]:
    return {c.key: c.label for c in exp.columns}


def _method_table(exp: Experiment, scores: dict, stderr: dict) -> list[str]:
    """One line per target, one column per method, the mean over complete columns, DynaGuide's ratio."""
    lines = [
        "| target | " + " | ".join(c.label for c in exp.columns) + " | DynaGuide / strongest baseline |",
        "|---|" + "|".join("--:" for _ in exp.columns) + "|--:|",
    ]
    means: dict[str, list[float]] = {c.key: [] for c in exp.columns}
    for t in exp.targets:
        row = {c.key: scores[(t.name, c.key)] for c in exp.columns if (t.name, c.key) in scores}
        best = max(row.values(), default=None)
        line = []
        for c in exp.columns:
            if c.key not in row:
                line.append("–")
                continue
            p = row[c.key]
            means[c.key].append(p)
            cell = f"{p:.2f} ± {stderr[(t.name, c.key)]:.2f}"
            cell = f"**{cell}**" if p == best else cell
            paper = exp.paper.get((t.name, c.key))
            line.append(cell + (f" [{paper}]" if paper else ""))
        lines.append(f"| {t.name} | " + " | ".join(line) + f" | {_ratio(row, exp.columns)} |")
    mean = {k: sum(v) / len(v) for k, v in means.items() if len(v) == len(exp.targets)}  # complete columns only
    partial = {
        k: f"{sum(v) / len(v):.2f} ({len(v)} of {len(exp.targets)})"
        for k, v in means.items()
        if 0 < len(v) < len(exp.targets)
    }
    lines.append(
        "| **mean** | "
        + " | ".join(f"{mean[c.key]:.2f}" if c.key in mean else partial.get(c.key, "–") for c in exp.columns)
        + f" | {_ratio(mean, exp.columns)} |"
    )
    return lines


def _variant_summary(
    exp: Experiment, cells: dict, scores: dict
) -> list[tuple[Column, int, float | None, float | None]]:
    """Per column (variant): (column, targets done, mean success over them, the policy's time per chunk call
    relative to the base policy's in the same table — measured, not idle: a ratio of wall times)."""
    names = [t.name for t in exp.targets]
    cost = {
        c.key: [r["timings"]["policy_s_per_chunk_call"] for t in names if (r := cells[(t, c.key)]) and "timings" in r]
        for c in exp.columns
    }
    base = [v for c in exp.columns if c.method == "base" for v in cost[c.key]]
    base_cost = sum(base) / len(base) if base else None
    out = []
    for c in exp.columns:
        done = [scores[(t, c.key)] for t in names if (t, c.key) in scores]
        mean = sum(done) / len(done) if done else None
        ratio = sum(cost[c.key]) / len(cost[c.key]) / base_cost if base_cost and cost[c.key] else None
        out.append((c, len(done), mean, ratio))
    return out


def _variant_table(exp: Experiment, cells: dict, scores: dict, stderr: dict) -> list[str]:
    """One line per column (variant), one column per target, the mean, and the policy's time per chunk
    relative to the base policy's."""
    names = [t.name for t in exp.targets]
    lines = [
        "| variant | " + " | ".join(names) + " | mean | policy time per chunk / base |",
        "|---|" + "|".join("--:" for _ in names) + "|--:|--:|",
    ]
    for c, done, mean, ratio in _variant_summary(exp, cells, scores):
        if not done:
            lines.append(f"| {c.label} | " + " | ".join("–" for _ in names) + " | – | – |")
            continue
        line = [f"{scores[(t, c.key)]:.2f} ± {stderr[(t, c.key)]:.2f}" if (t, c.key) in scores else "–" for t in names]
        mean_cell = f"{mean:.2f}" + ("" if done == len(names) else f" ({done})")
        lines.append(
            f"| {c.label} | " + " | ".join(line) + f" | {mean_cell} | {'–' if ratio is None else f'{ratio:.1f}×'} |"
        )
    return lines


def _frontier_plot(exp: Experiment, cells: dict, scores: dict, path: Path) -> None:
    """Mean success against the policy's time per chunk / base, one labelled point per variant done on every target."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    points = [(c, m, r) for c, done, m, r in _variant_summary(exp, cells, scores) if done == len(exp.targets) and r]
    if not points:
        return
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    for c, mean, ratio in points:
        ax.scatter(ratio, mean, color="tab:gray" if c.method == "base" else "tab:blue")
        ax.annotate(c.label.split(" (")[0], (ratio, mean), fontsize=7, xytext=(3, 3), textcoords="offset points")
    ax.set_xscale("log")
    ax.set_xlabel("policy time per chunk / base policy's (measured)")
    ax.set_ylabel(f"mean success over {', '.join(t.name for t in exp.targets)}")
    ax.set_ylim(0, 1)
    ax.set_title(f"{exp.name}: success against cost")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


DYNAMICS_METHODS = ("dynaguide", "rank")  # the columns that query a dynamics model


def with_dynamics(exp: Experiment, stage: str) -> Experiment:
    """``exp`` with every column that queries a dynamics model steered by the model of ``stage`` instead
    (an ablation's, e.g. ``dynamics_narrow``); each row records the stage in its settings."""
    columns = [dataclasses.replace(c, dynamics=stage) if c.method in DYNAMICS_METHODS else c for c in exp.columns]
    return dataclasses.replace(exp, title=f"{exp.title} — dynamics model: {stage}", columns=columns)


def cmd_experiment(args) -> int:
    import sys

    from ...outdir import check_out_dir
    from ...threads import set_threads
    from .commands import SHIPPED, read_settings
    from .pipeline import PlayTableModels

    if args.name == "exp5" and args.dynamics != "dynamics":
        raise ValueError("--dynamics applies to exp1-exp4 and the ablations; exp5 steers with the main model.")
    if args.name != "exp5" and args.levels:
        raise ValueError("--levels applies to exp5 only (it retrains a base policy per level).")
    if args.name != "exp5" and (args.policy_steps or args.policy_down_dims) and not args.policy_seeds:
        raise ValueError(
            "--policy-steps and --policy-down-dims set the budget of exp5's base policies, or of the ones "
            "--policy-seeds trains; pass --policy-seeds too (e.g. --policy-seeds 0 1 2)."
        )
    over_policies = args.policy_seeds and args.name != "exp5"  # never into the main policy's results
    if args.validated_from and not over_policies:
        raise ValueError("--validated-from applies to exp1-exp4 with --policy-seeds; pass --policy-seeds too.")
    if args.validate_per_policy and not over_policies:
        raise ValueError("--validate-per-policy applies to exp1-exp4 with --policy-seeds; pass --policy-seeds too.")
    if args.validate_per_policy and args.validated_from:
        raise ValueError(
            "--validate-per-policy chooses the tuned knobs on each policy's own validation, --validated-from takes "
            "the main experiment's: pass one of them."
        )
    set_threads(args.threads)
    out = Path(args.out or f"results/playtable/{args.name}" + ("_policies" if over_policies else ""))
    check_out_dir(out, resume=args.resume, overwrite=args.overwrite)
    settings = read_settings(Path(args.settings or SHIPPED / "settings.json"))
    models = PlayTableModels.load(args.root)
    command = "dynaguide " + " ".join(sys.argv[1:])
    if args.name == "exp5":  # its own loop: a base policy per level, then the same cells at each
        from .exp5 import LEVELS, POLICY_DOWN_DIMS, POLICY_STEPS, run_exp5

        run_exp5(
            models,
            out,
            settings,
            tuple(args.levels) if args.levels else LEVELS,
            rollouts=args.rollouts,
            num_envs=args.num_envs,
            command=command,
            compact=args.compact,
            policy_steps=args.policy_steps or POLICY_STEPS,
            policy_down_dims=tuple(args.policy_down_dims or POLICY_DOWN_DIMS),
            workers=args.workers,
            policy_seeds=tuple(args.policy_seeds or (0,)),
        )
        print((out / "results.md").read_text())
        return 0
    exp = EXPERIMENTS[args.name]
    if args.dynamics != "dynamics":
        exp = with_dynamics(exp, args.dynamics)
    for path in args.reuse:
        if not Path(path).is_file():
            raise FileNotFoundError(f"--reuse {path}: no such results file.")
    if args.policy_seeds:  # the cells again with base policies trained per seed (policy_seeds.py)
        from .exp5 import POLICY_DOWN_DIMS, POLICY_STEPS
        from .policy_seeds import run_over_policies

        run_over_policies(
            exp,
            models,
            out,
            settings,
            tuple(args.policy_seeds),
            args.policy_steps or POLICY_STEPS,
            tuple(args.policy_down_dims or POLICY_DOWN_DIMS),
            args.rollouts,
            args.num_envs,
            command,
            columns=args.columns,
            targets=args.targets,
            compact=args.compact,
            workers=args.workers,
            reuse=[Path(p) for p in args.reuse],
            validated_from=Path(args.validated_from) if args.validated_from else None,
            per_policy=args.validate_per_policy,
            validation_rollouts=args.validation_rollouts,
        )
        print((out / "results.md").read_text())
        return 0
    run_experiment(
        exp,
        models,
        out,
        settings,
        args.rollouts,
        args.validation_rollouts,
        args.num_envs,
        [Path(p) for p in args.reuse],
        command=command,
        columns=args.columns,
        targets=args.targets,
        compact=args.compact,
        workers=args.workers,
    )
    print((out / "results.md").read_text())
    return 0


def add_commands(subparsers) -> None:
    from ...argtypes import nonneg_int, positive_int, threads

    p = subparsers.add_parser(
        "experiment", help="one of the paper's experiments on the play table (validated, resumable)"
    )
    p.add_argument(
        "name",
        choices=sorted([*EXPERIMENTS, "exp5"]),
        help="; ".join(f"{k}: {e.title}" for k, e in EXPERIMENTS.items())
        + "; exp5: an under-represented behaviour (a base policy retrained per level, dynaguide.experiments.playtable.exp5)",
    )
    p.add_argument("--root", default="runs/playtable", help="trained play-table stack (with `--stages gc` for GC/CFG)")
    p.add_argument(
        "--out",
        default=None,
        help="results directory (default: results/playtable/<name>, with --policy-seeds <name>_policies)",
    )
    p.add_argument("--settings", default=None, help="DynaGuide's validated settings.json (default: the shipped one)")
    p.add_argument("--rollouts", type=positive_int, default=100, help="rollouts per cell (evaluation resets)")
    p.add_argument("--validation-rollouts", type=positive_int, default=40, help="rollouts per validation cell")
    p.add_argument("--num-envs", type=positive_int, default=100)
    p.add_argument(
        "--reuse",
        nargs="*",
        default=[],
        help="results.json files whose rows may be reused when their "
        "provenance (settings, resets, models) equals the request's",
    )
    p.add_argument(
        "--columns",
        nargs="*",
        default=None,
        help="only these method columns now (e.g. base dynaguide rank4); the report shows all finished cells",
    )
    p.add_argument("--targets", nargs="*", default=None, help="only these targets now (e.g. switch_on)")
    p.add_argument(
        "--compact",
        action="store_true",
        help="plan only for the envs still running (finished envs leave the policy batch; recorded in each row)",
    )
    p.add_argument(
        "--dynamics",
        default="dynamics",
        choices=DYNAMICS_STAGES,
        help="steer the DynaGuide and ranking columns with this dynamics model (an ablation's; use its own --out)",
    )
    p.add_argument(
        "--levels",
        nargs="+",
        type=float,
        default=None,
        help="exp5: the %% of switch_on's data kept, one base policy each (default: 1 2 5 10 20 100)",
    )
    p.add_argument(
        "--policy-steps",
        type=positive_int,
        default=None,
        help="exp5 and --policy-seeds: optimiser steps of each base policy trained (default: exp5.POLICY_STEPS; "
        "the main pipeline's is 8000)",
    )
    p.add_argument(
        "--policy-down-dims",
        nargs="+",
        type=positive_int,
        default=None,
        help="exp5 and --policy-seeds: the UNet widths of each base policy trained (default: exp5.POLICY_DOWN_DIMS; "
        "the main one is 64 128 256)",
    )
    p.add_argument(
        "--policy-seeds",
        nargs="+",
        type=nonneg_int,
        default=None,
        help="exp5: a base policy per seed at each level, all on the level's data (default: 0; e.g. 0 1 2 "
        "for the spread over three independently trained policies). exp1-exp4: evaluate the cells with a base "
        "policy per seed, trained by exp5's recipe on all the data, instead of the main one "
        "(dynaguide.experiments.playtable.policy_seeds)",
    )
    p.add_argument(
        "--validated-from",
        default=None,
        help="with --policy-seeds: the main experiment's results directory (e.g. results/playtable/exp3); its "
        "tuned columns then steer with the knob it chose on validation with the main policy",
    )
    p.add_argument(
        "--validate-per-policy",
        action="store_true",
        help="with --policy-seeds: choose each tuned column's knob again with every seed's own base policy, on "
        "the experiment's validation targets and resets (<out>/policy-seed<k>/validation/)",
    )
    p.add_argument(
        "--workers",
        type=positive_int,
        default=1,
        help="one-thread processes at once (then --threads is 1 in each): cells, or exp5's levels (each trained "
        "and evaluated) — 2 on a 2-core CPU",
    )
    p.add_argument("--threads", type=threads, default=0)
    p.add_argument("--resume", action="store_true", help="keep finished cells already in --out")
    p.add_argument("--overwrite", action="store_true", help="replace the files this command writes in --out")
    p.set_defaults(func=cmd_experiment)


__all__ = ["EXPERIMENTS", "Experiment", "Target", "Column", "run_experiment", "validate", "write_report", "success"]
