"""A bad value's one error line still says what would be accepted, within 80 columns."""

from __future__ import annotations

from pathlib import Path

import pytest
from testkit import one_line, run_p3dx


@pytest.mark.parametrize("command", ["track", "info", "teleop", "excite"])
def test_a_bad_baud_lists_every_rate(command: str) -> None:
    done = run_p3dx(command, "--baud", "12345")
    assert done.returncode == 2
    line = one_line(done)
    assert (
        line == f"p3dx {command}: error: --baud: got 12345; use 9600, 19200, 38400, 57600 or 115200"
    )
    assert len(line) <= 80


def test_replaying_some_other_file_says_it_is_not_a_capture(tmp_path: Path) -> None:
    other = tmp_path / "log.csv"
    other.write_text("t_s,x_m\n0.0,0.0\n")
    done = run_p3dx("replay", str(other), "--against-emulator", "--out", str(tmp_path))
    assert done.returncode == 1
    line = one_line(done)
    assert (
        line
        == f"p3dx replay: error: {other}:1: not a p3dx capture.jsonl (its first line is not JSON)"
    )
