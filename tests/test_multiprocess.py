"""Multi-process training on CPU (``accelerate launch``, 2 processes, gloo) for the policy, dynamics and classifier
trainers: ``model.loss`` works through the DDP wrapper, each process's generator is saved and restored, and a
run resumed across launches ends exactly where an uninterrupted one does."""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys

import pytest
import torch

TESTS = pathlib.Path(__file__).resolve().parent
TRAINERS = {"policy": "policy", "dynamics": "dynamics", "classifier": "outcome_classifier"}

pytestmark = pytest.mark.slow


def launch(out: pathlib.Path, steps: int) -> None:
    accelerate = shutil.which("accelerate", path=os.path.dirname(sys.executable)) or shutil.which("accelerate")
    if accelerate is None:
        pytest.skip("the accelerate launcher is not installed")
    # --multi_gpu is Accelerate's multi-process launcher; without GPUs the processes use gloo on the CPU
    cmd = [
        accelerate,
        "launch",
        "--multi_gpu",
        "--num_processes",
        "2",
        "--num_machines",
        "1",
        "--mixed_precision",
        "no",
        "--dynamo_backend",
        "no",
        "--main_process_port",
        "0",
        str(TESTS / "multiprocess_train.py"),
        str(out),
        str(steps),
    ]
    proc = subprocess.run(cmd, env={**os.environ, "OMP_NUM_THREADS": "1"}, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]


def artifact(root: pathlib.Path, name: str):
    from dynaguide.artifact import read_artifact

    return read_artifact(root / name / "model", TRAINERS[name])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("multiprocess")
    launch(root / "straight", 4)
    launch(root / "resumed", 2)
    launch(root / "resumed", 4)  # a second launch extends the first: every process restores its own generator
    return root


@pytest.mark.parametrize("name", list(TRAINERS))
def test_a_resumed_two_process_run_equals_an_uninterrupted_one(runs, name):
    meta, state = artifact(runs / "resumed", name)
    ref_meta, ref_state = artifact(runs / "straight", name)
    assert meta["extra"]["step"] == ref_meta["extra"]["step"] == 4
    for k in ref_state:
        assert torch.equal(state[k], ref_state[k]), k


@pytest.mark.parametrize("name", list(TRAINERS))
def test_the_state_holds_one_generator_per_process(runs, name):
    from dynaguide.train_state import STATE_FILE, load_train_state

    state = load_train_state(runs / "resumed" / name / STATE_FILE)
    assert len(state.generators) == 2 and not torch.equal(state.generators[0], state.generators[1])


def test_resuming_with_another_number_of_processes_is_refused(runs, tmp_path):
    sys.path.insert(0, str(TESTS))
    import multiprocess_train

    shutil.copytree(runs / "resumed", tmp_path / "copy")
    with pytest.raises(ValueError, match="2 process"):
        multiprocess_train.train_all(tmp_path / "copy", 6)
