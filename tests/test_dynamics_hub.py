"""The dynamics model in Hugging Face Hub format: save_pretrained / from_pretrained / push_to_hub, offline.

A Hub repo is reached here in the two ways that need no network: a directory, and a repo already in
the local Hugging Face cache (the cache layout huggingface_hub itself reads). ``push_to_hub`` is
checked against a local directory that stands in for the remote repo: ``HfApi.create_repo`` and
``HfApi.upload_folder`` are replaced, everything before them (what gets uploaded) is the real code.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch

from dynaguide.dynamics import DynamicsConfig, EncodedDynamics, LatentDynamicsModel, load_dynamics
from dynaguide.dynamics import hub
from dynaguide.encoders.identity import IdentityEncoder

CONFIG = DynamicsConfig(
    num_tokens=1,
    token_dim=5,
    proprio_dim=0,
    action_dim=2,
    horizon=4,
    d_model=16,
    num_heads=2,
    num_layers=1,
    residual=False,
)
INFO = {
    "action_space": "normalized",
    "window": "executed",
    "dataset": {"format": "lerobot", "repo_id": "someone/points"},
    "diagnostics": {
        "split": "held-out",
        "windows": 7,
        "error_by_progress": [],
        "action_sensitivity": {"real_error": 0.5, "shuffled_error": 1.5, "ratio": 3.0},
    },
}


def model():
    torch.manual_seed(0)
    return EncodedDynamics(IdentityEncoder(5), LatentDynamicsModel(CONFIG), INFO, "abc123")


def same_predictions(a, b):
    state, actions = torch.randn(3, 5), torch.randn(3, 4, 2)
    return torch.equal(a.predict(a.encode_context(state), actions), b.predict(b.encode_context(state), actions))


def cache_repo(cache: Path, repo_id: str, files_from: Path, commit: str = "0" * 40) -> Path:
    """Put ``files_from`` into ``cache`` as huggingface_hub lays out a downloaded model repo."""
    repo = cache / f"models--{repo_id.replace('/', '--')}"
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(commit)
    shutil.copytree(files_from, repo / "snapshots" / commit)
    return repo


def test_save_pretrained_round_trip_keeps_weights_training_info_and_writes_a_card(tmp_path):
    original = model()
    original.save_pretrained(tmp_path / "repo")
    assert json.loads((tmp_path / "repo" / "config.json").read_text())["dynaguide"] == "encoded-dynamics"
    assert {p.name for p in (tmp_path / "repo").iterdir()} == {"config.json", "README.md", "model", "encoder"}
    loaded = EncodedDynamics.from_pretrained(tmp_path / "repo")
    assert same_predictions(original, loaded)
    assert loaded.info == INFO and loaded.action_space == "normalized" and loaded.data_fingerprint == "abc123"
    card = (tmp_path / "repo" / "README.md").read_text()
    assert "datasets:\n- someone/points" in card and "ratio **3**" in card and hub.CARD_MARKER in card


def test_a_readme_someone_else_wrote_is_left_alone(tmp_path):
    (tmp_path / "repo").mkdir()
    (tmp_path / "repo" / "README.md").write_text("my own notes")
    model().save_pretrained(tmp_path / "repo")
    assert (tmp_path / "repo" / "README.md").read_text() == "my own notes"


def test_from_pretrained_and_load_dynamics_find_a_repo_in_the_local_hub_cache(tmp_path, monkeypatch):
    import huggingface_hub.constants as constants

    original = model()
    original.save_pretrained(tmp_path / "saved")
    cache_repo(tmp_path / "cache", "someone/dynamics", tmp_path / "saved")
    loaded = EncodedDynamics.from_pretrained("someone/dynamics", cache_dir=tmp_path / "cache", local_files_only=True)
    assert same_predictions(original, loaded)
    monkeypatch.setattr(constants, "HF_HUB_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    assert same_predictions(original, load_dynamics("someone/dynamics"))  # was a FileNotFoundError before
    with pytest.raises(FileNotFoundError, match="neither a directory nor a Hub repo in the local cache"):
        load_dynamics("someone/elsewhere")


def test_push_to_hub_uploads_what_save_pretrained_writes(tmp_path, monkeypatch):
    from huggingface_hub import HfApi

    remote = tmp_path / "remote"
    calls = []

    def create_repo(self, repo_id, **kwargs):
        calls.append(("create_repo", repo_id))
        return type("RepoUrl", (), {"repo_id": repo_id})()

    def upload_folder(self, *, repo_id, folder_path, repo_type=None, **kwargs):
        calls.append(("upload_folder", repo_id, repo_type))
        shutil.copytree(folder_path, remote / repo_id)
        return f"https://huggingface.co/{repo_id}/commit/local"

    monkeypatch.setattr(HfApi, "create_repo", create_repo)
    monkeypatch.setattr(HfApi, "upload_folder", upload_folder)
    original = model()
    assert original.push_to_hub("someone/dynamics").endswith("/commit/local")
    assert calls == [("create_repo", "someone/dynamics"), ("upload_folder", "someone/dynamics", "model")]
    assert same_predictions(original, EncodedDynamics.from_pretrained(remote / "someone" / "dynamics"))
    assert (remote / "someone" / "dynamics" / "README.md").is_file()


def test_a_directory_of_another_kind_is_refused_with_the_fix(tmp_path):
    (tmp_path / "repo").mkdir()
    (tmp_path / "repo" / "config.json").write_text(json.dumps({"model_type": "bert"}))
    with pytest.raises(ValueError, match="does not describe a dynaguide dynamics model"):
        load_dynamics(tmp_path / "repo")
    with pytest.raises(FileNotFoundError, match="No dynamics model at"):
        load_dynamics(tmp_path / "not" / "there")
