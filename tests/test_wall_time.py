import json

import pytest

from dynaguide.experiments.playtable import wall_time
from dynaguide.host import host


def test_each_invocation_is_appended_with_its_phases_and_cells_and_an_interrupt_is_kept(tmp_path):
    cells = [0]
    with wall_time.recorded(tmp_path, "first", lambda: cells[0], workers=2) as phase:
        with phase("validation"):
            cells[0] += 2
        with phase("evaluation"):
            cells[0] += 3
    with pytest.raises(KeyboardInterrupt):
        with wall_time.recorded(tmp_path, "second", lambda: cells[0]) as phase, phase("evaluation"):
            cells[0] += 1
            raise KeyboardInterrupt
    first, second = json.loads((tmp_path / "wall_time.json").read_text())
    assert (first["command"], first["workers"], first["cells_written"], first["interrupted"]) == ("first", 2, 5, False)
    assert set(first["seconds"]) == {"validation", "evaluation"}
    assert (second["cells_written"], second["interrupted"]) == (1, True)
    # each names its host: the CPU and the instructions torch runs on change wall times and trained weights
    assert first["host"] == host() and first["host"]["cpu"] and first["host"]["torch_cpu_capability"]
    line = wall_time.total_line(tmp_path)
    assert "over 2 invocations" in line and "6 cells written" in line and "validation" in line


def test_no_record_no_line(tmp_path):
    assert wall_time.total_line(tmp_path) is None
