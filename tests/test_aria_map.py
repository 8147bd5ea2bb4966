"""A MobileSim user's map: ARIA's ``.map`` (``2D-Map`` header, LINES in mm) works as
``--map`` for the built-in emulator's sonar, as a p3dx map does."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path

import pytest
from testkit import one_line, p3dx_argv, run_p3dx

from p3dx.emulator.world import load_map, parse_map
from p3dx.errors import ConfigError

ARIA_MAP = """2D-Map
MinPos: -5000 -3000
MaxPos: 5000 3000
NumPoints: 2
LineMinPos: -5000 -3000
LineMaxPos: 5000 3000
NumLines: 3
Cairn: RobotHome 0 0 0 "" ICON "home"
LINES
-5000 -3000 5000 -3000
5000 -3000 5000 3000
0 0 0 0
DATA
1200 800
1300 800
"""


def test_its_lines_are_the_walls_in_metres(tmp_path: Path) -> None:
    path = tmp_path / "lab.map"
    path.write_text(ARIA_MAP.replace("\n", "\r\n"))  # as MobileSim's Windows tools save it
    world = load_map(path)
    assert world.walls == ((-5.0, -3.0, 5.0, -3.0), (5.0, -3.0, 5.0, 3.0))  # 0-length: none
    assert world.ray_m(4.0, 0.0, 0.0, 5.0) == pytest.approx(1.0)
    assert world.ray_m(0.0, 0.0, -math.pi / 2, 5.0) == pytest.approx(3.0)
    assert world.ray_m(0.0, 0.0, math.pi, 5.0) is None  # no line there, the points unused


def test_a_bad_lines_entry_names_the_file_and_line() -> None:
    with pytest.raises(ConfigError, match=r"map lab\.map line 3: LINES takes x0 y0 x1 y1 in mm"):
        parse_map("2D-Map\nLINES\n1 2 3\n", name="lab.map")
    with pytest.raises(ConfigError, match="no LINES section"):
        parse_map("2D-Map\nMinPos: 0 0\n", name="lab.map")


@pytest.mark.e2e
def test_track_and_emulate_take_it(tmp_path: Path) -> None:
    path = tmp_path / "lab.map"
    path.write_text(ARIA_MAP)
    done = run_p3dx("track", "--lockstep", "--map", str(path), "--pose", "0,0,0",
                    "--duration", "2", "--out", str(tmp_path / "r"))  # fmt: skip
    assert done.returncode == 0, done.stderr
    bad = tmp_path / "bad.map"
    bad.write_text("2D-Map\nLINES\n1 2 x 4\n")
    done = subprocess.run([*p3dx_argv(), "emulate", "--tcp", "127.0.0.1:0", "--map", "bad.map"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 2
    assert "map bad.map line 3: LINES takes x0 y0 x1 y1 in mm" in one_line(done)
