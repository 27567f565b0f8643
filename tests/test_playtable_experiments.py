"""The paper's experiment definitions against the committed results: adding knobs must not orphan rows."""

import json
from pathlib import Path

import pytest

from dynaguide.experiments.playtable import paper

RESULTS = Path(__file__).resolve().parents[1] / "results" / "playtable"


@pytest.mark.parametrize("name", ["exp1", "exp2", "exp3", "exp4", "ablations"])
def test_committed_rows_are_the_cells_the_experiment_would_run_now(name):
    """Every committed cell's recorded settings equal what ``dynaguide experiment`` builds today, so a
    ``--resume`` keeps them instead of rolling them out again."""
    exp = paper.EXPERIMENTS[name]
    out = RESULTS / name
    rows = json.loads((out / "results.json").read_text())["runs"]
    settings = json.loads((out / "validation" / "settings.json").read_text())["settings"]
    checked = 0
    for column in exp.columns:
        for target in exp.targets:
            row = rows.get(exp.cell_name(column, target))
            if row is None:
                continue
            assert row["provenance"]["settings"] == json.loads(json.dumps(exp.run(column, target, settings).settings()))
            checked += 1
    assert checked >= len(exp.targets) * 3


def test_experiments_have_unique_cells_and_known_paper_keys():
    for exp in paper.EXPERIMENTS.values():
        names = [exp.cell_name(c, t) for c in exp.columns for t in exp.targets if c.method != "base"]
        assert len(names) == len(set(names)), exp.name
        keys = {c.key for c in exp.columns}
        assert {k for _, k in exp.paper} <= keys, exp.name
        assert {t for t, _ in exp.paper} <= {t.name for t in exp.targets}, exp.name


def test_an_experiment_steered_by_another_dynamics_model_changes_only_the_columns_that_query_one():
    exp = paper.EXPERIMENTS["exp1"]
    narrow = paper.with_dynamics(exp, "dynamics_narrow")
    assert "dynamics_narrow" in narrow.title and exp.columns[0].dynamics == "dynamics"  # the original untouched
    for before, after in zip(exp.columns, narrow.columns):
        uses = before.method in ("dynaguide", "rank")
        assert after.dynamics == ("dynamics_narrow" if uses else "dynamics")
        target = exp.targets[0]
        settings = {"scale": 32.0, "sigma": 1.0, "repeats": 4, "itps": 1.0, "dynaguide-repeat-tuned": 8.0}
        recorded = narrow.run(after, target, settings).settings()
        assert recorded.get("dynamics") == ("dynamics_narrow" if uses else None)  # rows cannot be mistaken


def test_exp5_only_options_are_refused_elsewhere_before_any_work(tmp_path, capsys):
    from dynaguide.cli import main

    out = tmp_path / "out"
    for extra, named in (
        (["--policy-steps", "100"], "--policy-seeds too"),  # a budget, but no --policy-seeds to train with it
        (["--policy-down-dims", "8", "16"], "--policy-seeds too"),
        (["--levels", "1"], "--levels applies to exp5 only"),
        (["--levels", "1", "--policy-seeds", "1"], "--levels applies to exp5 only"),
        (["--validated-from", str(tmp_path)], "--validated-from applies"),  # knobs, but no policies to steer
        (["--validate-per-policy"], "--validate-per-policy applies"),  # nor policies to choose them with
        (["--validate-per-policy", "--validated-from", str(tmp_path), "--policy-seeds", "0"], "pass one of them"),
    ):
        assert main(["experiment", "exp1", "--root", str(tmp_path / "none"), "--out", str(out), *extra]) != 0
        assert named in capsys.readouterr().err
    assert not out.exists()  # refused before the out dir or the stack is touched


def test_a_training_record_keeps_each_stage_once_with_its_latest_time(tmp_path):
    from dynaguide.experiments.playtable.exp5 import record_training
    from dynaguide.host import host

    seconds = lambda: json.loads((tmp_path / "training.json").read_text())["seconds"]
    record_training(tmp_path, {"collect": 5.0, "features": 3.0}, 3, (8, 16), "first")
    record_training(tmp_path, {"policy": 60.0}, 3, (8, 16), "second")  # a later call finishing another stage
    assert seconds() == {"collect": 5.0, "features": 3.0, "policy": 60.0}
    record_training(tmp_path, {}, 3, (8, 16), "nothing to do")  # everything cached: the record stands
    assert seconds() == {"collect": 5.0, "features": 3.0, "policy": 60.0}
    record_training(tmp_path, {"policy": 10.0}, 3, (8, 16), "root rebuilt")  # trained again from scratch
    assert seconds() == {"collect": 5.0, "features": 3.0, "policy": 10.0}  # not the 70 s of two trainings
    # the host that trained it: its weights depend on the CPU (another one can give another fingerprint)
    assert json.loads((tmp_path / "training.json").read_text())["host"] == host()


def test_a_sampling_mode_variant_steers_at_the_scale_validated_for_its_column():
    exp = paper.EXPERIMENTS["exp2"]
    settings = {"scale": 32.0, "sigma": 1.0, "repeats": 4, "itps": 300.0, "dynaguide-scene": 16.0}
    target = exp.targets[0]
    renoise = exp.run(paper.DYNAGUIDE_SCENE, target, settings)
    repeat = exp.run(paper.REPEAT_SCENE, target, settings)
    assert (renoise.scale, renoise.mode) == (16.0, "renoise")
    assert (repeat.scale, repeat.mode, repeat.goal_kind) == (16.0, "repeat", "scene")
    assert exp.run(paper.REPEAT, target, settings).scale == 32.0  # the demo-final repeat keeps DynaGuide's s
    exp1 = paper.EXPERIMENTS["exp1"]  # the repeat of its own s: what its validation chose, not DynaGuide's
    tuned = exp1.run(paper.REPEAT_TUNED, exp1.targets[0], {**settings, paper.REPEAT_TUNED.key: 8.0})
    assert (tuned.scale, tuned.mode) == (8.0, "repeat") and paper.REPEAT_TUNED.key in exp1.grids
    own = exp.run(paper.REPEAT_SCENE_TUNED, target, {**settings, paper.REPEAT_SCENE_TUNED.key: 64.0})
    assert (own.scale, own.mode, own.goal_kind) == (64.0, "repeat", "scene")  # Exp 2's repeat of its own s
    assert exp.grids[paper.REPEAT_SCENE_TUNED.key] == exp.grids[paper.DYNAGUIDE_SCENE.key]


def test_the_change_only_columns_have_no_cell_on_avoid_only_targets():
    """An avoid-only target seeks no change, so Exp 4's change-only columns skip it (results.md shows "–")
    instead of building an empty goal set; every other column has all six cells."""
    exp = paper.EXPERIMENTS["exp4"]
    settings = {"sigma": 1.0, "repeats": 4, "scale": 32.0, "dynaguide": 64.0, "cfg": 1.0, "dynaguide-to-change": 64.0}
    names = {r.name for r in exp.runs(exp.columns, exp.targets, settings)}
    seek_only = [t for t in exp.targets if t.seek]
    assert len(seek_only) == 3
    for column in exp.columns:
        cells = {exp.cell_name(column, t) for t in exp.targets} & names
        expected = seek_only if column.directions == "to_change" else exp.targets
        assert cells == {exp.cell_name(column, t) for t in expected}, column.key
