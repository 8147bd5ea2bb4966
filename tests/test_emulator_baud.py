"""The line rate between sessions and autobaud (issue 14, docs/emulator-baud.md), as raw bytes
over real ptys: clients that never scan reconnect, after a clean CLOSE and after a client
killed at the switched rate; p3dx's own scanning client still connects.

Waits are bounded polls (a busy machine only makes them slower), never timing windows.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import subprocess
import sys
import termios
import textwrap
import time
import tty
from collections.abc import Callable, Iterator

import pytest
from testkit import wait_for

import p3dx
from p3dx.emulator import Emulator, EmulatorHandle, serve_pty
from p3dx.protocol import (
    Command,
    Deframer,
    decode_config,
    decode_identity,
    decode_sip,
    encode_command,
)

pytestmark = pytest.mark.e2e

SIP = (0x32, 0x33)


def cmd(c: int, arg: int | None = None) -> bytes:
    return encode_command(c, arg)


class Port:
    """A raw-bytes client on the pty, at a rate it sets itself (it never scans)."""

    def __init__(self, path: str, baud: int = 9600) -> None:
        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        tty.setraw(self.fd)
        self.set_baud(baud)
        termios.tcflush(self.fd, termios.TCIFLUSH)  # stale bytes of an earlier client
        self.deframer = Deframer()
        self.pending: list[bytes] = []

    def set_baud(self, baud: int) -> None:
        attrs = termios.tcgetattr(self.fd)
        attrs[4] = attrs[5] = getattr(termios, f"B{baud}")
        termios.tcsetattr(self.fd, termios.TCSANOW, attrs)

    def send(self, *packets: bytes) -> None:
        os.write(self.fd, b"".join(packets))

    def next(self, pred: Callable[[bytes], bool] = lambda p: True, timeout_s: float = 3.0
             ) -> bytes | None:  # fmt: skip
        end = time.monotonic() + timeout_s
        while True:
            while self.pending:
                p = self.pending.pop(0)
                if pred(p):
                    return p
            left = end - time.monotonic()
            if left <= 0:
                return None
            if select.select([self.fd], [], [], left)[0]:
                with contextlib.suppress(BlockingIOError):
                    self.pending += self.deframer.feed(os.read(self.fd, 4096))

    def sip(self, timeout_s: float = 3.0) -> bytes:
        p = self.next(lambda p: p[3] in SIP, timeout_s)
        assert p is not None, "no SIP"
        return p

    def close(self) -> None:
        os.close(self.fd)


@contextlib.contextmanager
def port(h: EmulatorHandle, baud: int = 9600) -> Iterator[Port]:
    c = Port(h.url, baud)
    try:
        yield c
    finally:
        c.close()


def sdk_connect(c: Port, *, timeout_s: float = 15.0) -> bytes:
    """The vendor SDK's sync loop at one rate: SYNC0/1/2 (a SIP instead of an echo means a
    session left open: CLOSE it and start over), OPEN; returns the identity packet."""
    end = time.monotonic() + timeout_s
    step = 0
    while time.monotonic() < end:
        c.send(cmd(step))
        p = c.next(timeout_s=0.3)
        if p is None:
            step = 0
        elif p[3] in SIP:
            c.send(cmd(Command.CLOSE, 1))
            while c.next(timeout_s=0.3) is not None:  # drain the old session's tail
                pass
            step = 0
        elif step < 2 and p[3] == step and len(p) == 6:
            step += 1
        elif step == 2 and p[3] not in (0, 1):
            c.send(cmd(Command.OPEN, 1))
            return p
    raise AssertionError("the SDK-like client never got through at its rate")


def test_two_sessions_in_a_row_at_9600_the_first_switched_to_38400() -> None:
    emu = Emulator(dynamics="ideal")
    with serve_pty(emu, clock="real") as h:  # real time, paced, as `p3dx emulate --pty`
        for k in range(2):
            with port(h, 9600) as c:
                identity = sdk_connect(c)
                assert decode_identity(identity).name == "p3dx-emulator"
                c.sip()
                c.send(cmd(Command.CONFIG, 1))
                raw = c.next(lambda p: p[3] == 0x20)
                assert raw is not None
                config = decode_config(raw)
                assert (config.host_baud, config.auto_baud) == (0, 2)  # 9600 both times
                if k == 0:  # the SDK's switch: HOSTBAUD, 10 ms, local rate, 10 ms, PULSE
                    c.send(cmd(Command.HOSTBAUD, 2))
                    time.sleep(0.01)
                    c.set_baud(38400)
                    time.sleep(0.01)
                    c.send(cmd(Command.PULSE))
                    assert wait_for(lambda: emu.baud == 38400)
                    sip = decode_sip(c.sip())  # a SIP at 38400
                    assert sip.battery_decivolts == 130
                c.send(cmd(Command.CLOSE, 1))
                assert wait_for(lambda: emu.state == "waiting")
                c.set_baud(9600)  # the SDK sets its port back to the start rate
            assert wait_for(lambda: emu.baud == 9600)  # ... and so does the robot
        assert emu.counters.sessions == 2 and emu.counters.hostbaud_switches == 1


def test_killed_switched_session_then_a_9600_client() -> None:
    """A client switches to 38400 and is SIGKILLed: the session stays open at 38400 (a pty
    cannot tell). A 9600 client that never scans gets SIPs at 9600 once the watchdog holds
    the robot (autobaud), CLOSEs that session and connects."""
    emu = Emulator(dynamics="ideal", watchdog_ms=500)
    events: list[str] = []
    with serve_pty(emu, clock="real") as h:
        h.on_event(events.append)
        script = textwrap.dedent(f"""
            import os, signal, termios, time, tty
            from p3dx.protocol import encode_command as cmd
            fd = os.open({h.url!r}, os.O_RDWR | os.O_NOCTTY)
            tty.setraw(fd)
            os.write(fd, cmd(0) + cmd(1) + cmd(2) + cmd(1, 1))
            time.sleep(0.3)
            os.write(fd, cmd(50, 2))  # HOSTBAUD 38400
            time.sleep(0.01)
            a = termios.tcgetattr(fd)
            a[4] = a[5] = termios.B38400
            termios.tcsetattr(fd, termios.TCSANOW, a)
            print("switched", flush=True)
            os.kill(os.getpid(), signal.SIGKILL)
        """)
        proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                              timeout=60, cwd=os.getcwd())  # fmt: skip
        assert proc.returncode == -signal.SIGKILL, proc.stderr
        assert proc.stdout.strip() == "switched"
        assert wait_for(lambda: emu.baud == 38400 and emu.is_open)
        with port(h, 9600) as c:
            sdk_connect(c, timeout_s=30.0)
            sip = decode_sip(c.sip())
            assert not sip.motors_enabled  # a fresh session
            c.send(cmd(Command.CLOSE, 1))
        assert emu.counters.sessions == 2
        assert any("autobaud: SYNC0 at 9600" in e for e in events), events
        assert wait_for(lambda: emu.state == "waiting" and emu.baud == 9600)


def test_p3dx_scanning_client_after_clean_and_killed_switched_sessions() -> None:
    emu = Emulator(dynamics="ideal")
    with serve_pty(emu, clock="real") as h:
        with p3dx.connect(h.url, baud=9600, switch_baud=38400) as robot:
            assert robot.baud == 38400
        assert wait_for(lambda: emu.state == "waiting" and emu.baud == 9600)
        with p3dx.connect(h.url, baud=9600, switch_baud=None) as robot:
            assert robot.baud == 9600 and robot.client.bauds_tried == (9600,)
        script = textwrap.dedent(f"""
            import os, signal, p3dx
            r = p3dx.connect({h.url!r}, baud=9600, switch_baud=38400)
            print(r.baud, flush=True)
            os.kill(os.getpid(), signal.SIGKILL)
        """)
        proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                              timeout=60, cwd=os.getcwd())  # fmt: skip
        assert proc.returncode == -signal.SIGKILL and proc.stdout.strip() == "38400"
        # found by the scan (CLOSE at 38400), or at 9600 once the watchdog held the robot
        with p3dx.connect(h.url, baud=9600) as robot:
            assert robot.client.bauds_tried in ((9600,), (9600, 38400))
            robot.enable_motors()
            assert robot.wait_sip(2.0).motors_enabled
        assert emu.counters.sessions == 4


def test_a_client_at_19200_is_answered_there() -> None:
    emu = Emulator(dynamics="ideal")
    events: list[str] = []
    with serve_pty(emu, clock="lockstep", lockstep_timeout_s=0.1) as h, port(h, 19200) as c:
        h.on_event(events.append)
        c.send(cmd(Command.CLOSE))  # soar's CLOSE first: not a SYNC0, lost at 9600
        c.send(cmd(0))
        assert c.next(timeout_s=5.0) == cmd(0)
        assert emu.baud == 19200
        c.send(cmd(1), cmd(2))
        assert c.next(timeout_s=5.0) == cmd(1)
        assert c.next(timeout_s=5.0) is not None  # identity
        c.send(cmd(Command.OPEN))
        c.sip()
        c.send(cmd(Command.CONFIG))
        raw = c.next(lambda p: p[3] == 0x20)
        assert raw is not None and decode_config(raw).host_baud == 1
        assert emu.counters.baud_mismatch_bytes == len(cmd(Command.CLOSE))
        c.send(cmd(Command.CLOSE))
        assert wait_for(lambda: emu.state == "waiting" and emu.baud == 9600)
    assert any("autobaud: SYNC0 at 19200" in e for e in events), events


def test_no_autobaud_in_a_live_session() -> None:
    """A PULSE (the same bytes as SYNC0) at another rate while the host is alive is lost:
    the session stays at its rate."""
    emu = Emulator(dynamics="ideal")
    with serve_pty(emu, clock="lockstep", lockstep_timeout_s=0.1) as h, port(h, 9600) as c:
        c.send(cmd(0), cmd(1), cmd(2), cmd(1))
        c.sip()
        c.set_baud(115200)
        lost = emu.counters.baud_mismatch_bytes
        c.send(cmd(Command.PULSE))
        assert wait_for(lambda: emu.counters.baud_mismatch_bytes >= lost + 6)
        assert emu.baud == 9600 and emu.is_open and not emu.watchdog_tripped
        c.set_baud(9600)
        c.send(cmd(Command.PULSE))
        c.sip()
        c.send(cmd(Command.CLOSE))
