"""A record of trained dynamics models: each stage's wall time, seconds a step, final loss and fingerprints.

Reads what training leaves in each root (``train_times.json``, the stage's train state and model), so it runs
after ``dynaguide playtable-train``; the notes on how and beside what the trainings ran are given as arguments.

    python scripts/playtable/training_record.py --produced-by "..." --machine "..." \
        runs/playtable:dynamics_no_noise runs/playtable:dynamics_full runs/playtable:dynamics_narrow \
        runs/playtable:dynamics_light runs/playtable_fresh:dynamics \
        > results/playtable/training/ablation_dynamics_2026-12-25.json

A stage named in a root other than the first is recorded as ``<stage> (<root>)``.
"""

import argparse
import json
from pathlib import Path

from safetensors import safe_open
from safetensors.torch import load_file

from dynaguide.artifact import META_KEY, fingerprint_state

PARALLEL = (("dynamics_no_noise", "dynamics_full"), ("dynamics_narrow", "dynamics_light"))  # the two processes


def stage_seconds(root: Path) -> dict[str, float]:
    """Wall seconds of each stage as playtable-train wrote them, over every invocation in ``root``."""
    return {k: v for run in json.loads((root / "train_times.json").read_text()) for k, v in run.items() if k != "total"}


def record(root: Path, stage: str) -> dict:
    state = json.loads(safe_open(root / stage / "train_state.safetensors", "pt").metadata()[META_KEY])
    history = state["history"]
    model = root / stage / "model"
    return {
        "wall_s": round(stage_seconds(root)[stage], 1),
        "seconds_per_step": round(history["seconds"][-1] / (history["step"][-1] - history["start_step"]), 3),
        "final_step": state["step"],
        "final_loss": round(history["loss"][-1], 5),
        "weights_fingerprint": fingerprint_state(load_file(model / "model.safetensors")),
        "data_fingerprint": json.loads((model / "config.json").read_text())["data_fingerprint"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("stages", nargs="+", help="ROOT:STAGE")
    parser.add_argument("--produced-by", required=True, help="the commands that trained them")
    parser.add_argument("--machine", required=True, help="what shared the cores, and when")
    args = parser.parse_args()
    stages = [(Path(r), s) for r, s in (a.rsplit(":", 1) for a in args.stages)]
    first = stages[0][0]
    out = {
        "produced_by": args.produced_by,
        "timing_source": "each stage's wall seconds as playtable-train prints them (train_times.json); "
        "seconds_per_step from its train state's history",
        "machine": args.machine,
    }
    seconds = stage_seconds(first)
    if all(s in seconds for p in PARALLEL for s in p):
        out["wall_s_four_variants_two_processes"] = round(max(sum(seconds[s] for s in p) for p in PARALLEL), 1)
    out["stages"] = {(s if r == first else f"{s} (retrained, {r})"): record(r, s) for r, s in stages}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
