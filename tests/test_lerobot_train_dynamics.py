"""``dynaguide train-dynamics`` on LeRobotDatasets the test creates with ``LeRobotDataset.create``.

Checks that frames and windows come from LeRobot itself (image and video features), that the
chunks are normalised with the policy's own statistics, and that the output is a Hub-format model
the guide can load. Everything runs offline.
"""

from __future__ import annotations


import numpy as np
import pytest
import torch

pytest.importorskip("lerobot")
from dynaguide.torchvision_compat import ensure_torchvision_importable

if not ensure_torchvision_importable():
    pytest.skip("LeRobot needs torchvision", allow_module_level=True)

import lerobot_fixtures as fx

from dynaguide.cli import main
from dynaguide.datasets.lerobot import read_lerobot, resolve_dataset
from dynaguide.datasets.lerobot_policy import read_lerobot_policy
from dynaguide.dynamics import EncodedDynamics, load_dynamics

CHUNK = 4  # the fixture policy's n_action_steps


@pytest.fixture(scope="module")
def journey(tmp_path_factory):
    root = tmp_path_factory.mktemp("journey")
    paths = {
        "image": fx.create_dataset(root / "points_image", "image"),
        "video": fx.create_dataset(root / "points_video", "video"),
        "policy": root / "policy",
        "encoder": fx.make_encoder(root / "encoder"),
    }
    fx.make_policy(paths["image"], paths["policy"])
    return paths


def read(path):
    frames = []
    windows = read_lerobot(str(path), frames.append, chunk=CHUNK, target_offset=CHUNK, progress=False)
    return windows, np.concatenate(frames)


def test_windows_and_frames_are_lerobots_own(journey):
    windows, frames = read(journey["image"])
    demos = fx.episodes()
    assert np.array_equal(frames, np.concatenate([d["image"] for d in demos]))  # PNG frames decoded exactly
    starts = np.cumsum([0] + [len(d["action"]) for d in demos])
    assert len(windows) == windows.num_frames == starts[-1]
    for e, demo in enumerate(demos):
        for t in range(len(demo["action"])):
            i = starts[e] + t
            clamped = [min(t + k, len(demo["action"]) - 1) for k in range(CHUNK)]  # LeRobot repeats the last action
            assert np.array_equal(windows.actions[i], demo["action"][clamped])
            assert windows.obs_frame[i] == i and windows.target_frame[i] == starts[e] + min(
                t + CHUNK, len(demo["action"]) - 1
            )
            assert np.array_equal(windows.proprio[i], demo["state"][t]) and windows.episode[i] == e
    assert windows.progress[starts[1] - 1] == 1.0 and windows.progress[starts[1]] == 0.0
    assert windows.source["image_storage"] == "image" and windows.source["image_key"] == fx.IMAGE_KEY


def test_video_features_decode_to_the_same_windows_and_nearly_the_same_frames(journey):
    image_windows, image_frames = read(journey["image"])
    video_windows, video_frames = read(journey["video"])
    for name in ("obs_frame", "target_frame", "actions", "proprio", "episode"):
        assert np.array_equal(getattr(video_windows, name), getattr(image_windows, name)), name
    video, image = video_frames.astype(np.float32), image_frames.astype(np.float32)
    error = np.abs(video[:, None] - image[None]).mean(axis=(2, 3, 4))  # (video frame, image frame)
    nearest = error.argmin(axis=1)
    # AV1 is lossy, but every decoded frame is nearest to its own image (or to an identical one)
    assert all(np.array_equal(image_frames[j], image_frames[i]) for i, j in enumerate(nearest))
    assert error[np.arange(len(image)), np.arange(len(image))].max() < 8.0
    assert video_windows.source["image_storage"] == "video" and video_windows.source["video_decoder"]


def test_train_dynamics_trains_on_the_policys_normalised_chunks_and_writes_a_hub_model(journey, tmp_path, monkeypatch):
    import dynaguide.dynamics.training as training

    seen = {}
    real_train = training.train_dynamics

    def spy(config, data, noise_scheduler, *args, **kwargs):
        seen.update(data=data, scheduler=noise_scheduler)
        return real_train(config, data, noise_scheduler, *args, **kwargs)

    monkeypatch.setattr(training, "train_dynamics", spy)
    out = tmp_path / "dynamics"
    code = main(
        [
            "train-dynamics",
            "--dataset",
            str(journey["image"]),
            "--policy",
            str(journey["policy"]),
            "--encoder",
            str(journey["encoder"]),
            "--out",
            str(out),
            "--steps",
            "30",
            "--batch-size",
            "16",
            "--d-model",
            "32",
            "--layers",
            "1",
            "--heads",
            "2",
            "--quiet",
            "--threads",
            "1",
        ]
    )
    assert code == 0

    # the chunks it trained on are LeRobot's own normalisation of the dataset's actions (the policy's stats)
    _, preprocessor, _ = fx.make_policy(journey["image"])
    windows, _ = read(journey["image"])
    held_out = np.isin(windows.episode, [3])  # 4 episodes: the last one is held out for the diagnostics
    normaliser = next(s for s in preprocessor.steps if type(s).__name__ == "NormalizerProcessorStep")
    expected = normaliser._normalize_action(torch.from_numpy(windows.actions[~held_out]), inverse=False)
    torch.testing.assert_close(seen["data"].actions, expected)
    assert seen["data"].actions.abs().max() <= 1.0 + 1e-6 < np.abs(windows.actions).max()
    assert torch.equal(
        seen["scheduler"].alphas_cumprod, read_lerobot_policy(journey["policy"]).noise_scheduler().alphas_cumprod
    )

    model = EncodedDynamics.from_pretrained(out)
    assert model.action_space == "normalized" and model.info["window"] == "executed"
    assert (model.model.config.horizon, model.model.config.action_dim, model.model.config.target) == (CHUNK, 2, CHUNK)
    assert model.model.config.proprio_dim == 2 and model.info["dataset"]["frames"] == 64
    assert model.info["diagnostics"]["split"] == "held-out" and model.info["diagnostics"]["windows"] == 16
    card = (out / "README.md").read_text()
    for section in ("## Training data", "## Action space", "## Encoder", "## Diagnostics", "library_name: dynaguide"):
        assert section in card
    assert load_dynamics(out).model.state_dict().keys() == model.model.state_dict().keys()


def test_a_repo_id_is_read_from_the_local_lerobot_cache_and_never_downloaded(journey, tmp_path, monkeypatch):
    import lerobot.utils.constants as constants

    monkeypatch.setattr(constants, "HF_LEROBOT_HOME", tmp_path)
    fx.create_dataset(tmp_path / "someone" / "points", "image", repo_id="someone/points", count=1, length=4)
    assert resolve_dataset("someone/points") == ("someone/points", tmp_path / "someone" / "points")
    with pytest.raises(FileNotFoundError, match="not in the local LeRobot cache.*never downloads"):
        resolve_dataset("someone/elsewhere")


def test_bad_arguments_are_named(journey, tmp_path, capsys):
    base = ["train-dynamics", "--policy", str(journey["policy"]), "--encoder", str(journey["encoder"]), "--quiet"]
    assert main(base + ["--dataset", str(tmp_path / "missing"), "--out", str(tmp_path / "o1")]) == 2
    assert "--dataset" in capsys.readouterr().err
    (tmp_path / "taken").mkdir()
    (tmp_path / "taken" / "notes.txt").write_text("mine")
    assert main(base + ["--dataset", str(journey["image"]), "--out", str(tmp_path / "taken")]) == 2
    assert "--out" in capsys.readouterr().err and (tmp_path / "taken" / "notes.txt").read_text() == "mine"
    assert (
        main(
            [
                "train-dynamics",
                "--policy",
                str(journey["encoder"]),
                "--encoder",
                str(journey["encoder"]),
                "--dataset",
                str(journey["image"]),
                "--out",
                str(tmp_path / "o2"),
                "--quiet",
            ]
        )
        == 2
    )
    assert "policy_preprocessor.json" in capsys.readouterr().err
    assert main(base + ["--dataset", str(journey["image"]), "--out", str(tmp_path / "o3"), "--image-key", "cam"]) == 2
    assert "--image-key 'cam'" in capsys.readouterr().err


def test_a_killed_run_resumes_from_its_last_checkpoint(journey, tmp_path):
    out = tmp_path / "dynamics"
    base = [
        "train-dynamics",
        "--dataset",
        str(journey["image"]),
        "--policy",
        str(journey["policy"]),
        "--encoder",
        str(journey["encoder"]),
        "--out",
        str(out),
        "--batch-size",
        "8",
        "--d-model",
        "16",
        "--layers",
        "1",
        "--heads",
        "2",
        "--checkpoint-every",
        "5",
        "--quiet",
    ]
    assert main(base + ["--steps", "10"]) == 0
    assert main(base + ["--steps", "10"]) == 2  # a non-empty --out needs --resume or --overwrite
    assert main(base + ["--steps", "20", "--resume"]) == 0
    assert EncodedDynamics.from_pretrained(out).info["step"] == 20
