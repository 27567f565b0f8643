"""Rewrite a committed directory's report files from its results.json, after the report code changed.

    python scripts/playtable/rewrite_report.py report exp4 results/playtable/exp4 results/playtable/exp4_e2e
    python scripts/playtable/rewrite_report.py summary results/playtable/exp1/validation results/playtable/exp4

``report EXP DIR...``: ``paper.write_report`` with the settings ``DIR/validation/settings.json`` chose
(results.md, plot.png and, for Exp 4, stacked.png); results.md comes out unchanged unless the table's code
changed. ``summary DIR...``: ``runs.summarise``, every row of ``DIR/results.json`` in results.md and
distribution.png (the summary ``evaluate`` writes; do not point it at an experiment's top directory, whose
results.md is the report). Nothing is rolled out: the rows are read as they are.
"""

import argparse
import json
from pathlib import Path

from dynaguide.experiments.playtable import paper
from dynaguide.experiments.playtable.runs import summarise


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    report = sub.add_parser("report")
    report.add_argument("experiment", choices=sorted(paper.EXPERIMENTS))
    report.add_argument("dirs", nargs="+")
    sub.add_parser("summary").add_argument("dirs", nargs="+")
    args = parser.parse_args()
    for d in map(Path, args.dirs):
        if args.what == "report":
            chosen = json.loads((d / "validation" / "settings.json").read_text())["settings"]
            paper.write_report(paper.EXPERIMENTS[args.experiment], d, chosen)
        else:
            summarise(d)
        print(f"rewrote {d}")


if __name__ == "__main__":
    main()
