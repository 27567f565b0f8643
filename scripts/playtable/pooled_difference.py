"""Two columns of an experiment run over several base policies, compared with their rollouts pooled.

Each cell is pooled over the policies' rollouts (success = the rollouts' mean), and the difference between
two columns is given in standard errors of that difference: a standard error of rollouts, not of training
runs (the spread between policies is in the experiment's own results.md).

    python scripts/playtable/pooled_difference.py ablations results/playtable/ablations_policies/retrained_main_dynamics:dynaguide \
        results/playtable/ablations_policies:dynaguide-no-noise results/playtable/ablations_policies:dynaguide-full \
        results/playtable/ablations_policies:dynaguide-narrow results/playtable/ablations_policies:dynaguide-light \
        results/playtable/ablations_policies:dynaguide > results/playtable/analysis/dynamics_variants_pooled.txt

The first DIR:COLUMN is the reference; every other one is compared with it, target by target.
"""

import argparse
import math

from dynaguide.eval import ResultsFile
from dynaguide.experiments.playtable import paper
from dynaguide.experiments.playtable.policy_seeds import seed_dir, seeds_found


def pooled(exp, out: str, key: str, target) -> tuple[float, int]:
    """Success pooled over every policy's rollouts of the cell, and the number of rollouts."""
    column = next(c for c in exp.columns if c.key == key)
    rows = [
        ResultsFile(seed_dir(out, k) / "results.json").rows[exp.cell_name(column, target)] for k in seeds_found(out)
    ]
    n = sum(r["n_rollouts"] for r in rows)
    return sum(paper.success(r, target) * r["n_rollouts"] for r in rows) / n, n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("experiment", choices=sorted(paper.EXPERIMENTS))
    parser.add_argument("columns", nargs="+", help="DIR:COLUMN, the reference first")
    args = parser.parse_args()
    exp = paper.EXPERIMENTS[args.experiment]
    (ref_dir, ref_key), *others = [c.rsplit(":", 1) for c in args.columns]
    for target in exp.targets:
        p0, n0 = pooled(exp, ref_dir, ref_key, target)
        print(f"{target.name}: reference {ref_dir}:{ref_key} {p0:.3f} (n = {n0})")
        for out, key in others:
            p, n = pooled(exp, out, key, target)
            se = math.sqrt(p * (1 - p) / n + p0 * (1 - p0) / n0)
            print(f"  {out}:{key} {p:.3f} (n = {n}), difference {p - p0:+.3f} = {(p - p0) / se:+.1f} standard errors")


if __name__ == "__main__":
    main()
