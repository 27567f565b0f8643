"""Which collection the shipped play-table models were trained on.

    python scripts/playtable/data_provenance.py collect 541366e runs/provenance/541366e.hdf5
    python scripts/playtable/data_provenance.py collect adb5cc3 runs/provenance/adb5cc3.hdf5
    python scripts/playtable/data_provenance.py compare today=runs/playtable/train.hdf5 \
        541366e=runs/provenance/541366e.hdf5 adb5cc3=runs/provenance/adb5cc3.hdf5 \
        > results/playtable/training/data_provenance.txt

``collect COMMIT OUT`` writes the default training split (``PlayTablePipelineConfig``: 1100 episodes,
seed 0) with an older commit's code, checked out in a temporary git worktree that is removed after.
``compare`` prints what the shipped policy records (its data fingerprint and the ``agent_pos`` bounds it
normalises with), then per collection: its data fingerprint (as recorded, and as it would read before the
env-config key ``underrepresent`` was renamed ``behaviour_share``), its size, the range of its
``agent_pos``, and how many of its episodes equal the first collection's. The policy's bounds are the
extremes of a probe of its training windows, so they lie inside its training collection's range: a bound
outside a collection's range means the policy was trained on other episodes.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py
import numpy as np
from safetensors.numpy import load_file

from dynaguide.data.store import dataset_fingerprint
from dynaguide.envs.playtable.config import BEHAVIOUR_SHARE_KEY, BEHAVIOUR_SHARE_OLD_KEY

SHIPPED_POLICY = Path(__file__).resolve().parents[2] / "src/dynaguide/assets/playtable/policy/model"
# the env-config key as collections before 53f129b recorded it
PRE_RENAME = {BEHAVIOUR_SHARE_KEY: BEHAVIOUR_SHARE_OLD_KEY}

# Runs inside the old commit's tree; only arguments every commit since the play table's pipeline accepts.
COLLECT = """
import sys
from dynaguide.envs.playtable.collect import collect_episodes
from dynaguide.experiments.playtable.pipeline import PlayTablePipelineConfig, env_config
cfg = PlayTablePipelineConfig()
collect_episodes(sys.argv[1], cfg.train_episodes, seed=cfg.seed, config=env_config(cfg), progress=False)
"""


def collect(commit: str, out: str) -> None:
    out_path = Path(out).resolve()
    if out_path.exists():
        raise SystemExit(f"{out} exists; pick another path (this script never overwrites a collection).")
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "tree"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(tree), commit], check=True)
        try:
            env = {**os.environ, "PYTHONPATH": str(tree / "src"), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
            subprocess.run([sys.executable, "-c", COLLECT, str(out_path)], check=True, env=env)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], check=True)


def agent_pos_range(path: str) -> tuple[int, int, np.ndarray, np.ndarray]:
    with h5py.File(path, "r") as f:
        episodes = f["data"]
        pos = np.concatenate([episodes[name]["obs"]["agent_pos"][()] for name in episodes])
        return len(episodes), len(pos), pos.min(0), pos.max(0)


def same_episodes(path: str, reference: str) -> int:
    """How many episodes of ``path`` equal ``reference``'s of the same name (actions and every observation)."""
    with h5py.File(path, "r") as f, h5py.File(reference, "r") as g:
        a, b = f["data"], g["data"]
        same = lambda x, y: (
            np.array_equal(x["actions"][()], y["actions"][()])
            and set(x["obs"]) == set(y["obs"])
            and all(np.array_equal(x["obs"][k][()], y["obs"][k][()]) for k in x["obs"])
        )
        return sum(name in b and same(a[name], b[name]) for name in a)


def compare(labelled: list[str]) -> None:
    fmt = lambda v: "[" + ", ".join(f"{x:.5f}" for x in v) + "]"
    meta = json.loads((SHIPPED_POLICY / "config.json").read_text())
    weights = load_file(SHIPPED_POLICY / "model.safetensors")
    lo, hi = weights["lowdim_min"], weights["lowdim_max"]
    print(f"shipped policy: data fingerprint {meta['data_fingerprint']}, agent_pos bounds {fmt(lo)} .. {fmt(hi)}")
    first_label, _, first = labelled[0].partition("=")
    for item in labelled:
        label, _, path = item.partition("=")
        episodes, frames, pos_min, pos_max = agent_pos_range(path)
        outside = [i for i in range(len(lo)) if lo[i] < pos_min[i] or hi[i] > pos_max[i]]
        print(f"\n{label}: {episodes} episodes, {frames} frames")
        print(
            f"  data fingerprint {dataset_fingerprint(path)}; before the key rename {dataset_fingerprint(path, PRE_RENAME)}"
        )
        print(f"  agent_pos range {fmt(pos_min)} .. {fmt(pos_max)}")
        verdict = (
            f"outside this collection's range in dims {outside}: other episodes" if outside else "inside its range"
        )
        print(f"  the shipped policy's bounds: {verdict}")
        if path != first:
            print(f"  episodes identical to {first_label}'s (actions, every observation): {same_episodes(path, first)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    c = sub.add_parser("collect", help="the default training split with an older commit's code")
    c.add_argument("commit")
    c.add_argument("out")
    m = sub.add_parser("compare", help="fingerprints and agent_pos ranges beside the shipped policy's")
    m.add_argument("collections", nargs="+", metavar="LABEL=PATH")
    args = parser.parse_args()
    if args.command == "collect":
        collect(args.commit, args.out)
    else:
        compare(args.collections)


if __name__ == "__main__":
    main()
