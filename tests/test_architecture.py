"""The layering the README's architecture section draws, checked on every import statement (lazy ones too).

A module may import its own layer and the layers below it, never one above. The bottom layer (envs,
data, eval and their helpers) imports no torch at all, so the environments and the harness run
without it; the method (guidance/) knows nothing of the models, policies or adapters it serves.
"""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "dynaguide"
TORCH = ("torch", "torchvision", "diffusers", "transformers", "accelerate")

LAYERS = [  # bottom first
    {"atomic", "argtypes", "outdir", "envs", "data", "eval"},  # no torch
    {"artifact", "train_state", "training", "threads", "host", "torchvision_compat", "guidance"},
    {"encoders"},
    {"dynamics", "policy"},
    {"adapters", "datasets", "baselines", "bench", "models"},
    {"experiments"},
    {"cli", "__init__"},
]
LEVEL = {name: i for i, layer in enumerate(LAYERS) for name in layer}


def imports(path: Path) -> list[str]:
    """Absolute names of every module an ``import`` statement in ``path`` names (relative ones resolved)."""
    package = ["dynaguide", *path.relative_to(PACKAGE).with_suffix("").parts[:-1]]
    names = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            names.append(module)
            if node.module is None or module == "dynaguide":  # `from . import x` / `from dynaguide import x`
                names += [f"{module}.{a.name}" for a in node.names]
    return names


def layer_of(path: Path) -> str:
    return path.relative_to(PACKAGE).with_suffix("").parts[0]


def violations() -> list[str]:
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        layer = layer_of(path)
        assert layer in LEVEL, f"{path.relative_to(PACKAGE)}: add its layer {layer!r} to LAYERS (and the README)"
        for name in imports(path):
            top = name.split(".")[0]
            if LEVEL[layer] == 0 and top in TORCH:
                found.append(f"{path.relative_to(PACKAGE)} imports {name} (its layer must run without torch)")
            parts = name.split(".")
            if top == "dynaguide" and len(parts) > 1 and parts[1] in LEVEL and LEVEL[parts[1]] > LEVEL[layer]:
                found.append(f"{path.relative_to(PACKAGE)} ({layer}) imports {name} from a layer above it")
    return found


def test_no_module_imports_a_layer_above_its_own_and_the_bottom_layer_imports_no_torch():
    assert violations() == []


def test_the_method_knows_nothing_of_models_policies_or_adapters():
    for path in (PACKAGE / "guidance").rglob("*.py"):
        for name in imports(path):
            assert not name.startswith(
                ("dynaguide.dynamics", "dynaguide.policy", "dynaguide.adapters", "dynaguide.encoders")
            ), (path.name, name)


def test_the_check_sees_lazy_imports_and_would_fail():
    """The checker is not vacuous: an upward import inside a function, planted in envs/, is reported."""
    planted = PACKAGE / "envs" / "_planted_for_test.py"
    planted.write_text("def f():\n    import torch\n    from ..policy import runner\n")
    try:
        found = violations()
    finally:
        planted.unlink()
    assert any("_planted_for_test.py imports torch" in v for v in found)
    assert any("_planted_for_test.py (envs) imports dynaguide.policy" in v for v in found)
