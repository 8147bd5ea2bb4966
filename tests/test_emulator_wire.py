"""The emulator over real ptys and TCP sockets, driven by scripted raw-byte clients.

Each client script replays what ARIA, p2os or soar send
with the codec's encoder and deframer only (no p3dx client). Most runs use the lockstep
clock, so they are fast and need no sleeps; the ARIA run uses real time with the line
paced at the robot's baud rate, HOSTBAUD switch included.
"""

from __future__ import annotations

import contextlib
import math
import os
import select
import socket
import termios
import threading
import time
import tty
from collections.abc import Callable, Iterator
from functools import partial

import pytest
from testkit import wait_for as _poll

from p3dx.emulator import Emulator, EmulatorHandle, FaultPlan, serve_pty, serve_tcp
from p3dx.errors import ConfigError
from p3dx.protocol import (
    Command,
    ConfigPacket,
    Deframer,
    MotorSIP,
    decode_config,
    decode_identity,
    decode_io,
    decode_sip,
    encode_command,
)

pytestmark = pytest.mark.e2e

SIP = (0x32, 0x33)
_SPEED = {
    9600: termios.B9600,
    38400: termios.B38400,
    115200: termios.B115200,
    19200: termios.B19200,
    57600: termios.B57600,
}


def cmd(c: int, arg: int | bytes | None = None) -> bytes:
    return encode_command(c, arg)


class Raw:
    """A raw-bytes client on a pty path or a TCP address, with the codec's deframer."""

    def __init__(self, handle: EmulatorHandle) -> None:
        self.sock: socket.socket | None = None
        if handle.path is not None:
            self.fd = os.open(handle.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
            tty.setraw(self.fd)
        else:
            assert handle.address is not None
            self.sock = socket.create_connection(handle.address, timeout=5)
            self.sock.setblocking(False)
            self.fd = self.sock.fileno()
        self.deframer = Deframer()
        self.raw = bytearray()
        self.pending: list[bytes] = []
        self.eof = False
        self.stale_closes = 0

    def send(self, *packets: bytes) -> None:
        data = b"".join(packets)
        if self.sock is not None:
            self.sock.sendall(data)
        else:
            os.write(self.fd, data)

    def _pump(self, timeout: float) -> None:
        ready, _, _ = select.select([self.fd], [], [], max(0.0, timeout))
        if not ready:
            return
        try:
            data = self.sock.recv(65536) if self.sock is not None else os.read(self.fd, 65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self.eof = True
            return
        self.raw += data
        self.pending += self.deframer.feed(data)

    def next(
        self, pred: Callable[[bytes], bool] = lambda p: True, timeout: float = 3.0
    ) -> bytes | None:
        """The first packet matching ``pred`` (others before it are discarded)."""
        end = time.monotonic() + timeout
        while True:
            while self.pending:
                p = self.pending.pop(0)
                if pred(p):
                    return p
            if self.eof or time.monotonic() >= end:
                return None
            self._pump(end - time.monotonic())

    def collect(self, seconds: float) -> list[bytes]:
        end = time.monotonic() + seconds
        while time.monotonic() < end and not self.eof:
            self._pump(end - time.monotonic())
        out, self.pending = self.pending, []
        return out

    def sip(self, timeout: float = 3.0) -> MotorSIP:
        p = self.next(lambda p: p[3] in SIP, timeout)
        assert p is not None, "no SIP"
        return decode_sip(p)

    def set_baud(self, baud: int) -> None:
        attrs = termios.tcgetattr(self.fd)
        attrs[4] = attrs[5] = _SPEED[baud]
        termios.tcsetattr(self.fd, termios.TCSANOW, attrs)

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()
        else:
            os.close(self.fd)


wait_for = partial(_poll, timeout_s=5.0)  # this file's patience, in s


@contextlib.contextmanager
def client(handle: EmulatorHandle) -> Iterator[Raw]:
    c = Raw(handle)
    try:
        yield c
    finally:
        c.close()


def aria_connect(c: Raw, *, serial: bool, switch_baud: int | None = 38400) -> ConfigPacket:
    """ARIA's asyncConnectHandler: sync loop with stale-session CLOSE, OPEN int
    1, CONFIG int 1 every 200 ms, the HOSTBAUD switch, then the state reflector's burst."""
    if serial:
        c.send(b"WMS2\r")
        c.collect(0.2)
    s, tries = 0, 0
    while s < 3:
        tries += 1
        assert tries < 50, "ARIA gave up syncing"
        c.send(cmd(s))
        p = c.next(timeout=1.0)
        if p is None:
            s = 0
            continue
        if p[3] == s:
            if s == 2:
                assert decode_identity(p).robot_class == "Pioneer"
            s += 1
        elif p[3] == 0x32:  # still open from an earlier session
            c.stale_closes += 1
            c.send(cmd(Command.CLOSE, 1))
            for q in c.collect(0.2):
                if q[3] == 0x32:
                    c.send(cmd(Command.CLOSE, 1))
            s = 0
        else:
            s = 0
    time.sleep(0.1)
    c.send(cmd(Command.OPEN, 1))
    config = None
    start = time.monotonic()
    while config is None and time.monotonic() - start < 1.5:
        c.send(cmd(Command.CONFIG, 1))
        p = c.next(lambda p: p[3] == 0x20, timeout=0.2)
        if p is not None:
            config = decode_config(p)
    assert config is not None, "no CONFIG"
    if serial and switch_baud and config.auto_baud == 2:
        c.collect(0.05)
        c.send(cmd(Command.HOSTBAUD, {38400: 2, 115200: 4}[switch_baud]))
        time.sleep(0.01)
        c.set_baud(switch_baud)
        time.sleep(0.01)
        c.send(cmd(Command.PULSE))
        got = None
        end = time.monotonic() + 0.9
        while got is None and time.monotonic() < end:
            got = c.next(timeout=0.1)
            if got is None:
                c.send(cmd(Command.PULSE))
        assert got is not None, "no packet after HOSTBAUD"
    c.send(
        cmd(Command.SETV, config.trans_vel_max_mm_s or 0),
        cmd(Command.SETA, config.trans_accel_mm_s2 or 0),
        cmd(Command.SETA, -(config.trans_decel_mm_s2 or 0)),
        cmd(Command.SETRV, config.rot_vel_max_deg_s or 0),
        cmd(Command.SETRA, config.rot_accel_deg_s2 or 0),
        cmd(Command.SETRA, -(config.rot_decel_deg_s2 or 0)),
        cmd(Command.PULSE),
    )
    return config


# ---------------------------------------------------------------------- client sequences
def test_aria_connect_sequence_over_a_paced_pty() -> None:
    emu = Emulator(name="aria-test", dynamics="ideal")
    with serve_pty(emu, clock="real") as h, client(h) as c:
        config = aria_connect(c, serial=True)
        assert (config.name, config.subclass, config.host_baud) == ("aria-test", "p3dx-sh", 0)
        assert emu.baud == 38400 and emu.counters.hostbaud_switches == 1
        first = c.sip()
        assert not first.motors_enabled and first.field_count == 23
        c.send(cmd(Command.ENABLE, 1))
        sip = first
        for _ in range(15):  # ARIA's cycle: VEL and RVEL right after each SIP
            sip = c.sip()
            c.send(cmd(Command.VEL, 200), cmd(Command.RVEL, 10))
        assert sip.motors_enabled and sip.moving and sip.left_vel_mm_s > 0
        assert emu.counters.unknown_commands == 0 and emu.counters.bad_checksums == 0
        c.send(cmd(Command.CLOSE, 1))
        assert wait_for(lambda: emu.state == "waiting")
        c.collect(0.3)  # whatever was already on the line
        assert c.collect(0.3) == []  # SIPs stopped
        assert emu.baud == 9600  # the line is back at its start rate (issue 14)
        c.set_baud(9600)  # ARIA sets its port back to the start rate after CLOSE ...
        c.send(cmd(0))
        assert c.next(timeout=3.0) == cmd(0)  # ... and the next SYNC0 there is answered


def test_aria_over_tcp_in_lockstep() -> None:
    with (
        serve_tcp(port=0, clock="lockstep", emulator=Emulator(dynamics="ideal")) as h,
        client(h) as c,
    ):
        assert h.url == f"socket://127.0.0.1:{h.address[1]}"  # type: ignore[index]
        config = aria_connect(c, serial=False)
        assert config.trans_vel_max_mm_s == 750 and h.emulator.baud == 9600
        c.send(cmd(Command.ENABLE, 1))
        for _ in range(20):
            sip = c.sip()
            c.send(cmd(Command.VEL, 300), cmd(Command.RVEL, 0))
        assert sip.left_vel_mm_s == 300
        assert h.sim_time() == pytest.approx(h.emulator.time_s)


def test_p2os_connect_sequence() -> None:
    """p2os's connect and drive packets, in lockstep with one cycle end per SIP, sent only
    after that SIP arrived (serve.py: runs repeat only then). p2os itself sends a PULSE
    right after OPEN, before the first SIP: that PULSE may end the first cycle before or
    after the setup packets are read, so which SIP first shows SONAR 0 depended on the
    scheduler (5 of 20 runs failed with the CPU busy). The setup is therefore sent with the
    cycle end that follows the first SIP, and the lockstep timeout is long enough (60 s)
    that the emulator never advances on its own while this process waits for a core."""
    emu = Emulator(dynamics="ideal")
    with serve_pty(emu, clock="lockstep", lockstep_timeout_s=60.0) as h, client(h) as c:
        for s in range(3):  # p2os: SYNC n, read one packet; byte 3 must be n
            c.send(cmd(s))
            p = c.next(timeout=10.0)
            assert p is not None and p[3] == s
        c.send(cmd(Command.OPEN))  # bare OPEN
        c.sip(timeout=10.0)
        c.send(
            cmd(Command.SONAR, 0),
            cmd(Command.SETA, 300),
            cmd(Command.SETA, -300),
            cmd(Command.SETRA, 100),
            cmd(Command.SETRA, -100),
            cmd(Command.ROTKP, 30),
            cmd(Command.ROTKV, 20),
            cmd(Command.ROTKI, 0),
            cmd(Command.TRANSKP, 35),
            cmd(Command.TRANSKV, 20),
            cmd(Command.TRANSKI, 0),
            cmd(Command.BUMPSTALL, 0),
            cmd(Command.PULSE),
        )  # the cycle end comes after the setup on the line
        sip = c.sip(timeout=10.0)
        assert sip.flags & 0x1E == 0 and sip.sonar == ()  # SONAR 0 honoured
        c.send(
            bytes.fromhex("FA FB 04 07 3B 07 3B"),  # SETO: type byte, no value
            cmd(Command.ENABLE, 1),
            cmd(Command.VEL, 250),
            cmd(Command.RVEL, 0),
        )
        for _ in range(12):
            sip = c.sip(timeout=10.0)
            c.send(cmd(Command.PULSE))
        assert sip.motors_enabled and sip.left_vel_mm_s == 250
        # p2os reads fields 1-16 only; they sit at fixed offsets with no sonar.
        assert sip.digout == 0 and sip.grip_state == 0
        c.send(cmd(Command.STOP))  # bare STOP, then bare CLOSE
        c.send(cmd(Command.CLOSE))
        assert wait_for(lambda: emu.state == "waiting", timeout_s=30.0)
        assert emu.counters.unknown_commands == 0


def test_soar_connect_sequence() -> None:
    emu = Emulator(dynamics="ideal")
    with serve_pty(emu, clock="lockstep") as h, client(h) as c:
        c.send(cmd(Command.CLOSE))  # soar closes before it syncs
        c.collect(0.05)
        failures = 0
        for s in range(3):
            while True:
                c.send(cmd(s))
                p = c.next(timeout=1.0)
                if p is not None and p[3] == s:
                    break
                failures += 1
                assert failures < 5
        c.send(cmd(Command.OPEN))
        c.send(cmd(Command.PULSE))
        assert c.next(lambda p: p[3] in SIP, timeout=5.0) is not None
        for _ in range(5):  # SONAR 1 until FLAGS bit 1
            c.send(cmd(Command.SONAR, 1), cmd(Command.PULSE))
            if c.sip().flags & 0x02:
                break
        else:
            pytest.fail("FLAGS bit 1 never set")
        c.send(cmd(Command.ENABLE, 0), cmd(Command.IOREQUEST, 2), cmd(Command.PULSE))
        io = c.next(lambda p: p[3] == 0xF0, timeout=1.0)
        assert io is not None and len(decode_io(io).digital_inputs) == 4
        c.send(cmd(Command.CONFIG))  # bare CONFIG
        raw = c.next(lambda p: p[3] == 0x20, timeout=1.0)
        assert raw is not None and decode_config(raw).trans_vel_max_mm_s == 750
        for _ in range(5):  # ENABLE 1 until FLAGS bit 0
            c.send(cmd(Command.ENABLE, 1), cmd(Command.PULSE))
            sip = c.sip()
            if sip.motors_enabled:
                break
        else:
            pytest.fail("motors never enabled")
        assert sip.field_count >= 18  # soar needs fields up to CHARGESTATE
        c.send(cmd(Command.SETO))
        c.send(cmd(Command.STOP), cmd(Command.CLOSE))
        assert wait_for(lambda: emu.state == "waiting")
        assert emu.counters.unknown_commands == 0


def test_stale_session_recovered_by_close_and_resync() -> None:
    emu = Emulator(dynamics="ideal")
    with serve_pty(emu, clock="lockstep", lockstep_timeout_s=0.05) as h:
        with client(h) as crashed:
            aria_connect(crashed, serial=True, switch_baud=None)
            crashed.sip()
        # The first client died without CLOSE: the robot is still open, sending SIPs.
        time.sleep(0.2)
        assert emu.state == "open"
        with client(h) as c:
            config = aria_connect(c, serial=True, switch_baud=None)
            assert config.name == "p3dx-emulator" and c.stale_closes >= 1
            assert emu.counters.sessions == 2 and emu.state == "open"


def test_stale_moving_robot_closed_by_p2os_rule() -> None:
    emu = Emulator(dynamics="ideal")
    with serve_pty(emu, clock="lockstep", lockstep_timeout_s=0.05) as h:
        with client(h) as crashed:
            crashed.send(
                cmd(0), cmd(1), cmd(2), cmd(1), cmd(Command.ENABLE, 1), cmd(Command.VEL, 300)
            )
            for _ in range(3):
                crashed.send(cmd(Command.PULSE))
                crashed.sip()
        with client(h) as c:
            for _ in range(10):  # p2os: any non-echo reply -> bare CLOSE, restart
                c.send(cmd(0))
                p = c.next(timeout=1.0)
                if p is not None and p[3] == 0:
                    break
                c.send(cmd(Command.CLOSE))
                c.collect(0.1)
            else:
                pytest.fail("never resynced")
            assert emu.state == "handshake"


# ---------------------------------------------------------------------- physics on the wire
def lockstep_run(
    emu: Emulator, setup: list[bytes], cycles: int, per_cycle: list[bytes] | None = None
) -> list[MotorSIP]:
    """Open a session, apply ``setup`` right after the first SIP (t = 0), then return the
    next ``cycles`` SIPs: item k shows the state at t = 0.1·(k + 1) s."""
    with serve_pty(emu, clock="lockstep") as h, client(h) as c:
        c.send(cmd(0), cmd(1), cmd(2), cmd(1))
        c.sip()
        c.send(*setup)
        out = []
        for _ in range(cycles):
            c.send(*(per_cycle or [cmd(Command.PULSE)]))
            out.append(c.sip())
        c.send(cmd(Command.CLOSE))
        return out


def test_vel_step_time_constant_over_the_wire() -> None:
    emu = Emulator(dynamics="laser")
    sips = lockstep_run(
        emu, [cmd(Command.ENABLE, 1), cmd(Command.SETA, 2000), cmd(Command.VEL, 200)], 40
    )
    v = [(s.left_vel_mm_s + s.right_vel_mm_s) / 2 for s in sips]
    steady = 200 * emu.model.dynamics.gain_u
    assert v[-1] == pytest.approx(steady, abs=1)
    level = (1 - math.exp(-1)) * steady
    i = next(k for k, x in enumerate(v) if x >= level)
    # Item k is 0.1*(k+1) s after the step; interpolate the crossing between SIPs.
    v = [0.0, *v]
    i += 1
    t63 = 0.1 * (i - 1) + (level - v[i - 1]) / (v[i] - v[i - 1]) * 0.1
    assert t63 == pytest.approx(emu.model.dynamics.tau_u_s, rel=0.10)


def test_steady_turn_rate_and_limits_over_the_wire() -> None:
    emu = Emulator(dynamics="laser")
    sips = lockstep_run(emu, [cmd(Command.ENABLE, 1), cmd(Command.RVEL, 30)], 40)
    rot = sips[-1].rotvel_decideg_s / 10
    assert rot == pytest.approx(30 * emu.model.dynamics.gain_w, abs=0.15)  # 93 %
    emu = Emulator(dynamics="laser")
    sips = lockstep_run(emu, [cmd(Command.ENABLE, 1), cmd(Command.VEL, 3000)], 50)
    speeds = [s.left_vel_mm_s for s in sips]
    assert max(speeds) == 750  # clamped at TransVelMax
    accel = [(b - a) / 0.1 for a, b in zip([0, *speeds], speeds, strict=False)]
    assert max(accel) <= 300 + 10  # SETA default 300 mm/s2 (+ 1 mm/s rounding per SIP)


def test_watchdog_over_lockstep() -> None:
    emu = Emulator(dynamics="ideal")
    with serve_pty(emu, clock="lockstep", lockstep_timeout_s=0.02) as h, client(h) as c:
        c.send(cmd(0), cmd(1), cmd(2), cmd(1), cmd(Command.ENABLE, 1), cmd(Command.VEL, 400))
        for _ in range(40):  # PULSEs every cycle: never stops
            c.send(cmd(Command.PULSE))
            assert c.sip().motors_enabled
        assert c.sip().left_vel_mm_s == 400 and emu.counters.watchdog_trips == 0
        silent = [c.sip() for _ in range(50)]  # one SIP per lockstep timeout
        stop = next(i for i, s in enumerate(silent) if s.left_vel_mm_s == 0)
        assert (stop + 1) * 0.1 <= 2.0 + 0.4 / 0.3 + 0.2
        assert all(s.left_vel_mm_s == 400 for s in silent[:18])
        assert emu.counters.watchdog_trips == 1


# ---------------------------------------------------------------------- lockstep determinism
def scripted_run(faults: str) -> tuple[bytes, dict[str, int]]:
    emu = Emulator(dynamics="laser", faults=FaultPlan.parse(faults), seed=3, room=(5.0, 4.0))
    with serve_pty(emu, clock="lockstep", lockstep_timeout_s=3.0) as h, client(h) as c:
        # Only ever answer a SIP (as a SIP-chained client does): commands sent before the
        # first SIP could land on either side of it, which no lockstep can make repeatable.
        c.send(cmd(0), cmd(1), cmd(2), cmd(1))
        setup = [cmd(Command.ENABLE, 1), cmd(Command.ENCODER, 2)]
        seen_bad = 0

        def wait_cycle() -> bytes | None:
            """The next SIP, or None when the cycle's SIP arrived corrupted."""
            nonlocal seen_bad
            p = None
            end = time.monotonic() + 2.0
            while p is None and c.deframer.bad_checksums == seen_bad:
                assert time.monotonic() < end, "no SIP"
                p = c.next(lambda p: p[3] in SIP, timeout=0.01)
            seen_bad = c.deframer.bad_checksums
            return p

        for k in range(60):
            if wait_cycle() is None:
                c.send(cmd(Command.PULSE))  # a corrupted SIP still ends our cycle
                continue
            c.send(*setup, cmd(Command.VEL, 10 * k), cmd(Command.RVEL, (k % 7) - 3))
            setup = []
        wait_cycle()  # the last cycle's SIP, then CLOSE (sent with it, the race is real)
        c.send(cmd(Command.CLOSE))
        assert wait_for(lambda: emu.state == "waiting")  # counters final
        c.collect(0.1)
        return bytes(c.raw), emu.counters.as_dict()


def test_lockstep_runs_are_byte_identical() -> None:
    a, ca = scripted_run("")
    b, cb = scripted_run("")
    # 60 SIPs of >= 4 new sonar readings each (issue 14: was all 16, 89 bytes).
    assert a == b and len(a) > 60 * (41 + 3 * 4) and ca == cb


def test_lockstep_runs_with_faults_are_byte_identical() -> None:
    spec = "drop=0.1,corrupt=0.1,garbage=0.2,split=0.3"
    a, ca = scripted_run(spec)
    b, cb = scripted_run(spec)
    assert a == b and ca == cb
    assert ca["sips_dropped"] > 0 and ca["sips_corrupted"] > 0 and ca["garbage_bytes"] > 0


# ---------------------------------------------------------------------- faults on the wire
def test_drop_corrupt_garbage_seen_by_the_client() -> None:
    emu = Emulator(faults=FaultPlan.parse("drop=0.2,corrupt=0.15,garbage=0.3"), seed=11)
    with serve_pty(emu, clock="lockstep", lockstep_timeout_s=0.02) as h, client(h) as c:
        c.send(cmd(0), cmd(1), cmd(2), cmd(1))
        good = 0
        for _ in range(100):
            c.send(cmd(Command.PULSE))
            p = c.next(lambda p: p[3] in SIP, timeout=0.3)
            good += p is not None
        c.send(cmd(Command.CLOSE))
        assert wait_for(lambda: emu.state == "waiting")  # no SIP after this one
        c.collect(0.2)
        n = emu.counters
        assert n.sips_dropped > 0 and n.sips_corrupted > 0 and n.garbage_bytes > 0
        assert c.deframer.bad_checksums == n.sips_corrupted
        assert c.deframer.packets - 3 == n.sips - n.sips_corrupted  # 3 handshake replies
        assert c.deframer.bytes_skipped >= n.garbage_bytes


def test_split_and_delay_still_deliver_whole_packets() -> None:
    emu = Emulator(faults=FaultPlan.parse("split=1,delay=0.5,delay_ms=20"))
    with serve_pty(emu, clock="lockstep") as h, client(h) as c:
        c.send(cmd(0), cmd(1), cmd(2), cmd(1))
        for _ in range(10):
            c.send(cmd(Command.PULSE))
            c.sip()
        assert emu.counters.packets_split >= 13 and emu.counters.cycles_delayed > 0
        assert c.deframer.bad_checksums == 0 and c.deframer.bytes_skipped == 0


def test_estop_stall_battery_on_the_wire() -> None:
    emu = Emulator(
        dynamics="ideal", faults=FaultPlan.parse("estop=0.5-1,stall=left@1.5-2,battery=11.7@1")
    )
    sips = lockstep_run(emu, [cmd(Command.ENABLE, 1)], 25)
    assert sips[6].estop_pressed and not sips[6].motors_enabled
    assert not sips[12].estop_pressed
    assert sips[16].left_stalled and not sips[22].left_stalled
    assert sips[2].battery_decivolts == 130 and sips[20].battery_decivolts == 117
    assert emu.counters.estop_presses == 1


def test_tcp_disconnect_fault_closes_and_relistens() -> None:
    emu = Emulator(faults=FaultPlan.parse("disconnect=0.5"))
    with serve_tcp(port=0, clock="lockstep", emulator=emu) as h:
        with client(h) as c:
            c.send(cmd(0), cmd(1), cmd(2), cmd(1))
            for _ in range(12):
                c.send(cmd(Command.PULSE))
                if c.next(lambda p: p[3] in SIP, timeout=1.0) is None:
                    break
            assert c.eof  # the emulator closed the connection at 0.5 s
        assert emu.counters.link_cuts == 1 and emu.state == "waiting"
        with client(h) as c:  # the next client starts a fresh session
            c.send(cmd(0))
            assert c.next(timeout=2.0) == cmd(0)


def test_pty_disconnect_window_then_link_back() -> None:
    emu = Emulator(faults=FaultPlan.parse("disconnect=0.3-0.8"))
    with serve_pty(emu, clock="lockstep", lockstep_timeout_s=0.05) as h, client(h) as c:
        c.send(cmd(0), cmd(1), cmd(2), cmd(1))
        got = []
        for _ in range(20):
            c.send(cmd(Command.PULSE))
            p = c.next(lambda p: p[3] in SIP, timeout=0.3)
            got.append(p is not None)
        assert not all(got) and got[-1] and emu.counters.link_cuts == 1
        assert emu.counters.lost_while_cut > 0


def test_tcp_one_client_at_a_time() -> None:
    with serve_tcp(port=0, clock="lockstep") as h:
        first = Raw(h)
        first.send(cmd(0))
        assert first.next(timeout=2.0) == cmd(0)
        with client(h) as second:
            assert second.next(timeout=2.0) is None and second.eof
        first.send(cmd(1), cmd(2), cmd(1))
        assert wait_for(lambda: h.emulator.state == "open")
        first.close()
        assert wait_for(lambda: h.emulator.state == "waiting")  # the session ended with it
        with client(h) as third:
            third.send(cmd(0))
            assert third.next(timeout=2.0) == cmd(0)


def test_handle_lifecycle_and_errors() -> None:
    h = serve_pty(clock=4.0)
    assert h.path is not None and os.path.exists(h.path) and h.url == h.path
    assert h.sim_time() >= 0
    h.close()
    h.close()  # idempotent
    assert h.closed and "closed" in repr(h)
    with pytest.raises(ConfigError):
        serve_pty(clock="fast")
    with pytest.raises(ConfigError):
        serve_tcp(port=70000)
    with serve_tcp(port=0) as busy, pytest.raises(Exception, match="cannot listen"):
        serve_tcp(port=busy.address[1])  # type: ignore[index]


# ---------------------------------------------------------------------- line speed (issue 8)
def test_hostbaud_switch_and_back_at_the_start_rate_after_close() -> None:
    emu = Emulator()
    with serve_pty(emu, clock="lockstep", lockstep_timeout_s=0.1) as h:
        with client(h) as c:
            c.send(cmd(0), cmd(1), cmd(2), cmd(1))
            c.sip()
            c.send(cmd(Command.HOSTBAUD, 2))
            time.sleep(0.02)
            c.set_baud(38400)
            c.send(cmd(Command.PULSE))
            assert c.sip().battery_decivolts == 130  # talking at 38400 now
            c.send(cmd(Command.CONFIG))
            raw = c.next(lambda p: p[3] == 0x20)
            assert raw is not None
            assert (decode_config(raw).host_baud, decode_config(raw).auto_baud) == (2, 2)
            c.send(cmd(Command.CLOSE))
            assert wait_for(lambda: emu.state == "waiting")
            c.collect(0.1)
        assert emu.baud == 9600  # the session ended: the line is back at its start rate
        lost = emu.counters.baud_mismatch_bytes
        with client(h) as c:  # the next client starts at the FLASH rate and gets through
            c.set_baud(9600)
            c.send(cmd(0))
            assert c.next(timeout=3.0) == cmd(0)
        assert emu.counters.baud_mismatch_bytes == lost


def test_ignored_hostbaud_leaves_the_robot_at_its_rate() -> None:
    emu = Emulator(faults=FaultPlan.parse("ignore_hostbaud"))
    with serve_pty(emu, clock="lockstep", lockstep_timeout_s=0.1) as h, client(h) as c:
        c.send(cmd(0), cmd(1), cmd(2), cmd(1))
        c.sip()
        c.send(cmd(Command.HOSTBAUD, 2))
        time.sleep(0.02)
        c.set_baud(38400)
        c.send(cmd(Command.PULSE))
        assert c.next(timeout=0.5) is None  # the switch was not answered
        c.set_baud(9600)  # revert, as ARIA does after 900 ms
        c.send(cmd(Command.PULSE))
        assert c.sip().field_count == 23
        assert emu.baud == 9600 and emu.counters.hostbaud_ignored == 1
        assert emu.counters.baud_mismatch_bytes > 0


def test_hostbaud_read_only_after_the_client_changed_rate_is_still_heard() -> None:
    """A HOSTBAUD written at the old rate counts even when the serve thread gets to it only
    after the client has switched (a busy CPU or the GIL can hold it up longer than ARIA's
    10 ms). The serve thread is held deterministically by an rx tap that blocks."""
    emu = Emulator()
    armed, entered, release = threading.Event(), threading.Event(), threading.Event()

    def hold(direction: str, t: float, data: bytes) -> None:
        if direction == "rx" and armed.is_set():
            armed.clear()
            entered.set()
            release.wait(5.0)

    with serve_pty(emu, clock="lockstep", lockstep_timeout_s=0.1) as h, client(h) as c:
        h.add_tap(hold)
        c.send(cmd(0), cmd(1), cmd(2), cmd(1))
        c.sip()
        armed.set()
        c.send(cmd(Command.PULSE))  # read at 9600, then the serve thread is held
        assert entered.wait(5.0)
        c.send(cmd(Command.HOSTBAUD, 2))  # waits unread in the pty ...
        c.set_baud(38400)  # ... while the client switches
        release.set()
        got = None
        end = time.monotonic() + 3.0
        while got is None and time.monotonic() < end:
            c.send(cmd(Command.PULSE))
            got = c.next(lambda p: p[3] in SIP, timeout=0.2)
        assert got is not None, "no SIP at 38400"
        assert emu.baud == 38400 and emu.counters.hostbaud_switches == 1
