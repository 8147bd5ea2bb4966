"""The same short drive on the emulator and, with ``--port URL``, on a real robot.

pyserial's habit: one scenario, run on a virtual port by default and on hardware when a
port is given (``python -m pytest tests/test_hardware.py --port /dev/ttyUSB0``). On a
robot it drives 0.1 m/s straight for one second: give it a metre of free floor.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import pytest

import p3dx
from p3dx.emulator import serve_pty


@pytest.fixture(params=["emulator", "hardware"])
def robot_url(request: pytest.FixtureRequest) -> Iterator[str]:
    if request.param == "hardware":
        port = request.config.getoption("--port")
        if not port:
            pytest.skip("no --port given: hardware run skipped")
        yield str(port)
        return
    with serve_pty(clock="real") as handle:
        yield handle.url


@pytest.mark.e2e
def test_connect_enable_drive_stop_close(robot_url: str) -> None:
    with p3dx.connect(robot_url) as robot:
        assert robot.identity is not None and robot.identity.robot_class == "Pioneer"
        assert robot.max_v_m_s > 0.1
        state = robot.enable_motors()
        assert state.motors_enabled and not state.estop
        start = robot.wait_sip(1.0)
        for _ in range(10):  # one second at 10 Hz, a command per SIP as the loop does
            robot.set_velocity(0.1, 0.0)
            state = robot.wait_sip(1.0)
        assert state.v_m_s > 0.05
        assert 0.03 < math.hypot(state.x_m - start.x_m, state.y_m - start.y_m) < 0.2
        robot.stop()
        for _ in range(30):  # 300 mm/s^2 deceleration: stopped well within 3 s
            state = robot.wait_sip(1.0)
            if state.v_m_s == 0.0:
                break
        assert state.v_m_s == 0.0
    assert robot.closed
