"""What `pip install dynaguide` must be enough for, and that every import is declared somewhere.

The core install is for steering: ``import dynaguide``, the adapters, the guided sampler and the
dynamics model with its Hub format must work with every optional dependency absent. A fresh
interpreter marks them absent (``sys.modules[name] = None``: imports fail, ``find_spec`` says "not
installed"), then steers a toy policy with a saved-and-reloaded dynamics model.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OPTIONAL = (
    "gymnasium",
    "h5py",
    "matplotlib",
    "mujoco",
    "imageio",
    "accelerate",
    "transformers",
    "lerobot",
    "zarr",
    "torchvision",
    "pandas",
    "datasets",
    "av",
)  # not PIL: diffusers itself requires Pillow
CORE = {"torch", "numpy", "diffusers", "safetensors", "huggingface_hub", "tqdm"}
# import name -> distribution, for the imports whose names differ
DISTRIBUTION = {"PIL": "pillow"}
# imported only through requirements-lerobot.txt (LeRobot cannot be a resolvable extra: it pins torch<2.11)
LEROBOT_SET = {"lerobot", "torchvision", "av"}


def requirement_names(requirements):
    import re

    return {re.split(r"[<>=!~\[ ;]", r, maxsplit=1)[0].lower().replace("-", "_") for r in requirements}


def test_steering_needs_only_the_core_dependencies(tmp_path):
    code = textwrap.dedent(f"""
        import sys
        for name in {OPTIONAL!r}:
            sys.modules[name] = None
        import torch
        from diffusers import DDIMScheduler
        import dynaguide
        from dynaguide.adapters import plain_diffusers as adapter
        from dynaguide.dynamics import DynamicsConfig, EncodedDynamics, LatentDynamicsModel
        from dynaguide.encoders.identity import IdentityEncoder
        from dynaguide.guidance import GoalSet, ObjectiveGuide, SamplerConfig, dynamics_objective

        torch.manual_seed(0)
        config = DynamicsConfig(num_tokens=1, token_dim=3, action_dim=2, horizon=4, d_model=16, num_heads=2,
                                num_layers=1, residual=False)
        EncodedDynamics(IdentityEncoder(3), LatentDynamicsModel(config), {{"action_space": "normalized"}}
                        ).save_pretrained({str(tmp_path / "dyn")!r})
        model = EncodedDynamics.from_pretrained({str(tmp_path / "dyn")!r})
        goals = GoalSet(positives=model.embed_goals(torch.randn(2, 3)), sigma=1.0)
        context = model.encode_context(torch.randn(1, 3))
        guide = ObjectiveGuide(dynamics_objective(model, context, goals), 1.0)
        scheduler = DDIMScheduler(num_train_timesteps=100)
        chunk = adapter.sample_chunk(lambda x, t, c: torch.zeros_like(x), scheduler, None, (1, 4, 2), guide,
                                     SamplerConfig(num_inference_steps=5), generator=torch.Generator().manual_seed(0))
        assert chunk.shape == (1, 4, 2) and torch.isfinite(chunk).all()
        absent = [m for m in {OPTIONAL!r} if sys.modules.get(m) is not None]
        print("ok", absent)
    """)
    result = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip() == "ok []"


def test_core_is_small_and_every_third_party_import_is_declared():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = requirement_names(project["dependencies"])
    assert core == CORE
    extras = set().union(*(requirement_names(v) for v in project["optional-dependencies"].values()))
    assert not any("==" in r for r in project["dependencies"])  # no pin without a test showing the need
    imported = set()
    for path in (ROOT / "src" / "dynaguide").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else ([node.module] if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module else [])
            )
            imported |= {n.split(".")[0] for n in names}
    third_party = {n for n in imported if n not in sys.stdlib_module_names and n != "dynaguide"}
    undeclared = {
        n for n in third_party if DISTRIBUTION.get(n, n).lower() not in core | extras and n not in LEROBOT_SET
    }
    assert not undeclared, f"imported but in no dependency list of pyproject.toml: {sorted(undeclared)}"
    lerobot_file = (ROOT / "requirements-lerobot.txt").read_text()
    assert all(f"\n{name}==" in lerobot_file for name in LEROBOT_SET)
