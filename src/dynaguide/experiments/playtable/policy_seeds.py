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
(``<dir>/validation/settings.json``), taken as given the way DynaGuide's s is, and not chosen again —
or, with ``per_policy`` (``--validate-per-policy``), the knob is chosen again with each seed's own policy,
on the experiment's validation targets and resets (``<out>/policy-seed<k>/validation/``), and that
policy's cells steer with its own choice.
"""

from __future__ import annotations

import dataclasses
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
from .paper import Column, Experiment, grid_runs, invalid_rollouts, select, success, validate, write_report
from .runs import EVALUATION_SEEDS, VALIDATION_SEEDS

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
    per_policy: bool = False,
    validation_rollouts: int = 40,
) -> Path:
    """Train (resumable) a base policy per seed, evaluate the chosen cells with each, report the spread.

    Resumable at every cell. ``workers`` > 1: the trainings, then every (policy, cell), in that many
    one-thread processes. ``reuse``: results files whose rows serve a cell when their provenance (its
    policy's weights included) equals the cell's, e.g. Exp 5's level-100 rows for switch_on. ``per_policy``:
    the tuned columns' knobs chosen per seed (``validate_each``, ``validation_rollouts`` a cell) instead of
    taken from ``validated_from``. Each call's wall time, by phase, is appended to ``out/wall_time.json``."""
    from ...eval import ResultsFile
    from .runs import evaluate
    from .wall_time import recorded

    out = Path(out)
    earlier = read_chosen(out)  # a resume steers with the knobs the out was started with
    if per_policy and (validated_from or earlier is not None):
        raise ValueError(
            f"{out}: its tuned knobs are "
            + ("the main experiment's" if earlier is not None else "taken from --validated-from")
            + "; choose them per policy (--validate-per-policy) into another --out."
        )
    if not per_policy and choices_per_policy(out):
        raise ValueError(
            f"{out} chose its knobs on each policy's own validation; resume it with --validate-per-policy."
        )
    chosen = main_choices(exp, validated_from, models) if validated_from else earlier or {}
    if earlier is not None and chosen != earlier:
        raise ValueError(
            f"{out} steered with the knobs {earlier}; --validated-from gives {chosen}. Pass another --out."
        )
    todo, cells = select(exp, columns, targets)
    known = {c.key: None for c in exp.columns if c.tuned} if per_policy else chosen
    refused = [c.key for c in todo if c not in spread_columns(exp, known)]
    if refused:
        raise ValueError(
            f"--policy-seeds: the columns {refused} of {exp.name} either choose a knob on validation (pass "
            "--validated-from with the main experiment's results to take the knob it chose, or "
            "--validate-per-policy to choose it with each policy) or do not sample the base policy; pass "
            f"--columns from {[c.key for c in spread_columns(exp, known)]}."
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
    steered = {k: seed_settings(out, k, settings) for k in seeds}  # each seed's knobs (per policy: once chosen)
    job = dict(
        n_rollouts=rollouts, seed_base=EVALUATION_SEEDS, num_envs=num_envs, video_runs=set(), command=command,
        compact=compact, reuse=list(reuse),
    )  # fmt: skip
    files = lambda k: (seed_dir(out, k) / "results.json", seed_dir(out, k) / "validation" / "results.json")
    count = lambda: sum(len(ResultsFile(f).rows) for k in seeds for f in files(k))
    try:
        with recorded(out, command, count, workers=workers, compact=compact) as phase:
            with phase("policies"):
                roots = train_policies(models, out, seeds, policy_steps, policy_down_dims, command, workers, progress)
            if per_policy and any(c.tuned for c in todo):
                with phase("validation"):
                    tuned = dataclasses.replace(exp, columns=[c for c in todo if c.tuned])
                    job_v = {**job, "n_rollouts": validation_rollouts}  # reused rows match their resets too
                    steered = validate_each(tuned, models, roots, out, settings, command, workers, progress, job_v)
            runs = {k: exp.runs(todo, cells, steered[k]) for k in seeds}
            with phase("evaluation"):
                if workers > 1:
                    cells_in_workers(models, roots, runs, out, job, workers, progress)
                for k in seeds:  # here: what no worker did (everything, with one worker) and each table
                    evaluate(level_models(models, roots[k]), runs[k], seed_dir(out, k), progress=progress, **job)
    finally:  # the cells finished so far are reported even when a call fails or is interrupted
        for k in seeds:
            if (seed_dir(out, k) / "results.json").exists():
                write_report(exp, seed_dir(out, k), seed_settings(out, k, settings))
        write_spread(exp, out, settings, policy_steps, policy_down_dims)
    return out / "results.md"


CHOSEN = "validated_from.json"  # in out: the main experiment's chosen knobs its tuned columns steer with


def validate_each(
    exp: Experiment,
    models,
    roots: dict[int, Path],
    out: Path,
    settings: dict,
    command: str,
    workers: int,
    progress: bool,
    job: dict,
) -> dict[int, dict]:
    """Each seed's knobs for ``exp``'s tuned columns chosen as the main experiment chooses them
    (``paper.validate``: grid, validation targets, validation resets) but with that seed's base policy,
    into ``<out>/policy-seed<k>/validation/``; returns each seed's settings. ``job``: ``n_rollouts`` a
    cell, and the evaluation's other arguments; its ``reuse`` files serve a grid cell whose provenance (the
    seed's policy, the validation resets) a row there has, e.g. an earlier out's validation on a narrower grid."""
    rollouts, num_envs = job["n_rollouts"], min(job["num_envs"], job["n_rollouts"])
    if workers > 1:  # every seed's grid in the workers; validate() below then finds each row and chooses
        job = {**job, "seed_base": VALIDATION_SEEDS, "num_envs": num_envs}
        grid = [r for c in exp.columns for rs in grid_runs(exp, c, settings)[1].values() for r in rs]
        cells_in_workers(models, roots, {k: grid for k in roots}, out, job, workers, progress, "validation")
    return {
        k: validate(
            exp,
            level_models(models, root),
            seed_dir(out, k),
            settings,
            rollouts,
            num_envs,
            command,
            progress,
            reuse=job["reuse"],
            compact=job["compact"],
        )
        for k, root in roots.items()
    }


def choices_per_policy(out: Path) -> dict[int, dict[str, float]]:
    """The knobs each seed's own validation under ``out`` chose (seeds validated per policy only)."""
    found = {k: seed_dir(out, k) / "validation" / "settings.json" for k in seeds_found(out)}
    found = {k: json.loads(p.read_text()) for k, p in found.items() if p.is_file()}
    return {k: {key: r["settings"][key] for key in r["grids"]} for k, r in found.items()}


def seed_settings(out: Path, seed: int, settings: dict) -> dict:
    """The settings the cells of ``seed`` steer with: ``settings`` with its own validation's choices, if any."""
    return {**settings, **choices_per_policy(out).get(seed, {})}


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


def cells_in_workers(
    models, roots: dict[int, Path], runs: dict[int, list], out: Path, job: dict, workers: int, progress: bool, sub=""
) -> None:
    """Each seed's ``runs`` in one-thread worker processes, with that seed's base policy, their rows into
    ``<out>/policy-seed<k>/<sub>``."""
    from .workers import run_in_workers

    tasks = [
        (_cell_worker, [r], (roots[k], r, {**job, "out_dir": seed_dir(out, k) / sub})) for k in roots for r in runs[k]
    ]
    run_in_workers(models, tasks, workers, progress)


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
    chosen, each_policy = read_chosen(out) or {}, choices_per_policy(out)
    known = {key: None for knobs in each_policy.values() for key in knobs} | chosen
    columns = [c for c in spread_columns(exp, known) if any(done(c, t) for t in exp.targets)]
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
        )
        + (
            " Knobs chosen on each policy's own validation resets (policy-seed<k>/validation/): "
            + "; ".join(f"seed {k}: {json.dumps(v)}" for k, v in sorted(each_policy.items()))
            + "."
            if each_policy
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


__all__ = ["run_over_policies", "seed_dir", "validate_each", "write_spread"]
