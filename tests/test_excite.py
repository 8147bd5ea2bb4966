"""``p3dx excite``: the schedule, the box guard, and end-to-end lockstep runs through a pty,
checked from the wire capture (positions, commanded and measured speeds)."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from p3dx.emulator.model import RobotModel
from p3dx.params import params_for
from p3dx.protocol import Command, MotorSIP, decode_command, decode_packet
from p3dx.recording import read_capture
from p3dx.robot import Odometry
from tools.cli import main
from tools.excite import SLOPE, BoxGuard, Excitation, ExciteSettings, _StatePort, plan

# ------------------------------------------------------------------ the schedule


@settings(max_examples=15, deadline=None)
@given(st.floats(20, 200), st.floats(0.05, 1.0), st.floats(0.1, 2.0), st.integers(0, 10**6))
def test_schedule_stays_within_amplitudes_and_slopes(duration: float, u_amp: float,
                                                     w_amp: float, seed: int) -> None:
    exc = Excitation(duration, u_amp, w_amp, 0.3, math.radians(100), seed)
    t = np.arange(-1.0, duration + 1.0, 0.02)
    cmds = np.array([exc.at(float(x)) for x in t])
    assert np.all(np.abs(cmds[:, 0]) <= u_amp + 1e-12)
    assert np.all(np.abs(cmds[:, 1]) <= w_amp + 1e-12)
    assert exc.at(-0.5) == (0.0, 0.0) and exc.at(duration + 0.5) == (0.0, 0.0)
    # Ramps and chirps never ask for more than SLOPE of the acceleration limits.
    smooth = np.array([exc.phase_at(float(x)) in ("u ramps", "w ramps", "u chirp", "w chirp",
                                                  "combined chirps") for x in t[:-1]])
    same = np.array([exc.phase_at(float(a)) == exc.phase_at(float(b))
                     for a, b in itertools.pairwise(t)])
    rate = np.abs(np.diff(cmds, axis=0)) / 0.02
    sel = smooth & same
    assert np.all(rate[sel, 0] <= SLOPE * 0.3 * 1.01 + 1e-9)
    assert np.all(rate[sel, 1] <= SLOPE * math.radians(100) * 1.01 + 1e-9)


def test_schedule_excites_each_equation_and_their_coupling() -> None:
    exc = Excitation(60.0, 0.25, 0.7, 0.3, math.radians(100), 0)
    ph = exc.phases()
    assert list(ph) == ["u steps", "u ramps", "w steps", "w ramps", "u chirp", "w chirp",
                        "combined steps", "combined chirps"]

    def sample(name: str) -> np.ndarray:
        a, b = ph[name]
        return np.array([exc.at(float(t)) for t in np.arange(a, b, 0.1)])

    for name in ("u steps", "u ramps", "u chirp"):
        s = sample(name)
        assert np.all(s[:, 1] == 0) and np.std(s[:, 0]) > 0.05
    for name in ("w steps", "w ramps", "w chirp"):
        s = sample(name)
        assert np.all(s[:, 0] == 0) and np.std(s[:, 1]) > 0.1
    both = np.vstack([sample("combined steps"), sample("combined chirps")])
    uw = both[:, 0] * both[:, 1]
    # u·w must vary on its own, not just as a multiple of u or of w (θ3, θ5).
    basis = np.column_stack((both, np.ones(len(both))))
    resid = uw - basis @ np.linalg.lstsq(basis, uw, rcond=None)[0]
    assert np.std(resid) > 0.01
    with pytest.raises(ValueError):
        Excitation(0.0, 0.2, 0.5)


# ------------------------------------------------------------------ the guard on a model


class _ModelRobot:
    """RobotModel as a robot for the law: exact state, commands applied each cycle."""

    def __init__(self, dynamics: str, heading: float) -> None:
        self.model = RobotModel(dynamics, pose=(0.0, 0.0, heading))
        self.cmd = (0.0, 0.0)

    def state(self) -> object:
        m = self.model
        return type("S", (), {"x_m": m.x_m, "y_m": m.y_m, "theta_rad": m.theta_rad,
                              "v_m_s": m.u_m_s, "omega_rad_s": m.w_rad_s})()


@settings(max_examples=12, deadline=None)
@given(st.sampled_from(["laser", "no-laser", "laut", "ideal"]), st.floats(1.0, 3.0),
       st.floats(0.1, 0.5), st.floats(0.3, 1.2), st.floats(-math.pi, math.pi),
       st.integers(0, 1000))
def test_guard_keeps_the_model_inside_the_box(dynamics: str, side: float, v_max: float,
                                              w_max: float, heading: float, seed: int) -> None:
    robot = _ModelRobot(dynamics, heading)
    port = _StatePort(robot)
    s = ExciteSettings(v_max=v_max, w_max=w_max, box_m=side, duration_s=60.0, seed=seed)
    law = plan(s, decel=0.3, accel=0.3, rot_accel=math.radians(100), port=port)
    worst = 0.0
    for k in range(600):
        port.latest = robot.state()  # type: ignore[assignment]
        law.at(k * 0.1)
        m = robot.model
        out = law.evaluate((m.x_m, m.y_m, m.theta_rad), (0.0, 0.0, 0.0, 0.0))
        assert abs(out.u_ref) <= v_max + 1e-12 and abs(out.omega_ref) <= w_max + 1e-12
        m.command_velocity(out.u_ref)
        m.command_rotation(out.omega_ref)
        m.step(0.1)
        c, sn = math.cos(heading), math.sin(heading)
        lx, ly = c * m.x_m + sn * m.y_m, -sn * m.x_m + c * m.y_m
        worst = max(worst, abs(lx), abs(ly))
    assert worst <= side / 2


def test_guard_turns_back_before_the_edge() -> None:
    guard = BoxGuard(2.0, 0.3, 0.15, 0.5)
    state = type("S", (), {"x_m": 0.0, "y_m": 0.0, "theta_rad": 0.0, "v_m_s": 0.0,
                           "omega_rad_s": 0.0})()
    assert guard.command(state, (0.2, 0.0)) == (0.2, 0.0)  # sets the start pose
    near = type("S", (), {"x_m": 0.7, "y_m": 0.0, "theta_rad": 0.0, "v_m_s": 0.25,
                          "omega_rad_s": 0.0})()
    u, _ = guard.command(near, (0.25, 0.0))
    assert guard.mode == "return" and u <= 0.0
    with pytest.raises(ValueError):
        BoxGuard(0.1, 0.3, 0.1, 0.5)


# ------------------------------------------------------------------ end to end (pty)


def _capture_checks(run: Path) -> dict[str, float]:
    """Decode the capture independently: commanded VEL/RVEL, SIP speeds and positions."""
    cap = read_capture(run / "capture.jsonl")
    p = params_for("p3dx-sh")
    odo = Odometry(p)
    vel, rvel, pos, speeds = [], [], [], []
    for rec in cap.records:
        if rec.direction == "tx":
            c = decode_command(rec.raw)
            if c.command == Command.VEL:
                vel.append(c.value)
            elif c.command == Command.RVEL:
                rvel.append(c.value)
        else:
            try:
                pkt = decode_packet(rec.raw)
            except ValueError:
                continue
            if isinstance(pkt, MotorSIP):
                pos.append(odo.update(pkt.xpos_raw, pkt.ypos_raw, pkt.thpos_raw))
                v, _ = p.wheels_to_unicycle(pkt.left_vel_mm_s, pkt.right_vel_mm_s)
                assert pkt.rotvel_decideg_s is not None
                speeds.append((v, p.rotvel_rad_s(pkt.rotvel_decideg_s)))
    xy = np.array(pos)
    x0, y0, th0 = xy[0]
    c, s = math.cos(th0), math.sin(th0)
    lx = c * (xy[:, 0] - x0) + s * (xy[:, 1] - y0)
    ly = -s * (xy[:, 0] - x0) + c * (xy[:, 1] - y0)
    sp = np.abs(np.array(speeds))
    return {"vel": max(abs(v) for v in vel), "rvel": max(abs(v) for v in rvel),
            "box": float(max(np.max(np.abs(lx)), np.max(np.abs(ly)))),
            "u": float(sp[:, 0].max()), "w": float(sp[:, 1].max()), "sips": len(pos)}


@pytest.mark.e2e
@pytest.mark.parametrize("dynamics", ["laser", "no-laser", "ideal"])
def test_excite_never_leaves_its_square_nor_exceeds_its_limits(
    tmp_path: Path, dynamics: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "run"
    code = main(["excite", "--lockstep", "--dynamics", dynamics, "--duration", "40",
                 "--box", "1.5", "--v-max", "0.25", "--w-max", "0.7", "--out", str(out)])
    assert code == 0, capsys.readouterr().err
    assert {"log.csv", "capture.jsonl", "summary.json"} <= {p.name for p in out.iterdir()}
    got = _capture_checks(out)
    assert got["sips"] > 390
    assert got["vel"] <= 250 and got["rvel"] <= math.degrees(0.7)
    assert got["u"] <= 0.25 and got["w"] <= 0.7
    assert got["box"] <= 0.75
    assert got["box"] > 0.2 and got["vel"] > 150  # it did move


@pytest.mark.e2e
def test_excite_stops_first_on_estop(tmp_path: Path,
                                     capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "run"
    code = main(["excite", "--lockstep", "--duration", "30", "--faults", "estop=6",
                 "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 1 and "e-stop" in err
    cap = read_capture(out / "capture.jsonl")
    tx = [decode_command(r.raw) for r in cap.records if r.direction == "tx"]
    motion = [c for c in tx if c.command in (Command.VEL, Command.RVEL)]
    assert any(c.value for c in motion)  # it was moving before the e-stop
    assert [(c.name, c.value) for c in motion[-2:]] == [("VEL", 0), ("RVEL", 0)]
    assert tx[-1].name == "CLOSE"


@pytest.mark.e2e
def test_excite_reports_a_lost_link(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["excite", "--lockstep", "--duration", "30", "--faults", "disconnect=5",
                 "--out", str(tmp_path / "run")])
    assert code == 1 and "link lost" in capsys.readouterr().err


@pytest.mark.parametrize("argv", [
    ["--box", "0.2"], ["--v-max", "-1"], ["--w-max", "zero"], ["--duration", "1"],
    ["--port", "/dev/null", "--dynamics", "laut"], ["--dynamics", "no-such-preset"],
])
def test_excite_usage_errors_are_one_line(argv: list[str], tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["excite", *argv, "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error" in err
