"""Sum of the recorded wall time of every cell an experiment computed (its rows' ``wall_s``, validation included).

    python scripts/playtable/cell_wall_sums.py > results/bench/cell_wall_sums_playtable.txt

Rows reused from another results file are skipped (they were computed once, elsewhere). The rows were
measured under whatever else ran on the cores at the time, so a sum is that experiment's serial cost
as it happened, not an idle-machine figure. The ``*_e2e`` directories (and ``exp2_budget``,
``ablations_scratch`` and ``exp5_budget``, on a faster host) were run end to end in two workers on an idle machine
(``ablations_e2e`` in part in one worker beside a training job; its ``wall_time.json`` records each
invocation's workers): their sum beside their ``wall_time.json`` shows what the workers saved.

Then, for the goal-conditioned baselines (whose networks are not shipped), the evaluation cells of each
experiment by method, reused rows included (their wall time where they were computed). Last, each end-to-end
run's evaluation cells by column (the experiment's column of each cell), so a column's share of the cost is read
off.
"""

import json
from pathlib import Path

from dynaguide.experiments.playtable.paper import EXPERIMENTS

RESULTS = Path("results/playtable")
# each end-to-end run's directory and its experiment
END_TO_END = {
    "exp1_e2e": "exp1",
    "exp2_e2e": "exp2",
    "exp3_e2e": "exp3",
    "exp4_e2e": "exp4",
    "ablations_e2e": "ablations",
    "exp2_budget": "exp2",
    "ablations_scratch": "ablations",
}


def runs(name: str) -> dict:
    return json.loads((RESULTS / name / "results.json").read_text())["runs"]


def print_groups(name: str, groups: dict[str, list[float]]) -> None:
    for group, walls in groups.items():
        print(f"{name} {group}: {len(walls)} cells, {sum(walls) / 60:.1f} min of cell wall time summed")


for name in ("exp1", "exp2", "exp3", "exp4", "ablations", "exp5_2h", "exp5_budget", *END_TO_END):
    total, cells, compacted = 0.0, 0, 0
    for path in sorted((RESULTS / name).rglob("results.json")):
        for row in json.loads(path.read_text())["runs"].values():
            if "reused_from" in row:
                continue
            total += row.get("wall_s") or 0.0
            cells += 1
            compacted += bool(row.get("provenance", {}).get("compact"))
    print(f"{name}: {cells} cells ({compacted} compacted), {total / 60:.1f} min of cell wall time summed")

GOAL_CONDITIONED = ("gc", "gc-her", "cfg")
for name in ("exp1", "exp2", "exp3", "exp4"):
    by_method: dict[str, list[float]] = {}
    for row in runs(name).values():
        if row["method"] in GOAL_CONDITIONED:
            by_method.setdefault(row["method"], []).append(row.get("wall_s") or 0.0)
    print_groups(name, {m: by_method[m] for m in GOAL_CONDITIONED if m in by_method})

for name, experiment in END_TO_END.items():
    exp = EXPERIMENTS[experiment]
    column_of = {exp.cell_name(c, t): c.key for c in exp.columns for t in exp.targets}
    by_column: dict[str, list[float]] = {}
    for cell, row in runs(name).items():
        if "reused_from" not in row:
            by_column.setdefault(column_of[cell], []).append(row.get("wall_s") or 0.0)
    print_groups(name, by_column)
