"""An experiment over several independently trained base policies: how much of a result is one policy's luck.

    dynaguide experiment exp1 --policy-seeds 0 1 2 --columns base dynaguide [--targets ...] \\
        --out results/playtable/exp1_policies [--workers 2]

Exp 1–4 evaluate the main base policy. With ``--policy-seeds`` an experiment's cells are evaluated
instead with base policies trained by Exp 5's recipe on all the play data. They *are* Exp 5's
level-100 policies (``exp5.train_level(…, 100)``, the same roots, so each is trained once for both),
one per seed, at the budget ``--policy-steps`` / ``--policy-down-dims``. Exp 5's budget is the default
because three trainings of the main policy (8000 steps, widths 64 128 256) do not fit the CPU budget.
The encoder, dynamics model, goal sets and DynaGuide's settings (validated with the main policy) are
the main stack's; only the base policy changes.

Each policy's cells go to ``<out>/policy-seed<k>/`` (``results.json``, the experiment's ``results.md``,
``training.json``). ``<out>/results.md`` gives per cell the mean ± standard deviation over the
policies and each policy's value; ``<out>/plot.png`` shows the same as bars. Columns whose knob is
chosen on validation (``Column.tuned``, ``Column.scale_of``) are refused unless ``--validated-from`` names
the main experiment's results: then they steer with the knob that experiment chose with the main policy
(``<dir>/validation/settings.json``), taken as given the way DynaGuide's s is, and not chosen again.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from ...baselines.gc import GOAL_POLICIES
from .exp5 import (
    BEHAVIOUR,
    POLICY_DOWN_DIMS,
    POLICY_STEPS,
    check_budget,
    level_config,
    level_log,
    level_models,
    prepare_level,
    record_training,
    train_level,
)
from .paper import Column, Experiment, invalid_rollouts, select, success, write_report
from .runs import EVALUATION_SEEDS

ALL_DATA = 100.0  # Exp 5's level with switch_on at its full share: the main collection's schedule


def seed_dir(out: Path, seed: int) -> Path:
    """Where the cells of the base policy of ``seed`` go."""
    return Path(out) / f"policy-seed{seed}"


def seeds_found(out: Path) -> list[int]:
    """The seeds with a directory under ``out``."""
    names = (p.name for p in Path(out).glob("policy-seed*") if p.is_dir())
    return sorted(int(m[1]) for n in names if (m := re.fullmatch(r"policy-seed([0-9]+)", n)))


def spread_columns(exp: Experiment, chosen: dict | None = None) -> list[Column]:
    """The columns that can be run per policy: sampling the base policy (not a goal-conditioned network),
    with fixed knobs, or with a knob in ``chosen`` (the main experiment's validation, ``main_choices``)."""
    known = lambda key: key is None or key in (chosen or {})
    return [
        c
        for c in exp.columns
        if c.method not in GOAL_POLICIES and known(c.key if c.tuned else None) and known(c.scale_of)
    ]


def main_choices(exp: Experiment, main_out: Path, models) -> dict[str, float]:
    """The knobs the main experiment chose on validation (``<main_out>/validation/settings.json``) for the
    columns that sample the base policy; refused unless every validation row of those was rolled out with
    this stack's main base policy and encoder. (A goal-conditioned network's rows, CFG's, record its own
    weights as their policy: they are neither checked nor taken.)"""
    from ...eval import ResultsFile

    path = Path(main_out) / "validation"
    if not (path / "settings.json").is_file():
        raise FileNotFoundError(
            f"--validated-from {main_out}: no validation/settings.json (run the experiment there first)."
        )
    record = json.loads((path / "settings.json").read_text())
    fingerprints = models.fingerprints()  # hashes every weight: once
    main = {k: fingerprints[k] for k in ("policy", "encoder")}
    rows = ResultsFile(path / "results.json").rows.values() if (path / "results.json").is_file() else []
    rows = [r for r in rows if r["method"] not in GOAL_POLICIES]
    if not rows or any({k: r["provenance"]["models"].get(k) for k in main} != main for r in rows):
        raise ValueError(f"--validated-from {main_out}: its validation was not run with this stack's main base policy.")
    steered = {c.key for c in exp.columns if c.method not in GOAL_POLICIES}
    return {k: record["settings"][k] for k in record["grids"] if k in steered}


def run_over_policies(
    exp: Experiment,
    models,
    out: Path,
    settings: dict,
    seeds: tuple[int, ...],
    policy_steps: int = POLICY_STEPS,
    policy_down_dims: tuple[int, ...] = POLICY_DOWN_DIMS,
    rollouts: int = 100,
    num_envs: int = 100,
    command: str = "",
    progress: bool = True,
    columns: list[str] | None = None,
    targets: list[str] | None = None,
    compact: bool = False,
    workers: int = 1,
    reuse: list[Path] = (),
    validated_from: Path | None = None,
) -> Path:
    """Train (resumable) a base policy per seed, evaluate the chosen cells with each, report the spread.

    Resumable at every cell. ``workers`` > 1: the trainings, then every (policy, cell), in that many
    one-thread processes. ``reuse``: results files whose rows serve a cell when their provenance (its
    policy's weights included) equals the cell's, e.g. Exp 5's level-100 rows for switch_on. Each call's
    wall time, by phase, is appended to ``out/wall_time.json``."""
    from ...eval import ResultsFile
    from .runs import evaluate
    from .wall_time import recorded

    out = Path(out)
    earlier = read_chosen(out)  # a resume steers with the knobs the out was started with
    chosen = main_choices(exp, validated_from, models) if validated_from else earlier or {}
    if earlier is not None and chosen != earlier:
        raise ValueError(
            f"{out} steered with the knobs {earlier}; --validated-from gives {chosen}. Pass another --out."
        )
    todo, cells = select(exp, columns, targets)
    refused = [c.key for c in todo if c not in spread_columns(exp, chosen)]
    if refused:
        raise ValueError(
            f"--policy-seeds: the columns {refused} of {exp.name} either choose a knob on validation (pass "
            "--validated-from with the main experiment's results to take the knob it chose) or do not sample "
            f"the base policy; pass --columns from {[c.key for c in spread_columns(exp, chosen)]}."
        )
    if not seeds or min(seeds) < 0:
        raise ValueError(f"policy seeds must be seeds >= 0, got {seeds!r}.")
    if (out / "results.json").exists():
        raise ValueError(f"{out} holds an experiment run with the main base policy; pass another --out.")
    seeds = tuple(dict.fromkeys(int(k) for k in seeds))
    for k in sorted({*seeds, *seeds_found(out)}):  # never one table of policies trained with two budgets
        check_budget(seed_dir(out, k), policy_steps, policy_down_dims)
    if chosen and earlier is None:
        from ...atomic import atomic_write_json

        atomic_write_json(out / CHOSEN, {"from": str(validated_from), "settings": chosen})
    settings = {**settings, **chosen}
    runs = exp.runs(todo, cells, settings)
    job = dict(
        n_rollouts=rollouts, seed_base=EVALUATION_SEEDS, num_envs=num_envs, video_runs=set(), command=command,
        compact=compact, reuse=list(reuse),
    )  # fmt: skip
    count = lambda: sum(len(ResultsFile(seed_dir(out, k) / "results.json").rows) for k in seeds)
    try:
        with recorded(out, command, count, workers=workers, compact=compact) as phase:
            with phase("policies"):
                roots = train_policies(models, out, seeds, policy_steps, policy_down_dims, command, workers, progress)
            with phase("evaluation"):
                if workers > 1:
                    from .workers import run_in_workers

                    tasks = [
                        (_cell_worker, [r], (roots[k], r, {**job, "out_dir": seed_dir(out, k)}))
                        for k in seeds
                        for r in runs
                    ]
                    run_in_workers(models, tasks, workers, progress)
                for k in seeds:  # here: what no worker did (everything, with one worker) and each table
                    evaluate(level_models(models, roots[k]), runs, seed_dir(out, k), progress=progress, **job)
    finally:  # the cells finished so far are reported even when a call fails or is interrupted
        for k in seeds:
            if (seed_dir(out, k) / "results.json").exists():
                write_report(exp, seed_dir(out, k), settings)
        write_spread(exp, out, settings, policy_steps, policy_down_dims)
    return out / "results.md"


CHOSEN = "validated_from.json"  # in out: the main experiment's chosen knobs its tuned columns steer with


def read_chosen(out: Path) -> dict | None:
    """The knobs an earlier call on ``out`` took from the main experiment's validation (None: none taken)."""
    path = Path(out) / CHOSEN
    return json.loads(path.read_text())["settings"] if path.is_file() else None


def train_policies(
    models, out: Path, seeds: tuple[int, ...], policy_steps: int, down_dims, command: str, workers: int, progress: bool
) -> dict[int, Path]:
    """Each seed's base policy on all the data (finished ones are kept), its stage times in its
    ``training.json``; returns each seed's root."""
    if any(seeds):  # seed 0's data first: the later seeds copy them rather than collect them each
        _, seconds = prepare_level(models, BEHAVIOUR, ALL_DATA, policy_steps, down_dims, progress)
        if 0 in seeds:
            record_training(seed_dir(out, 0), seconds, policy_steps, down_dims, command)
    if workers > 1 and len(seeds) > 1:
        from .workers import run_in_workers

        tasks = [(_train_worker, [], (out, k, policy_steps, tuple(down_dims), command)) for k in seeds]
        run_in_workers(models, tasks, workers, progress, desc="base policies")
    else:
        for k in seeds:
            _train(models, out, k, policy_steps, down_dims, command, progress)
    return {k: Path(level_config(models.config, BEHAVIOUR, ALL_DATA, policy_steps, down_dims, k).root) for k in seeds}


def _train(models, out: Path, seed: int, policy_steps: int, down_dims, command: str, progress: bool) -> None:
    _, seconds = train_level(models, BEHAVIOUR, ALL_DATA, policy_steps, down_dims, progress, seed)
    record_training(seed_dir(out, seed), seconds, policy_steps, down_dims, command)


def _train_worker(models, out: Path, seed: int, policy_steps: int, down_dims, command: str) -> None:
    """One seed's training in a worker process, its progress bars in its root's ``log.txt``."""
    with level_log(models, BEHAVIOUR, ALL_DATA, policy_steps, down_dims, seed):
        _train(models, out, seed, policy_steps, down_dims, command, progress=True)


def _cell_worker(models, policy_root: Path, run, job: dict) -> None:
    """One cell with the base policy of ``policy_root`` in a worker process (no table: the parent writes it)."""
    from .runs import evaluate_in_worker

    evaluate_in_worker(level_models(models, policy_root), run, job)


def write_spread(exp: Experiment, out: Path, settings: dict, policy_steps: int, down_dims) -> None:
    """results.md: every cell any policy under ``out`` finished, the mean ± standard deviation over the
    policies that finished it, with each policy's value ("–": not finished), a line per target (per column
    for ``by_column`` experiments: the ablations); the mean averages each policy's mean over the table's
    targets (a policy missing one is left out). plot.png: the same as bars."""
    from ...atomic import atomic_write_bytes
    from ...eval import ResultsFile, grouped_bars, mean_sd
    from .wall_time import total_line

    found = seeds_found(out)
    rows = {k: ResultsFile(seed_dir(out, k) / "results.json").rows for k in found}
    value = lambda k, c, t: success(r, t) if (r := rows[k].get(exp.cell_name(c, t))) else None
    done = lambda c, t: [v for k in found if (v := value(k, c, t)) is not None]
    chosen = read_chosen(out) or {}
    columns = [c for c in spread_columns(exp, chosen) if any(done(c, t) for t in exp.targets)]
    targets = [t for t in exp.targets if any(done(c, t) for c in columns)]
    each = lambda vs: ", ".join("–" if v is None else f"{v:.2f}" for v in vs)
    cell = lambda vs, shown: f"{mean_sd(vs)[0]:.2f} ± {mean_sd(vs)[1]:.2f} [{each(shown)}]"
    lines = [
        f"# {exp.title} — over {len(found)} independently trained base policies",
        "",
        f"Base policies: Exp 5's recipe on all the play data ({policy_steps} steps, UNet widths "
        f"{list(down_dims)}), policy seeds {found}; the encoder, dynamics model, goal sets and DynaGuide's "
        "settings are the main stack's. Per cell: mean ± standard deviation over the policies (the spread "
        "between training runs, not a standard error) [each policy's success, seeds in order]. Each policy's "
        "own table, with standard errors: policy-seed<k>/results.md.",
        "",
    ]
    grid, bars = {}, {}  # (target, column) -> the cell's text; -> (mean, s.d.) for the plot
    for t in targets:
        for c in columns:
            vs = done(c, t)
            grid[(t.name, c.key)] = cell(vs, [value(k, c, t) for k in found]) if vs else "–"
            if vs:
                bars[(t.name, c.label)] = mean_sd(vs)
    means = {}
    for c in columns:  # each policy's mean over the targets, then their spread (policies missing a cell: left out)
        per_policy = [[value(k, c, t) for t in targets if c.applies_to(t)] for k in found]
        shown = [sum(v) / len(v) if v and None not in v else None for v in per_policy]
        vs = [v for v in shown if v is not None]
        means[c.key] = cell(vs, shown) if vs else "–"
    if exp.by_column:  # one line per column (the ablations' variants), targets across
        table = [["variant", *(t.name for t in targets), f"mean ({len(targets)} targets)"]]
        table += [[c.label, *(grid[(t.name, c.key)] for t in targets), means[c.key]] for c in columns]
    else:
        table = [["target", *(c.label for c in columns)]]
        table += [[t.name, *(grid[(t.name, c.key)] for c in columns)] for t in targets]
        table += [[f"**mean** ({len(targets)} targets)", *(means[c.key] for c in columns)]]
    lines += ["| " + " | ".join(table[0]) + " |", "|---|" + "|".join("--:" for _ in table[0][1:]) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in table[1:]]
    settings_line = {k: settings[k] for k in ("scale", "sigma", "repeats") if k in settings}
    every = [r for rs in rows.values() for r in rs.values()]
    n = sorted({r["n_rollouts"] for r in every})
    invalid = invalid_rollouts(every)
    lines += [
        "",
        f"{', '.join(map(str, n))} rollouts per cell and policy at the evaluation resets ({EVALUATION_SEEDS}+); "
        f"invalid rollouts in the whole table: {invalid} (never counted as success). "
        f"DynaGuide's settings: {json.dumps(settings_line)}."
        + (
            f" Knobs chosen on validation with the main base policy, taken as given: {json.dumps(chosen)}."
            if chosen
            else ""
        ),
    ]
    cost = []
    for k in found:
        record = seed_dir(out, k) / "training.json"
        seconds = json.loads(record.read_text())["seconds"] if record.exists() else {}
        cost.append(f"seed {k}: " + (f"{seconds['policy'] / 60:.1f} min" if "policy" in seconds else "not timed here"))
    lines += ["", "Base policy training (one worker): " + "; ".join(cost) + "."]
    timing = total_line(out)
    lines += ["", timing] if timing else []
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "results.md", ("\n".join(lines) + "\n").encode())
    if bars:
        title = f"{exp.name} over {len(found)} base policies (mean ± s.d.)"
        grouped_bars([t.name for t in targets], [c.label for c in columns], bars, out / "plot.png", title)


__all__ = ["run_over_policies", "seed_dir", "write_spread"]
