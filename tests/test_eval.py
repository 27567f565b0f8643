"""Tests of the evaluation harness against small fake environments and policies.

CorridorEnv: integer positions on a 1-D corridor, goals "left" at -10 and "right" at +10 (both end
the episode) and a mark "near_right" at +5 that is reported but does not end it. Seeds set the
start (seed % 3 - 1) and a hint (+1 for even seeds, -1 for odd) that HintPolicy walks along.
"""

from __future__ import annotations

import json
import math

import imageio.v3 as iio
import numpy as np
import pytest

from dynaguide.eval import (
    ResultsFile,
    bar_plot,
    make_row,
    markdown_table,
    rollout,
    save_rollout_gif,
    stacked_distribution,
    summarize,
    tile_rollouts,
    write_gif,
)
from dynaguide.eval.rollout import RolloutVideo
from dynaguide.eval.report import add_commands

GOAL, MARK = 10, 5


class CorridorEnv:
    behaviours = ("left", "right", "near_right")

    def __init__(self, num_envs: int = 3, max_steps: int = 40):
        self.num_envs, self.max_steps = num_envs, max_steps
        self.reset_calls: list[list[int]] = []

    def reset(self, seeds):
        assert len(seeds) == self.num_envs, "reset needs one seed per env"
        self.reset_calls.append(list(seeds))
        seeds = np.asarray(seeds)
        self.x = (seeds % 3 - 1).astype(np.int64)
        self.hint = np.where(seeds % 2 == 0, 1.0, -1.0).astype(np.float32)
        self.t = np.zeros(self.num_envs, np.int64)
        self.done = np.zeros(self.num_envs, bool)
        self.marked = np.zeros(self.num_envs, bool)
        self.step_calls = 0
        self.active_steps = np.zeros(self.num_envs, np.int64)  # steps taken while not done
        self.markers: list[list[float]] = [[] for _ in range(self.num_envs)]  # action[:, 1] while active
        return self._obs()

    def _obs(self):
        return {
            "pos": self.x[:, None].astype(np.float32),
            "t": self.t[:, None].astype(np.float32),
            "hint": self.hint[:, None].copy(),
        }

    def step(self, actions):
        assert actions.shape == (self.num_envs, 2) and actions.dtype == np.float32
        if self.done.all():
            raise AssertionError("env.step called although every env is done")
        self.step_calls += 1
        found: list[str | None] = [None] * self.num_envs
        for i in range(self.num_envs):
            if self.done[i]:
                continue  # done envs ignore their actions
            self.active_steps[i] += 1
            self.markers[i].append(float(actions[i, 1]))
            self.x[i] += int(np.clip(np.round(actions[i, 0]), -1, 1))
            self.t[i] += 1
            if self.x[i] <= -GOAL:
                found[i], self.done[i] = "left", True
            elif self.x[i] >= GOAL:
                found[i], self.done[i] = "right", True
            elif self.x[i] >= MARK and not self.marked[i]:
                found[i], self.marked[i] = "near_right", True
            if self.t[i] >= self.max_steps:
                self.done[i] = True
        return self._obs(), self.done.copy(), found

    def render(self):
        image = np.zeros((self.num_envs, 6, 2 * GOAL + 1, 3), np.uint8)
        image[np.arange(self.num_envs), 3, self.x + GOAL] = 255
        return image


class HintPolicy:
    """Walks along obs["hint"] (or a fixed per-slot direction); marks actions with (call, index)."""

    def __init__(self, n_obs_steps=2, n_action_steps=3, horizon=5, directions=None, outcome=False):
        self.n_obs_steps, self.n_action_steps, self.horizon = n_obs_steps, n_action_steps, horizon
        self.directions, self.outcome = directions, outcome
        self.histories: list[dict[str, np.ndarray]] = []
        self.resets: list[int] = []
        self.last_outcome_image = None

    def reset(self, num_envs):
        self.resets.append(num_envs)

    def predict_chunk(self, obs_history):
        self.histories.append({k: v.copy() for k, v in obs_history.items()})
        b = obs_history["hint"].shape[0]
        assert obs_history["hint"].shape == (b, self.n_obs_steps, 1)
        call = len(self.histories) - 1
        direction = obs_history["hint"][:, -1, 0] if self.directions is None else np.asarray(self.directions)
        chunk = np.zeros((b, self.horizon, 2), np.float32)
        chunk[:, :, 0] = direction[:, None]
        chunk[:, :, 1] = 100 * call + np.arange(self.horizon)  # marker: which call, which index
        if self.outcome:
            self.last_outcome_image = np.full((b, 12, 12, 3), call, np.uint8)
        return chunk


def expected(seed: int, max_steps: int) -> tuple[str, int]:
    """Label and step count of HintPolicy in CorridorEnv for one seed."""
    x0 = seed % 3 - 1
    if seed % 2 == 0:
        return (
            ("near_right", GOAL - x0)
            if GOAL - x0 <= max_steps
            else (("near_right", max_steps) if MARK - x0 <= max_steps else ("none", max_steps))
        )
    return ("left", GOAL + x0) if GOAL + x0 <= max_steps else ("none", max_steps)


# ---------------------------------------------------------------------------------------------- rollout


def test_first_behaviour_labels_and_steps():
    env = CorridorEnv(num_envs=3, max_steps=40)
    # right walker passes "near_right" before "right": the first behaviour is its label.
    policy = HintPolicy(directions=[1.0, -1.0, 0.0])
    result = rollout(env, policy, seeds=[0, 1, 2], progress=False)
    assert result.labels == ["near_right", "left", "none"]
    # x0 = seed % 3 - 1 = -1, 0, 1; right needs 10 - (-1) = 11 steps, left 10 + 0 = 10, idle the horizon.
    assert result.steps.tolist() == [11, 10, 40]
    assert result.counts() == {"left": 1, "right": 0, "near_right": 1, "none": 1}
    assert result.fractions()["none"] == pytest.approx(1 / 3)


class BreakingCorridorEnv(CorridorEnv):
    """CorridorEnv whose state breaks (reported as "invalid", env done) past x = -8, after a
    rollout walking left has already reported "near_left" at x = -2."""

    behaviours = ("left", "right", "near_right", "near_left")
    reports_invalid = True

    def step(self, actions):
        active = ~self.done
        obs, done, found = super().step(actions)
        for i in np.flatnonzero(active):
            if self.x[i] == -2 and found[i] is None:
                found[i] = "near_left"
            if self.x[i] <= -8:
                found[i], self.done[i] = "invalid", True
        return obs, self.done.copy(), found


def test_invalid_state_is_its_own_label_and_overrides_an_earlier_behaviour():
    env = BreakingCorridorEnv(num_envs=3, max_steps=40)
    result = rollout(env, HintPolicy(directions=[1.0, -1.0, 0.0]), seeds=[0, 1, 2], progress=False)
    assert result.labels == ["near_right", "invalid", "none"]
    assert result.counts() == {"left": 0, "right": 0, "near_right": 1, "near_left": 0, "invalid": 1, "none": 1}
    distribution, _ = summarize([result.labels], env.behaviours)
    assert list(distribution)[-2:] == ["invalid", "none"] and distribution["invalid"] == pytest.approx(1 / 3)
    # An env that never reports it (the touch-cubes toy, CorridorEnv) keeps its old label set.
    plain = rollout(CorridorEnv(num_envs=3), HintPolicy(directions=[1.0, -1.0, 0.0]), seeds=[0, 1, 2], progress=False)
    assert "invalid" not in plain.counts()
    assert "invalid" not in summarize([plain.labels], CorridorEnv.behaviours)[0]


class LazyCorridorEnv(CorridorEnv):
    """CorridorEnv whose step takes ``observe``: an unobserved step returns a poisoned ``t`` (-1), as an env
    that skips rendering returns stale images."""

    def step(self, actions, observe=True):
        obs, done, found = super().step(actions)
        self.observed = getattr(self, "observed", []) + [observe]
        if not observe:
            obs["t"] = np.full_like(obs["t"], -1.0)
        return obs, done, found


@pytest.mark.parametrize("n_obs_steps, n_action_steps", [(2, 3), (1, 4), (5, 3)])
def test_an_env_that_can_skip_observations_is_asked_only_for_the_frames_the_policy_sees(n_obs_steps, n_action_steps):
    lazy, plain = LazyCorridorEnv(num_envs=3, max_steps=25), CorridorEnv(num_envs=3, max_steps=25)
    runs = []
    for env in (lazy, plain):
        policy = HintPolicy(n_obs_steps=n_obs_steps, n_action_steps=n_action_steps, horizon=6)
        runs.append((rollout(env, policy, seeds=[0, 1, 2], progress=False), policy.histories))
    (lazy_result, lazy_seen), (plain_result, plain_seen) = runs
    assert lazy_result.labels == plain_result.labels and lazy_result.steps.tolist() == plain_result.steps.tolist()
    assert len(lazy_seen) == len(plain_seen)
    for a, b in zip(lazy_seen, plain_seen):  # the policy never got a skipped frame: the same histories
        assert all(np.array_equal(a[k], b[k]) for k in b)
    # o_s (returned by step s - 1) is read iff it lies in the last To frames before a replanning step
    wanted = [(s % n_action_steps == 0 or s % n_action_steps > n_action_steps - n_obs_steps) for s in range(1, 26)]
    assert lazy.observed == wanted[: len(lazy.observed)]
    assert (not all(lazy.observed)) == (n_obs_steps < n_action_steps)


def test_history_padding_repeats_first_frame():
    env = CorridorEnv(num_envs=2, max_steps=12)
    policy = HintPolicy(n_obs_steps=3, n_action_steps=4, horizon=6, directions=[0.0, 0.0])
    rollout(env, policy, seeds=[0, 1], progress=False)
    times = [h["t"][0, :, 0].tolist() for h in policy.histories]
    # replans at t = 0, 4, 8: histories end at t, and before the start the frame at t=0 repeats.
    assert times == [[0, 0, 0], [2, 3, 4], [6, 7, 8]]
    assert all(h["pos"].shape == (2, 3, 1) for h in policy.histories)
    # seed 0 starts at x = -1: the padded frames are copies of that first frame, not zeros.
    assert policy.histories[0]["pos"][:, :, 0].tolist() == [[-1, -1, -1], [0, 0, 0]]


def test_executes_exactly_the_first_n_action_steps_of_each_chunk():
    env = CorridorEnv(num_envs=2, max_steps=40)
    policy = HintPolicy(n_action_steps=3, horizon=8, directions=[1.0, -1.0])
    result = rollout(env, policy, seeds=[0, 1], progress=False)
    for i in range(2):
        markers = env.markers[i]
        assert len(markers) == result.steps[i]
        # step t executes index t % 3 of the chunk predicted at call t // 3 (never indices 3..7).
        assert markers == [100 * (t // 3) + t % 3 for t in range(len(markers))]
    assert result.n_chunks == math.ceil(max(result.steps) / 3)
    assert result.timings()["n_chunks"] == result.n_chunks and result.timings()["env_steps"] == 21


def test_batches_more_seeds_than_envs_in_seed_order():
    env = CorridorEnv(num_envs=3, max_steps=30)
    policy = HintPolicy()
    seeds = [10, 11, 12, 13, 14, 15, 16]  # 3 + 3 + 1: the last batch is padded
    result = rollout(env, policy, seeds=seeds, progress=False)
    assert result.seeds == seeds
    assert len(env.reset_calls) == 3 and all(len(c) == 3 for c in env.reset_calls)
    assert env.reset_calls[0] == [10, 11, 12] and env.reset_calls[2][0] == 16
    assert policy.resets == [3, 3, 3]
    assert [(lab, int(st)) for lab, st in zip(result.labels, result.steps)] == [expected(s, 30) for s in seeds]


def test_done_envs_are_not_stepped_and_the_loop_stops_when_all_are_done():
    env = CorridorEnv(num_envs=3, max_steps=40)
    policy = HintPolicy(n_action_steps=4, directions=[1.0, -1.0, 1.0])
    # env.step raises if called after every env is done; starts -1, 0, 1 -> 11, 10, 9 steps.
    result = rollout(env, policy, seeds=[0, 1, 2], progress=False)
    assert result.steps.tolist() == [11, 10, 9]
    assert env.active_steps.tolist() == [11, 10, 9]
    assert env.step_calls == 11  # the batch ends with its longest rollout, not at max_steps


def test_padding_envs_of_a_partial_batch_do_not_hold_it_open():
    env = CorridorEnv(num_envs=3, max_steps=40)
    # slot 0 walks left (done in 10 steps), the filler slots would idle to the horizon.
    policy = HintPolicy(directions=[-1.0, 0.0, 0.0])
    result = rollout(env, policy, seeds=[1], progress=False)
    assert result.labels == ["left"] and result.steps.tolist() == [10]
    assert env.t[1] == 10  # the batch stopped when the one real rollout ended


class BadPolicy(HintPolicy):
    def __init__(self, make, **kw):
        super().__init__(**kw)
        self.make = make

    def predict_chunk(self, obs_history):
        return self.make(super().predict_chunk(obs_history))


@pytest.mark.parametrize(
    "make, error, match",
    [
        (lambda c: c[:-1], ValueError, r"expected \(B=2"),
        (lambda c: c[:, :, 0], ValueError, r"expected \(B=2"),
        (lambda c: c[:, :2], ValueError, "fewer than policy.n_action_steps=3"),
        (lambda c: np.where(np.arange(c.shape[1])[None, :, None] == 1, np.nan, c), ValueError, "non-finite"),
        (lambda c: c + np.inf, ValueError, "non-finite"),
        (lambda c: c.tolist(), TypeError, "numpy array"),
    ],
)
def test_bad_policy_output_raises_clear_errors(make, error, match):
    with pytest.raises(error, match=match):
        rollout(CorridorEnv(num_envs=2), BadPolicy(make, n_action_steps=3), seeds=[0, 1], progress=False)


def test_non_finite_actions_beyond_the_executed_slice_are_allowed():
    def nan_tail(chunk):
        chunk[:, 3:] = np.nan
        return chunk

    result = rollout(CorridorEnv(num_envs=2), BadPolicy(nan_tail, n_action_steps=3), seeds=[0, 1], progress=False)
    assert result.labels == ["near_right", "left"]


def test_bad_policy_attributes_and_outcome_image_raise():
    policy = HintPolicy()
    policy.n_action_steps = 0
    with pytest.raises(ValueError, match="n_action_steps must be an int >= 1"):
        rollout(CorridorEnv(), policy, seeds=[0], progress=False)

    class FloatOutcome(HintPolicy):
        def predict_chunk(self, obs_history):
            chunk = super().predict_chunk(obs_history)
            self.last_outcome_image = np.zeros((chunk.shape[0], 4, 4, 3), np.float32)
            return chunk

    with pytest.raises(ValueError, match="last_outcome_image"):
        rollout(CorridorEnv(), FloatOutcome(), seeds=[0], record_video=1, progress=False)
    with pytest.raises(ValueError, match="no seeds"):
        rollout(CorridorEnv(), HintPolicy(), seeds=[], progress=False)


def test_records_frames_and_outcomes_of_the_first_rollouts():
    env = CorridorEnv(num_envs=2, max_steps=40)
    policy = HintPolicy(n_action_steps=4, outcome=True)
    result = rollout(env, policy, seeds=[0, 1, 2, 3], record_video=3, progress=False)
    assert [v.seed for v in result.videos] == [0, 1, 2]
    for v, steps, label in zip(result.videos, result.steps, result.labels):
        assert v.label == label
        assert v.frames.shape == (steps + 1, 6, 21, 3) and v.frames.dtype == np.uint8
        assert v.outcome_frames.shape == (steps + 1, 12, 12, 3)
    v = result.videos[0]  # seed 0 walks right from -1: frame t shows the agent at -1 + t
    assert [int(np.argmax(f[3, :, 0])) - GOAL for f in v.frames] == [-1 + t for t in range(len(v.frames))]
    # frame t sits beside the outcome of the chunk executed from t (call t // 4; the last keeps its chunk).
    calls = [int(o[0, 0, 0]) for o in v.outcome_frames]
    n = len(v.frames) - 1
    assert calls == [t // 4 for t in range(n)] + [(n - 1) // 4]
    assert rollout(CorridorEnv(), HintPolicy(), seeds=[0], progress=False).videos == []


# ---------------------------------------------------------------------------------------------- stats


def test_summarize_standard_error_over_seeds():
    per_seed = [["a", "a", "b", "none"], ["a", "b", "b", "b"]]
    dist, se = summarize(per_seed, ["a", "b", "c"])
    assert list(dist) == ["a", "b", "c", "none"] and list(se) == list(dist)
    # fractions: a 0.5 / 0.25, b 0.25 / 0.75, none 0.25 / 0; SE = std(ddof=1) / sqrt(2) = |x1 - x2| / 2.
    assert dist == pytest.approx({"a": 0.375, "b": 0.5, "c": 0.0, "none": 0.125})
    assert se == pytest.approx({"a": 0.125, "b": 0.25, "c": 0.0, "none": 0.125})


def test_summarize_binomial_standard_error_for_one_seed():
    dist, se = summarize([["a", "a", "a", "none"]], ("a", "b"))
    assert dist == pytest.approx({"a": 0.75, "b": 0.0, "none": 0.25})
    assert se["a"] == pytest.approx(math.sqrt(0.75 * 0.25 / 4))
    assert se["none"] == pytest.approx(math.sqrt(0.25 * 0.75 / 4)) and se["b"] == 0.0


def test_summarize_unequal_groups_and_bad_input():
    dist, _ = summarize([["a"], ["none", "none", "none", "a"]], ["a"])
    assert dist["a"] == pytest.approx((1.0 + 0.25) / 2)  # mean of per-seed fractions, not pooled
    with pytest.raises(ValueError, match="unknown label 'z'"):
        summarize([["a", "z"]], ["a"])
    with pytest.raises(ValueError, match="no rollouts"):
        summarize([["a"], []], ["a"])
    with pytest.raises(ValueError, match="at least one seed group"):
        summarize([], ["a"])
    with pytest.raises(TypeError, match="not a list of labels"):
        summarize(["aa"], ["a"])


# ---------------------------------------------------------------------------------------------- results


def test_results_file_resumes_and_writes_valid_json(tmp_path):
    path = tmp_path / "out" / "results.json"
    runs = {
        "base/right": ("base", "right"),
        "guided/right": ("dynaguide", "right"),
        "guided/left": ("dynaguide", "left"),
    }
    evaluated: list[str] = []

    def evaluate(stop_after: int | None):
        results = ResultsFile(path)
        for run, (method, target) in runs.items():
            if results.has(run):
                continue
            if stop_after is not None and len(evaluated) == stop_after:
                raise KeyboardInterrupt
            evaluated.append(run)
            per_seed = [["right", "left", "none"], ["right", "right", "left"]]
            results.put(run, make_row(method, target, per_seed, ("left", "right"), timings={"wall_s": np.float64(1.5)}))
        return results

    with pytest.raises(KeyboardInterrupt):
        evaluate(stop_after=1)  # interrupted after the first run
    assert evaluated == ["base/right"]
    results = evaluate(stop_after=None)  # resumes: the first run is not evaluated again
    assert evaluated == ["base/right", "guided/right", "guided/left"]
    data = json.loads(path.read_text())
    assert list(data["runs"]) == list(runs)
    row = data["runs"]["guided/left"]
    assert row["n_rollouts"] == 6 and row["n_seeds"] == 2 and row["target_labels"] == ["left"]
    assert row["distribution"]["right"] == pytest.approx(0.5) and row["stderr"]["right"] == pytest.approx(1 / 6)
    assert row["success"] == pytest.approx(1 / 3) and row["timings"] == {"wall_s": 1.5}
    assert len(results) == 3 and ResultsFile(path).get("base/right")["method"] == "base"
    assert not list(tmp_path.glob("out/.*.tmp"))  # no temporary files left behind


def test_results_file_rejects_bad_rows_and_files(tmp_path):
    results = ResultsFile(tmp_path / "results.json")
    with pytest.raises(ValueError, match=r"lacks \['n_rollouts'"):
        results.put("run", {"method": "m", "target": "t", "distribution": {}, "stderr": {}})
    with pytest.raises(TypeError, match="JSON-ready"):
        results.put("run", {**make_row("m", "a", [["a"]], ["a"]), "config": object()})
    with pytest.raises(ValueError, match="overwrite a computed field"):
        make_row("m", "a", [["a"]], ["a"], distribution={})
    assert not (tmp_path / "results.json").exists()
    (tmp_path / "other.json").write_text('{"hello": 1}')
    with pytest.raises(ValueError, match="not a dynaguide results file"):
        ResultsFile(tmp_path / "other.json")


def _rows():
    behaviours = ("left", "right", "near_right")
    return {
        "base": make_row(
            "base", "right", [["left", "right", "none", "left"], ["left", "near_right", "left", "left"]], behaviours
        ),
        "dynaguide→right": make_row("dynaguide", "right", [["right"] * 3 + ["left"], ["right"] * 4], behaviours),
        "avoid-left": make_row(
            "dynaguide",
            "no left",
            [["right", "none"], ["near_right", "right"]],
            behaviours,
            target_labels=["right", "near_right", "none"],
        ),
    }


def test_markdown_table_cells():
    table = markdown_table(_rows())
    lines = table.strip().splitlines()
    assert lines[0] == "| run | method | target | n | left | right | near_right | none |"
    assert len(lines) == 2 + 3
    # dynaguide→right: right fractions 0.75 / 1.0 -> 0.875 ± 0.125 (rounded half-even), in bold as the target.
    assert "| **0.88 ± 0.12** |" in lines[3] and "| 0.12 ± 0.12 |" in lines[3]
    assert lines[2].count("**") == 2  # base: only its target cell is bold
    assert lines[4].count("**") == 6  # avoid-left: three success labels
    as_list = markdown_table(list(_rows().values())).splitlines()
    assert as_list[2].startswith("| base → right | base |")


def test_bar_plot_writes_a_png(tmp_path):
    path = bar_plot(_rows(), tmp_path / "plots" / "distribution.png", title="corridor")
    image = iio.imread(path)
    assert image.ndim == 3 and image.shape[0] > 200 and image.shape[1] > 300
    assert len(np.unique(image.reshape(-1, image.shape[-1]), axis=0)) > 10  # not a blank canvas


def test_stacked_distribution_writes_one_panel_per_entry_and_refuses_nothing_to_show(tmp_path):
    rows = _rows()
    panels = {"first": dict(list(rows.items())[:2]), "second": dict(list(rows.items())[2:]), "empty": {}}
    image = iio.imread(stacked_distribution(panels, tmp_path / "plots" / "stacked.png", title="corridor"))
    assert image.ndim == 3 and image.shape[1] > image.shape[0]  # panels side by side
    assert len(np.unique(image.reshape(-1, image.shape[-1]), axis=0)) > 10  # not a blank canvas
    with pytest.raises(ValueError, match="every panel is empty"):
        stacked_distribution({"a": {}}, tmp_path / "none.png")


def test_cli_eval_report(tmp_path, capsys):
    import argparse

    results = ResultsFile(tmp_path / "results.json")
    for run, row in _rows().items():
        results.put(run, row)
    parser = argparse.ArgumentParser()
    add_commands(parser.add_subparsers())
    args = parser.parse_args(["eval-report", str(tmp_path / "results.json"), "--plot", str(tmp_path / "p.png")])
    assert args.func(args) == 0
    assert "| base |" in capsys.readouterr().out and (tmp_path / "p.png").stat().st_size > 0
    args = parser.parse_args(["eval-report", str(tmp_path / "missing.json")])
    assert args.func(args) == 2


# ---------------------------------------------------------------------------------------------- video


def test_gif_of_recorded_rollouts_is_written_and_readable(tmp_path):
    env = CorridorEnv(num_envs=2, max_steps=40)
    result = rollout(env, HintPolicy(outcome=True), seeds=[0, 1], record_video=2, progress=False)
    tiled = tile_rollouts(result.videos, target="left")
    n_frames = max(len(v.frames) for v in result.videos)
    assert tiled.shape[0] == n_frames and tiled.dtype == np.uint8
    # frame 6 px high + outcome resized to 6 px beside it; caption strip below.
    assert tiled.shape[1] > 6 and tiled.shape[2] == 2 * (21 + 1 + 6) + 2
    path = save_rollout_gif(result, tmp_path / "videos" / "rollouts.gif", fps=10, target="left")
    frames = iio.imread(path, index=None)
    assert frames.shape[0] == n_frames and frames.shape[1:3] == tiled.shape[1:3]
    # the agent pixel of rollout 0 at frame 0 (x = -1 -> column 9) survives palette quantisation.
    assert frames[0, 3, 9, :3].min() > 200


def test_gif_size_for_four_rollouts_of_80_steps_at_64px(tmp_path):
    rng = np.random.default_rng(0)
    background = (rng.integers(0, 40, (64, 64, 3)) + np.array([40, 60, 80])).astype(np.uint8)
    videos = []
    for r in range(4):
        frames = np.repeat(background[None], 81, axis=0)
        outcome = np.zeros_like(frames)
        for t in range(81):
            y, x = 8 + (t * (r + 1)) % 48, 8 + t % 48
            frames[t, y : y + 8, x : x + 8] = (230, 60, 40)
            outcome[t, 40:56, 40:56] = (40, 200, 90)
        videos.append(RolloutVideo(seed=100000 + r, label="right", frames=frames, outcome_frames=outcome))
    path = write_gif(tile_rollouts(videos, target="right"), tmp_path / "four.gif", fps=10)
    assert path.stat().st_size < 2_000_000
    assert iio.imread(path, index=None).shape[0] == 81


def test_write_gif_rejects_bad_frames(tmp_path):
    with pytest.raises(ValueError, match=r"uint8 array \(T, H, W, 3\)"):
        write_gif(np.zeros((4, 8, 8, 3), np.float32), tmp_path / "x.gif")
    with pytest.raises(ValueError, match="no videos"):
        tile_rollouts([])


class EpisodePolicy(HintPolicy):
    """A HintPolicy that takes the harness's EpisodeStart (the newer reset signature)."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.episodes = []

    def reset(self, num_envs, episodes=None):
        super().reset(num_envs)
        self.episodes.append(episodes)


def test_reset_hands_each_env_its_seed_and_first_observation_and_old_policies_still_work():
    env = CorridorEnv(num_envs=3, max_steps=6)
    policy = EpisodePolicy()
    rollout(env, policy, [10, 11, 12, 13], progress=False)
    first, second = policy.episodes
    assert first.seeds == (10, 11, 12) and second.seeds == (13, 13, 13)  # the filler envs repeat the seed
    np.testing.assert_array_equal(first.obs["pos"][:, 0], np.array([10, 11, 12]) % 3 - 1)
    np.testing.assert_array_equal(second.obs["hint"][:, 0], [-1.0, -1.0, -1.0])
    old = HintPolicy()  # reset(num_envs) only: called as before
    res = rollout(CorridorEnv(num_envs=3, max_steps=6), old, [10, 11, 12], progress=False)
    assert old.resets == [3] and len(res.labels) == 3


class CompactingHintPolicy(HintPolicy):
    """HintPolicy whose per-slot directions are per-env state: keep_envs must narrow them."""

    def __init__(self, **kw):
        super().__init__(**kw)
        self.kept: list[list[int]] = []

    def reset(self, num_envs):
        super().reset(num_envs)
        self.state = None if self.directions is None else np.asarray(self.directions, np.float32)

    def keep_envs(self, rows):
        self.kept.append(list(rows))
        if self.state is not None:
            self.state = self.state[rows]

    def predict_chunk(self, obs_history):
        self.directions, saved = self.state, self.directions
        try:
            return super().predict_chunk(obs_history)
        finally:
            self.directions = saved


def test_compaction_calls_the_policy_only_on_running_envs_with_the_same_outcomes():
    seeds = [0, 1, 2, 3, 4]  # two batches of 3: the second has one filler slot
    directions = [1.0, -1.0, 0.0]  # slot 2 idles to the horizon; slots 0 / 1 finish after ~10 steps
    full = rollout(
        CorridorEnv(3, 24), CompactingHintPolicy(n_action_steps=4, directions=directions), seeds, progress=False
    )
    policy = CompactingHintPolicy(n_action_steps=4, directions=directions)
    compact = rollout(CorridorEnv(3, 24), policy, seeds, progress=False, compact=True)
    assert compact.labels == full.labels and compact.steps.tolist() == full.steps.tolist()
    sizes = [h["hint"].shape[0] for h in policy.histories]
    # batch 1: chunks at t = 0, 4, 8 hold all three envs; slots 0 and 1 end after 11 and 10 steps, so from
    # t = 12 on only slot 2 (idling to the horizon) is planned for; batch 2 drops its filler at the first chunk
    assert sizes == [3, 3, 3, 1, 1, 1] + [2, 2, 2]
    assert policy.kept == [[2], [0, 1]]  # the rows that remain, relative to the policy batch before
    assert compact.n_chunks == full.n_chunks  # the same replanning steps, fewer rows in each


def test_compaction_narrows_per_env_goals_and_needs_a_policy_that_can_follow():
    import torch

    from dynaguide.baselines.gc import GCRunner
    from dynaguide.guidance import EpisodeGoals, GoalSet, keep_envs

    banks = torch.arange(4 * 2 * 3, dtype=torch.float32).reshape(4, 2, 3)  # env b's two goals
    goals = EpisodeGoals(lambda episodes: GoalSet(banks[: len(episodes.seeds)], per_sample=True))
    goals.start_episodes(type("E", (), {"seeds": (0, 1, 2, 3)})())
    keep_envs(goals, [1, 3])
    keep_envs(goals, [1])  # env 3 of the original batch is the only one left
    assert torch.equal(goals({"x": np.zeros((1, 1))}).positives, banks[3:4])
    runner = GCRunner.__new__(GCRunner)  # the drawn goal of each env follows it
    runner.runner = type("R", (), {"keep_envs": lambda self, rows: None})()
    runner.source, runner.choice = GoalSet(banks[0]), torch.tensor([1, 0, 1])
    runner.keep_envs([0, 2])
    assert runner.choice.tolist() == [1, 1]
    with pytest.raises(TypeError, match="keep_envs"):
        rollout(CorridorEnv(num_envs=2), HintPolicy(), seeds=[0, 1], progress=False, compact=True)


def test_recording_env_keeps_each_episode_as_the_store_lays_it_out():
    from dynaguide.eval.recording import RecordingVecEnv

    env = RecordingVecEnv(CorridorEnv(num_envs=3, max_steps=30))
    result = rollout(env, HintPolicy(), seeds=[10, 11, 12, 13], progress=False)
    env.flush()
    by_seed = {e.seed: e for e in env.episodes}
    assert sorted(by_seed) == [10, 11, 12, 13] and len(env.episodes) == 6  # the last batch's fillers repeat 13
    for seed, label, steps in zip(result.seeds, result.labels, result.steps):
        episode = by_seed[seed]
        assert episode.label == label
        assert len(episode.actions) == len(episode.obs["pos"]) == steps + 1  # the final frame, its action repeated
        np.testing.assert_array_equal(episode.actions[-1], episode.actions[-2])
        assert episode.obs["pos"][0, 0] == seed % 3 - 1  # frame t is observed before action t
        np.testing.assert_array_equal(np.diff(episode.obs["pos"][:, 0]), np.round(episode.actions[:-1, 0]))
