"""How far a re-run of an experiment lies from its committed results, cell by cell.

    python scripts/playtable/rerun_agreement.py exp1 results/playtable/exp1 results/playtable/exp1_e2e \
        > results/playtable/exp1_e2e/agreement.txt

For every cell both results files hold (reused rows excluded), the success of each (``paper.success``),
their difference and that difference in standard errors of the difference (binomial, each cell's own n);
then each column's mean over the targets present in both files.
"""

import json
import math
import sys
from pathlib import Path

from dynaguide.eval import binomial_stderr
from dynaguide.experiments.playtable import paper


def rows(directory: str) -> dict:
    return json.loads((Path(directory) / "results.json").read_text())["runs"]


def main(name: str, committed_dir: str, rerun_dir: str) -> None:
    exp = paper.EXPERIMENTS[name]
    committed, rerun = rows(committed_dir), rows(rerun_dir)
    means: dict[str, tuple[list[float], list[float]]] = {}
    print(f"{name}: {rerun_dir} against {committed_dir}")
    print("cell | committed | re-run | difference | in s.e.")
    for column in exp.columns:
        for target in exp.targets:
            cell = exp.cell_name(column, target)
            a, b = committed.get(cell), rerun.get(cell)
            if a is None or b is None or "reused_from" in b:
                continue
            pa, pb = paper.success(a, target), paper.success(b, target)
            se = math.hypot(binomial_stderr(pa, a["n_rollouts"]), binomial_stderr(pb, b["n_rollouts"]))
            z = abs(pb - pa) / se if se else 0.0
            label = cell if cell.endswith(target.name) else f"{cell} ({target.name})"  # a shared base cell
            print(f"{label} | {pa:.2f} | {pb:.2f} | {pb - pa:+.2f} | {z:.2f}")
            committed_means, rerun_means = means.setdefault(column.key, ([], []))
            committed_means.append(pa)
            rerun_means.append(pb)
    print("column | targets | committed mean | re-run mean")
    for key, (pa, pb) in means.items():
        print(f"{key} | {len(pa)} | {sum(pa) / len(pa):.4f} | {sum(pb) / len(pb):.4f}")


if __name__ == "__main__":
    main(*sys.argv[1:4])
