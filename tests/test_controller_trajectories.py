"""Reference trajectories (paper section 4) and the CSV trajectory reader."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.trajectories import (
    FigureEight,
    FromFile,
    Line,
    Positioning,
    Ref,
    Trajectory,
    TrajectoryFileError,
    by_name,
)


def test_paper_defaults() -> None:
    for t in (0.0, 1.3, 17.0, 41.9):
        assert Positioning().at(t) == Ref(2.0, 3.0, 0.0, 0.0)
        assert Line().at(t) == pytest.approx((0.2 * t, 1.0, 0.2, 0.0))
        assert FigureEight().at(t) == pytest.approx(
            (
                math.sin(0.3 * t),
                math.cos(0.15 * t) - 1,
                0.3 * math.cos(0.3 * t),
                -0.15 * math.sin(0.15 * t),
            )
        )
    assert [c().default_duration for c in (Positioning, Line, FigureEight)] == [40.0, 30.0, 42.0]
    assert [c().name for c in (Positioning, Line, FigureEight)] == ["positioning", "line", "eight"]
    assert FigureEight().at(0.0)[:2] == (0.0, 0.0)  # starts where the robot starts


@pytest.mark.parametrize(
    "traj",
    [
        Positioning(1, -1),
        Line(0.5, -1, -0.1, 0.25),
        FigureEight(),
        FigureEight(2, 0.1, 0.5, 0.4, 1, 1),
    ],
    ids=repr,
)
def test_velocity_is_the_derivative_of_position(traj: Trajectory) -> None:
    h = 1e-5
    for t in np.linspace(0.0, 40.0, 57):
        p0, p1, mid = traj.at(t - h), traj.at(t + h), traj.at(t)
        assert (p1.x_d - p0.x_d) / (2 * h) == pytest.approx(mid.xdot_d, abs=1e-6)
        assert (p1.y_d - p0.y_d) / (2 * h) == pytest.approx(mid.ydot_d, abs=1e-6)


@settings(max_examples=40)
@given(
    ax=st.floats(-2, 2),
    wx=st.floats(-1, 1),
    ay=st.floats(-2, 2),
    wy=st.floats(-1, 1),
    duration=st.floats(0.0, 60.0),
)
def test_eight_peak_axis_speed_is_exact(
    ax: float, wx: float, ay: float, wy: float, duration: float
) -> None:
    traj = FigureEight(ax, wx, ay, wy)
    ts = np.linspace(0.0, duration, 4001)
    sampled = max(max(abs(r.xdot_d), abs(r.ydot_d)) for r in map(traj.at, ts))
    peak = traj.peak_axis_speed(duration)
    assert sampled <= peak + 1e-12
    assert peak == pytest.approx(sampled, abs=1e-4 * max(1.0, abs(ay * wy * wy) * duration))


def test_peak_axis_speeds_against_tvmax() -> None:
    assert Positioning().peak_axis_speed(40) == 0.0
    assert Line().peak_axis_speed(30) == 0.2
    assert FigureEight().peak_axis_speed(42) == pytest.approx(0.3)
    assert Line(vx=0.1, vy=-0.5).peak_axis_speed(1) == 0.5
    with pytest.raises(ValueError, match="duration"):
        Line().peak_axis_speed(-1)


def test_parameters_must_be_finite() -> None:
    with pytest.raises(ValueError, match="vx must be finite"):
        Line(vx=math.nan)
    with pytest.raises(ValueError, match="wy must be finite"):
        FigureEight(wy=math.inf)


# --- FromFile ---------------------------------------------------------------------------------
def write(tmp_path: Path, text: str, name: str = "traj.csv") -> Path:
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_file_with_velocities(tmp_path: Path) -> None:
    p = write(tmp_path, "# a comment\nt,x,y,xdot,ydot\n0,0,0,1,0\n1,1,0,1,2\n\n2,1,2,0,2  # end\n")
    traj = FromFile.load(p)
    assert traj.velocities_given and traj.name == "traj" and traj.default_duration == 2.0
    assert traj.at(0.5) == pytest.approx((0.5, 0.0, 1.0, 1.0))
    assert traj.at(1.5) == pytest.approx((1.0, 1.0, 0.5, 2.0))
    assert traj.at(-1.0) == (0.0, 0.0, 0.0, 0.0)
    assert traj.at(5.0) == (1.0, 2.0, 0.0, 0.0)  # at rest after the last sample
    assert traj.peak_axis_speed(0.5) == 2.0  # the bracketing sample counts
    assert traj.describe()["samples"] == 3


def test_file_velocities_by_finite_differences_match_the_eight(tmp_path: Path) -> None:
    eight = FigureEight()
    ts = np.arange(0.0, 42.05, 0.05)
    lines = [f"{t!r},{eight.at(t).x_d!r},{eight.at(t).y_d!r}" for t in map(float, ts)]
    traj = FromFile.load(write(tmp_path, "\n".join(lines) + "\n"))
    assert not traj.velocities_given
    for t in np.linspace(0.1, 41.9, 50):
        got, want = traj.at(t), eight.at(t)
        assert got[:2] == pytest.approx(want[:2], abs=1e-3)
        assert got[2:] == pytest.approx(want[2:], abs=2e-3)
    assert traj.peak_axis_speed(42.0) == pytest.approx(0.3, abs=1e-3)
    by = by_name(str(tmp_path / "traj.csv"))
    assert isinstance(by, FromFile)


def test_two_samples_and_uneven_spacing(tmp_path: Path) -> None:
    traj = FromFile.load(write(tmp_path, "0,0,0\n2,1,-1\n"))
    assert traj.at(1.0) == pytest.approx((0.5, -0.5, 0.5, -0.5))
    traj = FromFile.load(write(tmp_path, "0,0,0\n0.5,0.25,0\n2,4,0\n", "uneven.csv"))
    # x = t^2 sampled unevenly: second-order differences are exact for a quadratic
    assert traj.xdot == pytest.approx((0.0, 1.0, 4.0))


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("0,0,0\n1,abc,0\n", ":2: expected numbers"),
        ("0,0,0\n1,1\n", ":2: expected 3 (t,x,y) or 5"),
        ("0,0,0\n1,1,1,1,1\n", ":2: 5 columns where earlier lines have 3"),
        ("0,0,0\n1,1,1\n1,2,2\n", ":3: time 1.0 s does not increase"),
        ("0,0,0\n1,nan,0\n", ":2: values must be finite"),
        ("t,x,y\n0,0,0\n", "need at least 2 samples"),
        ("", "need at least 2 samples"),
        ("t,x,y\nt,x,y\n0,0,0\n1,1,1\n", ":2: expected numbers"),
    ],
)
def test_bad_files_name_the_line(tmp_path: Path, text: str, message: str) -> None:
    p = write(tmp_path, text)
    with pytest.raises(TrajectoryFileError) as info:
        FromFile.load(p)
    assert message in str(info.value)
    assert str(p) in str(info.value)
    assert "\n" not in str(info.value)


def test_missing_file_is_a_one_line_error(tmp_path: Path) -> None:
    with pytest.raises(TrajectoryFileError, match="cannot read trajectory file: No such file"):
        FromFile.load(tmp_path / "nope.csv")
    with pytest.raises(TrajectoryFileError, match="cannot read"):
        by_name(str(tmp_path / "nope.csv"))


def test_by_name() -> None:
    assert by_name("positioning") == Positioning()
    assert by_name("line") == Line()
    assert by_name("eight") == FigureEight()
    with pytest.raises(ValueError, match="unknown trajectory 'circle'"):
        by_name("circle")
