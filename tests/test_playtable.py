"""Play-table benchmark: detectors, resets, experts, segmenter, VecEnv, collection."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is first imported (headless rendering)

import numpy as np
import pytest

pytest.importorskip("mujoco")

from dynaguide.envs.playtable import (
    BEHAVIOURS,
    PlayTableConfig,
    PlayTableEnv,
    PlayTableVecEnv,
    behaviour_schedule,
    detect_behaviour,
    detect_behaviours,
    parse_behaviour_share,
    run_expert,
    segment_stream,
)
from dynaguide.envs.playtable import scene
from dynaguide.envs.playtable.behaviours import STATE_DIM, STATE_SLICES


def make_state(**values) -> np.ndarray:
    """A scene state with every part at its low extreme, blocks resting, nothing touched."""
    s = np.zeros(STATE_DIM, np.float32)
    s[STATE_SLICES["tcp"]] = (0, -0.1, 0.2)
    for i, c in enumerate(("red", "blue", "pink")):
        s[STATE_SLICES[f"block_{c}"]] = (-0.1 + 0.1 * i, 0.0, scene.BLOCK_HALF)
    for name, v in values.items():
        s[STATE_SLICES[name]] = v
    return s


@pytest.fixture(scope="module")
def env():
    e = PlayTableEnv(PlayTableConfig(render=False))
    yield e
    e.close()


# ---------------------------------------------------------------- detectors
PART_CASES = {
    "button_on": ("light", 0.0, 1.0),
    "button_off": ("light", 1.0, 0.0),
    "switch_on": ("switch", 0.03, 0.05),
    "switch_off": ("switch", 0.05, 0.03),
    "drawer_open": ("drawer", 0.07, 0.08),
    "drawer_close": ("drawer", 0.08, 0.07),
    "door_right": ("door", 0.09, 0.11),
    "door_left": ("door", 0.11, 0.09),
}


@pytest.mark.parametrize("behaviour", list(PART_CASES))
def test_part_detector_fires_only_on_midpoint_crossing(behaviour):
    part, before, after = PART_CASES[behaviour]
    assert detect_behaviour(make_state(**{part: before}), make_state(**{part: after})) == behaviour
    # moving without crossing, or the reverse crossing, is not this behaviour
    assert detect_behaviour(make_state(**{part: before}), make_state(**{part: before})) is None
    assert detect_behaviour(make_state(**{part: after}), make_state(**{part: before})) != behaviour


@pytest.mark.parametrize("index,colour", list(enumerate(("red", "blue", "pink"))))
def test_lift_detector_needs_height_and_touch(index, colour):
    key = f"block_{colour}"
    rest = make_state()
    high = rest.copy()
    high[STATE_SLICES[key].start + 2] = scene.BLOCK_HALF + 0.05
    touched = high.copy()
    touched[STATE_SLICES["touch"].start + index] = 1.0
    assert detect_behaviour(rest, high) is None  # lifted but not held (e.g. knocked into the air)
    assert detect_behaviour(rest, touched) == f"lift_{colour}"
    assert detect_behaviour(touched, touched) is None  # already lifted: no new event
    low_touched = rest.copy()
    low_touched[STATE_SLICES["touch"].start + index] = 1.0
    low_touched[STATE_SLICES[key].start + 2] = scene.BLOCK_HALF + 0.02  # below the 4 cm threshold
    assert detect_behaviour(rest, low_touched) is None


def test_simultaneous_behaviours_are_ordered_and_shape_is_checked():
    both = detect_behaviours(make_state(light=0.0, door=0.2), make_state(light=1.0, door=0.0))
    assert both == ["button_on", "door_left"]
    with pytest.raises(ValueError, match="shape"):
        detect_behaviour(np.zeros(3), np.zeros(3))


# ---------------------------------------------------------------- resets
@pytest.mark.parametrize("target", BEHAVIOURS)
def test_reset_makes_target_feasible_and_places_blocks_apart(env, target):
    from dynaguide.envs.playtable.streams import feasible_behaviours

    for seed in range(4):
        env.reset(seed=seed, options={"target": target})
        assert target in feasible_behaviours(env)
        for part, extremes in (
            ("switch", (0, scene.SWITCH_RANGE)),
            ("drawer", (0, scene.DRAWER_RANGE)),
            ("door", (0, scene.DOOR_RANGE)),
        ):
            assert min(abs(env.part_value(part) - e) for e in extremes) < 1e-6
        xy = np.stack([env.block_position(c)[:2] for c in ("red", "blue", "pink")])
        dists = [np.linalg.norm(xy[i] - xy[j]) for i in range(3) for j in range(i + 1, 3)]
        assert min(dists) >= scene.BLOCK_MIN_DISTANCE - 1e-6
        assert np.all(xy[:, 0] >= scene.BLOCK_REGION_X[0]) and np.all(xy[:, 0] <= scene.BLOCK_REGION_X[1])


def test_reset_is_deterministic_under_a_seed(env):
    a = env.reset(seed=7)[0]["state"]
    trajectory_a = [env.step(np.array([0.3, -0.2, -0.5, 1.0]))[0]["state"] for _ in range(5)]
    b = env.reset(seed=7)[0]["state"]
    trajectory_b = [env.step(np.array([0.3, -0.2, -0.5, 1.0]))[0]["state"] for _ in range(5)]
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(np.stack(trajectory_a), np.stack(trajectory_b))
    assert not np.array_equal(env.reset(seed=8)[0]["state"], a)


def test_bad_actions_raise_clear_errors(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([0.0, np.nan, 0.0, 0.0]))
    with pytest.raises(TypeError):
        env.step("left")
    with pytest.raises(ValueError, match="unknown target"):
        env.reset(seed=0, options={"target": "open_fridge"})


def test_sim_state_round_trip(env):
    env.reset(seed=3)
    for _ in range(3):
        env.step(np.array([0.5, 0.5, -0.5, 0.0]))
    saved, scene_state = env.get_sim_state(), env.scene_state()
    env.reset(seed=4)
    env.set_sim_state(saved)
    np.testing.assert_allclose(env.scene_state(), scene_state, atol=1e-6)


# ---------------------------------------------------------------- experts
def _expert_successes(env, behaviour, seeds):
    ok = 0
    for seed in seeds:
        env.reset(seed=10_000 + seed, options={"target": behaviour})
        ok += run_expert(env, behaviour, np.random.default_rng(seed))["detected"] == behaviour
    return ok


# 20 seeded episodes per behaviour without rendering take about 10 s in all, so no slow marker.
@pytest.mark.parametrize("behaviour", BEHAVIOURS)
def test_expert_success_rate_at_least_95_percent(env, behaviour):
    assert _expert_successes(env, behaviour, range(100, 120)) >= 19  # >= 95% of 20


def test_a_decoy_lift_lines_up_beside_the_block_then_corrects_and_still_lifts(env):
    """``lift_decoy_probability``: recovery demonstrations. At 1 every lift first hovers 3–7 cm beside its
    block, then over it, and still lifts it; at 0 the demonstration is exactly the default one."""
    from dynaguide.envs.playtable.experts import ExpertConfig, ScriptedExpert

    decoy = ExpertConfig(lift_decoy_probability=1.0)
    lifted = 0
    for seed, colour in enumerate(("red", "blue", "pink", "red", "blue", "pink")):
        env.reset(seed=20_000 + seed, options={"target": f"lift_{colour}"})
        plan = ScriptedExpert(f"lift_{colour}", np.random.default_rng(seed), decoy)._plan(env)
        block = env.block_position(colour)
        above = next(i for i, w in enumerate(plan) if np.linalg.norm(w.position[:2] - block[:2]) < 0.01)
        beside, over = plan[above - 1].position, plan[above].position
        assert 0.03 <= np.linalg.norm(beside[:2] - over[:2]) <= 0.07 and beside[2] == over[2] > block[2] + 0.05
        result = run_expert(env, f"lift_{colour}", np.random.default_rng(seed), config=decoy)
        lifted += result["detected"] == f"lift_{colour}"
    assert lifted >= 5
    for config in (None, ExpertConfig(lift_decoy_probability=0.0)):
        env.reset(seed=20_000, options={"target": "lift_red"})
        actions = run_expert(env, "lift_red", np.random.default_rng(0), record=True, config=config)["actions"]
        if config is None:
            default = actions
    np.testing.assert_array_equal(actions, default)


# ---------------------------------------------------------------- segmenter
def test_segmenter_cuts_a_constructed_stream():
    away = dict(tcp=(0.0, -0.1, 0.2), opening=0.09)  # hand far from every handle, fingers open
    on_handle = dict(tcp=(scene.DRAWER_HANDLE_X, scene.DRAWER_HANDLE_Y0 - 0.15, scene.DRAWER_HANDLE_Z), opening=0.02)
    frames = [make_state(**away)] * 5
    for v in np.linspace(0, 0.15, 10):  # the hand pulls the drawer open (steps 5-14) ...
        frames.append(make_state(drawer=v, tcp=(scene.DRAWER_HANDLE_X, scene.DRAWER_HANDLE_Y0 - v, 0.06), opening=0.02))
    frames += [make_state(drawer=0.15, **on_handle)] * 4  # ... the drawer has settled, hand still on it
    frames += [make_state(drawer=0.15, **away)] * 2  # released and retreated: outcome frame at step 19
    lifted = make_state(drawer=0.15, touch=(0, 1, 0), **away)
    lifted[STATE_SLICES["block_blue"].start + 2] = 0.1
    frames += [make_state(drawer=0.15, **away)] * 4 + [lifted] * 6  # lift event at step 25
    frames += [make_state(drawer=0.15, **away)] * 10  # block put back, nothing happens
    segments = segment_stream(np.stack(frames))
    assert [s.label for s in segments] == ["drawer_open", "lift_blue", "none"]
    drawer, lift, none = segments
    assert drawer.start == 0 and drawer.end == 19  # not at 15-16, where the hand still holds the handle
    assert lift.start == drawer.end + 1 and lift.end == 25 + 2  # held still in the air for 2 steps
    assert none.start == lift.end + 1 and none.end == len(frames) - 1


def test_one_outcome_frame_for_episodes_segments_and_goals():
    """Episodes end at the outcome frame, stream segments end at the outcome frame, and the
    demo-final goal image is the episode's last frame."""
    from dynaguide.envs.playtable.collect import record_demo
    from dynaguide.envs.playtable.goals import demo_final_frames
    from dynaguide.envs.playtable.outcome import is_clear, outcome_step
    from dynaguide.envs.playtable.streams import run_stream

    env = PlayTableEnv(PlayTableConfig(image_size=64))
    for behaviour in ("drawer_close", "switch_on", "lift_pink", "button_off"):
        demo = record_demo(env, behaviour, 321)
        states = demo["obs"]["state"]
        assert demo["detected"] == behaviour and demo["outcome"] == len(states) - 1
        assert is_clear(states[-1], behaviour)
        if not behaviour.startswith("lift_"):
            assert (
                np.linalg.norm(states[-1][STATE_SLICES["tcp"]] - env.handle_position(behaviour.split("_")[0])) >= 0.04
            )
        goal = demo_final_frames(env, behaviour, 1, max_tries=1)  # held-out seeds; same convention
        assert goal.shape == (1, 64, 64, 3)
        env.set_sim_state(demo["final_state"])
        np.testing.assert_array_equal(env.render(), demo["obs"]["image"][-1])
    env.reset(seed=11)
    stream = run_stream(env, np.random.default_rng(11), num_behaviours=4)
    states = stream["obs"]["state"]
    from dynaguide.envs.playtable.behaviours import behaviour_events

    events = behaviour_events(states)
    for seg in segment_stream(states):
        if seg.label == "none":
            continue
        t_event = next(t for t, b in events if b == seg.label and seg.start <= t <= seg.end)
        assert outcome_step(states, t_event, seg.label) == seg.end and is_clear(states[seg.end], seg.label)
    env.close()


def test_segmenter_on_a_recorded_stream_matches_the_scripts():
    from dynaguide.envs.playtable.streams import run_stream

    env = PlayTableEnv(PlayTableConfig(render=False))
    env.reset(seed=5)
    stream = run_stream(env, np.random.default_rng(5), num_behaviours=3)
    labels = [s.label for s in segment_stream(stream["obs"]["state"]) if s.label != "none"]
    assert labels == [b for _, b in stream["commanded"]]


# ---------------------------------------------------------------- vec env and data
def test_an_unobserved_step_renders_nothing_and_keeps_the_state_current():
    venv = PlayTableVecEnv(2, PlayTableConfig(image_size=64, max_steps=40))
    first = venv.reset([0, 1])
    renders = []
    real = venv._renderer.render
    venv._renderer.render = lambda *a, **k: renders.append(1) or real(*a, **k)
    move = np.array([[1, 0, 0, 0], [0, 1, 0, 0]], np.float32)
    skipped, _, _ = venv.step(move, observe=False)
    assert not renders and np.array_equal(skipped["image"], first["image"])  # the last rendered images
    assert not np.allclose(skipped["agent_pos"], first["agent_pos"])  # the state moved
    seen, _, _ = venv.step(move)
    assert len(renders) == 2 and not np.array_equal(seen["image"], first["image"])
    assert np.array_equal(seen["image"], venv.render())  # observed again: this state's picture


def test_vec_env_protocol_and_first_behaviour_stop():
    venv = PlayTableVecEnv(2, PlayTableConfig(image_size=64, max_steps=40), targets=["button_on", None])
    obs = venv.reset([0, 1])
    assert obs["image"].shape == (2, 64, 64, 3) and obs["image"].dtype == np.uint8
    assert obs["agent_pos"].shape == (2, 4) and obs["state"].shape == (2, STATE_DIM)
    # Env 0 presses the button straight down; env 1 idles.
    pos = venv.envs[0].handle_position("button")
    venv.envs[0].set_layout({}, {}, pos + np.array([0, 0, 0.03]))
    seen = []
    for _ in range(10):
        obs, done, behaviours = venv.step(np.array([[0, 0, -1, 1], [0, 0, 0, 0]], np.float32))
        seen.append(behaviours[0])
        if done[0]:
            break
    assert "button_on" in seen and done[0] and not done[1]
    obs, done, behaviours = venv.step(np.zeros((2, 4), np.float32))
    assert done[0] and behaviours[0] is None  # finished envs stay done
    assert venv.render().shape == (2, 64, 64, 3)
    assert venv.first_behaviours == ["button_on", "none"]
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, 4)))
    venv.close()


def test_schedule_is_balanced_and_follows_the_behaviour_share():
    schedule = behaviour_schedule(110, seed=0)
    assert all(schedule.count(b) == 10 for b in BEHAVIOURS)
    under = behaviour_schedule(1000, seed=0, behaviour_share=parse_behaviour_share("switch_on=10"))
    others = [under.count(b) for b in BEHAVIOURS if b != "switch_on"]
    assert len(under) == 1000 and abs(under.count("switch_on") - 0.1 * np.mean(others)) <= 1
    over = behaviour_schedule(130, seed=0, behaviour_share=parse_behaviour_share("lift_red=300"))
    assert over.count("lift_red") == 30 and all(over.count(b) == 10 for b in BEHAVIOURS if b != "lift_red")
    with pytest.raises(ValueError, match="0, 1000"):
        parse_behaviour_share("lift_red=5000")
    assert behaviour_schedule(30, seed=4) == behaviour_schedule(50, seed=4)[:30]  # resume-safe prefix
    with pytest.raises(ValueError, match="BEHAVIOUR=PCT"):
        parse_behaviour_share("switch_on")


def test_collect_writes_and_resumes(tmp_path):
    import json

    import h5py

    from dynaguide.data.store import EpisodeReader
    from dynaguide.envs.playtable.collect import collect_episodes

    path = tmp_path / "play.hdf5"
    cfg = PlayTableConfig(image_size=64)
    collect_episodes(path, 1, seed=3, config=cfg, progress=False)
    with h5py.File(path, "r+") as f:  # as a collection begun before the share was renamed recorded it
        recorded = json.loads(f["data"].attrs["env_config"])
        recorded["underrepresent"] = recorded.pop("behaviour_share")
        f["data"].attrs["env_config"] = json.dumps(recorded)
    collect_episodes(path, 2, seed=3, config=cfg, resume=True, progress=False)
    reader = EpisodeReader(path)
    assert len(reader) == 2 and reader.env_name == "playtable"
    schedule = behaviour_schedule(2, seed=3)
    for i in range(2):
        ep = reader.episode(i)
        assert ep.commanded == schedule[i] and ep.detected == schedule[i]
        assert ep.obs["image"].shape[1:] == (64, 64, 3) and ep.obs["agent_pos"].shape[1] == 4
        assert len(ep.actions) == len(ep.obs["state"]) == len(ep.states)


def test_collect_records_the_expert_settings_only_when_given(tmp_path):
    from dynaguide.data.store import EpisodeReader
    from dynaguide.envs.playtable.collect import collect_episodes
    from dynaguide.envs.playtable.experts import ExpertConfig

    cfg = PlayTableConfig(image_size=64)
    lifts = {b: 0.0 for b in BEHAVIOURS if not b.startswith("lift_")}
    collect_episodes(tmp_path / "plain.hdf5", 1, config=cfg, behaviour_share=lifts, progress=False)
    expert = ExpertConfig(lift_decoy_probability=1.0)
    collect_episodes(tmp_path / "decoy.hdf5", 1, config=cfg, behaviour_share=lifts, progress=False, expert=expert)
    plain, decoy = EpisodeReader(tmp_path / "plain.hdf5"), EpisodeReader(tmp_path / "decoy.hdf5")
    assert "expert" not in plain.env_config  # a default collection's file is what it always was
    assert decoy.env_config["expert"]["lift_decoy_probability"] == 1.0
    assert decoy.commanded[0] == plain.commanded[0] and decoy.commanded[0].startswith("lift_")
    assert len(decoy.episode(0).actions) > len(plain.episode(0).actions)  # the detour beside the block


def test_stream_collection_writes_labelled_segments(tmp_path):
    from dynaguide.data.store import EpisodeReader
    from dynaguide.envs.playtable.collect import collect_streams

    summary = collect_streams(
        tmp_path / "s.hdf5", 1, behaviours_per_stream=2, seed=1, config=PlayTableConfig(image_size=64), progress=False
    )
    stream, segments = EpisodeReader(summary["streams"]), EpisodeReader(summary["segments"])
    commanded = stream.episode(0).commanded.split("+")
    labels = [segments.episode(i).detected for i in range(len(segments))]
    assert [lab for lab in labels if lab != "none"] == commanded
    assert sum(len(segments.episode(i)) for i in range(len(segments))) <= len(stream.episode(0))


def test_goal_sets_show_the_target_outcome():
    from dynaguide.envs.playtable.goals import build_goal_sets, underspecified_frame

    sets = build_goal_sets(1, config=PlayTableConfig(image_size=64), behaviours=("drawer_open", "lift_red"))
    assert set(sets) == {f"{k}/{b}" for k in ("demo_final", "underspecified") for b in ("drawer_open", "lift_red")}
    assert all(v.shape == (1, 64, 64, 3) and v.dtype == np.uint8 for v in sets.values())
    env = PlayTableEnv(PlayTableConfig(image_size=64))
    underspecified_frame(env, "door_right", np.random.default_rng(0))
    assert env.part_value("door") == pytest.approx(scene.DOOR_RANGE)
    env.close()


def test_underspecified_goals_always_show_the_gripper():
    """The gripper projects inside the picture (and a segmentation render confirms it is drawn
    there, clear of the border) in every underspecified goal image."""
    import mujoco

    from dynaguide.envs.playtable.goals import gripper_in_view, underspecified_frame

    env = PlayTableEnv(PlayTableConfig(image_size=64))
    seg = mujoco.Renderer(env.model, 64, 64)
    seg.enable_segmentation_rendering()
    hand = [env.model.geom(n).id for n in ("palm", "wrist_shell", "finger_left", "finger_right")]
    rng = np.random.default_rng(5)
    for behaviour in BEHAVIOURS:
        for _ in range(3):
            underspecified_frame(env, behaviour, rng)
            assert gripper_in_view(env)
            seg.update_scene(env.data, camera="static")
            ids = seg.render()[..., 0]
            mask = np.isin(ids, hand)
            assert mask.sum() >= 10, behaviour
            assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any()), behaviour
    seg.close()
    env.close()


def test_vec_env_set_targets_applies_to_later_plain_resets():
    from dynaguide.envs.playtable.config import PlayTableConfig
    from dynaguide.envs.playtable.vec_env import PlayTableVecEnv

    env = PlayTableVecEnv(2, PlayTableConfig(render=False))
    env.set_targets("drawer_close")  # the drawer must start open, whatever the seed
    env.reset([3, 4])
    assert all(e.part_value("drawer") > 0.1 for e in env.envs)
    env.set_targets(None)
    assert env.targets == [None, None]
    with pytest.raises(ValueError, match="unknown target behaviour"):
        env.set_targets("fly")
    env.close()
