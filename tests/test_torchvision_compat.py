"""dynaguide.torchvision_compat: the real torchvision's Python half works when its compiled ops cannot load.

Each check runs in a fresh interpreter: whether ``import torchvision`` works depends on what was
registered with torch before it, which the test process has already done.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from dynaguide import torchvision_compat

if torchvision_compat.compiled_ops_load() is None:
    pytest.skip("torchvision is not installed", allow_module_level=True)


def run(code: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, env=env, timeout=120
    )


def test_resnet18_and_transforms_work_after_the_schemas_are_defined():
    result = run("""
        import torch
        from dynaguide.torchvision_compat import ensure_torchvision_importable
        assert ensure_torchvision_importable()
        import torchvision, torchvision.transforms as T
        from torchvision.transforms import v2
        net = torchvision.models.resnet18(weights=None).eval()
        x = torch.rand(2, 3, 96, 96)
        assert T.RandomCrop(84)(x).shape == v2.CenterCrop(84)(x).shape == (2, 3, 84, 84)
        with torch.no_grad():
            assert net(T.CenterCrop(84)(x)).shape == (2, 1000)
        try:
            torchvision.ops.nms(torch.rand(3, 4), torch.rand(3), 0.5)
        except RuntimeError as error:  # the compiled ops stay unavailable, and say so
            assert torchvision.extension._has_ops() or "C++ ops" in str(error), error
        print("ok")
    """)
    assert result.returncode == 0 and result.stdout.strip() == "ok", result.stderr[-2000:]


def test_it_defines_nothing_when_the_compiled_ops_load_and_only_nms_qnms_otherwise():
    result = run("""
        import torch
        from dynaguide import torchvision_compat as tc
        loads = tc.compiled_ops_load()
        tc.ensure_torchvision_importable()
        defined = [] if tc._library is None else sorted(tc.SCHEMAS)
        print(loads, defined)
    """)
    assert result.returncode == 0, result.stderr[-2000:]
    loads, defined = result.stdout.strip().split(" ", 1)
    assert defined == ("[]" if loads == "True" else "['nms', 'qnms']")


def test_without_the_shim_this_torchvision_fails_exactly_as_described():
    if torchvision_compat.compiled_ops_load():
        pytest.skip("this torchvision's compiled ops load: nothing to work around")
    result = run("import torchvision")
    assert result.returncode != 0 and "operator torchvision::nms does not exist" in result.stderr
