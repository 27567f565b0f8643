"""Replacing an artifact: the old one stays readable until the new one is complete, and no temporary file is left."""

import os
import threading
import time

import pytest
import torch

from dynaguide import artifact as art
from dynaguide.artifact import CONFIG, WEIGHTS, load_artifact, read_meta, save_artifact
from dynaguide.atomic import remove_stale_temps
from dynaguide.encoders.autoencoder import AutoencoderConfig
from dynaguide.policy import PolicyConfig

CFG = AutoencoderConfig(image_size=16, downsample=4, base_channels=4, max_channels=8, latent_channels=2)


def save(directory, version: int):
    """An artifact whose every tensor and its 'extra' name the version, so a reader can check consistency."""
    state = {f"w{i}": torch.full((64, 64), float(version)) for i in range(4)}
    return save_artifact(directory, "encoder/autoencoder", CFG, state, f"data-{version}", {"version": version})


def check_consistent(directory) -> int:
    _, state, meta = load_artifact(directory, "encoder/autoencoder", AutoencoderConfig)
    version = meta["extra"]["version"]
    assert meta["data_fingerprint"] == f"data-{version}"
    assert all(bool((t == version).all()) for t in state.values()), "tensors from another version than the config"
    return version


def temps(directory):
    return [p.name for p in directory.iterdir() if p.name.startswith(".")]


def test_a_reader_always_sees_one_whole_artifact_while_it_is_replaced(tmp_path):
    d = tmp_path / "enc"
    save(d, 0)
    stop, seen, errors = threading.Event(), set(), []

    def reader():
        while not stop.is_set():
            try:
                seen.add(check_consistent(d))
            except Exception as error:
                errors.append(repr(error))

    thread = threading.Thread(target=reader)
    thread.start()
    try:
        for version in range(1, 40):
            save(d, version)
    finally:
        stop.set()
        thread.join()
    assert not errors, errors[:3]
    assert len(seen) > 1 and check_consistent(d) == 39
    assert temps(d) == []


def test_other_files_in_the_directory_are_kept(tmp_path):
    d = tmp_path / "enc"
    d.mkdir()
    (d / "notes.txt").write_text("mine")
    save(d, 1)
    save(d, 2)
    assert (d / "notes.txt").read_text() == "mine" and check_consistent(d) == 2


@pytest.mark.parametrize("fail_on", [WEIGHTS, CONFIG])
def test_a_failed_save_leaves_a_whole_artifact_and_no_temporary_file(tmp_path, monkeypatch, fail_on):
    d = tmp_path / "enc"
    save(d, 1)
    real = art.atomic_write_bytes

    def failing_inside(path, data):
        # the failure happens inside the atomic write: only the temporary file is affected
        import dynaguide.atomic as atomic

        if os.path.basename(path) == fail_on:
            original = os.replace
            monkeypatch.setattr(atomic.os, "replace", lambda *a: (_ for _ in ()).throw(OSError("disk full")))
            try:
                return real(path, data)
            finally:
                monkeypatch.setattr(atomic.os, "replace", original)
        return real(path, data)

    monkeypatch.setattr(art, "atomic_write_bytes", failing_inside)
    with pytest.raises(OSError, match="disk full"):
        save(d, 2)
    monkeypatch.undo()
    # weights failed: the old artifact is untouched; config failed: the new weights are a whole artifact already
    assert check_consistent(d) == (1 if fail_on == WEIGHTS else 2)
    assert temps(d) == []


def test_a_killed_writers_temporary_file_is_removed_by_the_next_save(tmp_path):
    d = tmp_path / "enc"
    save(d, 1)
    stale = d / f".{WEIGHTS}.abc123.tmp"
    stale.write_bytes(b"half a file")
    fresh = d / f".{CONFIG}.def456.tmp"  # a writer still at work: too young to be removed
    fresh.write_bytes(b"{")
    old = time.time() - 3600
    os.utime(stale, (old, old))
    save(d, 2)
    assert not stale.exists() and fresh.exists()
    assert remove_stale_temps(d, [CONFIG], older_than_s=0) == [fresh]


def test_the_config_in_the_weights_header_wins_over_a_stale_config_json(tmp_path):
    d = tmp_path / "enc"
    save(d, 1)
    stale = (d / CONFIG).read_bytes()
    save(d, 2)
    (d / CONFIG).write_bytes(stale)  # as if a reader looked between the two replaces
    assert check_consistent(d) == 2 and read_meta(d)["extra"]["version"] == 2


def test_artifacts_written_before_the_header_carried_the_config_still_load(tmp_path):
    import json

    from safetensors.torch import save_file

    cfg = PolicyConfig(
        action_dim=2,
        horizon=8,
        n_obs_steps=2,
        n_action_steps=4,
        image_keys=(),
        lowdim_keys=("p",),
        lowdim_dims=(2,),
        down_dims=(8, 16),
    )
    d = tmp_path / "old"
    d.mkdir()
    save_file({"w": torch.ones(2)}, str(d / WEIGHTS))
    import dataclasses

    (d / CONFIG).write_text(
        json.dumps({"kind": "policy", "config": dataclasses.asdict(cfg), "data_fingerprint": None, "extra": {}})
    )
    config, state, _ = load_artifact(d, "policy", PolicyConfig)
    assert config == cfg and torch.equal(state["w"], torch.ones(2))
