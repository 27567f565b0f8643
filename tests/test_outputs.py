"""No command deletes or overwrites what it did not create: non-empty outputs are refused unless the user says
--resume or --overwrite, --overwrite replaces only the command's own files, export checks its source first."""

import hashlib
import json
import pathlib
import shutil

import numpy as np
import pytest

from dynaguide.cli import main

ASSETS = pathlib.Path(__file__).resolve().parents[1] / "src" / "dynaguide" / "assets" / "touchcubes"


def snapshot(root: pathlib.Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture
def user_dir(tmp_path):
    d = tmp_path / "mine"
    d.mkdir()
    (d / "notes.txt").write_text("my notes")
    (d / "sub").mkdir()
    (d / "sub" / "data.bin").write_bytes(b"\x00\x01")
    return d


def test_demo_refuses_a_non_empty_out_and_the_cwd(user_dir, monkeypatch, capsys):
    before = snapshot(user_dir)
    assert main(["demo", "--out", str(user_dir), "--rollouts", "1"]) == 2
    err = capsys.readouterr().err
    assert "--resume" in err and "--overwrite" in err and "Traceback" not in err
    monkeypatch.chdir(user_dir)
    assert main(["demo", "--out", ".", "--rollouts", "1"]) == 2  # `demo --out .` used to empty the cwd
    assert snapshot(user_dir) == before


def test_demo_overwrite_replaces_only_its_own_files(user_dir, capsys):
    before = snapshot(user_dir)
    assert main(["demo", "--out", str(user_dir), "--rollouts", "2", "--overwrite", "--threads", "1"]) == 0
    after = snapshot(user_dir)
    assert {k: after[k] for k in before} == before  # the user's files are all still there, unchanged
    assert {"results.json", "results.md", "distribution.png"} <= set(after)
    rows = json.loads((user_dir / "results.json").read_text())["runs"]
    assert set(rows) == {"base", "dynaguide-scene-blue", "classifier-blue"}
    assert all(row["provenance"]["models"]["policy"] for row in rows.values())
    assert main(["demo", "--out", str(user_dir), "--rollouts", "2", "--resume", "--overwrite"]) == 2
    assert "exclude each other" in capsys.readouterr().err


def _episode_file(path):
    from dynaguide.data.store import EpisodeWriter

    rng = np.random.default_rng(0)
    with EpisodeWriter(path, "toy", {}) as w:
        for _ in range(2):
            w.add_episode(
                np.zeros((4, 2), np.float32),
                {"image": rng.integers(0, 255, (4, 16, 16, 3), dtype=np.uint8)},
                None,
                "none",
                "none",
            )
    return path


def test_train_encoder_refuses_a_non_empty_out_and_overwrite_keeps_other_files(user_dir, tmp_path, capsys):
    data = _episode_file(tmp_path / "frames.hdf5")
    argv = [
        "train-encoder",
        "--data",
        str(data),
        "--out",
        str(user_dir),
        "--steps",
        "2",
        "--batch-size",
        "2",
        "--downsample",
        "4",
        "--base-channels",
        "4",
        "--latent-channels",
        "2",
        "--checkpoint-every",
        "1",
    ]
    before = snapshot(user_dir)
    assert main(argv) == 2
    assert "--overwrite" in capsys.readouterr().err and snapshot(user_dir) == before
    assert main(argv + ["--overwrite"]) == 0
    after = snapshot(user_dir)
    assert {k: after[k] for k in before} == before and {"model.safetensors", "config.json"} <= set(after)
    assert not (user_dir / "train_state.safetensors").exists()  # the state lives beside the artifact
    assert (tmp_path / "mine.train" / "train_state.safetensors").is_file()
    assert main(argv + ["--steps", "3", "--resume"]) == 0  # the last --steps wins
    assert json.loads((user_dir / "config.json").read_text())["extra"]["step"] == 3


def test_export_needs_a_destination_and_checks_its_source_before_writing(user_dir, tmp_path, capsys):
    scales = ["--settings", str(ASSETS / "settings.json")]
    assert main(["touchcubes-export", "--root", str(ASSETS)] + scales) == 2  # no --dest: never the package by default
    assert "--dest" in capsys.readouterr().err
    shipped = snapshot(ASSETS)
    # a bad --root: nothing is deleted or written anywhere (it used to delete the shipped policy first)
    dest = tmp_path / "dest"
    shutil.copytree(ASSETS, dest)
    before = snapshot(dest)
    for root in (tmp_path / "nothing", user_dir):
        assert main(["touchcubes-export", "--root", str(root), "--dest", str(dest), "--overwrite"] + scales) == 2
        assert "Traceback" not in capsys.readouterr().err
    broken = tmp_path / "broken"
    shutil.copytree(ASSETS, broken)
    (broken / "dynamics" / "model" / "model.safetensors").write_bytes(b"truncated")
    assert main(["touchcubes-export", "--root", str(broken), "--dest", str(dest), "--overwrite"] + scales) == 2
    assert "truncated or corrupt" in capsys.readouterr().err
    assert snapshot(dest) == before and snapshot(ASSETS) == shipped
    # a non-empty --dest needs --overwrite; then the user's own files there are kept
    assert main(["touchcubes-export", "--root", str(ASSETS), "--dest", str(user_dir)] + scales) == 2
    mine = snapshot(user_dir)
    assert main(["touchcubes-export", "--root", str(ASSETS), "--dest", str(user_dir), "--overwrite"] + scales) == 0
    after = snapshot(user_dir)
    assert {k: after[k] for k in mine} == mine and "policy/model/model.safetensors" in after
    assert main(["touchcubes-export", "--root", str(ASSETS), "--dest", str(ASSETS)] + scales) == 2  # same directory
    assert snapshot(ASSETS) == shipped
