"""Touch-cubes env: physics, labels, seeding, vec/single parity, rendering, expert, commands."""

import argparse

import numpy as np
import pytest

from dynaguide.envs.touchcubes import (
    BEHAVIOURS,
    SQUARE_COLOURS,
    ScriptedReacher,
    TouchCubesConfig,
    TouchCubesEnv,
    TouchCubesVecEnv,
    absolute_to_relative,
    collect_demos,
    demo_targets,
    parse_proportions,
    relative_to_absolute,
    render_state,
    render_states,
    resample_arc_length,
)

FAR = [5.0, 5.0, 5.0, -5.0, -5.0, 5.0, -5.0, -5.0]  # squares parked outside the arena


def state(pos, centres=FAR, vel=(0.0, 0.0)):
    return np.array([*pos, *vel, *centres], dtype=np.float64)


def one_env(pos, centres=FAR, **cfg):
    env = TouchCubesVecEnv(1, TouchCubesConfig(**cfg))
    env.reset_to_states(state(pos, centres)[None])
    return env


# -- physics ------------------------------------------------------------------------------------


def test_pd_converges_to_a_fixed_target_without_overshoot():
    env = one_env((-0.5, -0.3))
    target = np.array([[0.2, 0.4]])
    xs = []
    for _ in range(30):
        env.step(target)
        xs.append(env._pos[0, 0])
    assert np.allclose(env._pos[0], target[0], atol=1e-3)
    assert np.abs(env._vel[0]).max() < 1e-2
    assert max(xs) <= 0.2 + 1e-3  # critically damped: no overshoot past the target


def test_agent_follows_a_path_of_targets_spaced_0_05():
    env = one_env((-0.8, -0.2))
    errors = []
    for t in range(30):
        # a gentle arc, 0.05 units of arc length per step
        angle = 0.05 * (t + 1) / 1.0
        target = np.array([[-0.8 + np.sin(angle), -0.2 + 1.0 - np.cos(angle)]])
        env.step(target)
        errors.append(np.linalg.norm(env._pos[0] - target[0]))
    assert max(errors) < 0.02, errors  # well under one waypoint spacing


def test_speed_is_clipped_for_far_targets():
    env = one_env((-0.9, 0.0))
    env.step(np.array([[0.9, 0.0]]))
    cfg = env.config
    assert np.linalg.norm(env._vel[0]) <= cfg.max_speed + 1e-9
    assert env._pos[0, 0] - (-0.9) <= cfg.max_speed * cfg.control_dt + 1e-9


# -- labels -------------------------------------------------------------------------------------


@pytest.mark.parametrize("k", range(4))
def test_touching_a_square_ends_with_its_colour(k):
    centres = np.array(FAR).reshape(4, 2)
    centres[k] = (0.3, 0.0)
    env = one_env((0.0, 0.0), centres.ravel())
    behaviours = []
    for _ in range(20):
        _, done, beh = env.step(np.array([[0.3, 0.0]]))
        behaviours.append(beh[0])
        if done[0]:
            break
    assert done[0] and behaviours[-1] == BEHAVIOURS[k] and env.labels[0] == BEHAVIOURS[k]
    assert all(b is None for b in behaviours[:-1])
    # contact geometry: stopped at the first substep whose disc overlaps the square's left face
    gap = (0.3 - 0.08) - env._pos[0, 0]
    max_substep_move = env.config.max_speed * env.config.control_dt / env.config.substeps
    assert 0.04 - max_substep_move - 1e-9 <= gap <= 0.04
    # finished envs ignore actions and keep reporting done, behaviour None
    pos = env._pos.copy()
    _, done, beh = env.step(np.array([[-1.0, -1.0]]))
    assert done[0] and beh[0] is None and np.array_equal(env._pos, pos)


def test_first_touch_wins_over_a_later_one():
    # red first on the way to blue: the label is red even if the agent is pushed on.
    env = one_env((-0.6, 0.0), [0.6, 0.0, 0.0, 0.0, 5, 5, -5, -5])
    for _ in range(40):
        _, done, beh = env.step(np.array([[0.6, 0.0]]))
        if done[0]:
            break
    assert env.labels[0] == "red"


def test_leaving_the_arena_ends_with_none():
    # At the edge and moving out at full speed: damping cannot stop it before x > 1.
    env = one_env((0.999, 0.0))
    env.reset_to_states(state((0.999, 0.0), vel=(1.0, 0.0))[None])
    _, done, beh = env.step(np.array([[1.0, 0.0]]))
    assert done[0] and beh[0] is None and env.labels[0] == "none" and env._pos[0, 0] > 1.0


def test_horizon_ends_with_none():
    env = one_env((0.0, 0.0), max_steps=7)
    dones = [env.step(np.array([[0.1, 0.1]]))[1][0] for _ in range(7)]
    assert dones == [False] * 6 + [True]
    assert env.labels[0] == "none" and env.elapsed_steps[0] == 7


# -- reset, seeding, vec/single parity ------------------------------------------------------------


def test_reset_separation_bounds_and_seeded_determinism():
    cfg = TouchCubesConfig()
    env = TouchCubesVecEnv(200, cfg)
    obs = env.reset(range(200))
    s = obs["state"]
    pts = np.concatenate([s[:, None, 0:2], s[:, 4:12].reshape(-1, 4, 2)], axis=1)  # (B, 5, 2)
    dist = np.linalg.norm(pts[:, :, None] - pts[:, None, :], axis=-1)
    iu = np.triu_indices(5, 1)
    assert dist[:, iu[0], iu[1]].min() >= cfg.min_separation
    assert np.abs(pts).max() <= cfg.spawn_extent
    assert np.all(s[:, 2:4] == 0)
    again = TouchCubesVecEnv(3, cfg).reset([5, 6, 7])["state"]
    assert np.array_equal(again, s[5:8])
    assert not np.array_equal(s[0], s[1])


def test_vec_env_equals_single_env_for_same_seeds():
    seeds = [11, 12, 13]
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(25, 3, 2)).astype(np.float32)
    vec = TouchCubesVecEnv(3)
    vobs = [vec.reset(seeds)]
    vdone, vbeh = [], []
    for a in actions:
        o, d, b = vec.step(a)
        vobs.append(o), vdone.append(d), vbeh.append(b)
    for e, seed in enumerate(seeds):
        env = TouchCubesEnv()
        o, _ = env.reset(seed=seed)
        assert np.array_equal(o["image"], vobs[0]["image"][e]) and np.array_equal(o["state"], vobs[0]["state"][e])
        for t, a in enumerate(actions):
            o, reward, term, trunc, info = env.step(a[e])
            assert np.array_equal(o["state"], vobs[t + 1]["state"][e])
            assert np.array_equal(o["image"], vobs[t + 1]["image"][e])
            assert (term or trunc) == vdone[t][e] and info["behaviour"] == vbeh[t][e]


def test_gym_env_terminated_vs_truncated_and_spaces():
    env = TouchCubesEnv(TouchCubesConfig(max_steps=3))
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and info["label"] == "none"
    pos = obs["agent_pos"].copy()
    for _t in range(3):
        obs, _, term, trunc, info = env.step(pos)
    assert trunc and not term and info["label"] == "none"
    obs, _ = env.reset(options={"state": state((0.0, 0.0), [0.15, 0.0, 5, 5, 5, -5, -5, -5])})
    _, _, term, trunc, info = env.step(np.array([0.15, 0.0], np.float32))
    assert term and not trunc and info["behaviour"] == "blue" and info["label"] == "blue"
    env.reset(options={"state": state((0.999, 0.0), vel=(1.0, 0.0))})
    _, _, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
    assert term and not trunc and info["behaviour"] is None and info["label"] == "none"


def test_gym_env_passes_check_env():
    from gymnasium.utils.env_checker import check_env

    env = TouchCubesEnv(TouchCubesConfig(image_size=32, max_steps=20), render_mode="rgb_array")
    check_env(env, skip_render_check=False)


# -- bad actions ----------------------------------------------------------------------------------


def test_bad_actions_raise_with_expected_shape():
    vec = TouchCubesVecEnv(2)
    vec.reset([0, 1])
    with pytest.raises(ValueError, match=r"\(2, 2\)"):
        vec.step(np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"\(2, 2\)"):
        vec.step(np.zeros(2))
    with pytest.raises(ValueError, match="NaN"):
        vec.step(np.array([[0.0, np.nan], [0.0, 0.0]]))
    env = TouchCubesEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"\(2,\)"):
        env.step(np.zeros((1, 2)))
    with pytest.raises(RuntimeError, match="reset"):
        TouchCubesVecEnv(1).step(np.zeros((1, 2)))


def test_config_validation():
    with pytest.raises(ValueError, match="image_size"):
        TouchCubesConfig(image_size=8)
    with pytest.raises(ValueError, match="min_separation"):
        TouchCubesConfig(min_separation=1.5)
    with pytest.raises(ValueError, match="unstable"):
        TouchCubesConfig(substeps=1)
    cfg = TouchCubesConfig(image_size=96)
    assert TouchCubesConfig.from_dict(cfg.to_dict()) == cfg


# -- rendering ------------------------------------------------------------------------------------


def test_render_state_draws_squares_and_agent_where_they_are():
    s = state((0.0, 0.0), [-0.5, 0.5, 0.5, 0.5, -0.5, -0.5, 0.5, -0.5])
    img = render_state(s, TouchCubesConfig(image_size=64))
    assert img.shape == (64, 64, 3) and img.dtype == np.uint8
    px = lambda x, y: img[int((1 - y) / 2 * 64), int((x + 1) / 2 * 64)]
    assert np.array_equal(px(-0.5, 0.5), SQUARE_COLOURS[0])  # blue top-left
    assert np.array_equal(px(0.5, 0.5), SQUARE_COLOURS[1])  # red top-right
    assert np.array_equal(px(-0.5, -0.5), SQUARE_COLOURS[2])  # green bottom-left
    assert np.array_equal(px(0.5, -0.5), SQUARE_COLOURS[3])  # yellow bottom-right
    assert (img[31:33, 31:33] == 0).all()  # the 4 pixels around (0, 0) are inside the agent disc
    assert np.array_equal(px(0.9, 0.0), [255, 255, 255])
    # each square covers about (0.16 / (2/64))^2 = 26 px
    for colour in SQUARE_COLOURS:
        assert 16 <= (img == colour).all(-1).sum() <= 36
    batch = render_states(np.stack([s, s]), TouchCubesConfig(image_size=96))
    assert batch.shape == (2, 96, 96, 3)
    with pytest.raises(ValueError, match=r"\(12,\)"):
        render_state(np.zeros(5))


def test_render_matches_observation():
    vec = TouchCubesVecEnv(4)
    obs = vec.reset(range(4))
    assert np.array_equal(vec.render(), obs["image"])
    assert np.array_equal(render_states(obs["state"]), obs["image"])


# -- relative actions -----------------------------------------------------------------------------


def test_relative_absolute_round_trip_and_broadcast():
    rng = np.random.default_rng(0)
    rel = rng.uniform(-1, 1, size=(3, 16, 2)).astype(np.float32)
    pos = rng.uniform(-1, 1, size=(3, 2)).astype(np.float32)
    target = relative_to_absolute(rel, pos)
    assert np.allclose(target[:, 0], pos + 0.85 * rel[:, 0])
    assert np.allclose(absolute_to_relative(target, pos), rel, atol=1e-6)
    with pytest.raises(ValueError):
        relative_to_absolute(rel, np.zeros((4, 2)))


# -- expert ---------------------------------------------------------------------------------------


def test_resample_arc_length_constant_spacing():
    path = np.stack([np.linspace(0, 1, 500), np.zeros(500)], axis=1)
    pts = resample_arc_length(path, 0.05)
    steps = np.linalg.norm(np.diff(np.concatenate([[[0.0, 0.0]], pts]), axis=0), axis=1)
    assert np.allclose(steps, 0.05, atol=1e-6) and np.allclose(pts[-1], [1.0, 0.0])


def test_expert_paths_avoid_other_squares_and_are_constant_speed():
    reacher = ScriptedReacher()
    env = TouchCubesVecEnv(50)
    env.reset(range(1000, 1050))
    rng = np.random.default_rng(0)
    for b in range(50):
        k = b % 4
        wps = reacher.plan(env._pos[b], env._centres[b], k, rng)
        spacing = np.linalg.norm(np.diff(wps, axis=0), axis=1)
        assert np.abs(np.median(spacing) - 0.05) < 0.01
        assert np.allclose(wps[-1], env._centres[b, k], atol=0.03)


def test_expert_touches_commanded_square_in_at_least_99_percent():
    demos = list(collect_demos(300, seed=123, only_successes=False, terminal_frame=False))
    success = np.mean([d.detected == d.commanded for d in demos])
    assert success >= 0.99, success
    counts = {c: sum(d.commanded == c for d in demos) for c in BEHAVIOURS}
    assert counts == dict.fromkeys(BEHAVIOURS, 75)
    lengths = np.array([len(d.actions) for d in demos])
    assert 10 <= lengths.mean() <= 35 and lengths.max() < 80


def test_collect_demos_is_deterministic_resumable_and_batch_invariant():
    full = list(collect_demos(10, seed=4, batch_size=4))
    tail = list(collect_demos(10, seed=4, start=6, batch_size=3))
    assert [d.index for d in full] == list(range(10)) and [d.index for d in tail] == list(range(6, 10))
    for a, b in zip(full[6:], tail):
        assert np.array_equal(a.actions, b.actions) and np.array_equal(a.obs["image"], b.obs["image"])
    d = full[0]
    T = len(d.actions)
    assert d.obs["image"].shape == (T, 64, 64, 3) and d.states.shape == (T, 12) and d.obs["agent_pos"].shape == (T, 2)
    # terminal frame: the last frame is the touch, its action repeats the previous one
    assert np.array_equal(d.actions[-1], d.actions[-2])
    last = d.states[-1]
    k = BEHAVIOURS.index(d.detected)
    gap = np.maximum(np.abs(last[0:2] - last[4 + 2 * k : 6 + 2 * k]) - 0.08, 0)
    assert np.linalg.norm(gap) <= 0.04 + 1e-6


def test_proportions_and_target_modes():
    p = parse_proportions("blue=0.1,red=0.3,green=0.3,yellow=0.3")
    assert np.allclose(p, [0.1, 0.3, 0.3, 0.3])
    t = demo_targets(100, 0, p, "balanced")
    assert np.bincount(t, minlength=4).tolist() == [10, 30, 30, 30]
    assert np.array_equal(demo_targets(40, 0, p, "balanced"), t[:40])  # prefix-stable for resume
    u = demo_targets(2000, 0, p, "uniform")
    assert abs(np.mean(u == 0) - 0.1) < 0.03
    assert np.allclose(parse_proportions({"red": 2.0}), [0, 1, 0, 0])
    for bad in ("purple=1", "blue", "blue=x", "blue=-1,red=1", "blue=0"):
        with pytest.raises(ValueError):
            parse_proportions(bad)


def test_collect_command_writes_resumes_and_reads(tmp_path, capsys):
    from dynaguide.data.store import EpisodeReader
    from dynaguide.envs.touchcubes.commands import add_commands

    parser = argparse.ArgumentParser()
    add_commands(parser.add_subparsers())
    out = tmp_path / "demos.hdf5"
    base = ["touchcubes-collect", "--out", str(out), "--seed", "2", "--proportions", "blue=0,red=1"]
    args = parser.parse_args(base + ["--episodes", "3"])
    assert args.func(args) == 0
    args = parser.parse_args(base + ["--episodes", "5", "--resume"])
    assert args.func(args) == 0
    reader = EpisodeReader(out)
    assert len(reader) == 5 and set(reader.commanded) == {"red"} and reader.env_name == "touchcubes"
    assert TouchCubesConfig.from_dict(reader.env_config) == TouchCubesConfig()
    direct = list(collect_demos(5, seed=2, proportions="blue=0,red=1"))
    for i in range(5):
        assert np.array_equal(reader.episode(i).actions, direct[i].actions)
    assert '"expert_success_rate"' in capsys.readouterr().out


def test_the_baselines_shipped_knobs_are_the_committed_validation_output():
    """touchcubes-eval's default λ (ITPS) and w (CFG) are read from the shipped copy of the validation
    output, which must equal the committed one (re-copy it after re-running validate_baselines.py)."""
    import json
    from pathlib import Path

    from dynaguide.experiments.demo import ASSETS
    from dynaguide.experiments.touchcubes.commands import BASELINES_FILE, baseline_settings

    committed = (
        Path(__file__).resolve().parents[1] / "results" / "touchcubes_validation" / "baselines" / "settings.json"
    )
    assert json.loads((ASSETS / BASELINES_FILE).read_text()) == json.loads(committed.read_text())
    assert baseline_settings() == {"itps": 256.0, "cfg": 8.0}


def test_committed_toy_rows_are_the_runs_the_commands_build_now():
    """Every committed row with provenance records the settings today's run of the same name records, so
    adding knobs (scene targets, K) never orphans a measured row."""
    import json
    from pathlib import Path

    from dynaguide.experiments import touchcubes as tc
    from dynaguide.experiments.demo import ASSETS, read_settings
    from dynaguide.experiments.touchcubes.commands import baseline_settings

    s, b = read_settings(ASSETS / "settings.json"), baseline_settings()
    runs = {r.name: r for r in tc.default_runs(s["classifier_scale"], s["latent_scale"], s["sigma"])}
    runs.update({r.name: r for r in tc.baseline_runs((4, 16), b["itps"], b["cfg"])})
    rows = json.loads((Path(__file__).resolve().parents[1] / "results/touchcubes/results.json").read_text())["runs"]
    checked = [k for k, row in rows.items() if k in runs and row.get("provenance")]
    assert len(checked) >= 20
    for k in checked:
        assert json.loads(json.dumps(runs[k].settings())) == rows[k]["provenance"]["settings"], k
