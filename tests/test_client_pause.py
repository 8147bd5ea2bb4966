"""A paused client (SIGSTOP ... SIGCONT) stops the robot before it sends anything else.

A robot resumes its old set-points on any packet, so after a pause longer than the
keep-alive period the first bytes out of the resumed client must be VEL 0, RVEL 0, never a
keep-alive PULSE (issue 15). Real subprocess, real signals, the robot side's bytes.
"""

from __future__ import annotations

import os
import signal
import textwrap
import time

from testkit import PtyRobot, python, wait_for

from p3dx.protocol import Command, Identity, decode_command, encode_identity

_CLIENT = textwrap.dedent("""
    import sys, time
    from p3dx.client import ArcosClient, ConnectSettings
    from p3dx.protocol import Command, encode_command
    from p3dx.transport import open_transport
    c = ArcosClient(open_transport(sys.argv[1]), link_timeout_s=5.0)
    c.connect(ConnectSettings(fallback_bauds=()))
    c.send_raw(encode_command(Command.VEL, 200), encode_command(Command.RVEL, 5))
    print("driving", flush=True)
    time.sleep(60)  # holds the set-points: only keep-alives from here on
""")


def _stopped(pid: int) -> bool:
    """The process is stopped (state T in /proc/PID/stat): it can write nothing more."""
    with open(f"/proc/{pid}/stat") as f:
        return f.read().rsplit(")", 1)[1].split()[0] in ("T", "t")


def test_first_packet_after_a_long_pause_is_the_stop() -> None:
    robot = PtyRobot(encode_identity(Identity("r", "Pioneer", "p3dx-sh")))
    proc = python(_CLIENT, robot.path)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "driving"
        for _ in range(3):
            time.sleep(0.7)  # at least one keep-alive PULSE between pauses
            os.kill(proc.pid, signal.SIGSTOP)
            assert wait_for(lambda: _stopped(proc.pid)), "SIGSTOP did not stop the client"
            assert robot.settle(), "the robot did not read what was written before the stop"
            n = robot.count()
            time.sleep(1.0)  # paused for 1.2 s > keepalive_s (0.5 s), SIPs pile up
            assert robot.count() == n, "a stopped process wrote"
            os.kill(proc.pid, signal.SIGCONT)
            end = time.monotonic() + 3.0
            while len(robot.since(n)) < 2 and time.monotonic() < end:
                time.sleep(0.01)
            first = [decode_command(p) for p in robot.since(n)[:2]]
            assert [(c.command, c.value) for c in first] == [(Command.VEL, 0), (Command.RVEL, 0)]
        pulses = [p for p in robot.received if p[3] == Command.PULSE and len(p) == 6]
        assert pulses, "the idle client kept the link alive with PULSE between pauses"
    finally:
        proc.kill()
        proc.wait()
        robot.close()
