"""How much faster one run's cells ran than another's: the same cells' recorded wall time, side by side.

    python scripts/playtable/wall_ratio.py results/playtable/exp2_e2e results/playtable/exp2_budget \
        > results/playtable/exp2_budget/wall_ratio.txt

For every cell both results files computed (validation included, reused rows excluded) with the same rollouts
(every rollout's label equal), its ``wall_s`` in each and their ratio; then the ratio of the sums. The
cells are the same work, so the ratio measures the host and its load, not the code. Where both runs trained
(a ``training.json`` at the same place: Exp 5's levels, the policy seeds), each stage's seconds likewise, and
whether the cells there were rolled out with the same policy weights (their fingerprint).
"""

import json
import sys
from pathlib import Path


def cells(directory: str) -> dict:
    rows = {}
    for path in sorted(Path(directory).rglob("results.json")):
        for name, row in json.loads(path.read_text())["runs"].items():
            if "reused_from" not in row:
                where = path.parent.relative_to(directory)
                rows[name if where == Path(".") else f"{where}/{name}"] = row
    return rows


def policies(rows: dict, where: Path) -> set[str]:
    """The policy fingerprints of the cells under ``where``."""
    return {r["provenance"]["models"]["policy"] for n, r in rows.items() if n.startswith(f"{where}/")}


def main(first: str, second: str) -> None:
    a, b = cells(first), cells(second)
    # the same rollouts (every one's label equal), so the same work
    same = sorted(n for n in a.keys() & b.keys() if a[n]["labels_per_seed"] == b[n]["labels_per_seed"])
    print(f"cell wall time: {first} / {second}; {len(same)} cells with the same rollouts in both")
    print("cell | first s | second s | ratio")
    for name in same:
        wa, wb = a[name]["wall_s"], b[name]["wall_s"]
        print(f"{name} | {wa:.0f} | {wb:.0f} | {wa / wb:.2f}")
    total_a, total_b = sum(a[n]["wall_s"] for n in same), sum(b[n]["wall_s"] for n in same)
    print(f"sum | {total_a / 60:.1f} min | {total_b / 60:.1f} min | {total_a / total_b:.2f}")
    trained = sorted(
        p.parent.relative_to(first)
        for p in Path(first).rglob("training.json")
        if (Path(second) / p.relative_to(first)).is_file()
    )
    if trained:
        print("training stage | first s | second s | ratio | same policy weights")
    sums = {}
    for where in trained:
        sa, sb = (json.loads((Path(d) / where / "training.json").read_text())["seconds"] for d in (first, second))
        pa, pb = policies(a, where), policies(b, where)
        weights = "yes" if pa == pb and len(pa) == 1 else "no"
        for stage in (s for s in sa if s in sb):
            print(f"{where}/{stage} | {sa[stage]:.0f} | {sb[stage]:.0f} | {sa[stage] / sb[stage]:.2f} | {weights}")
            sums.setdefault(stage, [0.0, 0.0])
            sums[stage][0] += sa[stage]
            sums[stage][1] += sb[stage]
    for stage, (ta, tb) in sums.items():
        print(f"sum {stage} | {ta / 60:.1f} min | {tb / 60:.1f} min | {ta / tb:.2f}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
