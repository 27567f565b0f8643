"""Every ``bash`` and ``python`` block of docs/lerobot.md runs, in order, offline, as the page promises.

The page's working directory is a temporary one holding ``data/points`` (a LeRobotDataset made
with ``LeRobotDataset.create``) and ``outputs/policy`` (a small DiffusionPolicy saved as
lerobot-train saves it). ``bash`` lines are ``dynaguide`` commands, run through the CLI's ``main``
(exit status 0 required); ``python`` blocks share one namespace, as a reader's session would.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

pytest.importorskip("lerobot")
from dynaguide.torchvision_compat import ensure_torchvision_importable

if not ensure_torchvision_importable():
    pytest.skip("LeRobot needs torchvision", allow_module_level=True)

import lerobot_fixtures as fx

from dynaguide.cli import main

DOC = Path(__file__).resolve().parents[1] / "docs" / "lerobot.md"
BLOCK = re.compile(r"^```(bash|python)\n(.*?)^```", re.S | re.M)


def blocks() -> list[tuple[str, str]]:
    return [(m.group(1), m.group(2)) for m in BLOCK.finditer(DOC.read_text(encoding="utf-8"))]


def test_the_page_has_the_whole_journey():
    text = "\n".join(code for _, code in blocks())
    for step in (
        "build_encoder(",
        "dynaguide train-dynamics",
        "EncodedDynamics.from_pretrained",
        "goals/",
        "steering.steer(",
        "preprocessor=preprocess",
        "dynaguide lerobot-eval",
    ):
        assert step in text, step
    assert "handle.observe(" not in text  # the processor hook makes it unnecessary


def test_every_command_and_snippet_of_the_page_runs(tmp_path, monkeypatch, capsys):
    fx.create_dataset(tmp_path / "data" / "points", "image", count=8)
    fx.make_policy(tmp_path / "data" / "points", tmp_path / "outputs" / "policy")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "lerobot_doc"}
    for number, (language, code) in enumerate(blocks()):
        if language == "python":
            exec(compile(code, f"{DOC.name} block {number}", "exec"), namespace)
            continue
        for line in code.replace("\\\n", " ").splitlines():
            if not line.strip() or line.lstrip().startswith("#"):
                continue
            argv = shlex.split(line)
            assert argv[0] == "dynaguide", line
            assert main(argv[1:]) == 0, (line, capsys.readouterr().err)
    assert (tmp_path / "dynamics" / "README.md").is_file() and (tmp_path / "eval" / "eval_info.json").is_file()
    assert namespace["handle"].chunks_sampled == 2
