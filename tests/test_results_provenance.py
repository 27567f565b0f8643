"""Results provenance: a row records the settings, scenes and model fingerprints it came from, and a resumed
evaluation recomputes any row whose provenance differs from the request instead of reporting it."""

import json
import pathlib

import pytest
import torch

from dynaguide.eval.results import ResultsFile, make_row
from dynaguide.experiments import touchcubes as tc

ASSETS = pathlib.Path(__file__).resolve().parents[1] / "src" / "dynaguide" / "assets" / "touchcubes"


def test_has_compares_provenance(tmp_path):
    results = ResultsFile(tmp_path / "results.json")
    a = {"settings": {"scale": 1.0, "seek": ("blue",)}, "models": {"policy": "abc"}}
    results.put("run", make_row("base", "none", [["blue"]], ["blue"], provenance=a))
    results.put("old", make_row("base", "none", [["blue"]], ["blue"]))  # a row from before provenance was recorded
    reread = ResultsFile(tmp_path / "results.json")
    assert reread.has("run") and reread.has("run", a)  # tuples and lists compare equal through JSON
    assert not reread.has("run", {**a, "models": {"policy": "xyz"}})
    assert not reread.has("run", {**a, "settings": {"scale": 2.0, "seek": ("blue",)}})
    assert reread.has("old") and not reread.has("old", a)


def _put_rows(path, prefix, n):
    results = ResultsFile(path)
    for i in range(n):
        results.put(f"{prefix}{i}", make_row("base", "none", [["blue"]], ["blue"]))


def test_rows_put_by_processes_at_once_are_all_kept(tmp_path):
    """Evaluation workers write one results file: each put re-reads it under a lock, so none is lost."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_put_rows, args=(tmp_path / "results.json", p, 40)) for p in "ab"]
    for proc in procs:
        proc.start()
    for proc in procs:
        proc.join()
    assert all(proc.exitcode == 0 for proc in procs)
    assert set(ResultsFile(tmp_path / "results.json").rows) == {f"{p}{i}" for p in "ab" for i in range(40)}
    assert sorted(x.name for x in tmp_path.iterdir()) == ["results.json"]  # no lock file, no temporaries


@pytest.fixture(scope="module")
def models():
    torch.set_num_threads(1)
    return tc.ToyModels.load(ASSETS)


def rows(out):
    return json.loads((out / "results.json").read_text())["runs"]


def test_a_stale_row_is_recomputed_not_reported(models, tmp_path):
    run = tc.ToyRun("base", "base")
    kw = dict(n_rollouts=2, num_envs=2, video_rollouts=0, progress=False)
    tc.evaluate(models, [run], tmp_path, **kw)
    first = rows(tmp_path)["base"]
    prov = first["provenance"]
    assert prov["settings"]["name"] == "base" and prov["n_rollouts"] == 2 and prov["seeds"] == [100000, 100001]
    assert set(prov["models"]) == {"policy"} and prov["env"]["image_size"] == 64

    # same request: kept (the file is not rewritten)
    mtime = (tmp_path / "results.json").stat().st_mtime_ns
    tc.evaluate(models, [run], tmp_path, **kw)
    assert (tmp_path / "results.json").stat().st_mtime_ns == mtime

    # other settings (more rollouts, other scenes): recomputed
    tc.evaluate(models, [run], tmp_path, **{**kw, "n_rollouts": 3, "num_envs": 3})
    assert rows(tmp_path)["base"]["n_rollouts"] == 3
    tc.evaluate(models, [run], tmp_path, seed_base=7, **{**kw, "n_rollouts": 3, "num_envs": 3})
    assert rows(tmp_path)["base"]["provenance"]["seeds"] == [7, 9]

    # a row some other run wrote under the same name with other settings: replaced, and the table shows the new one
    results = ResultsFile(tmp_path / "results.json")
    fake = make_row(
        "base",
        "none",
        [["red"] * 3],
        list(tc.BEHAVIOURS) + ["none"],
        provenance={**prov, "settings": {**prov["settings"], "scale": 9.0}},
    )
    results.put("base", fake)
    tc.evaluate(models, [run], tmp_path, seed_base=7, **{**kw, "n_rollouts": 3, "num_envs": 3})
    assert rows(tmp_path)["base"]["provenance"]["settings"]["scale"] == 0.0
    assert "| base |" in (tmp_path / "results.md").read_text()


def test_other_model_weights_are_recomputed(models, tmp_path):
    run = tc.ToyRun("classifier-blue", "classifier", ("blue",), scale=1.0, repeats=1)
    kw = dict(n_rollouts=2, num_envs=2, video_rollouts=0, progress=False)
    tc.evaluate(models, [run], tmp_path, **kw)
    before = rows(tmp_path)["classifier-blue"]["provenance"]["models"]
    assert set(before) == {"policy", "classifier"}
    changed = tc.ToyModels.load(ASSETS)
    with torch.no_grad():
        next(changed.classifier.parameters()).add_(0.01)  # a retrained classifier, same settings
    tc.evaluate(changed, [run], tmp_path, **kw)
    after = rows(tmp_path)["classifier-blue"]["provenance"]["models"]
    assert after["policy"] == before["policy"] and after["classifier"] != before["classifier"]
