"""The play-table pipeline at test size: data -> encoder -> cached features -> policy -> dynamics -> eval."""

import dataclasses
import json
import shutil

import numpy as np
import pytest
import torch

from dynaguide.cli import main
from dynaguide.dynamics.diagnostics import goal_retrieval
from dynaguide.experiments.playtable import pipeline as P
from dynaguide.experiments.playtable.config import PlayTablePipelineConfig
from dynaguide.policy import ReferencePolicy, PolicyConfig
from dynaguide.training import TrainConfig


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("playtable") / "run"
    assert main(["playtable-train", "--root", str(root), "--tiny", "--quiet"]) == 0
    return root


def test_train_writes_every_stage_and_a_rerun_is_a_no_op(tiny_root):
    for name in (
        "train.hdf5",
        "heldout.hdf5",
        "encoder/model.safetensors",
        "features/train.safetensors",
        "policy/model/model.safetensors",
        "dynamics/model/model.safetensors",
        "goals.npz",
        "pipeline.json",
    ):
        assert (tiny_root / name).exists(), name
    before = (tiny_root / "policy/model/model.safetensors").read_bytes()
    assert main(["playtable-train", "--root", str(tiny_root), "--tiny", "--quiet"]) == 0
    assert (tiny_root / "policy/model/model.safetensors").read_bytes() == before
    times = json.loads((tiny_root / "train_times.json").read_text())
    assert "policy" in times[0] and "policy" not in times[1]  # the second run trained nothing
    assert {"collect", "features"} <= set(times[0]) and not {"collect", "features"} & set(times[1])  # nor collected


def test_train_refuses_a_root_with_other_settings_or_foreign_files(tiny_root, tmp_path):
    with pytest.raises(ValueError, match="other pipeline settings"):
        main_raising(["playtable-train", "--root", str(tiny_root)])
    (tmp_path / "mine.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match="not written by playtable-train"):
        main_raising(["playtable-train", "--root", str(tmp_path), "--tiny"])
    assert (tmp_path / "mine.txt").read_text() == "keep me"


def test_a_pipeline_json_from_before_the_behaviour_share_loads_with_the_same_meaning(tmp_path):
    cfg = PlayTablePipelineConfig.tiny(str(tmp_path))
    legacy = {k: v for k, v in cfg.to_dict().items() if k != "behaviour_share"}
    (tmp_path / "pipeline.json").write_text(json.dumps({**legacy, "underrepresent": {"switch_on": 10.0}}))
    assert PlayTablePipelineConfig.load(tmp_path).behaviour_share == {"switch_on": 10.0}


def main_raising(argv):
    import os

    os.environ["DYNAGUIDE_TRACEBACK"] = "1"
    try:
        return main(argv)
    finally:
        del os.environ["DYNAGUIDE_TRACEBACK"]


def test_feature_cache_equals_encoding_on_the_fly(tiny_root):
    cfg = PlayTablePipelineConfig.load(tiny_root)
    cfg.root = str(tiny_root)
    encoder = P.load_encoder(cfg)
    cached = P.frame_tokens(cfg, encoder, "train.hdf5", progress=False)
    frames = P.windows(cfg).load()["image"]
    picks = np.array([0, 7, len(frames) // 2, len(frames) - 1])
    with torch.no_grad():
        fresh = encoder(frames[picks])
    # equal up to float rounding (oneDNN picks batch-size dependent kernels)
    assert torch.allclose(cached[picks], fresh, atol=1e-5, rtol=0)
    # the policy sees the same features from raw observations as it was trained on
    from dynaguide.experiments.playtable.runs import obs_transform

    models = P.PlayTableModels.load(tiny_root)
    feats = obs_transform(models)({"image": frames[picks][:, None], "agent_pos": np.zeros((4, 1, 4), np.float32)})
    assert np.allclose(feats[P.FEATURE_KEY][:, 0], P.image_features(cached[picks]), atol=1e-5, rtol=0)


def test_policy_and_dynamics_training_resume_bit_identically(tiny_root, tmp_path):
    cfg = PlayTablePipelineConfig.load(tiny_root)
    cfg.root = str(tiny_root)
    encoder = P.load_encoder(cfg)
    tokens = P.frame_tokens(cfg, encoder, "train.hdf5", progress=False)

    def run(dirname, steps_then):
        out = []
        for steps in steps_then:
            c = PlayTablePipelineConfig(**{**cfg.__dict__})
            c.root = str(tiny_root)
            c.policy = TrainConfig(steps=steps, batch_size=8, lr=1e-3, warmup_steps=2, checkpoint_every=3, log_every=1)
            c.dynamics = TrainConfig(
                steps=steps, batch_size=8, lr=1e-3, warmup_steps=2, checkpoint_every=3, log_every=1
            )
            policy = P.train_policy(
                P.policy_config(c, tokens.shape[1] * tokens.shape[2]),
                P.feature_windows(c, tokens),
                c.policy,
                tmp_path / dirname / "policy",
                progress=False,
                window_transform=lambda b: {k: v for k, v in b.items() if k != "obs/image"},
            )
            from dynaguide.dynamics.training import train_dynamics

            dyn = train_dynamics(
                P.dynamics_config(c, encoder),
                P.dynamics_data(c, policy, tokens),
                policy.make_scheduler(),
                c.dynamics,
                tmp_path / dirname / "dynamics",
                progress=False,
            )
            out = [policy.state_dict(), dyn.state_dict()]
        return out

    straight = run("straight", [6])
    resumed = run("resumed", [3, 6])
    for a, b in zip(straight, resumed):
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_goal_retrieval_on_a_constructed_case():
    # three behaviours whose goal sets sit around orthogonal points; predictions near their own set
    def point(i):
        z = torch.zeros(4, 2)
        z.view(-1)[i] = 5.0
        return z

    centres = {"a": point(0), "b": point(1), "c": point(2)}
    goals = {
        k: v[None] + 0.1 * torch.randn(6, 4, 2, generator=torch.Generator().manual_seed(i))
        for i, (k, v) in enumerate(centres.items())
    }
    predicted = torch.stack([centres["a"], centres["b"], centres["c"], centres["b"]]) + 0.05
    labels = ["a", "b", "c", "c"]  # the last prediction is wrong on purpose: c's demo predicted near b
    r = goal_retrieval(predicted, labels, goals, sigma=1.0)
    assert r["confusion"] == [[1, 0, 0], [0, 1, 0], [0, 1, 1]]
    assert r["accuracy"] == {"a": 1.0, "b": 1.0, "c": 0.5}
    # gain: from a scene at b's goal state, predicting a gains toward a and nothing toward c
    current = torch.stack([centres["b"]] * 4)
    gain = goal_retrieval(predicted[[0, 2]], ["a", "c"], goals, sigma=1.0, current=current[[0, 2]])
    assert gain["confusion"] == [[1, 0, 0], [0, 0, 0], [0, 0, 1]]
    with pytest.raises(ValueError, match="no goal set"):
        goal_retrieval(predicted, ["a", "b", "c", "zzz"], goals, sigma=1.0)


def test_policy_on_cached_features_standardises_and_projects():
    config = PolicyConfig(
        action_dim=4,
        horizon=8,
        n_obs_steps=2,
        image_keys=(),
        lowdim_keys=("agent_pos",),
        lowdim_dims=(4,),
        feature_keys=("f",),
        feature_dims=(10,),
        image_feature_dim=6,
        down_dims=(8, 16),
        n_action_steps=4,
    )
    assert config.cond_dim == 2 * (6 + 4)
    policy = ReferencePolicy(config)
    feats = torch.randn(50, 2, 10) * 7 + 3
    policy.set_normalization(torch.randn(50, 8, 4), torch.randn(50, 2, 4), feats)
    assert torch.allclose(policy.feature_mean, feats.reshape(-1, 10).mean(0))
    cond = policy.global_cond({"agent_pos": torch.zeros(3, 2, 4), "f": feats[:3]})
    assert cond.shape == (3, config.cond_dim)
    with pytest.raises(ValueError, match="built for 10"):
        policy.global_cond({"agent_pos": torch.zeros(3, 2, 4), "f": torch.zeros(3, 2, 9)})


def test_keypoint_head_reads_the_encoders_token_grid_and_is_opt_in():
    from dynaguide.policy.modeling_policy import FeatureKeypoints, SpatialSoftmax

    # a latent (B, C, g, g) flattened the way the encoders emit tokens: (B, g·g, C), token-major
    latent = torch.randn(2, 3, 4, 4)
    flat = latent.flatten(2).transpose(1, 2).reshape(2, -1)
    head = FeatureKeypoints(channels=3, keypoints=3, out_dim=5)
    head.conv = torch.nn.Identity()
    head.out = torch.nn.Identity()
    assert torch.allclose(head(flat[:, None]), SpatialSoftmax()(latent)[:, None])

    kw = dict(
        action_dim=4, horizon=8, n_obs_steps=2, n_action_steps=4, image_keys=(), lowdim_keys=("agent_pos",),
        lowdim_dims=(4,), feature_keys=("f",), feature_dims=(48,), image_feature_dim=6, down_dims=(8, 16),
    )  # fmt: skip
    plain = ReferencePolicy(PolicyConfig(**kw))
    spatial = ReferencePolicy(PolicyConfig(**kw, feature_channels=3, feature_keypoints=4))
    assert not any("keypoints" in k for k in plain.state_dict())  # shipped policies load unchanged
    assert set(plain.state_dict()) < set(spatial.state_dict())
    # the branch's coordinates enter the conditioning
    o = {"agent_pos": torch.zeros(1, 2, 4), "f": torch.randn(1, 2, 48)}
    with_branch = spatial.global_cond(o)
    with torch.no_grad():
        spatial.feature_keypoints["f"].out.weight.zero_()
        spatial.feature_keypoints["f"].out.bias.zero_()
    assert not torch.allclose(with_branch, spatial.global_cond(o))
    with pytest.raises(ValueError, match="square grid"):
        PolicyConfig(**{**kw, "feature_dims": (45,)}, feature_channels=3, feature_keypoints=4)
    with pytest.raises(ValueError, match="feature_channels"):
        PolicyConfig(**kw, feature_keypoints=4)


def test_heldout_demos_points_are_each_diagnostic_demos_own_window(tiny_root):
    from dynaguide.experiments.playtable.diagnostics import heldout_demos

    demos = heldout_demos(P.PlayTableModels.load(tiny_root))
    behaviour = next(b for b, eps in demos.diagnostic.items() if eps)
    episodes = demos.diagnostic[behaviour]
    assert not set(episodes) & set(P.split_heldout(P.PlayTablePipelineConfig.load(tiny_root))[behaviour]["goals"])
    for progress in (0.0, 1.0):
        idx, labels = demos.points(progress, [behaviour])
        assert labels == [behaviour] * len(episodes)
        # progress 0 is each demo's first window, 1 its last: the window's episode and step say so
        assert demos.windows.window_episode[idx.numpy()].tolist() == episodes
        steps = demos.windows.window_t[idx.numpy()].tolist()
        assert steps == ([0] * len(episodes) if progress == 0 else [demos.windows.lengths[e] - 1 for e in episodes])
    assert set(demos.goal_sets) == set(demos.diagnostic)  # one goal set per behaviour, every behaviour


def test_eval_and_diagnose_commands_end_to_end(tiny_root, tmp_path):
    out = tmp_path / "eval"
    argv = [
        "playtable-eval",
        "--root",
        str(tiny_root),
        "--out",
        str(out),
        "--seek",
        "drawer_open",
        "--rollouts",
        "2",
        "--num-envs",
        "2",
        "--repeats",
        "1",
        "--scale",
        "1",
        "--video-runs",
        "base-drawer_open",
    ]
    assert main(argv) == 0
    rows = json.loads((out / "results.json").read_text())["runs"]
    assert set(rows) == {"base-drawer_open", "dynaguide-drawer_open"}
    assert rows["base-drawer_open"]["config"]["reset_target"] == "drawer_open"
    assert (out / "distribution.png").exists() and (out / "videos" / "base-drawer_open.gif").exists()
    # a second call adding other runs to the directory summarises every row in it, not only its own
    again = argv[: argv.index("--seek")] + ["--seek", "door_left", "--rollouts", "1", "--num-envs", "1"]
    assert main(again + ["--repeats", "1", "--scale", "1", "--video-runs", "--resume"]) == 0
    table = (out / "results.md").read_text()
    assert all(f"| {name} |" in table for name in [*rows, "base-door_left", "dynaguide-door_left"])
    # DynaGuide without a scale is refused (no silent default), and the base alone runs without one
    assert (
        main(
            [
                "playtable-eval",
                "--root",
                str(tiny_root),
                "--out",
                str(tmp_path / "e2"),
                "--seek",
                "door_left",
                "--rollouts",
                "1",
                "--num-envs",
                "1",
            ]
        )
        == 2
    )
    assert (
        main(
            [
                "playtable-eval",
                "--root",
                str(tiny_root),
                "--out",
                str(tmp_path / "e3"),
                "--rollouts",
                "1",
                "--num-envs",
                "1",
                "--video-runs",
            ]
        )
        == 0
    )
    assert main(["playtable-diagnose", "--root", str(tiny_root), "--out", str(tmp_path / "diag")]) == 0
    report = json.loads((tmp_path / "diag" / "diagnostics.json").read_text())
    confusion = report["retrieval"]["progress_0.00"]["gain"]["confusion"]
    assert len(confusion) == 11 and all(len(row) == 11 for row in confusion)


def test_goal_conditioned_stages_and_every_baseline_through_the_harness(tiny_root, tmp_path):
    """`--stages gc gc_her` trains the GC policies; every method then runs by name on the same resets."""
    assert main(["playtable-train", "--root", str(tiny_root), "--tiny", "--quiet", "--stages", "gc", "gc_her"]) == 0
    models = P.PlayTableModels.load(tiny_root)
    assert models.gc.config.goal_key == P.GOAL_KEY and models.gc.config.goal_dropout == models.config.gc_goal_dropout
    assert models.gc_her.config.goal_dim == models.gc.config.goal_dim
    out = tmp_path / "baselines"
    argv = [
        "playtable-eval",
        "--root",
        str(tiny_root),
        "--out",
        str(out),
        "--seek",
        "drawer_open",
        "--rollouts",
        "2",
        "--num-envs",
        "2",
        "--methods",
        "rank",
        "itps",
        "gc",
        "gc-her",
        "cfg",
        "--num-samples",
        "2",
        "--itps-scale",
        "10",
        "--cfg-scale",
        "2",
    ]
    assert main(argv) == 0
    rows = json.loads((out / "results.json").read_text())["runs"]
    assert set(rows) == {
        "rank2-drawer_open",
        "itps-drawer_open",
        "gc-drawer_open",
        "gc-her-drawer_open",
        "cfg-drawer_open",
    }
    assert rows["cfg-drawer_open"]["config"]["scale"] == 2.0 and rows["rank2-drawer_open"]["config"]["num_samples"] == 2
    assert "dynamics" in rows["rank2-drawer_open"]["provenance"]["models"]
    assert "dynamics" not in rows["gc-drawer_open"]["provenance"]["models"]
    assert "num_samples" not in rows["gc-drawer_open"]["provenance"]["settings"]  # knobs a method ignores stay out
    assert (
        rows["gc-drawer_open"]["provenance"]["models"]["policy"]
        != rows["gc-her-drawer_open"]["provenance"]["models"]["policy"]
    )


def test_interaction_points_are_the_envs_handles_and_blocks():
    from dynaguide.envs.playtable.config import BEHAVIOURS, PlayTableConfig
    from dynaguide.envs.playtable.env import PlayTableEnv
    from dynaguide.envs.playtable.targets import InteractionPoints

    env, points = PlayTableEnv(PlayTableConfig(render=False, stop_at_first_behaviour=False)), InteractionPoints()
    rng = np.random.default_rng(0)
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        for _ in range(40):  # move parts around so the handles are not at their reset positions
            obs, *_ = env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        for b in BEHAVIOURS:
            part = b.split("_")[0]
            expected = env.block_position(b.split("_")[1]) if part == "lift" else env.handle_position(part)
            assert np.allclose(points(obs["state"][None], b)[0], expected, atol=1e-5), b
    with pytest.raises(ValueError, match="scene states"):
        points(np.zeros((1, 3)), "drawer_open")


def test_validate_export_and_demo_on_exported_models(tiny_root, tmp_path):
    val = tmp_path / "validation"
    assert (
        main(
            [
                "playtable-validate",
                "--root",
                str(tiny_root),
                "--out",
                str(val),
                "--targets",
                "drawer_open",
                "--scales",
                "0",
                "1",
                "--rollouts",
                "2",
                "--num-envs",
                "2",
                "--repeats",
                "1",
            ]
        )
        == 0
    )
    settings = json.loads((val / "settings.json").read_text())
    assert settings["scale"] in (0.0, 1.0) and settings["demo_targets"] == ["drawer_open"]
    dest = tmp_path / "shipped"
    assert (
        main(
            [
                "playtable-export",
                "--root",
                str(tiny_root),
                "--dest",
                str(dest),
                "--settings",
                str(val / "settings.json"),
            ]
        )
        == 0
    )
    assert not list(dest.rglob("train_state*"))  # weights and configs only, no optimiser state
    out = tmp_path / "demo"
    assert main(["playtable-demo", "--models", str(dest), "--out", str(out), "--rollouts", "2"]) == 0
    assert (out / "results.md").exists() and (out / "videos" / "dynaguide-drawer_open.gif").exists()
    # a second demo into the same --out is refused unless resumed; resuming recomputes nothing
    assert main(["playtable-demo", "--models", str(dest), "--out", str(out), "--rollouts", "2"]) == 2
    before = (out / "results.json").read_bytes()
    assert main(["playtable-demo", "--models", str(dest), "--out", str(out), "--rollouts", "2", "--resume"]) == 0
    assert (out / "results.json").read_bytes() == before


def test_dynamics_stage_alone_needs_the_policy_checkpoint(tmp_path):
    cfg = PlayTablePipelineConfig.tiny(str(tmp_path / "run"))
    P.run_pipeline(cfg, progress=False, stages=("collect", "goals", "encoder", "features"))
    assert (tmp_path / "run" / "goals.npz").exists() and not (tmp_path / "run" / "policy").exists()
    with pytest.raises(FileNotFoundError, match="run the policy stage first"):
        P.run_pipeline(cfg, progress=False, stages=("dynamics",))
    with pytest.raises(ValueError, match="unknown stages"):
        P.run_pipeline(cfg, progress=False, stages=("train",))


def test_shipped_models_load_and_steer_one_chunk():
    from dynaguide.experiments.playtable.commands import SHIPPED, read_settings
    from dynaguide.experiments.playtable.runs import PlayTableRun, make_runner

    models = P.PlayTableModels.load(SHIPPED)
    settings = read_settings(SHIPPED / "settings.json")
    assert set(settings["demo_targets"]) <= set(models.goal_images)
    run = PlayTableRun(
        "t", "dynaguide", (settings["demo_targets"][0],), scale=settings["scale"], sigma=settings["sigma"], repeats=1
    )
    runner = make_runner(models, run, paint_outcome=True)
    runner.reset(1)
    frame = models.goal_images[run.seek[0]][:1]
    chunk = runner.predict_chunk(
        {"image": np.repeat(frame[:, None], 2, 1), "agent_pos": np.zeros((1, 2, 4), np.float32)}
    )
    assert chunk.shape == (1, models.config.horizon, 4) and np.isfinite(chunk).all()
    assert runner.last_outcome_image.shape[0] == 1


def test_to_change_goals_keep_per_episode_the_direction_the_first_frame_does_not_show():
    from dynaguide.eval.rollout import EpisodeStart
    from dynaguide.experiments.playtable import runs
    from dynaguide.experiments.playtable.commands import SHIPPED

    models = P.PlayTableModels.load(SHIPPED)
    images = models.goal_images
    seek = ("button_on", "button_off", "door_left")
    source = runs.to_change_goals(models, seek, avoid=("drawer_open",), per_behaviour=5)
    frames = np.stack([images["button_off"][0], images["button_on"][0]])  # each already shows one direction
    source.start_episodes(EpisodeStart((0, 1), {"image": frames}))
    assert source.chosen == [["button_on", "door_left"], ["button_off", "door_left"]]  # a lone direction stays
    goals = source.goals
    assert goals.per_sample and goals.positives.shape[:2] == (2, 10) and goals.negatives.shape[:2] == (2, 5)
    only = lambda b: runs.goal_set(models, (b,), per_behaviour=5).positives
    assert torch.equal(goals.positives[0, :5], only("button_on")) and torch.equal(
        goals.positives[1, :5], only("button_off")
    )
    source.keep_envs([1])  # a compacted batch keeps its envs' own goals
    assert torch.equal(source.goals.positives[0, :5], only("button_off"))
    assert runs.opposite("door_left") == "door_right" and runs.opposite("lift_red") is None
    with pytest.raises(ValueError, match="needs sought behaviours"):  # an avoid-only target has no change
        runs.to_change_goals(models, (), avoid=("drawer_open",))
    with pytest.raises(ValueError, match="dynaguide and rank only"):
        runs.PlayTableRun("x", "gc", ("button_on",), directions="to_change")
    with pytest.raises(ValueError, match="directions must be one of"):
        runs.PlayTableRun("x", "dynaguide", ("button_on",), directions="sideways")


def test_scene_goals_show_the_outcome_in_each_resets_own_layout():
    from dynaguide.envs.playtable.behaviours import STATE_SLICES
    from dynaguide.envs.playtable.env import PlayTableEnv
    from dynaguide.envs.playtable.goals import _pose_outcome
    from dynaguide.eval.rollout import EpisodeStart
    from dynaguide.experiments.playtable import runs
    from dynaguide.experiments.playtable.commands import SHIPPED

    models = P.PlayTableModels.load(SHIPPED)
    env = PlayTableEnv(P.env_config(models.config))
    obs, _ = env.reset(seed=5, options={"target": "lift_red"})
    before = env.scene_state()
    _pose_outcome(env, "lift_red", np.random.default_rng(0), block=(*before[STATE_SLICES["block_red"]][:2], 0.0))
    after = env.scene_state()
    red, blue = STATE_SLICES["block_red"], STATE_SLICES["block_blue"]
    assert np.allclose(after[red][:2], before[red][:2]) and after[red][2] > before[red][2] + 0.05  # lifted in place
    assert np.allclose(after[blue], before[blue]) and after[STATE_SLICES["door"]] == before[STATE_SLICES["door"]]

    source = runs.scene_goals(models, ("lift_red",), avoid=("door_left",), per_behaviour=3, reset_target="lift_red")
    first = {k: np.stack([obs[k], env.reset(seed=6, options={"target": "lift_red"})[0][k]]) for k in ("image", "state")}
    source.start_episodes(EpisodeStart((5, 6), first))
    goals = source.goals
    assert goals.per_sample and goals.positives.shape[:2] == (2, 3) and goals.negatives.shape[:2] == (2, 3)
    assert not torch.allclose(goals.positives[0], goals.positives[1])  # each episode its own scene
    source.start_episodes(EpisodeStart((5, 6), first))
    assert torch.equal(source.goals.positives, goals.positives)  # a function of the reset alone
    with pytest.raises(RuntimeError, match="differs from the episode's"):
        source.start_episodes(EpisodeStart((6, 5), first))
    with pytest.raises(ValueError, match="scene goals"):
        runs.PlayTableRun("x", "gc", ("lift_red",), goal_kind="scene")


def test_experiment_runner_validates_evaluates_and_resumes_without_repeating_cells(tiny_root, tmp_path, monkeypatch):
    """A tiny experiment (2 targets, 4 rollouts): tuned knobs on validation resets, every cell, report, resume."""
    from dynaguide.experiments.playtable import paper

    if not (tiny_root / "gc" / "model").exists():
        assert main(["playtable-train", "--root", str(tiny_root), "--tiny", "--quiet", "--stages", "gc"]) == 0
    exp = paper.Experiment(
        "tiny",
        "tiny",
        [
            paper.Target("drawer_open", ("drawer_open",), reset_target="drawer_open"),
            paper.Target("no-door", avoid=("door_left", "door_right")),
        ],
        [paper.BASE, paper.DYNAGUIDE, paper.RANK, paper.ITPS, paper.CFG],
        [paper.Target("drawer_open", ("drawer_open",), reset_target="drawer_open")],
        grids={"itps": (1.0, 10.0), "cfg": (1.0, 2.0)},
        paper={("drawer_open", "dynaguide"): "0.60"},
    )
    exp.targets[1] = paper.Target("drawer_open-seek", ("drawer_open",), reset_target="drawer_open")  # itps seeks one
    monkeypatch.setitem(paper.EXPERIMENTS, "tiny", exp)
    settings = {"scale": 1.0, "sigma": 1.0, "repeats": 1, "demo_targets": ["drawer_open"]}
    models = P.PlayTableModels.load(tiny_root)
    out = tmp_path / "exp"
    import dynaguide.eval as ev

    real_rollout, done = ev.rollout, []

    def interrupted(*a, **k):  # the 6th rollout is interrupted (Ctrl-C)
        if len(done) == 5:
            raise KeyboardInterrupt
        done.append(1)
        return real_rollout(*a, **k)

    monkeypatch.setattr(ev, "rollout", interrupted)
    with pytest.raises(KeyboardInterrupt):
        paper.run_experiment(exp, models, out, settings, rollouts=4, validation_rollouts=2, num_envs=4, progress=False)
    finished = set(json.loads((out / "validation" / "results.json").read_text())["runs"])
    assert len(finished) == 4  # the 4 validation cells (itps, cfg × 2 values) before the interrupt; 5th: a cell
    counted = []
    monkeypatch.setattr(ev, "rollout", lambda *a, **k: counted.append(1) or real_rollout(*a, **k))
    paper.run_experiment(exp, models, out, settings, rollouts=4, validation_rollouts=2, num_envs=4, progress=False)
    rows_now = json.loads((out / "results.json").read_text())["runs"]
    assert len(counted) == len(rows_now) - 1  # every cell but the one finished before the interrupt, once
    chosen = json.loads((out / "validation" / "settings.json").read_text())
    assert chosen["settings"]["itps"] in (1.0, 10.0) and chosen["settings"]["cfg"] in (1.0, 2.0)
    rows = json.loads((out / "results.json").read_text())["runs"]
    assert "base-drawer_open" in rows and len([k for k in rows if k.startswith("base")]) == 1  # shared base row
    assert {"dynaguide-drawer_open", "rank4-drawer_open", "itps-drawer_open", "cfg-drawer_open"} <= set(rows)
    table = (out / "results.md").read_text()
    assert "[0.60]" in table and "| **mean** |" in table and (out / "plot.png").stat().st_size > 0
    # resume: nothing is rolled out again
    calls = []
    monkeypatch.setattr(ev, "rollout", lambda *a, **k: calls.append(1))
    before = (out / "results.json").read_bytes()
    paper.run_experiment(exp, models, out, settings, rollouts=4, validation_rollouts=2, num_envs=4, progress=False)
    assert not calls and (out / "results.json").read_bytes() == before
    # every invocation's wall time is kept, the interrupted one too, with the cells it finished
    timed = json.loads((out / "wall_time.json").read_text())
    assert [e["interrupted"] for e in timed] == [True, False, False]
    assert [e["cells_written"] for e in timed] == [5, len(rows_now) - 1, 0]
    assert all(set(e["seconds"]) <= {"validation", "evaluation"} and e["total_s"] > 0 for e in timed)
    assert "over 3 invocations" in (out / "results.md").read_text()
    # reuse: another directory takes equal-provenance rows from this one (under its own names) without rolling out
    again = tmp_path / "again"
    paper.run_experiment(
        exp,
        models,
        again,
        settings,
        rollouts=4,
        validation_rollouts=2,
        num_envs=4,
        progress=False,
        reuse=[out / "results.json", out / "validation" / "results.json"],
    )
    assert not calls
    assert (
        json.loads((again / "results.json").read_text())["runs"]["dynaguide-drawer_open"]["distribution"]
        == rows["dynaguide-drawer_open"]["distribution"]
    )
    # compaction: full-batch rows serve a compacting request; new cells record that they were compacted
    paper.run_experiment(
        exp, models, out, settings, rollouts=4, validation_rollouts=2, num_envs=4, progress=False, compact=True
    )
    assert not calls and (out / "results.json").read_bytes() == before
    monkeypatch.setattr(ev, "rollout", real_rollout)
    compacted = tmp_path / "compacted"
    paper.run_experiment(
        exp, models, compacted, settings, rollouts=4, validation_rollouts=2, num_envs=4, progress=False, compact=True
    )
    new_rows = json.loads((compacted / "results.json").read_text())["runs"]
    assert set(new_rows) == set(rows) and all(r["provenance"]["compact"] for r in new_rows.values())
    assert all(sum(r["distribution"].values()) == pytest.approx(1) for r in new_rows.values())


def test_a_change_only_column_is_validated_and_evaluated_on_the_targets_that_seek_something(
    tiny_root, tmp_path, monkeypatch
):
    """An avoid-only target has no change to seek: the change-only column gets no cell there, and its knob is
    chosen on the validation targets it applies to, each cell scored against its own target."""
    from dynaguide.experiments.playtable import paper, runs

    seek = paper.Target("button", ("button_on", "button_off"))
    avoid = paper.Target("no-door", avoid=("door_left", "door_right"))
    exp = paper.Experiment(
        "tiny", "tiny", [seek, avoid], [paper.BASE, paper.DYNAGUIDE_TO_CHANGE], [avoid, seek],
        grids={"dynaguide-to-change": (1.0, 2.0)}, stacked=True,
    )  # fmt: skip
    settings = {"scale": 1.0, "sigma": 1.0, "repeats": 1}
    out = tmp_path / "exp"
    real_evaluate = runs.evaluate

    def drawer_first(models, todo, directory, *args, **kwargs):  # as if every rollout opened the drawer first:
        real_evaluate(models, todo, directory, *args, **kwargs)  # a success for no-door, a failure for button
        path = directory / "results.json"
        data = json.loads(path.read_text())
        for row in data["runs"].values():
            row["distribution"] = {**dict.fromkeys(row["distribution"], 0.0), "drawer_open": 1.0}
        path.write_text(json.dumps(data))

    monkeypatch.setattr(runs, "evaluate", drawer_first)
    models = P.PlayTableModels.load(tiny_root)
    paper.run_experiment(exp, models, out, settings, rollouts=2, validation_rollouts=2, num_envs=2, progress=False)
    assert set(json.loads((out / "results.json").read_text())["runs"]) == {"base", "dynaguide-to-change-button"}
    validation = json.loads((out / "validation" / "results.json").read_text())["runs"]
    assert set(validation) == {"dynaguide-to-change-button-s1", "dynaguide-to-change-button-s2"}
    grid = json.loads((out / "validation" / "settings.json").read_text())["grids"]["dynaguide-to-change"]
    assert grid["mean_success"] == {"1": 0.0, "2": 0.0}  # scored against the button, not against no-door
    assert "| no-door |" in (out / "results.md").read_text()
    assert (out / "stacked.png").stat().st_size > 0  # each cell's whole distribution, Exp 4's stacked plots


def test_underspecified_goals_are_built_and_steer_with_their_own_fingerprint(tiny_root):
    """The goals stage also renders underspecified goals; a run names its goal kind only when it is not the
    default (so rows recorded before the knob existed keep their provenance)."""
    from dynaguide.experiments.playtable.runs import PlayTableRun, goal_set, make_runner

    models = P.PlayTableModels.load(tiny_root)
    assert set(models.underspecified_images) == set(models.goal_images)
    demo, under = (goal_set(models, ("drawer_open",), kind=k).positives for k in ("demo_final", "underspecified"))
    assert demo.shape == under.shape and not torch.equal(demo, under)
    assert models.fingerprints("dynaguide")["goals"] != models.fingerprints("dynaguide", "underspecified")["goals"]
    assert models.fingerprints("base") == models.fingerprints("base", "underspecified")  # base sees no goal
    plain = PlayTableRun("a", "dynaguide", ("drawer_open",), scale=1.0)
    assert not {"goal_kind", "goals_per_behaviour", "num_inference_steps"} & set(plain.settings())
    run = PlayTableRun("b", "dynaguide", ("drawer_open",), scale=1.0, goal_kind="underspecified", goals_per_behaviour=1)
    assert run.settings()["goal_kind"] == "underspecified" and run.settings()["goals_per_behaviour"] == 1
    assert make_runner(models, run).guide_factory.goal_set({}).positives.shape[0] == 1
    fast = PlayTableRun("k", "dynaguide", ("drawer_open",), scale=1.0, num_inference_steps=3)
    assert make_runner(models, fast).sampler_config.num_inference_steps == 3
    with pytest.raises(ValueError, match="goal_kind must be one of"):
        PlayTableRun("c", "dynaguide", ("drawer_open",), goal_kind="sketch")
    with pytest.raises(ValueError, match="num_inference_steps must be a positive integer"):
        PlayTableRun("d", "dynaguide", ("drawer_open",), num_inference_steps=0)


def test_ablation_dynamics_models_train_as_stages_and_steer_with_their_own_fingerprint(tiny_root, tmp_path):
    """`--stages dynamics_no_noise dynamics_full dynamics_narrow dynamics_light` train the ablations' dynamics
    models beside the main one; a run names its dynamics model only when it is not the main one (earlier rows keep their provenance)."""
    from dynaguide.experiments.playtable.runs import PlayTableRun, make_runner

    argv = [
        "playtable-train",
        "--root",
        str(tiny_root),
        "--tiny",
        "--quiet",
        "--stages",
        "dynamics_no_noise",
        "dynamics_full",
        "dynamics_narrow",
        "dynamics_light",
    ]
    assert main(argv) == 0
    models = P.PlayTableModels.load(tiny_root)
    assert set(models.dynamics_variants) == {"dynamics_no_noise", "dynamics_full", "dynamics_narrow", "dynamics_light"}
    assert models.dynamics_of("dynamics_full").config.architecture == "full"
    narrow = models.dynamics_of("dynamics_narrow").config
    assert (
        narrow.decoder_width == models.dynamics.config.d_model // 4 and narrow.d_model == models.dynamics.config.d_model
    )
    assert models.dynamics_of("dynamics_no_noise").config == models.dynamics.config  # same model, other training
    prints = {stage: models.fingerprints("dynaguide", dynamics=stage)["dynamics"] for stage in P.DYNAMICS_VARIANTS}
    light = models.dynamics_of("dynamics_light").config
    assert (light.decoder_width, light.num_decoder_layers, light.decoder_mlp_ratio) == (narrow.decoder_width, 1, 2)
    assert len(set(prints.values())) == 5
    main_run = PlayTableRun("a", "dynaguide", ("drawer_open",), scale=1.0)
    ablated = PlayTableRun("b", "dynaguide", ("drawer_open",), scale=1.0, dynamics="dynamics_no_noise")
    assert "dynamics" not in main_run.settings() and ablated.settings()["dynamics"] == "dynamics_no_noise"
    for run, stage in ((main_run, "dynamics"), (ablated, "dynamics_no_noise")):
        assert make_runner(models, run).guide_factory.dynamics.model is models.dynamics_of(stage)
    rank = PlayTableRun("r", "rank", ("drawer_open",), dynamics="dynamics_full")
    assert make_runner(models, rank) is not None
    with pytest.raises(ValueError, match="dynamics must be one of"):
        PlayTableRun("c", "dynaguide", ("drawer_open",), dynamics="dynamics_big")
    out = tmp_path / "diag"  # the diagnostics of an ablation's model, by name
    assert (
        main(["playtable-diagnose", "--root", str(tiny_root), "--dynamics", "dynamics_narrow", "--out", str(out)]) == 0
    )
    assert json.loads((out / "diagnostics.json").read_text())["dynamics"] == "dynamics_narrow"


def test_ablation_report_has_one_line_per_variant_with_its_cost(tiny_root, tmp_path):
    from dynaguide.experiments.playtable import paper

    dg = paper.Column
    exp = paper.Experiment(
        "tiny-ablations",
        "tiny ablations",
        [paper.Target("drawer_open", ("drawer_open",), reset_target="drawer_open")],
        [
            paper.BASE,
            paper.DYNAGUIDE,
            dg("dynaguide-M2", "M = 2", "dynaguide", repeats=2),
            dg("dynaguide-goals1", "1 goal image", "dynaguide", goals_per_behaviour=1),
            dg("dynaguide-K2", "K = 2", "dynaguide", num_inference_steps=2),
        ],
        [],
        by_column=True,
    )
    settings = {"scale": 1.0, "sigma": 1.0, "repeats": 1, "demo_targets": ["drawer_open"]}
    out = tmp_path / "ablations"
    models = P.PlayTableModels.load(tiny_root)
    paper.run_experiment(exp, models, out, settings, rollouts=2, validation_rollouts=2, num_envs=2, progress=False)
    rows = json.loads((out / "results.json").read_text())["runs"]
    assert rows["dynaguide-M2-drawer_open"]["provenance"]["settings"]["repeats"] == 2
    assert rows["dynaguide-K2-drawer_open"]["provenance"]["settings"]["num_inference_steps"] == 2
    table = (out / "results.md").read_text().splitlines()
    variants = [line for line in table if line.startswith("| ") and not line.startswith("| variant")]
    assert [line.split(" | ")[0][2:] for line in variants] == [c.label for c in exp.columns]
    assert variants[0].endswith("| 1.0× |")  # the base policy against itself
    assert (out / "frontier.png").is_file()  # success against cost, a point per variant


def test_dinov2_tokens_as_the_pipelines_encoder_from_a_local_directory(tmp_path):
    """`playtable-train --encoder dino --dino-weights DIR`: the DINOv2 weights become the root's frozen
    encoder (nothing trained, nothing downloaded), the policy and dynamics model train on its tokens."""
    transformers = pytest.importorskip("transformers")
    from dynaguide.encoders import DinoEncoder

    weights = tmp_path / "dinov2"
    config = transformers.Dinov2Config(
        hidden_size=16, num_hidden_layers=1, num_attention_heads=2, intermediate_size=32, patch_size=14, image_size=56
    )
    DinoEncoder.from_config(config, image_size=56, seed=0).save_pretrained(weights)
    root = tmp_path / "run"
    argv = ["playtable-train", "--root", str(root), "--tiny", "--quiet", "--encoder", "dino"]
    argv += ["--dino-weights", str(weights), "--dino-image-size", "56", "--dino-pool", "2"]
    assert main(argv + ["--stages", "collect", "goals", "encoder", "features", "policy", "dynamics"]) == 0
    models = P.PlayTableModels.load(root)
    assert isinstance(models.encoder, DinoEncoder) and models.encoder.latent_shape == (4, 16)
    assert models.dynamics.config.num_tokens == 4 and models.dynamics.config.token_dim == 16
    assert models.policy.config.feature_dims == (64,)
    assert P.PlayTablePipelineConfig.load(root).encoder.kind == "dino"
    from dynaguide.experiments.playtable.runs import PlayTableRun, make_runner

    runner = make_runner(models, PlayTableRun("d", "dynaguide", ("drawer_open",), scale=1.0), paint_outcome=True)
    runner.reset(1)  # DINOv2 has no decoder: no outcome picture, the chunk is steered all the same
    frame = models.goal_images["drawer_open"][:1]
    chunk = runner.predict_chunk(
        {"image": np.repeat(frame[:, None], 2, 1), "agent_pos": np.zeros((1, 2, 4), np.float32)}
    )
    assert np.isfinite(chunk).all() and runner.last_outcome_image is None
    with pytest.raises(ValueError, match="needs its weights"):
        P.PlayTablePipelineConfig.tiny(str(tmp_path / "x")).encoder.__class__(kind="dino")
    with pytest.raises(ValueError, match="add --encoder dino"):
        main_raising(["playtable-train", "--root", str(tmp_path / "y"), "--tiny", "--dino-weights", str(weights)])


def test_experiment_cells_run_in_worker_processes_and_resume_in_one(tiny_root, tmp_path, monkeypatch):
    """``workers=2``: every cell rolled out in a worker, rows with the provenance a one-process run asks for."""
    from dynaguide.experiments.playtable import paper

    exp = paper.Experiment(
        "tiny-workers",
        "tiny",
        [paper.Target("drawer_open", ("drawer_open",), reset_target="drawer_open")],
        [paper.BASE, paper.DYNAGUIDE, paper.RANK],
        [],
    )
    settings = {"scale": 1.0, "sigma": 1.0, "repeats": 1}
    models = P.PlayTableModels.load(tiny_root)
    out = tmp_path / "exp"
    run = lambda workers: paper.run_experiment(
        exp, models, out, settings, rollouts=2, num_envs=2, progress=False, workers=workers
    )
    run(2)
    rows = json.loads((out / "results.json").read_text())["runs"]
    assert set(rows) == {"base-drawer_open", "dynaguide-drawer_open", "rank4-drawer_open"}
    assert all(r["n_rollouts"] == 2 for r in rows.values())
    import dynaguide.eval as ev

    calls = []
    monkeypatch.setattr(ev, "rollout", lambda *a, **k: calls.append(1))
    run(1)
    assert not calls and "| **mean** |" in (out / "results.md").read_text()
    # a stack other than the root's (here: other policy weights) is refused in the worker, and the error surfaces
    import dataclasses
    import copy

    other = copy.deepcopy(models.policy)
    with torch.no_grad():
        next(other.parameters()).add_(1.0)
    changed = dataclasses.replace(models, policy=other)
    with pytest.raises(ValueError, match="not the one being evaluated"):
        paper.run_experiment(
            exp, changed, tmp_path / "other", settings, rollouts=2, num_envs=2, progress=False, workers=2
        )


def test_exp5_retrains_only_the_base_policy_per_level_and_resumes(tiny_root, tmp_path, monkeypatch):
    from dynaguide.data.store import EpisodeReader
    from dynaguide.experiments.playtable import exp5

    models = P.PlayTableModels.load(tiny_root)
    settings = {"scale": 1.0, "sigma": 1.0, "repeats": 1}
    out = tmp_path / "exp5"
    run = lambda: exp5.run_exp5(
        models, out, settings, (50.0,), rollouts=2, num_envs=2, progress=False, policy_steps=3, policy_down_dims=(8, 16)
    )
    run()
    level = tiny_root / "exp5" / "policy3-8-16" / "switch_on-50"
    assert P.PlayTablePipelineConfig.load(level).policy.steps == 3  # the level's own budget
    assert not (level / "heldout.hdf5").exists()  # a level trains a policy only
    commanded = lambda path: [EpisodeReader(path).episode(i, []).commanded for i in range(len(EpisodeReader(path)))]
    main_count = commanded(tiny_root / "train.hdf5").count("switch_on")
    assert 0 < commanded(level / "train.hdf5").count("switch_on") < main_count
    deprived = exp5.level_models(models, level)
    assert deprived.fingerprints()["encoder"] == models.fingerprints()["encoder"]  # the same φ, copied
    assert deprived.fingerprints()["policy"] != models.fingerprints()["policy"]  # its own base policy
    assert deprived.dynamics is models.dynamics
    rows = json.loads((out / "switch_on-50" / "results.json").read_text())["runs"]
    assert set(rows) == {"base-switch_on-50", "rank4-switch_on-50", "dynaguide-switch_on-50"}
    assert "| 50 |" in (out / "results.md").read_text() and (out / "plot.png").stat().st_size > 0
    timed = json.loads((out / "switch_on-50" / "training.json").read_text())
    assert timed["policy_steps"] == 3 and {"collect", "policy"} <= set(timed["seconds"])
    assert "| 50 | 0 | 3 steps, [8, 16] |" in (out / "results.md").read_text()  # the budget and its cost, reported
    videos = out / "switch_on-50" / "videos"
    assert sorted(g.name for g in videos.glob("*.gif")) == ["dynaguide-switch_on-50.gif"]
    assert "videos/dynaguide-switch_on-50.gif" in (out / "results.md").read_text()
    # a finished row without its GIF (e.g. computed before videos were asked for) gets one; its numbers stay
    before = (out / "switch_on-50" / "results.json").read_bytes()
    (videos / "dynaguide-switch_on-50.gif").unlink()
    run()
    assert (videos / "dynaguide-switch_on-50.gif").stat().st_size > 0
    assert (out / "switch_on-50" / "results.json").read_bytes() == before
    import dynaguide.eval as ev

    calls = []
    monkeypatch.setattr(ev, "rollout", lambda *a, **k: calls.append(1))
    run()
    assert not calls  # trained and evaluated: nothing again


def test_exp5_runs_levels_in_worker_processes_each_with_its_own_policy(tiny_root, tmp_path):
    from dynaguide.experiments.playtable import exp5

    models = P.PlayTableModels.load(tiny_root)
    settings = {"scale": 1.0, "sigma": 1.0, "repeats": 1}
    out = tmp_path / "exp5"
    exp5.run_exp5(
        models,
        out,
        settings,
        (50.0, 100.0),
        rollouts=2,
        num_envs=2,
        progress=False,
        policy_steps=2,
        policy_down_dims=(8, 16),
        workers=2,
    )
    for p in ("50", "100"):
        rows = json.loads((out / f"switch_on-{p}" / "results.json").read_text())["runs"]
        assert set(rows) == {f"{c}-switch_on-{p}" for c in exp5.COLUMNS}
        assert (tiny_root / "exp5" / "policy2-8-16" / f"switch_on-{p}" / "log.txt").exists()
    table = (out / "results.md").read_text()
    assert "| 50 |" in table and "| 100 |" in table
    with pytest.raises(ValueError, match="policy_steps"):
        exp5.run_exp5(models, out, settings, (50.0,), policy_steps=0)
    with pytest.raises(ValueError, match="another budget"):  # never a table mixing two budgets' policies
        exp5.run_exp5(models, out, settings, (50.0,), policy_steps=3, policy_down_dims=(8, 16))


def test_exp5_policy_seeds_train_on_the_levels_data_and_report_the_spread(tiny_root, tmp_path):
    from dynaguide.experiments.playtable import exp5

    models = P.PlayTableModels.load(tiny_root)
    settings = {"scale": 1.0, "sigma": 1.0, "repeats": 1}
    out = tmp_path / "exp5"
    run = lambda seeds, workers=1: exp5.run_exp5(
        models, out, settings, (50.0,), rollouts=2, num_envs=2, progress=False, policy_steps=2,
        policy_down_dims=(8, 16), policy_seeds=seeds, workers=workers,
    )  # fmt: skip
    run((0,))
    run((0, 1, 2), workers=2)  # seed 0's data made ready first, then the seeds in parallel copy them
    for k in (1, 2):  # seed 0's collection and features copied, not made again
        assert set(json.loads((out / f"switch_on-50-seed{k}" / "training.json").read_text())["seconds"]) == {"policy"}
    budget = tiny_root / "exp5" / "policy2-8-16"
    first, second = (exp5.level_models(models, budget / n) for n in ("switch_on-50", "switch_on-50-seed1"))
    assert (budget / "switch_on-50-seed1" / "train.hdf5").read_bytes() == (
        budget / "switch_on-50" / "train.hdf5"
    ).read_bytes()
    assert P.PlayTablePipelineConfig.load(budget / "switch_on-50-seed2").policy.seed == models.config.policy.seed + 2
    assert first.fingerprints()["policy"] != second.fingerprints()["policy"]  # trained again, from another seed
    assert all(not (out / f"switch_on-50-seed{k}" / "videos").exists() for k in (1, 2))  # numbers only
    rows = json.loads((out / "switch_on-50-seed2" / "results.json").read_text())["runs"]
    assert set(rows) == {f"{c}-switch_on-50-seed2" for c in exp5.COLUMNS}
    report = (out / "results.md").read_text()
    assert "| 50 | 3 |" in report  # the level's three policies in the spread table
    assert report.count("| 50 | 0 |") == 1 and "| 50 | 2 |" in report  # a cost line per policy
    assert exp5.parse_level_name("switch_on-50-seed2") == ("switch_on", 50.0, 2)
    assert exp5.parse_level_name("switch_on-1") == ("switch_on", 1.0, 0)


def test_an_experiment_over_policy_seeds_steers_each_seeds_own_policy_and_reports_the_spread(
    tiny_root, tmp_path, monkeypatch
):
    """``--policy-seeds``: every cell again with each seed's base policy (Exp 5's level-100 roots), the rows
    computed in workers with that policy's weights; the spread table; a resume repeats nothing."""
    from dynaguide.experiments.playtable import exp5, paper, policy_seeds

    exp = paper.Experiment(
        "tiny-seeds",
        "tiny",
        [paper.Target(b, (b,), reset_target=b) for b in ("drawer_open", "button_on")],
        [paper.BASE, paper.DYNAGUIDE, paper.ITPS],
        [],
    )
    settings = {"scale": 1.0, "sigma": 1.0, "repeats": 1}
    models = P.PlayTableModels.load(tiny_root)
    out = tmp_path / "seeds"
    run = lambda workers, **kw: policy_seeds.run_over_policies(
        exp, models, out, settings, (0, 1), policy_steps=3, policy_down_dims=(8, 16), rollouts=2, num_envs=2,
        progress=False, columns=["base", "dynaguide"], workers=workers, **kw,
    )  # fmt: skip
    run(2)
    budget = tiny_root / "exp5" / "policy3-8-16"
    fingerprints = {k: exp5.level_models(models, budget / exp5.level_name("switch_on", 100, k)) for k in (0, 1)}
    fingerprints = {k: m.fingerprints()["policy"] for k, m in fingerprints.items()}
    assert fingerprints[0] != fingerprints[1] != models.fingerprints()["policy"]
    for k in (0, 1):
        rows = json.loads((policy_seeds.seed_dir(out, k) / "results.json").read_text())["runs"]
        assert set(rows) == {f"{c}-{t}" for c in ("base", "dynaguide") for t in ("drawer_open", "button_on")}
        assert all(r["provenance"]["models"]["policy"] == fingerprints[k] for r in rows.values())  # its own policy
        assert "policy" in json.loads((policy_seeds.seed_dir(out, k) / "training.json").read_text())["seconds"]
    report = (out / "results.md").read_text()
    assert "over 2 independently trained base policies" in report and "| **mean** (2 targets) |" in report
    line = next(x for x in report.splitlines() if x.startswith("| drawer_open |"))
    assert line.count("[") == 2 and line.count(",") == 2  # base and DynaGuide: two policies' values each
    assert (out / "plot.png").stat().st_size > 0 and (policy_seeds.seed_dir(out, 1) / "results.md").exists()
    import dynaguide.eval as ev

    calls = []
    monkeypatch.setattr(ev, "rollout", lambda *a, **k: calls.append(1))
    run(1, targets=["drawer_open"])
    assert not calls  # every cell of every policy finished: nothing again
    assert "| button_on |" in (out / "results.md").read_text()  # the table: every finished cell, not this call's
    policy_seeds.run_over_policies(  # rows of the same policy and settings elsewhere serve a new out
        exp, models, tmp_path / "again", settings, (0,), policy_steps=3, policy_down_dims=(8, 16), rollouts=2,
        num_envs=2, progress=False, columns=["base", "dynaguide"], reuse=[policy_seeds.seed_dir(out, 0) / "results.json"],
    )  # fmt: skip
    again = json.loads((policy_seeds.seed_dir(tmp_path / "again", 0) / "results.json").read_text())["runs"]
    assert not calls and all(r["reused_from"] == name for name, r in again.items())
    with pytest.raises(ValueError, match="choose a knob on validation"):
        policy_seeds.run_over_policies(exp, models, out, settings, (0,), policy_steps=3, columns=["itps"])
    exp1 = paper.EXPERIMENTS["exp1"]  # GC samples its own network, not the base policy: nothing to spread
    assert [c.key for c in policy_seeds.spread_columns(exp1)] == ["base", "dynaguide", "dynaguide-repeat", "rank4"]
    with pytest.raises(ValueError, match="another budget"):  # never one table of two budgets' policies
        policy_seeds.run_over_policies(
            exp, models, out, settings, (0,), policy_steps=2, policy_down_dims=(8, 16), columns=["base"]
        )
    policy_seeds.write_spread(dataclasses.replace(exp, by_column=True), out, settings, 3, (8, 16))
    lines = (out / "results.md").read_text().splitlines()  # the ablations' layout: a line per variant
    assert "| variant | drawer_open | button_on | mean (2 targets) |" in lines
    line = next(x for x in lines if x.startswith(f"| {paper.DYNAGUIDE.label} |"))
    assert line.count("[") == 3 and line.count(",") == 3  # both targets and the mean: two policies' values each


def test_a_tuned_column_over_policy_seeds_steers_with_the_knob_the_main_experiment_chose(tiny_root, tmp_path):
    """``--validated-from``: a tuned column runs per policy with the main validation's choice, never its own;
    a validation made with another main policy, or another choice into the same out, is refused."""
    from dynaguide.experiments.playtable import paper, policy_seeds

    target = paper.Target("drawer_open", ("drawer_open",), reset_target="drawer_open")
    exp = paper.Experiment("tiny-tuned", "tiny", [target], [paper.BASE, paper.ITPS], [target], {"itps": (3.0, 7.0)})
    settings = {"scale": 1.0, "sigma": 1.0, "repeats": 1}
    models = P.PlayTableModels.load(tiny_root)
    main = tmp_path / "main"
    chosen = paper.validate(exp, models, main, settings, rollouts=2, num_envs=2, command="", progress=False)["itps"]
    out = tmp_path / "seeds"
    run = lambda validated, to=out: policy_seeds.run_over_policies(
        exp, models, to, settings, (0,), policy_steps=3, policy_down_dims=(8, 16), rollouts=2, num_envs=2,
        progress=False, columns=["itps"], validated_from=validated,
    )  # fmt: skip
    with pytest.raises(ValueError, match="validated-from"):
        run(None)  # a tuned knob is never chosen per policy, nor silently defaulted
    record = json.loads((main / "validation" / "results.json").read_text())  # a goal-conditioned network's row:
    goal_row = json.loads(json.dumps(next(iter(record["runs"].values()))))  # its own weights as its policy
    goal_row["method"], goal_row["provenance"]["models"]["policy"] = "cfg", "f" * 16
    record["runs"]["cfg-drawer_open-s1"] = goal_row
    (main / "validation" / "results.json").write_text(json.dumps(record))
    record = json.loads((main / "validation" / "settings.json").read_text())
    record["grids"]["cfg"], record["settings"]["cfg"] = {"chosen": 1.0}, 1.0
    (main / "validation" / "settings.json").write_text(json.dumps(record))
    run(main)
    assert policy_seeds.read_chosen(out) == {"itps": chosen}  # the base policy's knobs only
    row = json.loads((policy_seeds.seed_dir(out, 0) / "results.json").read_text())["runs"]["itps-drawer_open"]
    assert row["provenance"]["settings"]["scale"] == chosen  # the main experiment's choice
    assert (
        "taken as given" in (out / "results.md").read_text() and "| drawer_open |" in (out / "results.md").read_text()
    )
    run(None)  # a resume finds the knob the out was started with
    other = tmp_path / "other"  # the same validation, but made with another main policy
    shutil.copytree(main, other)
    results = other / "validation" / "results.json"
    record = json.loads(results.read_text())
    next(iter(record["runs"].values()))["provenance"]["models"]["policy"] = "0" * 16
    results.write_text(json.dumps(record))
    with pytest.raises(ValueError, match="main base policy"):
        run(other, tmp_path / "elsewhere")
    record = json.loads((main / "validation" / "settings.json").read_text())
    record["settings"]["itps"] = 11.0
    (other / "validation" / "settings.json").write_text(json.dumps(record))
    shutil.copy(main / "validation" / "results.json", results)
    with pytest.raises(ValueError, match="steered with the knobs"):  # never one table of two choices
        run(other)


def test_a_tuned_column_over_policy_seeds_can_be_validated_again_with_each_policy(tiny_root, tmp_path):
    """``--validate-per-policy``: each seed's grid rolled out with its own policy on the validation resets
    (in workers), each seed choosing from its own rows and steering its cells with that choice; never mixed
    with the main experiment's knobs in one out."""
    from dynaguide.experiments.playtable import paper, policy_seeds
    from dynaguide.experiments.playtable.runs import VALIDATION_SEEDS

    target = paper.Target("drawer_open", ("drawer_open",), reset_target="drawer_open")
    exp = paper.Experiment("tiny-each", "tiny", [target], [paper.BASE, paper.ITPS], [target], {"itps": (3.0, 7.0)})
    settings = {"scale": 1.0, "sigma": 1.0, "repeats": 1}
    models = P.PlayTableModels.load(tiny_root)
    out = tmp_path / "each"
    run = lambda workers, **kw: policy_seeds.run_over_policies(
        exp, models, out, settings, (0, 1), policy_steps=3, policy_down_dims=(8, 16), rollouts=2, num_envs=2,
        progress=False, columns=["itps"], workers=workers, per_policy=True, validation_rollouts=2, **kw,
    )  # fmt: skip
    run(2)
    rows = {k: json.loads((policy_seeds.seed_dir(out, k) / "validation" / "results.json").read_text())["runs"]
            for k in (0, 1)}  # fmt: skip
    for k in (0, 1):  # each seed's grid, with its own policy, on the validation resets
        assert set(rows[k]) == {"itps-drawer_open-s3", "itps-drawer_open-s7"}
        assert {r["provenance"]["models"]["policy"] for r in rows[k].values()} == {
            next(iter(json.loads((policy_seeds.seed_dir(out, k) / "results.json").read_text())["runs"].values()))[
                "provenance"
            ]["models"]["policy"]
        }
        assert all(r["provenance"]["seeds"][0] == VALIDATION_SEEDS for r in rows[k].values())
    assert (
        rows[0]["itps-drawer_open-s3"]["provenance"]["models"]["policy"]
        != (rows[1]["itps-drawer_open-s3"]["provenance"]["models"]["policy"])
    )
    # seed 1's rows made to favour 7: it chooses 7 from its own rows, seed 0 keeps the tie-break's 3
    results = policy_seeds.seed_dir(out, 1) / "validation" / "results.json"
    record = json.loads(results.read_text())
    row = record["runs"]["itps-drawer_open-s7"]
    row["distribution"] = {label: float(label == "drawer_open") for label in {*row["distribution"], "drawer_open"}}
    row["stderr"] = {label: 0.0 for label in row["distribution"]}
    results.write_text(json.dumps(record))
    (results.parent / "settings.json").unlink()
    (policy_seeds.seed_dir(out, 1) / "results.json").unlink()
    run(1)
    assert policy_seeds.choices_per_policy(out) == {0: {"itps": 3.0}, 1: {"itps": 7.0}}
    for k, scale in ((0, 3.0), (1, 7.0)):
        row = json.loads((policy_seeds.seed_dir(out, k) / "results.json").read_text())["runs"]["itps-drawer_open"]
        assert row["provenance"]["settings"]["scale"] == scale
    report = (out / "results.md").read_text()
    assert "each policy's own validation" in report and 'seed 1: {"itps": 7.0}' in report
    with pytest.raises(ValueError, match="validate-per-policy"):  # a resume keeps the out's way of choosing
        policy_seeds.run_over_policies(exp, models, out, settings, (0,), policy_steps=3, columns=["base"])
    # a wider grid into another out: the earlier out's validation rows serve the cells they match (seed 1's
    # favoured 7 included, so it is taken, not rolled out again); only the new value is rolled out
    wide = dataclasses.replace(exp, grids={"itps": (1.0, 3.0, 7.0)})
    earlier = [policy_seeds.seed_dir(out, k) / "validation" / "results.json" for k in (0, 1)]
    out = tmp_path / "wide"
    policy_seeds.run_over_policies(
        wide, models, out, settings, (0, 1), policy_steps=3, policy_down_dims=(8, 16), rollouts=2, num_envs=2,
        progress=False, columns=["itps"], workers=1, per_policy=True, validation_rollouts=2, reuse=earlier,
    )  # fmt: skip
    for k in (0, 1):
        grid = json.loads((policy_seeds.seed_dir(out, k) / "validation" / "results.json").read_text())["runs"]
        assert {name: "reused_from" in row for name, row in grid.items()} == {
            "itps-drawer_open-s1": False, "itps-drawer_open-s3": True, "itps-drawer_open-s7": True,
        }  # fmt: skip
    assert policy_seeds.choices_per_policy(out)[1] == {"itps": 7.0}


def test_distill_records_steered_rollouts_and_fine_tunes_on_the_stacks_features(tiny_root, tmp_path):
    from dynaguide.envs.playtable.vec_env import PlayTableVecEnv
    from dynaguide.experiments.playtable.distill import RECORD_SEEDS, distill_runs, recorded_features
    from dynaguide.experiments.playtable.pipeline import PlayTableModels, drop_pixels, env_config
    from dynaguide.experiments.playtable.runs import make_runner
    from dynaguide.policy.distill import distill_policy, record_steered
    from dynaguide.training import TrainConfig

    models = PlayTableModels.load(tiny_root)
    settings = {"scale": 1.0, "sigma": 1.0, "repeats": 1}
    base_run, distilled_run, steered_run = distill_runs("drawer_open", settings)
    assert (base_run.method, distilled_run.method, steered_run.method) == ("base", "base", "dynaguide")
    assert steered_run.seek == ("drawer_open",) and distilled_run.reset_target == "drawer_open"
    # the command keeps only the target's successes: a tiny policy has none, and says so
    argv = ["playtable-distill", "--root", str(tiny_root), "--out", str(tmp_path / "cli"), "--target", "drawer_open"]
    assert main([*argv, "--record-rollouts", "2", "--num-envs", "2", "--steps", "2", "--rollouts", "2"]) == 2
    # keeping every episode, the recorded frames get the stack's features and fine-tune a copy of the policy
    env = PlayTableVecEnv(2, env_config(models.config))
    env.set_targets("drawer_open")
    kept = (*env.behaviours, "none", "invalid")
    seeds = range(RECORD_SEEDS, RECORD_SEEDS + 2)
    record_steered(env, make_runner(models, steered_run), seeds, kept, tmp_path, "playtable", {}, progress=False)
    env.close()
    windows = recorded_features(models, tmp_path, progress=False)
    assert windows.load()["image_features"].shape[-1] == models.policy.config.feature_dims[0]
    train = TrainConfig(steps=2, batch_size=4, lr=1e-4, warmup_steps=1, checkpoint_every=2, log_every=1)
    distilled = distill_policy(models.policy, lambda r: windows, drop_pixels, train, tmp_path, progress=False)
    base, tuned = models.policy.state_dict(), distilled.state_dict()
    assert distilled.config == models.policy.config
    assert any(not torch.equal(base[k], tuned[k]) for k in base)
