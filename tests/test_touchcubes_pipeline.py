"""A smoke run of the toy pipeline at toy sizes: collect, train every model, steer, evaluate, report."""

import json

import numpy as np
import pytest
import torch

from dynaguide.experiments import touchcubes as tc
from dynaguide.guidance.goal_bank import FILE as GOALS_FILE, save_goal_bank


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    torch.set_num_threads(2)
    root = tmp_path_factory.mktemp("toy")
    cfg = tc.ToyConfig.tiny(str(root))
    tc.collect(cfg, progress=False)
    policy = tc.train_toy_policy(cfg, progress=False)
    tc.train_classifier(cfg, policy, progress=False)
    encoder = tc.train_encoder(cfg, progress=False)
    tc.train_toy_dynamics(cfg, policy, encoder, progress=False)
    save_goal_bank(cfg.path(GOALS_FILE), tc.goal_latents(cfg, encoder))
    for step in tc.GOAL_MODES:
        tc.train_goal_policy(cfg, encoder, step, progress=False)
    return cfg


def test_features_and_relative_actions_round_trip():
    state = np.zeros((1, 2, 12), dtype=np.float32)
    state[..., 0:2] = 0.5
    state[..., 4:6] = [0.7, 0.1]
    rel = tc.rel_state(state)
    assert rel.shape == (1, 2, 10) and np.allclose(rel[0, 0, :2], [0.2, -0.4])
    batch = {
        "obs/agent_pos": np.full((1, 2, 2), 0.5, np.float32),
        "obs/state": state,
        "actions": np.full((1, 16, 2), 0.6, np.float32),
    }
    rel_actions = tc.window_features(batch)["actions"]
    back = tc.to_env_actions(rel_actions, {"agent_pos": batch["obs/agent_pos"]})
    assert np.allclose(back, 0.6, atol=1e-6)


def test_a_root_keeps_the_expert_its_demos_were_drawn_by(trained):
    import dataclasses

    from dynaguide.data.store import EpisodeReader
    from dynaguide.envs.touchcubes import ScriptedReacherConfig

    stored = EpisodeReader(trained.path("train.hdf5")).env_config["collection"]["expert"]
    assert stored == dataclasses.asdict(trained.expert)
    tc.collect(trained, progress=False)  # the same expert: nothing to do
    straighter = dataclasses.replace(trained, expert=ScriptedReacherConfig(max_control_points=1, normal_offset=0.05))
    with pytest.raises(ValueError, match="another expert.*--expert-control-points"):
        tc.collect(straighter, progress=False)
    with pytest.raises(ValueError, match="holds 48 demos, not the 96.*--train-episodes"):
        tc.collect(dataclasses.replace(trained, train_episodes=96), progress=False)


def test_a_root_keeps_the_policy_network_it_trained(trained, capsys):
    from dynaguide.cli import main

    before = sorted(p.name for p in trained.path("policy").iterdir())
    code = main(["touchcubes-train", "--root", trained.root, "--down-dims", "32", "64", "128", "--steps", "policy"])
    assert code == 2
    assert "pass --down-dims 16 32 or a new --root" in capsys.readouterr().err
    code = main(["touchcubes-train", "--root", trained.root, "--down-dims", "16", "32", "--n-obs-steps", "8"])
    assert code == 2
    assert "pass --n-obs-steps 2 or a new --root" in capsys.readouterr().err
    assert sorted(p.name for p in trained.path("policy").iterdir()) == before


def test_class_weights_for_seek_and_avoid():
    assert tc.class_weights(("blue",), ("red",)) == [1.0, -1.0, 0.0, 0.0]
    assert tc.class_weights((), ("red",)) == [0.0, -1.0, 0.0, 0.0]
    assert tc.class_weights(("blue",), ("red", "green", "yellow")) == pytest.approx([1, -1 / 3, -1 / 3, -1 / 3])


def test_pipeline_trains_steers_and_reports(trained, tmp_path):
    cfg = trained
    diag = json.loads((cfg.path("dynamics") / "diagnostics.json").read_text())
    assert diag["action_sensitivity"]["ratio"] > 0
    models = tc.ToyModels.load(cfg.root)
    assert set(models.goals) == {"blue", "red", "green", "yellow"}
    runs = [
        tc.ToyRun("base", "base"),
        tc.ToyRun("classifier-blue", "classifier", ("blue",), scale=1.0, repeats=2),
        tc.ToyRun("dynaguide-blue", "dynaguide", ("blue",), ("red",), scale=1.0, repeats=2),
    ]
    path = tc.evaluate(models, runs, tmp_path, n_rollouts=6, num_envs=6, video_rollouts=2, progress=False)
    results = json.loads(path.read_text())["runs"]
    assert set(results) == {"base", "classifier-blue", "dynaguide-blue"}
    for row in results.values():
        assert row["n_rollouts"] == 6 and abs(sum(row["distribution"].values()) - 1) < 1e-6
    assert (tmp_path / "distribution.png").stat().st_size > 0
    assert (tmp_path / "videos" / "dynaguide-blue.gif").stat().st_size > 0
    # resume: a second call finds every run done and rolls out nothing
    before = path.stat().st_mtime_ns
    tc.evaluate(models, runs, tmp_path, n_rollouts=6, num_envs=6, video_rollouts=0, progress=False)
    assert path.stat().st_mtime_ns == before  # results.json untouched: nothing re-run
    assert json.loads(path.read_text())["runs"] == results


def test_a_policy_with_a_longer_history_trains_and_is_steered_with_it(trained, tmp_path):
    import dataclasses
    import shutil

    cfg = dataclasses.replace(trained, root=str(tmp_path / "h4"), n_obs_steps=4)
    cfg.path("policy").parent.mkdir()
    shutil.copy(trained.path("train.hdf5"), cfg.path("train.hdf5"))
    policy = tc.train_toy_policy(cfg, progress=False)
    assert policy.config.n_obs_steps == 4
    models = dataclasses.replace(tc.ToyModels.load(trained.root), policy=policy)
    run = tc.ToyRun("dynaguide-blue", "dynaguide", ("blue",), scale=1.0, repeats=1)
    path = tc.evaluate(models, [run], tmp_path / "out", n_rollouts=4, num_envs=4, video_rollouts=0, progress=False)
    assert json.loads(path.read_text())["runs"]["dynaguide-blue"]["n_rollouts"] == 4


def test_a_pixel_observing_policy_sees_the_frame_through_the_encoder_never_the_layout(trained, tmp_path):
    import dataclasses
    import shutil

    from dynaguide.experiments.touchcubes.runs import policy_view

    cfg = dataclasses.replace(trained, root=str(tmp_path / "px"), observation="pixels")
    cfg.path("policy").parent.mkdir()
    shutil.copy(trained.path("train.hdf5"), cfg.path("train.hdf5"))
    with pytest.raises(ValueError, match="train the toy's encoder first"):
        tc.train_toy_policy(cfg, progress=False)
    models = tc.ToyModels.load(trained.root)
    policy = tc.train_toy_policy(cfg, models.encoder, progress=False)
    assert policy.config.lowdim_keys == ("agent_pos",) and policy.config.feature_keys == (tc.FEATURE_KEY,)
    models = dataclasses.replace(models, policy=policy)
    rng = np.random.default_rng(0)
    obs = {
        "image": rng.integers(0, 256, (3, 2, 64, 64, 3), dtype=np.uint8),
        "agent_pos": np.zeros((3, 2, 2), np.float32),
        "state": np.zeros((3, 2, 12), np.float32),
    }
    view = policy_view(models)
    seen = view(obs)
    assert set(seen) == {"agent_pos", tc.FEATURE_KEY} and seen[tc.FEATURE_KEY].shape == (
        3,
        2,
        policy.config.feature_dims[0],
    )
    moved = view({**obs, "state": np.ones((3, 2, 12), np.float32)})  # another layout, the same frames
    assert np.array_equal(moved[tc.FEATURE_KEY], seen[tc.FEATURE_KEY])
    other = view({**obs, "image": obs["image"][::-1]})
    assert not np.allclose(other[tc.FEATURE_KEY][0], seen[tc.FEATURE_KEY][0])
    run = tc.ToyRun("dynaguide-blue", "dynaguide", ("blue",), scale=1.0, repeats=1)
    path = tc.evaluate(
        models,
        [tc.ToyRun("base", "base"), run],
        tmp_path / "out",
        n_rollouts=4,
        num_envs=4,
        video_rollouts=0,
        progress=False,
    )
    rows = json.loads(path.read_text())["runs"]
    assert rows["base"]["n_rollouts"] == 4 and rows["dynaguide-blue"]["n_rollouts"] == 4
    assert (
        "encoder" in rows["base"]["provenance"]["models"]
    )  # the base run's row is tied to the encoder it sees through


def test_every_baseline_runs_in_the_toy_harness_beside_dynaguide(trained, tmp_path):
    """Each baseline by name, on the same scenes, resumable, with a comparison table per target and method."""
    models = tc.ToyModels.load(trained.root)
    assert models.gc.config.goal_key == tc.GOAL_KEY and models.gc_her.config.goal_dim == models.gc.config.goal_dim
    runs = [
        tc.ToyRun("base", "base"),
        tc.ToyRun("dynaguide-scene-blue", "dynaguide", ("blue",), scale=1.0, goals="scene"),
    ]
    runs += [r for r in tc.baseline_runs(rank_samples=(2,)) if r.seek == ("blue",)]
    assert {r.method for r in runs} == {"base", "dynaguide", "rank", "itps", "gc", "gc-her", "cfg"}
    path = tc.evaluate(models, runs, tmp_path, n_rollouts=4, num_envs=4, video_rollouts=0, progress=False)
    rows = json.loads(path.read_text())["runs"]
    assert set(rows) == {r.name for r in runs}
    table = (tmp_path / "comparison.md").read_text()
    assert "rank N=2" in table and "gc-her" in table and "| blue |" in table
    assert rows["gc-blue"]["provenance"]["models"]["gc"] != rows["gc-her-blue"]["provenance"]["models"]["gc_her"]
    # the comparison file and results.md keep every row of the file, also after a partial request
    tc.evaluate(models, runs[:1], tmp_path, n_rollouts=4, num_envs=4, video_rollouts=0, progress=False)
    assert "itps-blue" in (tmp_path / "results.md").read_text()
    with pytest.raises(ValueError, match="seeks exactly one target"):
        tc.ToyRun("gc-x", "gc", ("blue",), ("red",))


def test_scene_goals_are_embedded_once_per_batch_of_scenes(trained):
    models = tc.ToyModels.load(trained.root)
    calls = []

    def embed(images):
        calls.append(len(images))
        return models.encoder(images)

    source = tc.scene_goal_source(embed, ("blue",), ("red",))
    rng = np.random.default_rng(0)
    state = rng.uniform(-0.8, 0.8, (3, 2, 12)).astype(np.float32)
    first = source({"state": state})
    moved = state.copy()
    moved[..., 0:4] += 0.1  # the agent moves, the squares stay: the same goals, not embedded again
    assert source({"state": moved}) is first and len(calls) == 2
    fresh = tc.scene_goal_source(models.encoder, ("blue",), ("red",))({"state": state})
    assert torch.equal(first.positives, fresh.positives) and torch.equal(first.negatives, fresh.negatives)
    other = state.copy()
    other[..., 4:6] += 0.1  # a new scene: embedded anew
    assert not torch.equal(source({"state": other}).positives, first.positives) and len(calls) == 4


def test_scene_goal_images_show_the_agent_at_the_target_square():
    from dynaguide.envs.touchcubes import TouchCubesVecEnv

    env = TouchCubesVecEnv(2)
    env.reset([3, 4])
    states = env.states
    images = tc.scene_goal_images(states, "green")
    assert images.shape == (2, 4, 64, 64, 3) and images.dtype == np.uint8
    size = images.shape[2]
    for b in range(2):
        centre = states[b, 8:10]  # green is the third square
        for side in range(4):
            rows, cols = np.nonzero((images[b, side] < 30).all(-1))  # the black agent disc
            agent = np.array([cols.mean(), -rows.mean()]) / (size - 1) * 2 + np.array([-1, 1])  # row 0 is y = +1
            expected = centre + tc.SIDES[side] * 0.116  # half-size 0.08 + 0.9 · agent radius 0.04
            assert np.linalg.norm(agent - expected) < 0.06


def test_demo_runs_on_exported_models_and_says_what_is_missing(trained, tmp_path, capsys):
    from dynaguide.cli import main

    assets = tmp_path / "assets"
    settings = tmp_path / "settings.json"
    settings.write_text(
        json.dumps({"latent_scale": 1, "sigma": 1, "classifier_scale": 1, "max_steps": 12, "source": "test"})
    )
    assert (
        main(
            [
                "touchcubes-export",
                "--root",
                trained.root,
                "--dest",
                str(assets),
                "--settings",
                str(settings),
            ]
        )
        == 0
    )
    assert not list(assets.rglob("*.pt")) and not list(assets.rglob("train_state*"))  # no optimiser state, no pickle
    assert (assets / GOALS_FILE).is_file()
    out = tmp_path / "demo"
    assert main(["demo", "--models", str(assets), "--out", str(out), "--rollouts", "4", "--target", "red"]) == 0
    rows = json.loads((out / "results.json").read_text())["runs"]
    assert set(rows) == {"base", "dynaguide-scene-red", "classifier-red"}
    # the validated horizon travels with the settings: exported, then the demo's episodes end there
    assert json.loads((assets / "settings.json").read_text())["max_steps"] == 12
    assert {row["provenance"]["env"]["max_steps"] for row in rows.values()} == {12}
    assert max(row["timings"]["env_steps"] for row in rows.values()) <= 4 * 12
    assert "dynaguide-scene-red" in capsys.readouterr().out
    assert main(["demo", "--models", str(tmp_path / "nothing"), "--out", str(tmp_path / "demo2")]) == 2
    assert "touchcubes-train" in capsys.readouterr().err


def test_validation_picks_the_best_scale_ties_to_the_gentler_and_flags_the_grid_edge():
    from dynaguide.experiments.touchcubes.validation import GRIDS, choose

    def grid(name, shares):
        cells = [c for c in GRIDS[name] if c[1] != "base"]
        out = {c[0]: {"distribution": {"blue": shares.get(c[3], 0.0)}} for c in cells}
        return out | {c[0]: {"distribution": {"blue": 0.2}} for c in GRIDS[name] if c[1] == "base"}

    # classifier: s=4 and s=8 tie (the base cell does not compete)
    settings = choose(
        {"classifier": grid("classifier", {2: 0.5, 4: 0.8, 8: 0.8}), "dynaguide": grid("dynaguide", {8: 0.9})}
    )
    assert settings["classifier_scale"] == 4.0 and settings["latent_scale"] == 8.0
    assert settings["at_grid_edge"] == []
    edge = choose({"classifier": grid("classifier", {8: 0.9}), "dynaguide": grid("dynaguide", {4: 0.9})})
    assert edge["at_grid_edge"] == ["classifier_scale", "latent_scale"]


def test_validation_takes_the_shortest_horizon_at_which_the_base_policy_finishes_beyond_noise():
    from dynaguide.experiments.touchcubes.validation import choose_horizon

    def cells(nones, n=200):
        return {f"base-T{t}": {"max_steps": t, "n_rollouts": n, "distribution": {"none": p}} for t, p in nones.items()}

    # the shipped policy's validation cells: 0.035 at 160 is under 5 % but not beyond its noise (bound 0.056)
    assert choose_horizon(cells({80: 0.205, 120: 0.085, 160: 0.035, 240: 0.02})) == 240
    assert choose_horizon(cells({80: 0.205, 120: 0.085, 160: 0.035, 240: 0.02}, n=2000)) == 160
    assert choose_horizon(cells({240: 0.0, 80: 0.01})) == 80
    with pytest.raises(ValueError, match="stalls in more than 5% .* at every horizon"):
        choose_horizon(cells({80: 0.3, 160: 0.04}))


def test_scene_targets_pick_each_scenes_square_from_where_the_agent_starts():
    state = np.zeros((2, 12), np.float32)
    # agent at the origin; squares blue, red, green, yellow (BEHAVIOURS order) at distances 0.2, 0.9, 0.5, 0.3
    state[0, 4:12] = [0.2, 0.0, 0.0, 0.9, -0.5, 0.0, 0.0, -0.3]
    state[1] = state[0]
    state[1, 0:2] = [0.0, 0.9]  # the agent starts on the red square: now blue / green are far
    order = dict(zip(tc.BEHAVIOURS, range(4)))
    assert list(order) == ["blue", "red", "green", "yellow"]
    assert tc.scene_target_colours(state, "furthest") == ["red", "yellow"]
    assert tc.scene_target_colours(state, "nearest") == ["blue", "red"]
    with pytest.raises(ValueError, match="unknown scene target 'middle'"):
        tc.scene_target_colours(state, "middle")
    with pytest.raises(ValueError, match="a scene_target is sought by method 'dynaguide' or 'rank'"):
        tc.ToyRun("x", "dynaguide", ("blue",), goals="scene", scene_target="furthest")
    assert "scene_target" not in tc.ToyRun("y", "dynaguide", ("blue",)).settings()  # old rows keep provenance


def test_a_per_scene_target_is_one_run_with_goals_built_once_per_episode(trained, tmp_path):
    from dynaguide.envs.touchcubes import TouchCubesVecEnv
    from dynaguide.eval import EpisodeStart

    models = tc.ToyModels.load(trained.root)
    env = TouchCubesVecEnv(3)
    obs = env.reset([100000, 100001, 100002])
    goals = tc.scene_target_goals(models.encoder, "furthest")
    goals.start_episodes(EpisodeStart((100000, 100001, 100002), obs))
    assert goals.chosen == tc.scene_target_colours(obs["state"], "furthest")
    for b, colour in enumerate(goals.chosen):  # env b's bank: its own scene, its own square, from 4 sides
        with torch.no_grad():
            own = models.encoder(tc.scene_goal_images(obs["state"][b : b + 1], colour)[0])
        torch.testing.assert_close(goals({"state": obs["state"][:, None]}).positives[b], own)
    run = tc.ToyRun("dynaguide-scene-furthest", "dynaguide", scale=1.0, goals="scene", scene_target="furthest")
    assert run.target == "the furthest square" and run.name in {r.name for r in tc.default_runs(1.0, 1.0, 1.0)}
    path = tc.evaluate(models, [run], tmp_path, n_rollouts=5, num_envs=3, video_rollouts=0, progress=False)
    row = json.loads(path.read_text())["runs"][run.name]
    seeds = range(100000, 100005)
    wanted = tc.scene_target_colours(TouchCubesVecEnv(5).reset(list(seeds))["state"], "furthest")
    assert row["scene_targets"] == wanted and row["provenance"]["settings"]["scene_target"] == "furthest"
    labels = row["labels_per_seed"][0]
    assert row["success"] == pytest.approx(np.mean([a == b for a, b in zip(labels, wanted)]))
    # compacted: scenes that finish leave the batch and the per-scene banks narrow with it (a bank that
    # did not would no longer match the batch and Eq. 2 would refuse it)
    path = tc.evaluate(
        models, [run], tmp_path / "c", n_rollouts=5, num_envs=3, video_rollouts=0, progress=False, compact=True
    )
    compacted = json.loads(path.read_text())["runs"][run.name]
    assert compacted["provenance"]["compact"] and compacted["scene_targets"] == wanted


def test_observed_goals_are_read_off_the_frame_and_match_the_renders_of_the_true_layout():
    from dynaguide.envs.touchcubes import TouchCubesVecEnv

    obs = TouchCubesVecEnv(20).reset(list(range(300000, 300020)))
    for colour in tc.BEHAVIOURS:
        seen = tc.observed_goal_images(obs["image"], colour)
        true = tc.scene_goal_images(obs["state"], colour)
        assert seen.shape == true.shape == (20, 4, *obs["image"].shape[1:])
        differ = np.any(seen != true, axis=-1).mean(axis=(2, 3))  # share of pixels per goal image
        assert np.median(differ) < 0.005 and differ.max() < 0.03, (colour, differ.max())
    blank = np.full_like(obs["image"][:1], 255)
    with pytest.raises(ValueError, match="shows no blue square"):
        tc.observed_goal_images(blank, "blue")


def test_observed_goal_runs_steer_through_the_harness(trained, tmp_path):
    models = tc.ToyModels.load(trained.root)
    run = tc.ToyRun("dynaguide-observed-blue", "dynaguide", ("blue",), scale=1.0, goals="observed")
    rank = tc.ToyRun("rank2-observed-blue", "rank", ("blue",), num_samples=2, goals="observed")
    path = tc.evaluate(models, [run, rank], tmp_path, n_rollouts=3, num_envs=3, video_rollouts=0, progress=False)
    rows = json.loads(path.read_text())["runs"]
    assert rows[run.name]["provenance"]["settings"]["goals"] == "observed" and rows[rank.name]["n_rollouts"] == 3
    with pytest.raises(ValueError, match="goals must be one of"):
        tc.ToyRun("x", "dynaguide", ("blue",), goals="sketch")


def test_distillation_records_steered_successes_and_fine_tunes_a_copy_of_the_base_policy(trained, tmp_path):
    from dynaguide.data.store import EpisodeReader
    from dynaguide.envs.touchcubes import TouchCubesConfig, TouchCubesVecEnv
    from dynaguide.policy.distill import distill_policy, record_steered
    from dynaguide.training import TrainConfig

    models = tc.ToyModels.load(trained.root)
    steered = tc.make_runner(models, tc.ToyRun("d", "dynaguide", ("blue",), scale=1.0, goals="scene"))
    config = TouchCubesConfig(max_steps=12)
    kept = (*tc.BEHAVIOURS, "none")  # a tiny policy rarely touches anything: keep every episode here
    summary = record_steered(
        TouchCubesVecEnv(3, config),
        steered,
        range(600000, 600005),
        kept,
        tmp_path,
        "touchcubes",
        config.to_dict(),
        progress=False,
    )
    reader = EpisodeReader(tmp_path / "steered.hdf5")
    assert summary["kept"] == len(reader) == 5 and summary["targets"] == list(kept)
    assert {"image", "agent_pos", "state"} <= set(reader.episode(0).obs)
    again = record_steered(None, None, range(600000, 600005), kept, tmp_path, "touchcubes", {}, progress=False)
    assert again == summary  # recorded once: a rerun reads the summary
    with pytest.raises(ValueError, match="toward .* pass another out directory"):
        record_steered(None, None, range(600000, 600005), ("red",), tmp_path, "touchcubes", {}, progress=False)
    train = TrainConfig(steps=3, batch_size=8, lr=1e-4, warmup_steps=1, checkpoint_every=3, log_every=1)
    distilled = distill_policy(
        models.policy,
        lambda r: tc.windows(tc.ToyConfig(root=str(tmp_path)), r.path.name),
        tc.window_features,
        train,
        tmp_path,
        progress=False,
    )
    assert distilled.config == models.policy.config
    base, tuned = models.policy.state_dict(), distilled.state_dict()
    normalisers = [k for k in base if "normal" in k or k.endswith(("_mean", "_std", "_min", "_max"))]
    assert normalisers and all(torch.equal(base[k], tuned[k]) for k in normalisers)  # reads and writes as before
    assert any(not torch.equal(base[k], tuned[k]) for k in base if k not in normalisers)  # but its weights moved
    with pytest.raises(ValueError, match="none of the 2 steered rollouts reached"):
        record_steered(
            TouchCubesVecEnv(2, config), steered, [1, 2], ("no-such",), tmp_path / "x", "touchcubes", {}, progress=False
        )
