"""A control loop paused between ``wait_sip`` and ``set_velocity`` sends nothing from that SIP.

SIGSTOP can land after the loop took its SIP and before it sent the command; after SIGCONT
the client's reader stops the robot (VEL 0, RVEL 0: the pause outlasted the keep-alive),
and the pre-pause command, computed from a SIP a second old, must not follow and set the
robot driving again (issue 18 point 3). Real subprocess, real pty, real signals: the law
stops its own process at a chosen cycle, so the pause falls exactly in that window, and
the robot end of the pty records every byte.
"""

from __future__ import annotations

import json
import os
import signal
import textwrap
import time
from pathlib import Path

from testkit import PtyRobot, python

from p3dx.emulator.server import Emulator
from p3dx.protocol import Command, Identity, decode_command, encode_config, encode_identity

#: VEL 123 mm/s: the only command the law gives, so any VEL 123 after the pause is its
_U_MM_S = 123

_CLIENT = textwrap.dedent("""
    import json, os, signal, sys
    import p3dx
    from controller.laws import TrackerOutput
    from controller.loop import ControlLoop

    class Still:
        default_duration = 30.0
        def at(self, t):
            return (0.0, 0.0, 0.0, 0.0)

    class PausingLaw:
        a = 0.15
        def __init__(self):
            self.n = 0
        def evaluate(self, pose, ref):
            self.n += 1
            if self.n == 6:  # between this cycle's wait_sip and its set_velocity
                print("pausing", flush=True)
                os.kill(os.getpid(), signal.SIGSTOP)
                print("resumed", flush=True)
            return TrackerOutput(0.123, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    with p3dx.connect(sys.argv[1], fallback_bauds=(), switch_baud=None,
                      command_timeout_s=None) as robot:
        robot.enable_motors()
        result = ControlLoop(robot, PausingLaw(), Still(), duration_s=20.0).run()
    print(json.dumps({"exit": result.exit.name, "cycles": result.cycles,
                      "faults": list(result.faults_seen)}), flush=True)
""")


def _commands(packets: list[bytes]) -> list[tuple[int, int | None]]:
    out = []
    for p in packets:
        c = decode_command(p)
        out.append((int(c.command), getattr(c, "value", None)))
    return out


def _stopped(pid: int) -> bool:
    """The process is in state T (stopped), by /proc."""
    text = Path(f"/proc/{pid}/stat").read_text()
    return text.rsplit(")", 1)[1].split()[0] in ("T", "t")


def test_a_command_computed_before_a_pause_is_never_sent_after_it() -> None:
    emu = Emulator()
    ident = encode_identity(Identity(emu.name, emu.params.robot_class, emu.subclass))
    robot = PtyRobot(ident, config=encode_config(emu.config_packet()))
    proc = python(_CLIENT, robot.path)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "pausing"
        end = time.monotonic() + 10.0
        while not _stopped(proc.pid) and time.monotonic() < end:
            time.sleep(0.01)
        assert _stopped(proc.pid)
        time.sleep(0.2)  # whatever was written before the stop has been read by now
        before = _commands(robot.since(0))
        n = robot.count()
        assert (Command.VEL, _U_MM_S) in before, "the loop drove before the pause"
        time.sleep(1.0)  # 1.2 s > keepalive_s (0.5 s): the reader will stop the robot
        assert robot.count() == n, "a stopped process wrote"
        os.kill(proc.pid, signal.SIGCONT)
        out, _ = proc.communicate(timeout=30)
        after = _commands(robot.since(n))
        # the first thing out after the pause is the stop, and the old command never follows
        assert after[:2] == [(Command.VEL, 0), (Command.RVEL, 0)], after
        assert (Command.VEL, _U_MM_S) not in after, after
        assert after[-3:] == [(Command.VEL, 0), (Command.RVEL, 0), (Command.CLOSE, 1)]
        report = json.loads(out.strip().splitlines()[-1])
        assert any(f.startswith("command not sent: its SIP was") for f in report["faults"]), report
        assert proc.returncode == 0
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
            proc.kill()
            proc.wait()
        robot.close()
