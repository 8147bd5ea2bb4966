"""RobotState fields in SI from the emulator's SIPs, and lockstep determinism of a session."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

import p3dx
from p3dx.emulator.faults import FaultPlan
from p3dx.emulator.serve import serve_pty
from p3dx.emulator.server import Emulator
from p3dx.errors import MotorsDisabledError
from p3dx.recording import read_capture


def test_state_fields_in_si() -> None:
    emu = Emulator(room=(4.0, 3.0), pose=(0.5, -0.25, math.pi / 2), battery_v=12.6)
    with serve_pty(emu, clock="lockstep") as h, p3dx.connect(h.url, clock=h.sim_time) as robot:
        st = robot.wait_sip(1.0)
        assert st.battery_v == pytest.approx(12.6)
        assert st.sonar_enabled and len(st.sonar_m) == 16
        ranges = [r for r in st.sonar_m if r is not None]
        assert ranges and all(0.0 < r < 3.0 for r in ranges)  # walls of a 4 x 3 m room
        assert not st.motors_enabled and not st.estop and not st.moving
        assert -math.pi < st.theta_rad <= math.pi
        h.emulator.set_battery(11.4)
        h.emulator.stall(True, False)
        robot.stop()
        robot.enable_motors()
        robot.set_velocity(0.2, 0.0)
        for _ in range(5):
            st = robot.wait_sip(1.0)
            robot.set_velocity(0.2, 0.0)
        assert st.battery_v == pytest.approx(11.4)
        assert st.stall_left and not st.stall_right
        assert st.t_s == pytest.approx(h.sim_time(), abs=0.11)


def test_no_echo_is_none_and_motors_off_message_names_causes() -> None:
    with serve_pty(Emulator(battery_v=11.0), clock="lockstep") as h:
        with p3dx.connect(h.url) as robot:
            st = robot.wait_sip(1.0)
            assert all(r is None for r in st.sonar_m)  # no room: every reading is 5000 mm
            robot.client.send(0)  # PULSE: end the cycle
            with pytest.raises(MotorsDisabledError) as err:
                robot.set_velocity(0.1, 0.0)
        msg = str(err.value)
        assert "MOTORS button" in msg and "11.0 V" in msg and "enable_motors()" in msg


def _run(path: Path) -> None:
    plan = FaultPlan(drop=0.1, corrupt=0.05, garbage=0.1, seed=3)
    with (
        serve_pty(Emulator(faults=plan), clock="lockstep") as h,
        p3dx.connect(h.url, clock=h.sim_time, capture=path) as robot,
    ):
        robot.enable_motors()
        for k in range(40):
            robot.wait_sip(1.0)
            robot.set_velocity(0.3, 0.5 if k < 20 else -0.5)
        # one cycle end per SIP in lockstep: wait for the SIP before stop()
        robot.wait_sip(1.0)
        robot.stop()


def test_lockstep_sessions_are_byte_identical(tmp_path: Path) -> None:
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    _run(a)
    _run(b)
    ra = [(r.t_s, r.direction, r.raw) for r in read_capture(a).records]
    rb = [(r.t_s, r.direction, r.raw) for r in read_capture(b).records]
    assert len(ra) > 100
    assert ra == rb
