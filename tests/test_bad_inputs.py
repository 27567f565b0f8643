"""Catalogue of bad inputs: every one is refused at the boundary with an error naming the problem, and nothing
the user had is lost.

Three kinds of entries, each a (name, error type, words the message must contain):

* ``api``: a call into the Python API;
* ``cli``: ``dynaguide.cli.main([...])`` in-process: exit status 2 and exactly one line on stderr,
  no traceback;
* ``files``: a corrupt, truncated, mistyped or other-kind file, loaded through the API.

Every case runs in a workspace of the user's files (a trained tiny policy, dynamics model,
autoencoder, goal bank, results, an episode file, notes); its content hashes must be identical
after the case.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import pathlib
import shutil

import numpy as np
import pytest
import torch

from dynaguide.artifact import CONFIG, WEIGHTS, config_from_dict, load_artifact, read_meta, save_artifact
from dynaguide.cli import main
from dynaguide.dynamics.configuration_dynamics import DynamicsConfig
from dynaguide.dynamics.encoded import load_dynamics_model
from dynaguide.dynamics.modeling_dynamics import LatentDynamicsModel
from dynaguide.encoders.autoencoder import AutoencoderConfig, AutoencoderEncoder, train_autoencoder
from dynaguide.encoders import load_encoder
from dynaguide.eval.results import ResultsFile, make_row
from dynaguide.experiments import touchcubes as tc
from dynaguide.guidance import GoalSet, ObjectiveGuide, SamplerConfig, guided_sample
from dynaguide.guidance.goal_bank import load_goal_bank, save_goal_bank
from dynaguide.outdir import check_out_dir
from dynaguide.policy import ReferencePolicy, PolicyConfig, load_policy
from dynaguide.train_state import STATE_FILE, load_train_state, read_train_info, save_train_state
from dynaguide.training import TrainConfig, train

ASSETS = pathlib.Path(__file__).resolve().parents[1] / "src" / "dynaguide" / "assets" / "touchcubes"
POLICY = PolicyConfig(
    action_dim=2,
    horizon=8,
    n_obs_steps=2,
    n_action_steps=4,
    image_keys=(),
    lowdim_keys=("p",),
    lowdim_dims=(2,),
    down_dims=(8, 16),
    diffusion_step_embed_dim=8,
    n_groups=4,
)
DYNAMICS = DynamicsConfig(
    num_tokens=4,
    token_dim=3,
    proprio_dim=2,
    action_dim=2,
    horizon=4,
    d_model=16,
    num_heads=2,
    num_layers=1,
    num_decoder_layers=1,
)
AE = AutoencoderConfig(image_size=16, downsample=4, base_channels=4, max_channels=8, latent_channels=2)


# ------------------------------------------------------------------------------------------ workspace
@pytest.fixture(scope="module")
def ws(tmp_path_factory) -> pathlib.Path:
    """The user's files: one of every kind the project reads."""
    from dynaguide.data.store import EpisodeWriter

    root = tmp_path_factory.mktemp("ws")
    (root / "notes.txt").write_text("the user's notes")
    save_artifact(root / "policy", "policy", POLICY, ReferencePolicy(POLICY).state_dict())
    torch.manual_seed(0)
    save_artifact(root / "dynamics", "dynamics", DYNAMICS, LatentDynamicsModel(DYNAMICS).state_dict())
    AutoencoderEncoder.from_config(AE).save(root / "encoder")
    save_goal_bank(root / "goals.safetensors", {"blue": torch.zeros(2, 4, 3), "red": torch.ones(2, 4, 3)})
    rng = np.random.default_rng(0)
    with EpisodeWriter(root / "frames.hdf5", "toy", {}) as w:
        for _ in range(2):
            w.add_episode(
                np.zeros((4, 2), np.float32),
                {"image": rng.integers(0, 255, (4, 16, 16, 3), dtype=np.uint8), "pos": np.zeros((4, 2), np.float32)},
                None,
                "none",
                "none",
            )
    results = ResultsFile(root / "results.json")
    results.put("base", make_row("base", "none", [["blue", "none"]], ["blue", "red"]))
    _train_tiny(root / "run")  # a training state
    (root / "out").mkdir()
    (root / "out" / "keep.txt").write_text("keep")
    (root / "afile").write_text("not a directory")
    (root / "bad").mkdir()  # scratch directory for the corrupt files of the `files` cases
    return root


def _train_tiny(out_dir, config: TrainConfig | None = None, model=None):
    model = model or torch.nn.Linear(2, 1)
    config = config or TrainConfig(steps=2, batch_size=4, checkpoint_every=1, log_every=1, warmup_steps=0)
    return train(
        model,
        lambda m, b: m(b).pow(2).mean(),
        lambda g: torch.randn(4, 2, generator=g),
        config,
        out_dir,
        lambda m, info: None,
        progress=False,
    )


def snapshot(root: pathlib.Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and "bad" not in p.relative_to(root).parts
    }


def bad_copy(ws: pathlib.Path, name: str) -> pathlib.Path:
    """A scratch copy of one of the user's artifacts/files, to damage (the original stays untouched)."""
    src, dst = ws / name, ws / "bad" / name
    if dst.exists():
        shutil.rmtree(dst) if dst.is_dir() else dst.unlink()
    (shutil.copytree if src.is_dir() else shutil.copy)(src, dst)
    return dst


def rewrite_header_config(directory: pathlib.Path, edit) -> pathlib.Path:
    """Re-save an artifact with its config edited (the header and config.json both get the edit)."""
    meta = read_meta(directory)
    _, state, _ = load_artifact(
        directory,
        meta["kind"],
        {"policy": PolicyConfig, "dynamics": DynamicsConfig, "encoder/autoencoder": AutoencoderConfig}[meta["kind"]],
    )
    config = dict(meta["config"])
    edit(config)
    save_artifact(directory, meta["kind"], config, state)
    return directory


def legacy_artifact(directory: pathlib.Path, config_text: bytes) -> pathlib.Path:
    """An artifact as written before the weights' header carried the config (config.json is then read)."""
    from safetensors.torch import save_file

    directory.mkdir(parents=True, exist_ok=True)
    save_file({"w": torch.zeros(2)}, str(directory / WEIGHTS))
    (directory / CONFIG).write_bytes(config_text)
    return directory


# ------------------------------------------------------------------------------------------ cases
API: list[tuple[str, object, type, str]] = []
FILES: list[tuple[str, object, type, str]] = []
CLI: list[tuple[str, list[str], str]] = []


def api(name, error, match):
    def register(fn):
        API.append((name, fn, error, match))
        return fn

    return register


def files(name, error, match):
    def register(fn):
        FILES.append((name, fn, error, match))
        return fn

    return register


def objective(a):
    return -a.pow(2).sum((1, 2))


# TrainConfig
for field, value, error, match in [
    ("steps", -1, ValueError, "steps"),
    ("steps", 2.5, TypeError, "steps must be an integer"),
    ("batch_size", 0, ValueError, "batch_size"),
    ("batch_size", "64", TypeError, "batch_size"),
    ("lr", math.nan, ValueError, "lr"),
    ("lr", 0.0, ValueError, "lr must be > 0"),
    ("lr", -1e-3, ValueError, "lr"),
    ("schedule", "linear", ValueError, "schedule"),
    ("ema_decay", 1.5, ValueError, "ema_decay"),
    ("checkpoint_every", 0, ValueError, "checkpoint_every"),
    ("log_every", 0, ValueError, "log_every"),
    ("warmup_steps", -1, ValueError, "warmup_steps"),
    ("seed", 1.5, TypeError, "seed"),
    ("weight_decay", -1.0, ValueError, "weight_decay"),
    ("grad_clip", math.inf, ValueError, "grad_clip"),
]:
    api(f"TrainConfig.{field}={value!r}", error, match)(lambda ws, f=field, v=value: TrainConfig(**{f: v}))

# SamplerConfig
for kwargs, error, match in [
    ({"mode": "ddim"}, ValueError, "mode"),
    ({"repeats": 0}, ValueError, "repeats"),
    ({"num_inference_steps": 0}, ValueError, "num_inference_steps"),
    ({"repeats": 1.5}, TypeError, "repeats"),
    ({"eta": math.nan}, ValueError, "eta"),
    ({"langevin_snr": -1.0}, ValueError, "langevin_snr"),
    ({"on_nonfinite": "ignore"}, ValueError, "on_nonfinite"),
    ({"clipped_model_output": "yes"}, ValueError, "clipped"),
]:
    api(f"SamplerConfig{kwargs}", error, match)(lambda ws, k=kwargs: SamplerConfig(**k))

# guidance scale and guide
for scale, error in [
    (math.nan, ValueError),
    (math.inf, ValueError),
    (-math.inf, ValueError),
    ("1", TypeError),
    (None, TypeError),
    (True, TypeError),
]:
    api(f"ObjectiveGuide(scale={scale!r})", error, "guidance scale")(lambda ws, s=scale: ObjectiveGuide(objective, s))
api("ObjectiveGuide(objective=3)", TypeError, "callable")(lambda ws: ObjectiveGuide(3, 1.0))


class _NanScaleGuide:
    scale = math.nan

    def __call__(self, x, t):
        return torch.zeros_like(x)


def _scheduler():
    from diffusers import DDIMScheduler

    return DDIMScheduler(num_train_timesteps=100)


api("guided_sample(guide.scale=nan)", ValueError, "guidance scale must be finite")(
    lambda ws: guided_sample(lambda x, t, c: x, _scheduler(), torch.zeros(1, 4, 2), None, _NanScaleGuide())
)
api("guided_sample(noise 2-D)", ValueError, "noise must be a tensor")(
    lambda ws: guided_sample(lambda x, t, c: x, _scheduler(), torch.zeros(4, 2))
)
api("guided_sample(noise NaN)", ValueError, "noise contains NaN")(
    lambda ws: guided_sample(lambda x, t, c: x, _scheduler(), torch.full((1, 4, 2), math.nan))
)
api("guided_sample(config=dict)", TypeError, "SamplerConfig")(
    lambda ws: guided_sample(lambda x, t, c: x, _scheduler(), torch.zeros(1, 4, 2), config={"repeats": 2})
)

# GoalSet
for name, kwargs, match in [
    ("no goals", {}, "at least one"),
    ("sigma=0", {"positives": torch.zeros(2, 3), "sigma": 0.0}, "sigma"),
    ("sigma=nan", {"positives": torch.zeros(2, 3), "sigma": math.nan}, "sigma"),
    ("distance=l1", {"positives": torch.zeros(2, 3), "distance": "l1"}, "distance"),
    ("NaN positives", {"positives": torch.full((2, 3), math.nan)}, "NaN"),
    ("1-D positives", {"positives": torch.zeros(3)}, "batch of latents"),
    ("shape mismatch", {"positives": torch.zeros(2, 3), "negatives": torch.zeros(2, 4)}, "same encoder"),
    (
        "negative weights",
        {"positives": torch.zeros(2, 3), "positive_weights": torch.tensor([1.0, -1.0])},
        "positive finite",
    ),
]:
    api(f"GoalSet({name})", ValueError, match)(lambda ws, k=kwargs: GoalSet(**k))

# dynamics model inputs
_dyn = LatentDynamicsModel(DYNAMICS).eval()
for name, tokens, proprio, match in [
    ("NaN proprio", torch.zeros(2, 4, 3), torch.tensor([[0.0, math.nan], [0.0, 0.0]]), "proprio contains NaN"),
    ("inf tokens", torch.full((2, 4, 3), math.inf), torch.zeros(2, 2), "tokens contain NaN"),
    ("token shape", torch.zeros(2, 5, 3), torch.zeros(2, 2), "observation tokens"),
    ("missing proprio", torch.zeros(2, 4, 3), None, "proprio"),
    ("proprio size", torch.zeros(2, 4, 3), torch.zeros(2, 3), "proprio vector of size 2"),
    ("proprio batch", torch.zeros(2, 4, 3), torch.zeros(3, 2), "proprio must be"),
]:
    api(f"dynamics.encode_context({name})", ValueError, match)(
        lambda ws, t=tokens, p=proprio: _dyn.encode_context(t, p)
    )
api("dynamics.predict(action shape)", ValueError, "action chunks")(
    lambda ws: _dyn.predict(_dyn.encode_context(torch.zeros(1, 4, 3), torch.zeros(1, 2)), torch.zeros(1, 4, 3))
)

# autoencoder
for kwargs, match in [
    ({"image_size": 0}, "image_size"),
    ({"downsample": 3}, "power of 2"),
    ({"image_size": 20, "downsample": 8}, "multiple"),
    ({"latent_channels": "8"}, "latent_channels"),
]:
    api(f"AutoencoderConfig{kwargs}", ValueError, match)(lambda ws, k=kwargs: AutoencoderConfig(**k))
_frames = np.zeros((4, 16, 16, 3), np.uint8)
for name, kwargs, error, match in [
    ("latent_l2=nan", {"latent_l2": math.nan}, ValueError, "latent_l2"),
    ("latent_l2=-1", {"latent_l2": -1.0}, ValueError, "latent_l2"),
    ("float images", {"images_uint8": _frames.astype(np.float32)}, ValueError, "uint8"),
    ("no images", {"images_uint8": _frames[:0]}, ValueError, "zero images"),
    ("train_config=steps", {"train_config": 5}, TypeError, "TrainConfig"),
    ("config swapped", {"config": _frames, "images_uint8": AE}, TypeError, "AutoencoderConfig"),
]:

    def _ae(ws, k=kwargs):
        args = {"images_uint8": _frames, "config": AE, "train_config": TrainConfig(steps=1), "progress": False, **k}
        return train_autoencoder(**args)

    api(f"train_autoencoder({name})", error, match)(_ae)

# toy runs and evaluation
for name, kwargs, match in [
    ("method", {"method": "gpc"}, "unknown method"),
    ("colour", {"seek": ("purple",)}, "unknown colours"),
    ("scale=nan", {"scale": math.nan}, "scale must be a finite"),
    ("sigma=0", {"sigma": 0.0}, "sigma must be > 0"),
    ("repeats=0", {"repeats": 0}, "repeats"),
    ("goals", {"goals": "random"}, "goals must be"),
    ("nothing to seek", {"seek": ()}, "seek or avoid"),
]:
    api(f"ToyRun({name})", ValueError, match)(
        lambda ws, k=kwargs: tc.ToyRun(**{"name": "r", "method": "dynaguide", "seek": ("blue",), **k})
    )
for name, kwargs, match in [
    ("n_rollouts=0", {"n_rollouts": 0}, "n_rollouts"),
    ("num_envs=-1", {"num_envs": -1}, "num_envs"),
    ("seed_base=-5", {"seed_base": -5}, "seed_base"),
]:
    api(f"evaluate({name})", ValueError, match)(
        lambda ws, k=kwargs: tc.evaluate(None, [tc.ToyRun("base", "base")], ws / "bad" / "eval", progress=False, **k)
    )
api("evaluate(duplicate runs)", ValueError, "unique")(
    lambda ws: tc.evaluate(None, [tc.ToyRun("b", "base"), tc.ToyRun("b", "base")], ws / "bad" / "eval")
)

# results rows
api("ResultsFile.put(empty name)", ValueError, "non-empty")(
    lambda ws: ResultsFile(ws / "bad" / "r.json").put("", make_row("base", "none", [["a"]], ["a"]))
)
api("ResultsFile.put(row without fields)", ValueError, "lacks")(
    lambda ws: ResultsFile(ws / "bad" / "r.json").put("x", {})
)
api("make_row(non-JSON field)", TypeError, "JSON-ready")(
    lambda ws: ResultsFile(ws / "bad" / "r.json").put("x", make_row("base", "none", [["a"]], ["a"], obj=object()))
)
api("make_row(unknown target label)", ValueError, "target_labels")(
    lambda ws: make_row("base", "none", [["a"]], ["a"], target_labels=["zzz"])
)

# typed configs from dicts
for name, data, error, match in [
    ("unknown field", {"colour": 1}, ValueError, "Unknown fields"),
    ("int as string", {"horizon": "16"}, TypeError, "horizon must be an integer"),
    ("tuple as string", {"down_dims": "abc"}, TypeError, "down_dims must be a list"),
    ("tuple of wrong items", {"down_dims": [8, "x"]}, TypeError, r"down_dims\[1\]"),
    ("bool as int", {"clip_sample": 1}, TypeError, "clip_sample must be true or false"),
]:
    api(f"config_from_dict({name})", error, match)(lambda ws, d=data: config_from_dict(PolicyConfig, d))


@dataclasses.dataclass
class _Required:
    size: int


api("config_from_dict(missing required)", ValueError, "missing the required fields")(
    lambda ws: config_from_dict(_Required, {})
)

# goal banks and output directories
for name, bank, match in [
    ("empty", {}, "non-empty dict"),
    ("NaN", {"a": torch.full((2, 3), math.nan)}, "finite"),
    ("shapes", {"a": torch.zeros(2, 3), "b": torch.zeros(2, 4)}, "different latent shapes"),
    ("integers", {"a": torch.zeros(2, 3, dtype=torch.long)}, "finite floats"),
]:
    api(f"save_goal_bank({name})", ValueError, match)(
        lambda ws, b=bank: save_goal_bank(ws / "bad" / "g.safetensors", b)
    )
api("check_out_dir(a file)", FileExistsError, "is a file")(lambda ws: check_out_dir(ws / "afile"))
api("check_out_dir(resume and overwrite)", ValueError, "exclude each other")(
    lambda ws: check_out_dir(ws / "x", True, True)
)
api("check_out_dir(non-empty)", FileExistsError, "--resume")(lambda ws: check_out_dir(ws / "out"))


def _load_frames(**kwargs):
    from dynaguide.encoders.commands import load_frames

    return lambda ws: load_frames(str(ws / "frames.hdf5"), "image", **kwargs)


api("load_frames(every=0)", ValueError, "--every")(_load_frames(every=0))
api("load_frames(max_images=-4)", ValueError, "--max-images")(_load_frames(max_images=-4))
api("load_frames(obs key not RGB)", ValueError, "RGB images")(
    lambda ws: __import__("dynaguide.encoders.commands", fromlist=["x"]).load_frames(str(ws / "frames.hdf5"), "pos")
)


# ------------------------------------------------------------------------------------------ files
def _damaged_weights(content):
    def case(ws):
        d = bad_copy(ws, "policy")
        (d / WEIGHTS).write_bytes(content(d / WEIGHTS))
        return load_policy(d)

    return case


for name, content in [
    ("truncated", lambda p: p.read_bytes()[: len(p.read_bytes()) // 2]),
    ("empty", lambda p: b""),
    ("garbage", lambda p: b"\x00garbage" * 10),
    ("JSON text", lambda p: b'{"kind": "policy"}'),
]:
    files(f"model.safetensors {name}", ValueError, "truncated or corrupt")(_damaged_weights(content))

for name, text, match in [
    ("invalid JSON", b"{kind: policy", "valid artifact JSON"),
    ("no kind", b'{"config": {}}', "string 'kind'"),
    ("kind not a string", b'{"kind": 3, "config": {}}', "string 'kind'"),
    ("config a list", b'{"kind": "policy", "config": []}', "'config' object"),
]:
    files(f"legacy config.json {name}", ValueError, match)(
        lambda ws, t=text: load_policy(legacy_artifact(ws / "bad" / "legacy", t))
    )

for name, edit, match in [
    ("missing field taken as a default that does not fit", lambda c: c.pop("down_dims"), "do not fit"),
    ("mistyped field", lambda c: c.update(horizon="8"), "horizon must be an integer"),
    ("unknown field", lambda c: c.update(wings=2), "Unknown fields"),
    ("mistyped tuple", lambda c: c.update(lowdim_keys="p"), "lowdim_keys must be a list"),
    ("invalid value", lambda c: c.update(horizon=7), "multiple"),
]:
    files(f"artifact config {name}", ValueError, match)(
        lambda ws, e=edit: load_policy(rewrite_header_config(bad_copy(ws, "policy"), e))
    )


def _swap_weights(ws):
    d = bad_copy(ws, "policy")
    meta = read_meta(d)
    save_artifact(d, "policy", meta["config"], {"unet.w": torch.zeros(3)})
    return load_policy(d)


files("weights that do not fit the config", ValueError, "do not fit")(_swap_weights)
for name, loader, directory, match in [
    ("policy loader on a dynamics model", load_policy, "dynamics", "'policy' was expected"),
    ("dynamics loader on a policy", load_dynamics_model, "policy", "'dynamics' was expected"),
    ("encoder loader on a policy", load_encoder, "policy", "not an encoder"),
    ("classifier loader on an encoder", tc.load_classifier, "encoder", "'outcome_classifier' was expected"),
    ("policy loader on an empty directory", load_policy, "out", "No artifact"),
]:
    files(name, FileNotFoundError if "empty" in name else ValueError, match)(
        lambda ws, f=loader, d=directory: f(ws / d)
    )


def _state_case(make, reader=load_train_state):
    def case(ws):
        path = ws / "bad" / STATE_FILE
        make(path, ws)
        return reader(path)

    return case


def _resave_state(edit):
    def make(path, ws):
        state = load_train_state(ws / "run" / STATE_FILE)
        edit(state)
        save_train_state(path, state)

    return make


def _raw_safetensors(metadata):
    def make(path, ws):
        from safetensors.torch import save_file

        save_file({"x": torch.zeros(1)}, str(path), metadata=metadata)

    return make


for name, make, match in [
    (
        "truncated",
        lambda p, ws: p.write_bytes((ws / "run" / STATE_FILE).read_bytes()[:100]),
        "not a readable training state",
    ),
    ("garbage", lambda p, ws: p.write_bytes(b"\x80\x04junk"), "not a readable training state"),
    ("no dynaguide header", _raw_safetensors({"format": "pt"}), "not a dynaguide training state"),
    ("other format", _raw_safetensors({"dynaguide": json.dumps({"format": "other/9"})}), "has format"),
    ("step not an integer", _resave_state(lambda s: setattr(s, "step", "12")), "step must be a non-negative integer"),
    ("negative step", _resave_state(lambda s: setattr(s, "step", -3)), "step must be a non-negative integer"),
    ("a generator missing", _resave_state(lambda s: setattr(s, "generators", [])), "written by 0 process"),
]:
    reader = (lambda p: _train_tiny(p.parent)) if name == "a generator missing" else load_train_state
    files(f"train state {name}", ValueError, match)(_state_case(make, reader))
files("train state with another config", ValueError, "different training config")(
    lambda ws: _train_tiny(
        ws / "run", TrainConfig(steps=2, batch_size=8, checkpoint_every=1, log_every=1, warmup_steps=0)
    )
)
files("train state for another model", ValueError, "does not fit this model")(
    lambda ws: _train_tiny(ws / "run", model=torch.nn.Linear(3, 1))
)
files("train state header read", ValueError, "not a readable training state")(
    _state_case(lambda p, ws: p.write_bytes(b"tiny"), read_train_info)
)


def _goal_case(make):
    def case(ws):
        path = ws / "bad" / "goals.safetensors"
        path.unlink(missing_ok=True)
        make(path, ws)
        return load_goal_bank(path)

    return case


for name, make, match in [
    (
        "truncated",
        lambda p, ws: p.write_bytes((ws / "goals.safetensors").read_bytes()[:50]),
        "not a readable goal bank",
    ),
    ("a model file", lambda p, ws: p.write_bytes((ws / "policy" / WEIGHTS).read_bytes()), "not a dynaguide goal bank"),
    (
        "names that do not match",
        _raw_safetensors({"dynaguide": json.dumps({"format": "dynaguide-goal-bank/1", "names": ["blue"]})}),
        "not a dynaguide goal bank",
    ),
    ("missing", lambda p, ws: None, "no goal bank"),
]:
    files(f"goal bank {name}", FileNotFoundError if name == "missing" else ValueError, match)(_goal_case(make))


def _results(content):
    def case(ws):
        path = ws / "bad" / "results.json"
        path.write_bytes(content)
        return ResultsFile(path)

    return case


good_row = make_row("base", "none", [["a"]], ["a"])
for name, content, match in [
    ("invalid JSON", b'{"format": ', "not valid JSON"),
    ("binary", b"\xff\xfe\x00", "not valid JSON"),
    ("other format", json.dumps({"format": "x", "runs": {}}).encode(), "not a dynaguide results file"),
    ("runs a list", json.dumps({"format": "dynaguide-results/1", "runs": []}).encode(), "not a dynaguide results file"),
    ("row a number", json.dumps({"format": "dynaguide-results/1", "runs": {"a": 3}}).encode(), "is not an object"),
    (
        "fraction above 1",
        json.dumps(
            {
                "format": "dynaguide-results/1",
                "runs": {"a": {**good_row, "distribution": {**good_row["distribution"], "a": 2.0}}},
            }
        ).encode(),
        "must be in",
    ),
    (
        "n_rollouts 0",
        json.dumps({"format": "dynaguide-results/1", "runs": {"a": {**good_row, "n_rollouts": 0}}}).encode(),
        "n_rollouts",
    ),
    (
        "stderr a string",
        json.dumps(
            {"format": "dynaguide-results/1", "runs": {"a": {**good_row, "stderr": {**good_row["stderr"], "a": "x"}}}}
        ).encode(),
        "finite stderr",
    ),
]:
    files(f"results.json {name}", ValueError, match)(_results(content))


def _episodes(content):
    def case(ws):
        from dynaguide.data.store import EpisodeReader

        path = ws / "bad" / "data.hdf5"
        path.write_bytes(content(ws))
        return EpisodeReader(path)

    return case


files("episode file not HDF5", ValueError, "not an HDF5 file")(_episodes(lambda ws: b"hello"))
files("episode file empty", ValueError, "not an HDF5 file")(_episodes(lambda ws: b""))


def _settings(content):
    def case(ws):
        from dynaguide.experiments.demo import read_settings

        path = ws / "bad" / "settings.json"
        path.write_text(content)
        return read_settings(path)

    return case


for name, content, match in [
    ("invalid JSON", "{", "not valid JSON"),
    ("a list", "[1]", "JSON object"),
    ("missing key", '{"sigma": 1, "classifier_scale": 1}', "latent_scale"),
    ("sigma 0", '{"latent_scale": 1, "sigma": 0, "classifier_scale": 1}', "sigma"),
    ("NaN scale", '{"latent_scale": NaN, "sigma": 1, "classifier_scale": 1}', "latent_scale"),
    ("horizon 0", '{"latent_scale": 1, "sigma": 1, "classifier_scale": 1, "max_steps": 0}', "max_steps"),
    ("horizon float", '{"latent_scale": 1, "sigma": 1, "classifier_scale": 1, "max_steps": 1.5}', "max_steps"),
]:
    files(f"settings.json {name}", ValueError, match)(_settings(content))


# ------------------------------------------------------------------------------------------ CLI
def cli(name, argv, match):
    CLI.append((name, argv, match))


for option, value in [
    ("--rollouts", "-5"),
    ("--rollouts", "0"),
    ("--rollouts", "abc"),
    ("--threads", "-1"),
    ("--threads", "two"),
    ("--seed-base", "-1"),
]:
    cli(f"demo {option} {value}", ["demo", "--out", "{ws}/bad/demo", option, value], f"argument {option}")
cli("demo --target purple", ["demo", "--out", "{ws}/bad/demo", "--target", "purple"], "--target must be one of")
cli("demo --out a file", ["demo", "--out", "{ws}/afile"], "is a file")
cli("demo --out non-empty", ["demo", "--out", "{ws}/out"], "--overwrite")
cli("demo --models missing", ["demo", "--out", "{ws}/bad/demo", "--models", "{ws}/nothing"], "demo models missing")
cli("distill --target purple", ["distill", "--out", "{ws}/bad/d", "--target", "purple"], "--target must be one of")
cli("distill --record-rollouts 0", ["distill", "--out", "{ws}/bad/d", "--record-rollouts", "0"], "record-rollouts")
cli("demo --resume --overwrite", ["demo", "--out", "{ws}/out", "--resume", "--overwrite"], "exclude each other")
for option, value in [
    ("--classifier-scale", "nan"),
    ("--latent-scale", "inf"),
    ("--sigma", "0"),
    ("--sigma", "-1"),
    ("--rollouts", "-1"),
    ("--num-envs", "0"),
    ("--threads", "-3"),
]:
    cli(
        f"touchcubes-eval {option} {value}",
        ["touchcubes-eval", "--root", str(ASSETS), "--out", "{ws}/bad/e", option, value],
        f"argument {option}",
    )
cli(
    "touchcubes-eval --runs unknown",
    ["touchcubes-eval", "--root", str(ASSETS), "--out", "{ws}/bad/e", "--runs", "nope"],
    "unknown run names",
)
cli(
    "touchcubes-eval --root missing",
    ["touchcubes-eval", "--root", "{ws}/nothing", "--out", "{ws}/bad/e"],
    "No artifact",
)
cli(
    "touchcubes-train --steps unknown",
    ["touchcubes-train", "--root", "{ws}/bad/t", "--steps", "everything"],
    "unknown steps",
)
cli(
    "touchcubes-train --threads -2",
    ["touchcubes-train", "--root", "{ws}/bad/t", "--threads", "-2"],
    "argument --threads",
)
cli("touchcubes-train --root a file", ["touchcubes-train", "--root", "{ws}/afile"], "is a file")
cli("touchcubes-train --n-obs-steps 0", ["touchcubes-train", "--n-obs-steps", "0"], "argument --n-obs-steps")
cli("touchcubes-train --down-dims 0", ["touchcubes-train", "--down-dims", "32", "0"], "argument --down-dims")
cli("touchcubes-train --policy-steps 0", ["touchcubes-train", "--policy-steps", "0"], "argument --policy-steps")
cli(
    "touchcubes-train --expert-control-points 3",
    ["touchcubes-train", "--expert-control-points", "3"],
    "argument --expert-control-points",
)
cli(
    "touchcubes-train --expert-normal-offset -1",
    ["touchcubes-train", "--expert-normal-offset", "-1"],
    "argument --expert-normal-offset",
)
scales = ["--settings", str(ASSETS / "settings.json")]
cli("touchcubes-export without --dest", ["touchcubes-export", "--root", str(ASSETS)] + scales, "--dest")
cli(
    "touchcubes-export --settings not JSON",
    ["touchcubes-export", "--root", str(ASSETS), "--dest", "{ws}/bad/x", "--settings", "{ws}/notes.txt"],
    "not valid JSON",
)
cli(
    "touchcubes-export --settings without the scales",
    ["touchcubes-export", "--root", str(ASSETS), "--dest", "{ws}/bad/x", "--settings", "{ws}/results.json"],
    "must be a finite number",
)
cli(
    "touchcubes-export --root missing",
    ["touchcubes-export", "--root", "{ws}/nothing", "--dest", "{ws}/bad/x"] + scales,
    "No encoder|No artifact",
)
cli(
    "touchcubes-export into a non-empty --dest",
    ["touchcubes-export", "--root", str(ASSETS), "--dest", "{ws}/out"] + scales,
    "--overwrite",
)
enc = ["train-encoder", "--data", "{ws}/frames.hdf5", "--out", "{ws}/bad/enc", "--downsample", "4"]
for option, value in [
    ("--max-images", "-4"),
    ("--max-images", "0"),
    ("--steps", "-1"),
    ("--steps", "1.5"),
    ("--batch-size", "0"),
    ("--every", "0"),
    ("--threads", "-1"),
    ("--lr", "0"),
    ("--lr", "nan"),
    ("--image-size", "0"),
    ("--checkpoint-every", "0"),
    ("--latent-l2", "-1"),
]:
    cli(f"train-encoder {option} {value}", enc + [option, value], f"argument {option}")
cli(
    "train-encoder --data missing",
    ["train-encoder", "--data", "{ws}/nothing.hdf5", "--out", "{ws}/bad/enc"],
    "does not exist",
)
cli(
    "train-encoder --data not HDF5",
    ["train-encoder", "--data", "{ws}/notes.txt", "--out", "{ws}/bad/enc"],
    "not an HDF5 file",
)
cli("train-encoder --obs-key not images", enc + ["--obs-key", "pos"], "RGB images")
cli("train-encoder --obs-key missing", enc + ["--obs-key", "depth"], "depth")
cli("train-encoder --out non-empty", ["train-encoder", "--data", "{ws}/frames.hdf5", "--out", "{ws}/out"], "--resume")
cli(
    "train-encoder --downsample 3",
    ["train-encoder", "--data", "{ws}/frames.hdf5", "--out", "{ws}/bad/enc", "--downsample", "3"],
    "power of 2",
)
cli("train-encoder --out a file", ["train-encoder", "--data", "{ws}/frames.hdf5", "--out", "{ws}/afile"], "is a file")
cli("eval-report on a corrupt file", ["eval-report", "{ws}/notes.txt"], "not valid JSON")
cli("bench --repeats 0", ["bench", "--repeats", "0"], "argument --repeats")
cli("bench --batch-sizes 0", ["bench", "--batch-sizes", "0"], "argument --batch-sizes")
cli("bench --device banana", ["bench", "--device", "banana"], "--device 'banana' is not a torch device")
cli("unknown command", ["fly"], "invalid choice")
cli("unknown option", ["demo", "--colour", "blue"], "unrecognized arguments")


# ------------------------------------------------------------------------------------------ tests
def test_the_catalogue_has_at_least_100_distinct_bad_inputs():
    names = [c[0] for c in API] + [c[0] for c in FILES] + [c[0] for c in CLI]
    assert len(names) == len(set(names)), [n for n in names if names.count(n) > 1]
    assert len(names) >= 100, len(names)


@pytest.mark.parametrize("name, fn, error, match", API + FILES, ids=[c[0] for c in API + FILES])
def test_api_and_file_inputs_are_refused_with_a_clear_error(ws, name, fn, error, match):
    before = snapshot(ws)
    with pytest.raises(error, match=match):
        fn(ws)
    assert snapshot(ws) == before, "a bad input changed the user's files"


@pytest.mark.parametrize("name, argv, match", CLI, ids=[c[0] for c in CLI])
def test_cli_inputs_end_in_one_line_naming_the_problem(ws, capsys, name, argv, match):
    import re

    before = snapshot(ws)
    code = main([a.replace("{ws}", str(ws)) for a in argv])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip() and "it/s" not in line]
    assert code == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert re.search(match, lines[0]), lines[0]
    assert snapshot(ws) == before, "a bad input changed the user's files"
