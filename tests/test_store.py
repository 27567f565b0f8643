"""Episode store: round trip, atomic publish and resume, errors, foreign robomimic files, windows."""

import json
import pickle

import h5py
import numpy as np
import pytest

from dynaguide.data.store import EpisodeReader, EpisodeWriter, dataset_fingerprint
from dynaguide.data.windows import WindowIndex


def make_episode(T, rng, action_dim=2, image=8):
    return {
        "actions": rng.normal(size=(T, action_dim)).astype(np.float32),
        "obs": {
            "image": rng.integers(0, 256, size=(T, image, image, 3), dtype=np.uint8),
            "agent_pos": rng.normal(size=(T, 2)).astype(np.float32),
        },
        "states": rng.normal(size=(T, 12)).astype(np.float32),
        "commanded": "red",
        "detected": "blue",
    }


def write(path, episodes, env="touchcubes", env_config=None, **kw):
    with EpisodeWriter(path, env, env_config or {"image_size": 8}, **kw) as w:
        for ep in episodes:
            w.add_episode(**ep)
    return path


def test_round_trip_five_episodes(tmp_path):
    rng = np.random.default_rng(0)
    eps = [make_episode(T, rng) for T in (3, 7, 1, 12, 5)]
    path = write(tmp_path / "d.hdf5", eps)
    assert not (tmp_path / "d.hdf5.partial").exists()
    r = EpisodeReader(path)
    assert len(r) == 5 and r.env_name == "touchcubes" and r.env_config == {"image_size": 8}
    assert r.action_dim == 2 and r.lengths.tolist() == [3, 7, 1, 12, 5]
    assert r.obs_keys == ("agent_pos", "image") and r.obs_shape("image") == (8, 8, 3)
    for i, ep in enumerate(eps):
        got = r.episode(i)
        assert np.array_equal(got.actions, ep["actions"]) and np.array_equal(got.states, ep["states"])
        for k in ep["obs"]:
            assert np.array_equal(got.obs[k], ep["obs"][k]) and got.obs[k].dtype == ep["obs"][k].dtype
        expected = ("red", "blue", i, f"demo_{i}", len(ep["actions"]))
        assert (got.commanded, got.detected, got.index, got.name, len(got)) == expected
    with h5py.File(path) as f:
        data = f["data"]
        assert data.attrs["total"] == 28
        assert json.loads(data.attrs["env_args"])["env_kwargs"] == {"image_size": 8}
        img = data["demo_1/obs/image"]
        assert img.compression == "gzip" and img.compression_opts == 4 and img.chunks == img.shape
    only = r.episode(-1, obs_keys=["agent_pos"])
    assert list(only.obs) == ["agent_pos"] and only.index == 4
    # the reader survives pickling (for data-loader workers)
    assert np.array_equal(pickle.loads(pickle.dumps(r)).episode(1).actions, eps[1]["actions"])


def test_interrupted_writer_leaves_only_partial_and_resume_continues(tmp_path):
    rng = np.random.default_rng(1)
    eps = [make_episode(4, rng) for _ in range(5)]
    path = tmp_path / "d.hdf5"
    with pytest.raises(KeyboardInterrupt):
        with EpisodeWriter(path, "touchcubes", {"image_size": 8}) as w:
            for ep in eps[:3]:
                w.add_episode(**ep)
            raise KeyboardInterrupt
    assert not path.exists() and (tmp_path / "d.hdf5.partial").exists()
    with pytest.raises(FileNotFoundError, match="resume"):
        EpisodeReader(path)
    with pytest.raises(FileExistsError, match="resume=True"):
        EpisodeWriter(path, "touchcubes", {"image_size": 8})
    with pytest.raises(ValueError, match="env_config"):
        EpisodeWriter(path, "touchcubes", {"image_size": 16}, resume=True)
    with EpisodeWriter(path, "touchcubes", {"image_size": 8}, resume=True) as w:
        assert len(w) == 3
        for ep in eps[3:]:
            assert w.add_episode(**ep) >= 3
    r = EpisodeReader(path)
    assert len(r) == 5 and r.names == [f"demo_{i}" for i in range(5)]
    for i, ep in enumerate(eps):
        assert np.array_equal(r.episode(i).actions, ep["actions"])
    with pytest.raises(ValueError, match="close any EpisodeReader"):
        EpisodeWriter(path, "touchcubes", {"image_size": 8}, resume=True)  # r holds the file open
    assert path.exists() and not (tmp_path / "d.hdf5.partial").exists()  # the finished file stays published
    r.close()
    # resuming a finished file extends it and republishes it
    with EpisodeWriter(path, "touchcubes", {"image_size": 8}, resume=True) as w:
        assert len(w) == 5
        w.add_episode(**make_episode(2, rng))
    assert len(EpisodeReader(path)) == 6 and not (tmp_path / "d.hdf5.partial").exists()


def test_resume_drops_an_episode_cut_off_mid_write(tmp_path):
    rng = np.random.default_rng(2)
    path = tmp_path / "d.hdf5"
    w = EpisodeWriter(path, "touchcubes", {})
    w.add_episode(**make_episode(3, rng))
    w.close(publish=False)
    with h5py.File(tmp_path / "d.hdf5.partial", "a") as f:  # a half-written group: no num_samples
        f["data"].create_group("demo_1").create_dataset("actions", data=np.zeros((2, 2)))
    with EpisodeWriter(path, "touchcubes", {}, resume=True) as w:
        assert len(w) == 1
    assert len(EpisodeReader(path)) == 1


def test_writer_rejects_bad_episodes(tmp_path):
    rng = np.random.default_rng(3)
    with EpisodeWriter(tmp_path / "d.hdf5", "touchcubes", {}) as w:
        ep = make_episode(4, rng)
        with pytest.raises(ValueError, match="first axis must be T=4"):
            w.add_episode(ep["actions"], {"image": ep["obs"]["image"][:3]}, None, "red", "red")
        with pytest.raises(ValueError, match="finite"):
            w.add_episode(np.full((4, 2), np.nan), ep["obs"], None, "red", "red")
        with pytest.raises(ValueError, match="action_dim"):
            w.add_episode(np.zeros(4), ep["obs"], None, "red", "red")
        with pytest.raises(TypeError, match="commanded"):
            w.add_episode(ep["actions"], ep["obs"], None, 3, "red")
        w.add_episode(**ep)
        with pytest.raises(ValueError, match="action dim 3"):
            w.add_episode(**make_episode(4, rng, action_dim=3))


# -- reader errors ----------------------------------------------------------------------------------


def test_reader_error_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        EpisodeReader(tmp_path / "nope.hdf5")


def test_reader_error_not_hdf5(tmp_path):
    p = tmp_path / "x.hdf5"
    p.write_text("hello")
    with pytest.raises(ValueError, match="not an HDF5 file"):
        EpisodeReader(p)


def test_reader_error_no_data_group(tmp_path):
    p = tmp_path / "x.hdf5"
    with h5py.File(p, "w") as f:
        f.create_group("mask")
    with pytest.raises(ValueError, match=r"no 'data' group .*mask"):
        EpisodeReader(p)


def test_reader_error_episode_without_actions(tmp_path):
    p = tmp_path / "x.hdf5"
    with h5py.File(p, "w") as f:
        f.create_dataset("data/demo_0/obs/image", data=np.zeros((3, 4, 4, 3), np.uint8))
    with pytest.raises(ValueError, match="demo_0 has no 'actions'"):
        EpisodeReader(p)


def test_reader_error_obs_length_mismatch(tmp_path):
    p = tmp_path / "x.hdf5"
    with h5py.File(p, "w") as f:
        f.create_dataset("data/demo_0/actions", data=np.zeros((3, 2)))
        f.create_dataset("data/demo_0/obs/pos", data=np.zeros((4, 2)))
    with pytest.raises(ValueError, match="obs/pos has 4 frames but demo_0/actions has 3"):
        EpisodeReader(p)


def test_reader_error_action_dim_mismatch(tmp_path):
    p = tmp_path / "x.hdf5"
    with h5py.File(p, "w") as f:
        f.create_dataset("data/demo_0/actions", data=np.zeros((3, 2)))
        f.create_dataset("data/demo_1/actions", data=np.zeros((3, 7)))
    with pytest.raises(ValueError, match="action dim mismatch: demo_1 has 7, demo_0 has 2"):
        EpisodeReader(p)


def test_reader_error_unknown_obs_keys_lists_available(tmp_path):
    path = write(tmp_path / "d.hdf5", [make_episode(3, np.random.default_rng(0))])
    r = EpisodeReader(path)
    with pytest.raises(ValueError, match=r"no obs \['depth'\].*available obs keys: \['agent_pos', 'image'\]"):
        r.episode(0, obs_keys=["depth"])
    with pytest.raises(ValueError, match="available obs keys"):
        WindowIndex(r, ["image", "depth"])
    with pytest.raises(IndexError):
        r.episode(1)


def test_reads_robomimic_file_written_by_others(tmp_path):
    # As robomimic's dataset tools write it: env_args JSON, no env/env_config/commanded/detected,
    # demos numbered out of lexicographic order, obs + next_obs, float64 actions.
    p = tmp_path / "robomimic.hdf5"
    rng = np.random.default_rng(0)
    with h5py.File(p, "w") as f:
        data = f.create_group("data")
        data.attrs["total"] = 3 + 5
        data.attrs["env_args"] = json.dumps({"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": 20}})
        for i, T in ((10, 5), (2, 3)):
            g = data.create_group(f"demo_{i}")
            g.attrs["num_samples"] = T
            g.create_dataset("actions", data=rng.normal(size=(T, 7)))
            g.create_dataset("obs/robot0_eef_pos", data=rng.normal(size=(T, 3)))
            g.create_dataset("next_obs/robot0_eef_pos", data=rng.normal(size=(T, 3)))
            g.create_dataset("rewards", data=np.zeros(T))
        f.create_group("mask")
    r = EpisodeReader(p)
    assert r.names == ["demo_2", "demo_10"] and r.lengths.tolist() == [3, 5]
    assert r.env_name == "Lift" and r.env_config == {"control_freq": 20} and r.env_args["type"] == 1
    ep = r.episode(0)
    assert ep.commanded == "unknown" and ep.detected == "unknown" and ep.states is None
    assert ep.actions.dtype == np.float32 and ep.actions.shape == (3, 7)
    w = WindowIndex(r, ["robot0_eef_pos"], n_obs_steps=2, horizon=4)
    batch = w.get(np.arange(len(w)))
    assert batch["actions"].shape == (8, 4, 7) and batch["label"] == ["unknown"] * 8
    assert len(dataset_fingerprint(p)) == 16


# -- windows --------------------------------------------------------------------------------------


@pytest.fixture
def hand_made(tmp_path):
    """Two episodes whose values encode (episode, frame): easy to check every index rule."""
    eps = []
    for e, T in enumerate((5, 2)):
        t = np.arange(T, dtype=np.float32)
        eps.append(
            {
                "actions": np.stack([t + 100 * e, -t], axis=1),
                "obs": {
                    "frame": (t + 100 * e)[:, None],
                    "img": np.broadcast_to((np.arange(T) + 10 * e).astype(np.uint8)[:, None, None, None], (T, 2, 2, 3)),
                },
                "states": None,
                "commanded": "red",
                "detected": ["red", "none"][e],
            }
        )
    return EpisodeReader(write(tmp_path / "w.hdf5", eps))


def test_window_index_history_padding_action_padding_and_segment_end(hand_made):
    w = WindowIndex(hand_made, ["frame", "img"], n_obs_steps=3, horizon=4, target="segment_end", target_key="frame")
    assert len(w) == 7
    b = w.get(np.arange(7))
    hist = b["obs/frame"][..., 0]
    assert hist.tolist() == [[0, 0, 0], [0, 0, 1], [0, 1, 2], [1, 2, 3], [2, 3, 4], [100, 100, 100], [100, 100, 101]]
    assert b["obs/img"].shape == (7, 3, 2, 2, 3) and b["obs/img"][6, :, 0, 0, 0].tolist() == [10, 10, 11]
    chunk = b["actions"][..., 0]
    assert chunk.tolist() == [
        [0, 1, 2, 3],
        [1, 2, 3, 4],
        [2, 3, 4, 4],
        [3, 4, 4, 4],
        [4, 4, 4, 4],  # episode 0, T=5
        [100, 101, 101, 101],
        [101, 101, 101, 101],  # episode 1, T=2
    ]
    assert np.array_equal(b["actions"][..., 1], -(chunk - np.where(chunk >= 100, 100, 0)))
    assert b["target/frame"][:, 0].tolist() == [4, 4, 4, 4, 4, 101, 101]
    assert np.allclose(b["progress"], [0, 0.25, 0.5, 0.75, 1, 0, 1])
    assert b["episode"].tolist() == [0] * 5 + [1] * 2 and b["t"].tolist() == [0, 1, 2, 3, 4, 0, 1]
    assert b["label"] == ["red"] * 5 + ["none"] * 2
    assert w.indices_of_episodes([1]).tolist() == [5, 6]


def test_window_index_int_target_and_default_target_key(hand_made):
    w = WindowIndex(hand_made, ["frame"], n_obs_steps=1, horizon=1, target=2)
    b = w.get(np.array([0, 3, 4, 5, 6, 2]))
    assert b["target/frame"][:, 0].tolist() == [2, 4, 4, 101, 101, 4]
    assert b["obs/frame"].shape == (6, 1, 1) and b["actions"].shape == (6, 1, 2)


def test_window_index_argument_errors(hand_made):
    with pytest.raises(TypeError, match="list of str"):
        WindowIndex(hand_made, "frame")
    with pytest.raises(ValueError, match="segment_end"):
        WindowIndex(hand_made, ["frame"], target="end")
    with pytest.raises(ValueError, match="n_obs_steps"):
        WindowIndex(hand_made, ["frame"], n_obs_steps=0)
    w = WindowIndex(hand_made, ["frame"])
    with pytest.raises(IndexError, match=r"\[0, 7\)"):
        w.get(np.array([7]))
    with pytest.raises(TypeError, match="integer"):
        w.get(np.array([0.5]))


def test_fingerprint_is_stable_and_changes_with_content(tmp_path):
    rng = np.random.default_rng(5)
    eps = [make_episode(3, rng) for _ in range(3)]
    a = dataset_fingerprint(write(tmp_path / "a.hdf5", eps))
    assert a == dataset_fingerprint(write(tmp_path / "b.hdf5", eps))
    eps[2]["actions"] = eps[2]["actions"] + 1
    assert a != dataset_fingerprint(write(tmp_path / "c.hdf5", eps))
    assert a != dataset_fingerprint(write(tmp_path / "d.hdf5", eps[:2]))


def test_fingerprint_can_read_an_env_config_key_under_its_old_name(tmp_path):
    rng = np.random.default_rng(6)
    eps = [make_episode(3, rng) for _ in range(2)]
    old = write(tmp_path / "old.hdf5", eps, "playtable", {"underrepresent": {}, "seed": 0})
    new = write(tmp_path / "new.hdf5", eps, "playtable", {"behaviour_share": {}, "seed": 0})
    assert dataset_fingerprint(new) != dataset_fingerprint(old)  # the key's name is part of the hash
    assert dataset_fingerprint(new, {"behaviour_share": "underrepresent"}) == dataset_fingerprint(old)
    assert dataset_fingerprint(new, {"seed": "other"}) != dataset_fingerprint(old)
