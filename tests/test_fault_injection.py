"""Fault injection: a training subprocess is SIGKILLed at a chosen point of a checkpoint (artifact weights,
artifact config, training state) or of a results write; a resumed run then ends with exactly the artifact
an uninterrupted run writes, and nothing is missing or left behind.

The kill is injected in the child by wrapping ``os.replace``: on the n-th replace onto a given file
name the process kills itself, just before or just after the rename.
"""

from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys

import pytest
import torch

TESTS = pathlib.Path(__file__).resolve().parent
STEPS, EVERY = 6, 2

CHILD = r"""
import os, signal, sys
target, nth, when = sys.argv[2].split(":")
real, count = os.replace, [0]

def replace(src, dst, *args, **kwargs):
    if os.path.basename(dst) == target:
        count[0] += 1
        if count[0] == int(nth):
            if when == "after":
                real(src, dst)
            os.kill(os.getpid(), signal.SIGKILL)
    return real(src, dst, *args, **kwargs)

os.replace = replace
sys.path.insert(0, sys.argv[3])
import test_fault_injection as t
getattr(t, sys.argv[4])(sys.argv[1])
"""


def run_training(out_dir: str):
    """A small dynamics model, trained deterministically (one thread) with a checkpoint every 2 steps."""
    from diffusers import DDIMScheduler

    from dynaguide.dynamics.configuration_dynamics import DynamicsConfig
    from dynaguide.dynamics.training import DynamicsData, train_dynamics
    from dynaguide.training import TrainConfig

    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    n = 64
    tokens = torch.randn(n, 4, 3, generator=g)
    actions = torch.randn(n, 4, 2, generator=g)
    target = tokens + actions.sum((1, 2))[:, None, None]
    data = DynamicsData(
        torch.cat([tokens, target]),
        torch.arange(n),
        torch.arange(n) + n,
        actions,
        torch.randn(n, 2, generator=g),
        torch.zeros(n),
        torch.arange(n),
    )
    config = DynamicsConfig(
        num_tokens=4,
        token_dim=3,
        proprio_dim=2,
        action_dim=2,
        horizon=4,
        d_model=16,
        num_heads=2,
        num_layers=1,
        num_decoder_layers=1,
    )
    train_dynamics(
        config,
        data,
        DDIMScheduler(num_train_timesteps=100),
        TrainConfig(steps=STEPS, batch_size=8, checkpoint_every=EVERY, log_every=1, warmup_steps=1),
        out_dir,
        progress=False,
    )


def write_results(out_dir: str):
    from dynaguide.eval.results import ResultsFile, make_row

    results = ResultsFile(pathlib.Path(out_dir) / "results.json")
    for name in ("a", "b", "c"):
        if not results.has(name):
            results.put(name, make_row("base", "none", [[name, "none"]], ["a", "b", "c"]))


def kill_child(out_dir, point: str, entry: str) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, str(out_dir), point, str(TESTS), entry],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == -signal.SIGKILL, (proc.returncode, proc.stderr[-2000:])


def leftovers(root: pathlib.Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob(".*"))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    from dynaguide.artifact import load_artifact
    from dynaguide.dynamics.configuration_dynamics import DynamicsConfig

    out = tmp_path_factory.mktemp("reference")
    run_training(str(out))
    return load_artifact(out / "model", "dynamics", DynamicsConfig)


POINTS = [
    pytest.param("train_state.safetensors:2:before", id="state being written"),
    pytest.param("model.safetensors:2:before", id="artifact weights being written"),
    pytest.param("model.safetensors:2:after", id="between artifact weights and config"),
    pytest.param("config.json:2:after", id="artifact written, state not yet"),
]


@pytest.mark.parametrize("point", POINTS)
def test_a_kill_during_a_checkpoint_then_resume_gives_the_uninterrupted_artifact(tmp_path, reference, point):
    from dynaguide.artifact import load_artifact
    from dynaguide.dynamics.configuration_dynamics import DynamicsConfig
    from dynaguide.train_state import STATE_FILE, read_train_info

    kill_child(tmp_path, point, "run_training")
    # what the killed run left is whole: a loadable artifact and a readable state of a completed checkpoint
    _, _, meta = load_artifact(tmp_path / "model", "dynamics", DynamicsConfig)
    assert meta["extra"]["step"] in (EVERY, 2 * EVERY)
    assert read_train_info(tmp_path / STATE_FILE)["step"] in (EVERY, 2 * EVERY)
    run_training(str(tmp_path))  # resume
    config, state, meta = load_artifact(tmp_path / "model", "dynamics", DynamicsConfig)
    ref_config, ref_state, ref_meta = reference
    assert config == ref_config and meta["extra"]["step"] == STEPS == read_train_info(tmp_path / STATE_FILE)["step"]
    assert state.keys() == ref_state.keys()
    for k in state:
        assert torch.equal(state[k], ref_state[k]), k
    assert meta["extra"]["final_loss"] == ref_meta["extra"]["final_loss"]
    assert leftovers(tmp_path) == []  # the killed writer's temporary file was removed by the next save


def test_a_kill_during_a_results_write_keeps_the_finished_rows(tmp_path):
    import json

    kill_child(tmp_path, "results.json:2:before", "write_results")
    assert list(json.loads((tmp_path / "results.json").read_text())["runs"]) == ["a"]  # the first row, whole
    write_results(str(tmp_path))  # resume
    assert list(json.loads((tmp_path / "results.json").read_text())["runs"]) == ["a", "b", "c"]
    assert leftovers(tmp_path) == []
