"""No file a user can be handed is unpickled: a payload in any loadable file kind is refused and never runs.

The payload is a pickle whose ``__reduce__`` creates a marker file when it is unpickled. It is
written (raw, and inside a ``torch.save`` zip) to every path the project loads, under its proper
name; every loader must refuse it with a clear error and the marker must never appear.
"""

import pathlib
import pickle
import re

import numpy as np
import pytest
import torch

from dynaguide.artifact import CONFIG, WEIGHTS, load_artifact, read_meta, save_artifact
from dynaguide.cli import main
from dynaguide.encoders import load_encoder
from dynaguide.eval.results import ResultsFile
from dynaguide.guidance.goal_bank import load_goal_bank
from dynaguide.policy import PolicyConfig, load_policy
from dynaguide.train_state import LEGACY_STATE_FILE, STATE_FILE, read_train_info
from dynaguide.training import TrainConfig, train

SRC = pathlib.Path(__file__).resolve().parents[1] / "src" / "dynaguide"


class Payload:
    def __init__(self, marker: pathlib.Path):
        self.marker = marker

    def __reduce__(self):
        return (pathlib.Path.touch, (self.marker,))  # runs on unpickling


@pytest.fixture(params=["pickle", "torch-zip"])
def payload(request, tmp_path):
    """(bytes of a malicious file, marker path that must never be created)."""
    marker = tmp_path / "PWNED"
    if request.param == "pickle":
        blob = pickle.dumps(Payload(marker))
    else:
        torch.save({"step": 1, "x": Payload(marker)}, tmp_path / "payload.pt")
        blob = (tmp_path / "payload.pt").read_bytes()
    assert not marker.exists()
    return blob, marker


def _refused(fn, marker, match, error=ValueError):
    with pytest.raises(error, match=match):
        fn()
    assert not marker.exists(), "the payload ran"


def _train_tiny(out_dir, steps=1):
    model = torch.nn.Linear(2, 1)
    return train(
        model,
        lambda m, b: m(b).pow(2).mean(),
        lambda g: torch.randn(4, 2, generator=g),
        TrainConfig(steps=steps, batch_size=4, checkpoint_every=1, log_every=1, warmup_steps=0),
        out_dir,
        lambda m, info: None,
        progress=False,
    )


def test_train_state_payloads_are_refused(payload, tmp_path):
    blob, marker = payload
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / STATE_FILE).write_bytes(blob)
    _refused(lambda: _train_tiny(tmp_path / "a"), marker, "not a readable training state")
    _refused(lambda: read_train_info(tmp_path / "a" / STATE_FILE), marker, "not a readable training state")
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / LEGACY_STATE_FILE).write_bytes(blob)  # what dynaguide 0.1 wrote, under its name
    _refused(lambda: _train_tiny(tmp_path / "b"), marker, "old pickle format")
    assert (tmp_path / "b" / LEGACY_STATE_FILE).read_bytes() == blob  # refused, and left as it was


def test_touchcubes_train_refuses_a_payload_state_before_doing_anything(payload, tmp_path, capsys):
    blob, marker = payload
    for step in ("policy", "encoder"):
        root = tmp_path / step
        (root / step).mkdir(parents=True)
        (root / step / LEGACY_STATE_FILE).write_bytes(blob)
        assert main(["touchcubes-train", "--root", str(root)]) == 2
        assert not marker.exists()
        assert "old pickle format" in capsys.readouterr().err
        assert sorted(p.name for p in root.rglob("*")) == sorted([LEGACY_STATE_FILE, step])  # nothing collected


def test_train_encoder_resume_refuses_payload_states(payload, tmp_path, capsys):
    blob, marker = payload
    out = tmp_path / "enc"
    out.mkdir()
    (out / LEGACY_STATE_FILE).write_bytes(blob)
    data = tmp_path / "missing.hdf5"
    assert main(["train-encoder", "--data", str(data), "--out", str(out), "--resume"]) == 2
    assert not marker.exists()
    state_dir = tmp_path / "enc2.train"
    state_dir.mkdir()
    (state_dir / STATE_FILE).write_bytes(blob)
    from dynaguide.encoders.autoencoder import AutoencoderConfig, train_autoencoder
    from dynaguide.training import TrainConfig

    images = np.zeros((4, 16, 16, 3), np.uint8)
    cfg = AutoencoderConfig(image_size=16, downsample=4, base_channels=4, max_channels=8, latent_channels=2)
    _refused(
        lambda: train_autoencoder(cfg, images, TrainConfig(steps=1, batch_size=2), tmp_path / "enc2", progress=False),
        marker,
        "not a readable training state|No artifact",
    )


def test_goal_bank_payloads_are_refused(payload, tmp_path, capsys):
    blob, marker = payload
    (tmp_path / "goals.safetensors").write_bytes(blob)
    _refused(lambda: load_goal_bank(tmp_path / "goals.safetensors"), marker, "not a readable goal bank")
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "goals.pt").write_bytes(blob)
    _refused(lambda: load_goal_bank(tmp_path / "old" / "goals.safetensors"), marker, "old pickle format")
    _refused(lambda: load_goal_bank(tmp_path / "old" / "goals.pt"), marker, "old pickle format")
    # the demo's models directory with a payload goal bank: refused in one line
    models = _copy_assets(tmp_path / "models")
    (models / "goals.safetensors").write_bytes(blob)
    assert main(["demo", "--models", str(models), "--out", str(tmp_path / "out"), "--rollouts", "1"]) == 2
    assert "goal bank" in capsys.readouterr().err and not marker.exists()


def test_artifact_file_payloads_are_refused(payload, tmp_path):
    blob, marker = payload
    cfg = PolicyConfig(
        action_dim=2,
        horizon=8,
        n_obs_steps=2,
        n_action_steps=4,
        image_keys=(),
        lowdim_keys=("p",),
        lowdim_dims=(2,),
        down_dims=(8, 16),
        diffusion_step_embed_dim=8,
        n_groups=4,
    )
    weights = tmp_path / "weights"
    save_artifact(weights, "policy", cfg, {"w": torch.zeros(2)})
    (weights / WEIGHTS).write_bytes(blob)
    _refused(lambda: load_artifact(weights, "policy", PolicyConfig), marker, "not a readable safetensors file")
    _refused(lambda: load_policy(weights), marker, "not a readable safetensors file")
    _refused(lambda: load_encoder(weights), marker, "not a readable safetensors file|not an encoder")
    # an artifact from before the header carried the config: config.json is read, as JSON only
    legacy = tmp_path / "legacy"
    legacy.mkdir()
    from safetensors.torch import save_file

    save_file({"w": torch.zeros(2)}, str(legacy / WEIGHTS))
    (legacy / CONFIG).write_bytes(blob)
    _refused(lambda: read_meta(legacy), marker, "valid artifact JSON")
    _refused(lambda: load_encoder(legacy), marker, "valid artifact JSON|not valid JSON")


def test_results_settings_and_dataset_payloads_are_refused(payload, tmp_path, capsys):
    blob, marker = payload
    (tmp_path / "results.json").write_bytes(blob)
    _refused(lambda: ResultsFile(tmp_path / "results.json"), marker, "not valid JSON")
    assert main(["eval-report", str(tmp_path / "results.json")]) == 2 and not marker.exists()
    models = _copy_assets(tmp_path / "models")
    (models / "settings.json").write_bytes(blob)
    assert main(["demo", "--models", str(models), "--out", str(tmp_path / "out"), "--rollouts", "1"]) == 2
    assert "settings.json" in capsys.readouterr().err and not marker.exists()
    (tmp_path / "data.hdf5").write_bytes(blob)
    from dynaguide.data.store import EpisodeReader

    _refused(lambda: EpisodeReader(tmp_path / "data.hdf5"), marker, "not an HDF5 file")
    assert main(["train-encoder", "--data", str(tmp_path / "data.hdf5"), "--out", str(tmp_path / "enc")]) == 2
    assert "not an HDF5 file" in capsys.readouterr().err and not marker.exists()


def test_no_loader_in_the_package_can_unpickle():
    """Static guard: the package never calls an unpickling loader."""
    pattern = re.compile(
        r"torch\.load\(|pickle\.loads?\(|weights_only\s*=\s*False|allow_pickle\s*=\s*True|"
        r"joblib\.load|dill\.load"
    )
    offenders = [
        f"{p.relative_to(SRC)}:{i}"
        for p in SRC.rglob("*.py")
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if pattern.search(line)
    ]
    assert not offenders, offenders
    assert not list((SRC / "assets").rglob("*.pt")) and not list((SRC / "assets").rglob("*.pkl"))


def _copy_assets(dest: pathlib.Path) -> pathlib.Path:
    """The shipped demo models, copied (the test edits the copy)."""
    import shutil

    shutil.copytree(SRC / "assets" / "touchcubes", dest)
    return dest
