"""A lockstep run's bytes do not depend on how the machine schedules the client.

Any PULSE ends a lockstep emulator's cycle, so a PULSE timed by the wall clock (the
keep-alive after 0.5 s of silence) or a stop sent because the reader woke late (it looks
like a SIGSTOP pause) would shift the run by a cycle whenever the process is starved for
half a second. With ``lockstep=True`` the client sends nothing by the wall clock. Here one
session is starved on purpose: the reader thread is held up 0.7 s by a slow tap at chosen
packets (the SYNC echoes, OPEN/CONFIG, the baud switch, the motor-enable wait, a motion
primitive and the control loop), and
the main thread sleeps 0.7 s between steps and between cycles; its capture is byte for byte
and time stamp for time stamp the one of an unstarved session (with ``lockstep=False`` the
starved run loses two cycles to keep-alives and pause stops).

Left by design (DESIGN §5): the emulator ends a cycle by itself after ``lockstep_timeout_s``
(1 s) without an answer, for clients that never answer; a longer starvation still moves
it on. This test sets it beyond its starvation.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import pytest

import p3dx
from controller.laws import FuzzyTracker
from controller.loop import ControlLoop, CycleRow, ExitReason
from controller.trajectories import FigureEight
from p3dx.client import ArcosClient, ClientStats, ConnectSettings
from p3dx.emulator.serve import serve_pty
from p3dx.emulator.server import Emulator
from p3dx.errors import P3dxError
from p3dx.protocol import SIP_TYPES, Command
from p3dx.recording import CaptureWriter, read_capture
from p3dx.robot import Robot
from p3dx.transport import open_transport

pytestmark = pytest.mark.e2e

#: Longer than the keep-alive (0.5 s) and the reader's pause limit; well inside the link
#: timeout and the loop's stale limit given below (a starved run is slow, not lost).
STARVE_S = 0.7
#: Packets received (1 = the first) at which the reader is held up: the SYNC0 and SYNC1
#: echoes, and SIPs: OPEN/CONFIG, the baud switch, the motor-enable wait, a primitive's
#: wait, the control loop.
SLOW_PACKETS = frozenset({1, 2})
SLOW_SIPS = frozenset({1, 2, 4, 9, 30})
#: Control cycles after which the main thread sleeps.
SLOW_CYCLES = frozenset({5, 12})


def _session(path: Path, *, starve: bool) -> tuple[ClientStats, int]:
    """Connect, enable, a primitive, 3 s of the fuzzy law on the eight, stop, close;
    returns the client's counters and how many times a thread was starved."""
    packets = sips = 0
    starved = 0

    def slow_tap(direction: str, t_s: float, raw: bytes, packet: object | None) -> None:
        nonlocal packets, sips, starved
        if direction != "rx":
            return
        packets += 1
        is_sip = len(raw) > 3 and raw[3] in SIP_TYPES
        sips += is_sip
        if starve and (packets in SLOW_PACKETS or (is_sip and sips in SLOW_SIPS)):
            starved += 1
            time.sleep(STARVE_S)

    def nap() -> None:
        nonlocal starved
        if starve:
            starved += 1
            time.sleep(STARVE_S)

    def on_cycle(row: CycleRow) -> None:
        if round(row.t_s / 0.1) in SLOW_CYCLES:
            nap()

    # The emulator's own lockstep timeout (1 s by default) and the link timeout are the
    # wall-time limits left, for a client that is gone: set beyond the starvation here.
    with serve_pty(Emulator(), clock="lockstep", lockstep_timeout_s=60.0) as h:
        # p3dx.connect's steps, with the slow tap in place from the first byte on
        client = ArcosClient(open_transport(h.url, baud=9600), clock=h.sim_time,
                             link_timeout_s=30.0, lockstep=True)  # fmt: skip
        robot = Robot(client, command_timeout_s=None)
        writer = CaptureWriter(path, settings={"url": h.url})
        client.add_tap(writer)
        client.add_tap(slow_tap)
        with writer, robot:
            client.connect(ConnectSettings(baud=9600, switch_baud=38400))
            assert client.lockstep  # honoured: SYNC2 named the p3dx emulator
            robot.enable_motors()
            nap()  # the enabling SIP waits for its answer meanwhile
            robot.move(0.2)
            nap()  # the SIP that ended the move waits
            loop = ControlLoop(robot, FuzzyTracker(), FigureEight(), duration_s=3.0,
                               stale_s=30.0, max_sip_age_s=None, on_cycle=on_cycle)  # fmt: skip
            result = loop.run()
            assert result.exit is ExitReason.COMPLETED and result.cycles == 30
            robot.wait_sip(30.0)  # the SIP that answers the loop's stop, then close
    return robot.stats, starved


def test_a_starved_lockstep_session_gives_the_same_capture_as_an_unstarved_one(
    tmp_path: Path,
) -> None:
    quiet, starved = tmp_path / "quiet.jsonl", tmp_path / "starved.jsonl"
    stats_quiet, _ = _session(quiet, starve=False)
    stats_starved, naps = _session(starved, starve=True)
    assert naps == len(SLOW_PACKETS) + len(SLOW_SIPS) + 2 + len(SLOW_CYCLES)  # all happened
    a = [(r.t_s, r.direction, r.raw) for r in read_capture(quiet).records]
    b = [(r.t_s, r.direction, r.raw) for r in read_capture(starved).records]
    assert a == b
    assert stats_quiet.keepalives == stats_starved.keepalives == 0
    assert stats_starved.baud_switches == 1 and stats_starved.baud_reverts == 0
    assert stats_starved.sips == stats_quiet.sips > 40


def test_lockstep_is_not_honoured_by_a_robot_that_is_not_the_emulator() -> None:
    """Safety first: a robot keeps its keep-alive and the stop after a pause."""
    with (
        serve_pty(Emulator(name="Pioneer-P3DX"), clock="lockstep") as h,
        p3dx.connect(h.url, clock=h.sim_time, lockstep=True, switch_baud=None) as robot,
    ):
        assert not robot.client.lockstep
        robot.client.send(Command.PULSE)


@pytest.mark.parametrize("lockstep", [False, True])
def test_lockstep_connect_to_a_silent_port_still_tries_every_rate(lockstep: bool) -> None:
    """The long lockstep waits for a SYNC echo apply only once the port has answered (or
    bytes are on their way): a silent port gives the same verdict, every rate tried,
    with lockstep as without (a robot left at 19200 or 57600 is still found)."""
    master, slave = os.openpty()
    try:
        with pytest.raises(P3dxError) as err:
            p3dx.connect(os.ttyname(slave), lockstep=lockstep, step_timeout_s=0.05)
        assert "tried 9600, 38400, 115200, 19200, 57600 baud" in str(err.value)
    finally:
        os.close(master)
        os.close(slave)
