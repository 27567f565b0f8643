"""robomimic .hdf5 (with filter keys) and Diffusion Policy .zarr replay buffers as train-dynamics datasets.

Windows of both follow LeRobot's clamping rule; without --policy the chunks are min-max normalised
to [-1, 1] over the training episodes. The files are written here in each project's own layout.
"""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import torch

from dynaguide.cli import main
from dynaguide.data.store import EpisodeWriter
from dynaguide.datasets.robomimic import read_robomimic
from dynaguide.datasets.windows import clamped_windows
from dynaguide.dynamics import EncodedDynamics
from dynaguide.encoders import build_encoder

LENGTHS = (5, 7, 6, 4)
ROBOMIMIC_ENV_TYPES = {1, 2, 3}  # robomimic.envs.env_base.EnvType: ROBOSUITE, GYM, IG_MOMART


def demos(seed=0):
    rng = np.random.default_rng(seed)
    return [
        {
            "actions": rng.normal(size=(n, 2)).astype(np.float32) * 3,
            "image": rng.integers(0, 255, (n, 16, 16, 3), dtype=np.uint8),
            "agent_pos": rng.normal(size=(n, 2)).astype(np.float32),
        }
        for n in LENGTHS
    ]


def write_robomimic(path, episodes, masks):
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "Points", "type": 2, "env_kwargs": {}})
        for i, e in enumerate(episodes):
            demo = data.create_group(f"demo_{i}")
            demo["actions"] = e["actions"]
            demo["obs/image"] = e["image"]
            demo["obs/agent_pos"] = e["agent_pos"]
        for key, names in masks.items():
            f[f"mask/{key}"] = np.array([n.encode() for n in names])
    return path


def write_zarr(path, episodes):
    zarr = pytest.importorskip("zarr")
    root = zarr.open_group(str(path), mode="w", zarr_format=2)  # Diffusion Policy's stores are zarr v2
    data = root.create_group("data")
    data.create_array("img", data=np.concatenate([e["image"] for e in episodes]))
    data.create_array("state", data=np.concatenate([e["agent_pos"] for e in episodes]))
    data.create_array("action", data=np.concatenate([e["actions"] for e in episodes]))
    root.create_group("meta").create_array("episode_ends", data=np.cumsum(LENGTHS))
    return path


@pytest.fixture(scope="module")
def encoder_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("enc") / "encoder"
    build_encoder("autoencoder", image_size=16, downsample=4).save(out)
    return out


def test_clamped_windows_repeat_the_last_action_and_frame_within_each_episode():
    w = clamped_windows(np.array([3, 2]), chunk=3, target_offset=2)
    assert w["action_index"].tolist() == [[0, 1, 2], [1, 2, 2], [2, 2, 2], [3, 4, 4], [4, 4, 4]]
    assert w["target_frame"].tolist() == [2, 2, 2, 4, 4] and w["episode"].tolist() == [0, 0, 0, 1, 1]
    assert w["progress"].tolist() == [0.0, 0.5, 1.0, 0.0, 1.0]


def test_robomimic_filter_key_selects_the_split_in_mask_order(tmp_path):
    episodes = demos()
    path = write_robomimic(tmp_path / "d.hdf5", episodes, {"train": ["demo_2", "demo_0"], "valid": ["demo_1"]})
    frames = []
    w = read_robomimic(path, frames.append, chunk=3, target_offset=3, state_key="agent_pos", filter_key="train")
    chosen = [episodes[2], episodes[0]]
    assert np.array_equal(np.concatenate(frames), np.concatenate([e["image"] for e in chosen]))
    assert len(w) == LENGTHS[2] + LENGTHS[0] and w.source["filter_key"] == "train" and w.source["env_name"] == "Points"
    assert np.array_equal(w.actions[0], chosen[0]["actions"][[0, 1, 2]])
    assert np.array_equal(w.actions[LENGTHS[2] - 1], chosen[0]["actions"][[-1, -1, -1]])  # clamped in its own demo
    assert np.array_equal(w.proprio[LENGTHS[2]], chosen[1]["agent_pos"][0])
    with pytest.raises(ValueError, match=r"--filter-key 'test' is not a filter key .*\['train', 'valid'\]"):
        read_robomimic(path, frames.append, chunk=3, target_offset=3, filter_key="test")


def test_our_episode_writer_records_a_valid_robomimic_env_type(tmp_path):
    with EpisodeWriter(tmp_path / "ours.hdf5", "touchcubes", {"image_size": 16}) as writer:
        e = demos()[0]
        writer.add_episode(e["actions"], {"image": e["image"], "agent_pos": e["agent_pos"]}, None, "red", "red")
    with h5py.File(tmp_path / "ours.hdf5") as f:
        env_args = json.loads(f["data"].attrs["env_args"])
    assert env_args["type"] in ROBOMIMIC_ENV_TYPES and env_args["env_name"] == "touchcubes"
    w = read_robomimic(tmp_path / "ours.hdf5", lambda x: None, chunk=2, target_offset=2)
    assert len(w) == LENGTHS[0]


def test_train_dynamics_on_a_robomimic_split_normalises_with_the_training_demos(tmp_path, encoder_dir, monkeypatch):
    import dynaguide.dynamics.training as training

    seen = {}
    real = training.train_dynamics
    monkeypatch.setattr(
        training, "train_dynamics", lambda c, d, *a, **k: (seen.setdefault("data", d), real(c, d, *a, **k))[1]
    )
    episodes = demos()
    path = write_robomimic(
        tmp_path / "d.hdf5", episodes, {"train": ["demo_0", "demo_1", "demo_2"], "valid": ["demo_3"]}
    )
    out = tmp_path / "dyn"
    assert (
        main(
            [
                "train-dynamics",
                "--dataset",
                str(path),
                "--filter-key",
                "train",
                "--chunk",
                "3",
                "--state-key",
                "agent_pos",
                "--encoder",
                str(encoder_dir),
                "--out",
                str(out),
                "--steps",
                "3",
                "--batch-size",
                "4",
                "--d-model",
                "16",
                "--decoder-d-model",
                "8",
                "--layers",
                "1",
                "--heads",
                "2",
                "--val-episodes",
                "1",
                "--quiet",
            ]
        )
        == 0
    )
    train = np.concatenate([e["actions"] for e in episodes[:2]])  # demo_2 is the held-out one
    low, high = train.min(0), train.max(0)
    model = EncodedDynamics.from_pretrained(out)
    assert model.model.config.decoder_width == 8  # a narrow decoder, saved with the model
    norm = model.info["action_normalization"]
    assert (
        norm["from"] == "dataset" and np.allclose(norm["stats"]["min"], low) and np.allclose(norm["stats"]["max"], high)
    )
    expected = 2 * (torch.from_numpy(train[[0, 1, 2]]) - torch.from_numpy(low)) / torch.from_numpy(high - low) - 1
    torch.testing.assert_close(seen["data"].actions[0], expected)
    assert (
        model.info["dataset"]["filter_key"] == "train" and model.info["training"]["windows"] == LENGTHS[0] + LENGTHS[1]
    )


def test_diffusion_policy_zarr_replay_buffer(tmp_path, encoder_dir):
    from dynaguide.datasets.replay_buffer import read_replay_buffer

    episodes = demos(1)
    path = write_zarr(tmp_path / "pusht_replay.zarr", episodes)
    frames = []
    w = read_replay_buffer(path, frames.append, chunk=3, target_offset=3, state_key="state")
    assert np.array_equal(np.concatenate(frames), np.concatenate([e["image"] for e in episodes]))
    assert len(w) == sum(LENGTHS) and np.array_equal(w.actions[LENGTHS[0] - 2], episodes[0]["actions"][[-2, -1, -1]])
    assert np.array_equal(w.proprio[LENGTHS[0]], episodes[1]["agent_pos"][0]) and w.source["image_key"] == "img"
    out = tmp_path / "dyn"
    assert (
        main(
            [
                "train-dynamics",
                "--dataset",
                str(path),
                "--chunk",
                "3",
                "--encoder",
                str(encoder_dir),
                "--out",
                str(out),
                "--steps",
                "2",
                "--batch-size",
                "4",
                "--d-model",
                "16",
                "--layers",
                "1",
                "--heads",
                "2",
                "--quiet",
            ]
        )
        == 0
    )
    assert EncodedDynamics.from_pretrained(out).info["dataset"]["format"] == "diffusion_policy_zarr"


def test_argument_mistakes_are_named(tmp_path, encoder_dir, capsys):
    path = write_robomimic(tmp_path / "d.hdf5", demos(), {})
    base = ["train-dynamics", "--encoder", str(encoder_dir), "--out", str(tmp_path / "o"), "--quiet"]
    assert main(base + ["--dataset", str(path)]) == 2
    err = capsys.readouterr().err
    assert "--policy" in err and "--chunk" in err
    assert main(base + ["--dataset", str(tmp_path / "x.zarr"), "--chunk", "2", "--filter-key", "train"]) == 2
    assert "--filter-key is for robomimic" in capsys.readouterr().err
