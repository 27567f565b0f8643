"""The `dynaguide` command: every sub-command is registered, and bad input ends in a message, not a traceback."""

from dynaguide.cli import build_parser, main


def test_every_command_is_registered():
    commands = set(build_parser()._subparsers._group_actions[0].choices)
    assert {
        "demo",
        "touchcubes-train",
        "touchcubes-eval",
        "touchcubes-export",
        "touchcubes-collect",
        "bench",
        "playtable-collect",
        "playtable-bench",
        "playtable-pictures",
        "playtable-goals",
        "train-encoder",
        "eval-report",
    } <= commands


def test_missing_models_give_a_one_line_error(tmp_path, capsys):
    assert main(["touchcubes-eval", "--root", str(tmp_path / "none"), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "error: No artifact at" in err and "Traceback" not in err


def test_no_command_prints_help(capsys):
    assert main([]) == 0
    assert "demo" in capsys.readouterr().out
