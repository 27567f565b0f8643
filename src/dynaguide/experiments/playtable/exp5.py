"""Exp 5, an under-represented behaviour: base policies retrained with one behaviour kept at p % of the data.

    dynaguide experiment exp5 --root runs/playtable [--levels 1 2 5 10 20 100] [--rollouts 100] [--workers 2]

For each level p a root ``<root>/exp5/policy<steps>-<widths>/<behaviour>-<p>/`` holds that level's training
data (the main collection's schedule with the behaviour in p % of the rounds,
``collect.behaviour_schedule``; no held-out split, which the level does not use) and a base policy
trained on it with the main pipeline's settings but its own budget (``POLICY_STEPS``, ``POLICY_DOWN_DIMS``). Only the base
policy is deprived, as in the paper: the frozen encoder (copied into the level's root, so its features
are the same φ), the dynamics model and the goal sets are the main root's. Each level is evaluated —
base, sampling and ranking (N = 4), DynaGuide at its validated s, σ, M — on the evaluation resets where
the behaviour is possible, into ``<out>/<behaviour>-<p>/results.json`` (one results file per level, so
levels run in separate worker processes); ``<out>/results.md`` and ``plot.png`` put success against p.
Level 100 is the same recipe on all the data: the reference the deprived levels are read against.

Cost on the 2-core CPU: the main pipeline's 8000-step policy takes 45 min to 2 h per level (by host),
which put the five levels past 4 h; ``POLICY_STEPS`` and ``POLICY_DOWN_DIMS`` are sized so that the six
levels fit 2 h in two workers. Each level's stage times go to ``<out>/<behaviour>-<p>/training.json``,
which also records the budget: an ``out`` refuses levels of another budget.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import re
import shutil
from pathlib import Path

from .runs import EVALUATION_SEEDS, PlayTableRun

LEVELS = (1.0, 2.0, 5.0, 10.0, 20.0, 100.0)  # % of the behaviour's share kept (the paper also has 40, 60, 80)
BEHAVIOUR = "switch_on"
# Each level's base policy budget, chosen for time alone before any level was evaluated: on this 2-core
# CPU (AVX2) with two workers, a step of the main policy (64, 128, 256) costs 0.95 s and of this one 0.38 s,
# so 3000 steps (19 min) leave the six levels inside 2 h with their data and evaluations.
POLICY_STEPS = 3000
POLICY_DOWN_DIMS = (32, 64, 128)
COLUMNS = ("base", "rank4", "dynaguide")
VIDEO_COLUMNS = ("dynaguide",)  # each level's GIF: what steering makes of the deprived policy (≈ 1.2 MB each)


def level_name(behaviour: str, percent: float, seed: int = 0) -> str:
    """``switch_on-1``; a base policy trained with another seed on the same data: ``switch_on-1-seed2``."""
    return f"{behaviour}-{percent:g}" + (f"-seed{seed}" if seed else "")


_LEVEL_NAME = re.compile(r"(?P<behaviour>.+)-(?P<percent>[0-9.]+)(?:-seed(?P<seed>[0-9]+))?")


def parse_level_name(name: str) -> tuple[str, float, int]:
    """The inverse of :func:`level_name`: (behaviour, percent, seed)."""
    m = _LEVEL_NAME.fullmatch(name)
    if m is None:
        raise ValueError(f"{name!r} is not a level name (<behaviour>-<percent>[-seed<k>]).")
    return m["behaviour"], float(m["percent"]), int(m["seed"] or 0)


def level_config(
    main, behaviour: str, percent: float, policy_steps: int = POLICY_STEPS, down_dims=POLICY_DOWN_DIMS, seed: int = 0
):  # fmt: skip
    """The level's pipeline settings: the main ones, its data deprived, its own policy budget, policy seed and root.

    The data depend on the level alone (the collection's seed is the main one), so the policies of one
    level's seeds differ only in their initialisation and batch order: independently trained on the same data."""
    budget = "policy" + "-".join(str(d) for d in (policy_steps, *down_dims))
    return dataclasses.replace(
        main,
        root=str(Path(main.root) / "exp5" / budget / level_name(behaviour, percent, seed)),
        behaviour_share={behaviour: float(percent)},
        policy_down_dims=tuple(int(d) for d in down_dims),
        policy=dataclasses.replace(main.policy, steps=int(policy_steps), seed=main.policy.seed + int(seed)),
    )


def train_level(
    models, behaviour: str, percent: float, policy_steps: int = POLICY_STEPS, down_dims=POLICY_DOWN_DIMS,
    progress: bool = True, seed: int = 0,
) -> tuple[Path, dict[str, float]]:  # fmt: skip
    """The level's root: its data and base policy (resumable); the main root's encoder copied in.
    Returns the root and the seconds of each stage that had work to do now (a cached stage is not timed)."""
    return prepare_level(models, behaviour, percent, policy_steps, down_dims, progress, seed, ("features", "policy"))


def prepare_level(
    models, behaviour: str, percent: float, policy_steps: int = POLICY_STEPS, down_dims=POLICY_DOWN_DIMS,
    progress: bool = True, seed: int = 0, stages: tuple[str, ...] = ("features",),
) -> tuple[Path, dict[str, float]]:  # fmt: skip
    """The level's root with its data collected and ``stages`` run (by default its features only: what
    a later seed copies, so preparing seed 0 first keeps parallel seeds from collecting the same data).
    Returns the root and the seconds of each stage that had work to do now."""
    import time

    from .pipeline import collect, run_pipeline

    cfg = level_config(models.config, behaviour, percent, policy_steps, down_dims, seed)
    root = Path(cfg.root)
    if cfg.differs_from_saved():
        raise ValueError(f"{root} was built with other settings (pipeline.json); move it away or pass another --root.")
    if not (root / "encoder" / "config.json").exists():
        shutil.copytree(
            Path(models.config.root) / "encoder", root / "encoder", ignore=shutil.ignore_patterns("*.train")
        )
    if seed:
        _copy_level_data(level_config(models.config, behaviour, percent, policy_steps, down_dims), cfg)
    cfg.save()
    t0 = time.time()
    collected = collect(cfg, progress, heldout=False)
    seconds = {"collect": time.time() - t0} if collected else {}
    seconds.update(run_pipeline(cfg, progress=progress, stages=stages))
    return root, seconds


def _copy_level_data(source, cfg) -> None:
    """Seed k of a level trains on seed 0's data: copy its collection when it is complete, and its feature
    cache (the same files collect and features would write; both check them again: a cache keyed to other
    data or another encoder is rebuilt), else collect here."""
    from ...data.store import EpisodeReader
    from .pipeline import feature_path

    src, dst = Path(source.root) / "train.hdf5", Path(cfg.root) / "train.hdf5"
    if dst.exists() or not src.exists() or len(EpisodeReader(src)) < source.train_episodes:
        return
    _copy_file(src, dst)
    features = feature_path(source, "train.hdf5")
    if features.exists() and not feature_path(cfg, "train.hdf5").exists():
        _copy_file(features, feature_path(cfg, "train.hdf5"))


def _copy_file(src: Path, dst: Path) -> None:
    """Copy through a temporary sibling, so an interrupted copy never leaves a complete-looking ``dst``."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    part = dst.with_name(dst.name + ".part")
    shutil.copyfile(src, part)
    part.replace(dst)


def level_models(models, root: Path):
    """The main stack with the level's base policy in place of the main one."""
    from ...policy import load_policy
    from .config import PlayTablePipelineConfig

    cfg = PlayTablePipelineConfig.load(root)
    cfg.root = str(root)
    return dataclasses.replace(models, config=cfg, policy=load_policy(root / "policy" / "model"))


def level_runs(settings: dict, behaviour: str, percent: float, seed: int = 0) -> list[PlayTableRun]:
    tag = level_name(behaviour, percent, seed)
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
    policy_steps: int = POLICY_STEPS,
    policy_down_dims: tuple[int, ...] = POLICY_DOWN_DIMS,
    workers: int = 1,
    policy_seeds: tuple[int, ...] = (0,),
) -> Path:
    """Train (resumable) and evaluate every level; the report covers every level finished under ``out``
    (its wall time: every invocation's, ``wall_time.json``).

    ``policy_seeds``: a base policy per seed at every level (seed 0 is the level's main one; the others
    train on the same data and are reported as the spread over independently trained policies).
    ``workers`` > 1 runs (level, seed) jobs in that many one-thread processes (each reloads the stack from
    ``models.config.root`` and logs its progress bars to ``log.txt`` in the level's root)."""
    out = Path(out)
    for percent in levels:
        if not 0 < percent <= 100:
            raise ValueError(f"levels are percentages in (0, 100], got {percent!r}.")
    levels = tuple({level_name(behaviour, p): float(p) for p in levels}.values())  # 5 and 5.0: one level, one root
    if policy_steps < 1:
        raise ValueError(f"policy_steps must be >= 1, got {policy_steps!r}.")
    if not policy_down_dims or min(policy_down_dims) < 1:
        raise ValueError(f"policy_down_dims must be positive widths, got {policy_down_dims!r}.")
    if not policy_seeds or min(policy_seeds) < 0:
        raise ValueError(f"policy_seeds must be seeds >= 0, got {policy_seeds!r}.")
    jobs = [(p, int(k)) for p in levels for k in dict.fromkeys(policy_seeds)]
    job = dict(
        settings=settings, behaviour=behaviour, rollouts=rollouts, num_envs=num_envs, command=command,
        compact=compact, policy_steps=policy_steps, policy_down_dims=tuple(policy_down_dims),
    )  # fmt: skip
    for percent, seed in jobs:
        check_level_out(out, behaviour, percent, policy_steps, policy_down_dims, seed)
    from ...eval import ResultsFile
    from .wall_time import recorded

    count = lambda: sum(len(ResultsFile(p).rows) for p in out.glob(f"{behaviour}-*/results.json"))
    try:
        with recorded(out, command, count, workers=workers, compact=compact) as phase, phase("levels"):
            if workers <= 1:
                for percent, seed in jobs:
                    run_level(models, out, percent, progress=progress, seed=seed, **job)
            else:
                from .workers import run_in_workers

                # seed 0's data first where later seeds will copy them (else two workers would collect them)
                shared = [p for p in levels if any(k for q, k in jobs if q == p)]
                prepare = [(_prepare_worker, [], (behaviour, p, policy_steps, tuple(policy_down_dims))) for p in shared]
                run_in_workers(models, prepare, workers, progress, desc="exp5 data")
                tasks = [(_level_worker, level_runs(settings, behaviour, p, k), (out, p, k, job)) for p, k in jobs]
                run_in_workers(models, tasks, workers, progress, desc="exp5 levels")
    finally:  # the levels finished so far are reported even when one fails or is interrupted
        write_report(out, behaviour, settings)
    return out / "results.md"


def budget_record(policy_steps: int, down_dims) -> dict:
    """A level's policy budget as ``training.json`` records it."""
    return {"policy_steps": int(policy_steps), "policy_down_dims": [int(d) for d in down_dims]}


def check_level_out(out: Path, behaviour: str, percent: float, policy_steps: int, down_dims, seed: int = 0) -> None:
    """Refuse to put a level's rows beside rows of a base policy trained with another budget."""
    check_budget(Path(out) / level_name(behaviour, percent, seed), policy_steps, down_dims)


def check_budget(level_out: Path, policy_steps: int, down_dims) -> None:
    """Refuse ``level_out`` when its rows (``training.json``) come from a base policy of another budget."""
    record = level_out / "training.json"
    budget = budget_record(policy_steps, down_dims)
    if record.exists():
        saved = json.loads(record.read_text())
        found = {k: saved.get(k) for k in budget}
    elif (level_out / "results.json").exists():
        found = "not recorded"
    else:
        return
    if found != budget:
        raise ValueError(
            f"{level_out} holds a level whose base policy had another budget ({found}; asked: {budget}); "
            "pass another --out, or that budget (--policy-steps, --policy-down-dims)."
        )


def run_level(models, out: Path, percent: float, *, settings, behaviour, rollouts, num_envs, command, compact,
              policy_steps, policy_down_dims, progress=True, seed=0) -> None:  # fmt: skip
    """One level (one policy seed): train its base policy (resumable), record the stage times, evaluate its
    three cells (``run_exp5`` has checked every level's ``out`` against the budget first)."""
    from .runs import evaluate

    root, seconds = train_level(models, behaviour, percent, policy_steps, policy_down_dims, progress, seed)
    tag = level_name(behaviour, percent, seed)
    level_out = Path(out) / tag
    record_training(level_out, seconds, policy_steps, policy_down_dims, command)
    evaluate(
        level_models(models, root),
        level_runs(settings, behaviour, percent, seed),
        level_out,
        rollouts,
        EVALUATION_SEEDS,
        num_envs,
        video_runs=set() if seed else {f"{c}-{tag}" for c in VIDEO_COLUMNS},  # the other seeds: numbers only
        command=command,
        progress=progress,
        compact=compact,
    )


def record_training(level_out: Path, seconds: dict[str, float], policy_steps: int, down_dims, command: str) -> None:
    """Record this call's stage seconds in ``level_out/training.json`` beside the policy's budget, keeping
    the earlier calls' stages. A stage timed again replaces its earlier time: it finished before (only a
    finished call records), so it was run again from scratch (its root rebuilt), not resumed. A stage killed
    and resumed counts only its resumed part."""
    from ...atomic import atomic_write_bytes
    from ...host import host  # the weights trained depend on it (dynaguide.host)

    level_out.mkdir(parents=True, exist_ok=True)
    record = level_out / "training.json"
    earlier = json.loads(record.read_text())["seconds"] if record.exists() else {}
    if seconds or not record.exists():
        merged = {**earlier, **seconds}
        entry = {**budget_record(policy_steps, down_dims), "seconds": merged, "command": command, "host": host()}
        atomic_write_bytes(record, (json.dumps(entry, indent=1) + "\n").encode())


def _level_worker(models, out: Path, percent: float, seed: int, job: dict) -> None:
    """One level in a worker process (``workers.run_in_workers``), its progress bars in the level's log."""
    with level_log(models, job["behaviour"], percent, job["policy_steps"], job["policy_down_dims"], seed):
        run_level(models, out, percent, progress=True, seed=seed, **job)


def _prepare_worker(models, behaviour: str, percent: float, policy_steps: int, down_dims) -> None:
    """Seed 0's data of one level in a worker process, logged like ``_level_worker``."""
    with level_log(models, behaviour, percent, policy_steps, down_dims):
        prepare_level(models, behaviour, percent, policy_steps, down_dims)


@contextlib.contextmanager
def level_log(models, behaviour: str, percent: float, policy_steps: int, down_dims, seed: int = 0):
    """Send stdout and stderr (the progress bars) to ``log.txt`` in the level's root while the block runs."""
    cfg = level_config(models.config, behaviour, percent, policy_steps, down_dims, seed)
    log = Path(cfg.root) / "log.txt"
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "a") as f, contextlib.redirect_stderr(f), contextlib.redirect_stdout(f):
        yield


def cost_table(out: Path, behaviour: str, jobs: list[tuple[float, int]]) -> list[str]:
    """Markdown lines: each (level, policy seed)'s base-policy budget and wall time per stage
    (``training.json``, the rows' ``wall_s``)."""
    from ...eval import ResultsFile

    lines = [
        "",
        "| % kept | policy seed | policy budget | collect | features | policy | cells | level |",
        "|--:|--:|--|--:|--:|--:|--:|--:|",
    ]
    minutes = lambda s: f"{s / 60:.1f} min" if s else "–"
    for percent, seed in jobs:
        level_out = out / level_name(behaviour, percent, seed)
        record = json.loads((level_out / "training.json").read_text()) if (level_out / "training.json").exists() else {}
        seconds = record.get("seconds", {})
        cells = sum(r.get("wall_s") or 0.0 for r in ResultsFile(level_out / "results.json").rows.values())
        stages = [seconds.get(k, 0.0) for k in ("collect", "features", "policy")]
        budget = f"{record.get('policy_steps', '?')} steps, {record.get('policy_down_dims', '?')}"
        row = [minutes(x) for x in (*stages, cells, (sum(stages) + cells) * all(stages))]
        lines.append(f"| {percent:g} | {seed} | {budget} | " + " | ".join(row) + " |")
    return lines + [
        "",
        "(wall time in one worker process; – where a stage's time was not recorded, e.g. run before it was, "
        "or not done: a later seed copies its level's data and features)",
    ]


def _success(row: dict | None, behaviour: str) -> float | None:
    return None if row is None else row["distribution"].get(behaviour, 0.0)


def seed_table(found: dict[tuple[float, int], dict], behaviour: str) -> list[str]:
    """Markdown lines for the levels with several base policies: each column's mean ± sample standard
    deviation over the policies (the spread between training runs, not a standard error), and each value."""
    from ...eval import mean_sd

    levels = sorted({p for p, k in found if sum(q == p for q, _ in found) > 1})
    if not levels:
        return []
    lines = [
        "",
        "Levels with several independently trained base policies (same data, policy seeds differ): "
        "mean ± standard deviation over the policies [each policy's success, seed 0 first]",
        "",
        "| % kept | policies | " + " | ".join(COLUMNS) + " |",
        "|--:|--:|" + "|".join("--:" for _ in COLUMNS) + "|",
    ]
    for percent in levels:
        seeds = sorted(k for p, k in found if p == percent)
        cells = []
        for c in COLUMNS:
            values = [v for k in seeds if (v := _success(found[percent, k][c], behaviour)) is not None]
            if not values:
                cells.append("–")
                continue
            mean, sd = mean_sd(values)
            cells.append(f"{mean:.2f} ± {sd:.2f} [" + ", ".join(f"{v:.2f}" for v in values) + "]")
        lines.append(f"| {percent:g} | {len(seeds)} | " + " | ".join(cells) + " |")
    return lines


def write_report(out: Path, behaviour: str, settings: dict) -> None:
    """results.md (success per level and method ± s.e.) and plot.png (success against p) of every level run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ...atomic import atomic_write_bytes
    from ...eval import ResultsFile, binomial_stderr
    from .wall_time import total_line

    found: dict[tuple[float, int], dict] = {}  # (percent, policy seed) -> column -> row
    for path in sorted(out.glob(f"{behaviour}-*/results.json")):
        _, percent, seed = parse_level_name(path.parent.name)
        rows = ResultsFile(path).rows
        found[percent, seed] = {c: rows.get(f"{c}-{path.parent.name}") for c in COLUMNS}
    main = {p: cells for (p, k), cells in found.items() if k == 0}  # the table and plot: seed 0, as before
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
    for percent in sorted(main):
        cells = []
        for c in COLUMNS:
            row = main[percent][c]
            if row is None:
                cells.append("–")
                continue
            p, n = row["distribution"].get(behaviour, 0.0), row["n_rollouts"]
            se = binomial_stderr(p, n)
            curves[c].append((percent, p, se))
            cells.append(f"{p:.2f} ± {se:.2f}")
        dg, rank = (main[percent][c] for c in ("dynaguide", "rank4"))
        ratio = "–"
        if dg is not None and rank is not None:
            r = rank["distribution"].get(behaviour, 0.0)
            ratio = f"{dg['distribution'].get(behaviour, 0.0) / r:.2f}×" if r > 0 else "∞"
        lines.append(f"| {percent:g} | " + " | ".join(cells) + f" | {ratio} |")
    lines += ["", "Settings: " + json.dumps({k: settings[k] for k in ("scale", "sigma", "repeats")})]
    timing = total_line(out)
    lines += ["", timing] if timing else []
    lines += seed_table(found, behaviour)
    lines += cost_table(out, behaviour, sorted(found))
    gifs = [g for p in sorted(main) for g in sorted((out / level_name(behaviour, p) / "videos").glob("*.gif"))]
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
