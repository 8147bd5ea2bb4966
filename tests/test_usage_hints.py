"""A bad value's one error line still says what would be accepted, within 80 columns."""

from __future__ import annotations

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
