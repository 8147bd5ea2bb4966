"""Issue 8 behaviour not covered elsewhere: an unanswered HOSTBAUD over a *paced* real-time
pty, the rate in use in ``p3dx info`` (switched, reverted, back at the start rate after a
session, and a session a crashed client left open at 115200), and ``baud_in_use`` in
``p3dx track``'s summary.json (switched, off, reverted).

Already covered (not repeated here): the HOSTBAUD switch and the start rate after CLOSE on
the raw wire (tests/test_emulator_wire.py, tests/test_emulator_baud.py), ``p3dx.connect``
after a switched session, to a robot left open at 38400 and an ignored HOSTBAUD in lockstep
(tests/test_client_emulator.py), ``p3dx info`` at 38400 after a switch
(tests/test_client_info.py). Wire times are figures of bench/line.py, not asserted.
"""

from __future__ import annotations

import json
import os
import re
import termios
import threading
import tty
from functools import partial
from pathlib import Path

import pytest
from testkit import wait_for as _poll

from p3dx.client import ArcosClient, ConnectSettings
from p3dx.emulator.faults import FaultPlan
from p3dx.emulator.serve import EmulatorHandle, serve_pty
from p3dx.emulator.server import Emulator
from p3dx.protocol import BAUD_TO_CODE, Command, Deframer, decode_command, encode_command
from p3dx.robot import Robot
from p3dx.transport import TimedTransport, open_transport
from tools.cli import main

pytestmark = pytest.mark.e2e


def test_unanswered_switch_reverts_in_budget_and_session_goes_on_paced() -> None:
    """Real time, pacing on: HOSTBAUD 115200 is ignored; the client reverts after its
    900 ms budget and the session carries on at 9600 (commands in, SIPs out)."""
    rx: list[tuple[float, bytes]] = []
    lock = threading.Lock()

    def tap(direction: str, t: float, data: bytes) -> None:
        if direction == "rx":
            with lock:
                rx.append((t, data))

    emu = Emulator(faults=FaultPlan.parse("ignore_hostbaud"))
    with serve_pty(emu, clock="real") as h:  # real time: paced by default
        h.add_tap(tap)
        line = TimedTransport(open_transport(h.url, baud=9600))
        client = ArcosClient(line)
        with Robot(client) as robot:
            client.connect(ConnectSettings(baud=9600, switch_baud=115200))
            # the switch went out, the local rate changed, and came back to 9600
            t_host = next(t for t, d in line.writes if d[3] == Command.HOSTBAUD)
            assert [b for _, b in line.rates] == [115200, 9600]
            t_there, t_back = (t for t, _ in line.rates)
            assert t_host < t_there < t_back
            # the full budget was given (10 + 10 ms, then 900 ms of PULSEs), and not a second
            # one; the slack is for a busy machine (the exact figure: bench/line.py)
            assert 0.9 <= t_back - t_host < 1.8, t_back - t_host
            pulses = [d for t, d in line.writes if t_there < t < t_back]
            # at the new rate: PULSE after PULSE (one per 100 ms wait), nothing else
            assert len(pulses) >= 3
            assert all(decode_command(p).command == Command.PULSE for p in pulses)
            assert robot.baud == 9600 and emu.baud == 9600
            assert robot.stats.baud_reverts == 1 and robot.stats.baud_switches == 0
            assert emu.counters.hostbaud_ignored == 1
            lost = emu.counters.baud_mismatch_bytes
            assert lost > 0  # the PULSEs at 115200 really were garbage to the robot

            robot.enable_motors()
            sips0 = robot.stats.sips
            seqs = []
            for _ in range(10):
                seqs.append(robot.wait_sip(1.0).sip_seq)
                robot.set_velocity(0.2, 0.0)
            robot.stop()
            robot.wait_sip(1.0)
            assert seqs == sorted(set(seqs)) and robot.stats.sips - sips0 >= 10
            assert emu.counters.baud_mismatch_bytes == lost  # one rate on both ends again
            assert emu.true_pose[0] > 0.05  # the VELs moved the robot
    with lock:
        after = b"".join(d for t, d in rx if t > t_back)
    cmds = [decode_command(p) for p in Deframer().feed(after)]
    assert sum(1 for c in cmds if c.command == Command.VEL and c.value == 200) >= 9
    assert any(c.command == Command.ENABLE for c in cmds)


def _info(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    code = main(["info", *argv, "--sips", "1"])
    return code, capsys.readouterr().out


def _port_baud(out: str) -> int:
    m = re.search(r"^port +\S+ at (\d+) baud$", out, re.M)
    assert m, out
    return int(m.group(1))


def _leave_open_at(h: EmulatorHandle, baud: int) -> None:
    """A raw client opens a session, switches the line to ``baud`` and dies (no CLOSE)."""
    fd = os.open(h.url, os.O_RDWR | os.O_NOCTTY)
    try:
        tty.setraw(fd)
        os.write(fd, b"".join(encode_command(c) for c in (0, 1, 2, Command.OPEN)))
        assert _wait_for(lambda: h.emulator.is_open)
        os.write(fd, encode_command(Command.HOSTBAUD, BAUD_TO_CODE[baud]))
        assert _wait_for(lambda: h.emulator.baud == baud)
        attrs = termios.tcgetattr(fd)
        attrs[4] = attrs[5] = getattr(termios, f"B{baud}")
        termios.tcsetattr(fd, termios.TCSANOW, attrs)
    finally:
        os.close(fd)


_wait_for = partial(_poll, timeout_s=5.0)  # this file's patience, in s


def test_info_reports_rate_in_use_after_switched_and_crashed_sessions(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """Each ``p3dx info`` starts at 9600: after a switched session the line is back there
    (issue 14); a session a crashed client left open at 115200 is found by the scan."""
    with serve_pty(Emulator(), clock="lockstep") as h:
        code, out = _info(["--port", h.url, "--switch-baud", "38400"], capsys)
        assert code == 0 and _port_baud(out) == 38400
        assert "HostBaud 9600 (code 0), AutoBaud 2" in out
        # the session ended: back at the start rate (once the emulator has read the CLOSE)
        assert _wait_for(lambda: h.emulator.baud == 9600)
        code, out = _info(["--port", h.url, "--switch-baud", "off"], capsys)
        assert code == 0 and _port_baud(out) == 9600
        assert "HostBaud 9600 (code 0)" in out
        _leave_open_at(h, 115200)
        # 9600 and 38400 get nothing from the open session; CLOSE at 115200 ends it and
        # the SYNC0 there is answered there (autobaud)
        code, out = _info(["--port", h.url, "--switch-baud", "off"], capsys)
        assert code == 0 and _port_baud(out) == 115200
        assert "HostBaud 115200 (code 4)" in out
        assert h.emulator.counters.sessions == 4
        assert _wait_for(lambda: h.emulator.baud == 9600)


def test_info_reports_old_rate_after_unanswered_switch(
    capsys: pytest.CaptureFixture[str],
) -> None:
    with serve_pty(Emulator(faults=FaultPlan(ignore_hostbaud=True)), clock="lockstep") as h:
        code, out = _info(["--port", h.url, "--switch-baud", "115200"], capsys)
        assert code == 0 and _port_baud(out) == 9600
        assert h.emulator.counters.hostbaud_ignored == 1


def _track(tmp_path: Path, name: str, *extra: str) -> dict[str, object]:
    out = tmp_path / name
    code = main(["track", "--lockstep", "--trajectory", "line", "--duration", "1",
                 "--out", str(out), *extra])  # fmt: skip
    assert code == 0, name
    summary: dict[str, object] = json.loads((out / "summary.json").read_text())
    return summary


def test_track_summary_records_rate_in_use(tmp_path: Path) -> None:
    s = _track(tmp_path, "fast", "--switch-baud", "115200")
    assert s["baud_in_use"] == 115200
    link = s["settings"]["link"]  # type: ignore[index]
    assert (link["baud"], link["switch_baud"]) == (9600, 115200)
    assert link["emulator"]["pace"] is False  # lockstep: pacing off by default

    s = _track(tmp_path, "off", "--switch-baud", "off", "--pace")
    assert s["baud_in_use"] == 9600
    assert s["settings"]["link"]["emulator"]["pace"] is True  # type: ignore[index]

    s = _track(tmp_path, "reverted", "--switch-baud", "115200", "--faults", "ignore_hostbaud")
    assert s["baud_in_use"] == 9600
    assert s["robot_stats"]["baud_reverts"] == 1  # type: ignore[index]
    assert "1 baud switches reverted" in s["faults_seen"]  # type: ignore[operator]


@pytest.mark.parametrize("flag", ["--pace", "--no-pace"])
def test_pace_is_for_the_builtin_emulator_only(
    flag: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["track", "--port", "/dev/null", flag]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--pace/--no-pace" in err and "built-in" in err
