"""Handshake logic of ArcosClient against scripted raw-byte peers on real ptys.

These peers are deliberately small and *wrong* in ways the emulator is not (silent, stuck
open, answering garbage), to reach the client's error paths with real bytes. The normal
paths are exercised against the real emulator in test_client_emulator.py.
"""

from __future__ import annotations

import time

import pytest
from testkit import PtyPeer

import p3dx
from p3dx.client import ArcosClient, ConnectSettings
from p3dx.errors import ConnectError, ConnectionTimeout, HandshakeError, TransportError
from p3dx.protocol import (
    Command,
    ConfigPacket,
    Identity,
    MotorSIP,
    decode_command,
    encode_command,
    encode_config,
    encode_identity,
    encode_sip,
)
from p3dx.transport import open_transport

IDENT = Identity("peer", "Pioneer", "p3dx-sh")


class RawPeer(PtyPeer):
    """A robot side written from the docs in a few lines, on the master end of a pty.

    ``mode``: "robot" (handshake, OPEN -> SIPs every 20 ms, CONFIG, CLOSE), "stuck_open"
    (starts open streaming SIPs; CLOSE -> robot), "garbage" (answers every packet with
    junk bytes), "no_sip" (handshakes but never streams), "silent".
    """

    def __init__(self, mode: str = "robot") -> None:
        super().__init__(name="p3dx-test-peer")
        self.mode = mode
        self.open = mode == "stuck_open"
        self._next_sip = time.monotonic()
        self._x = 0
        self.start()

    def tick(self) -> None:
        if self.open and self.mode != "no_sip" and time.monotonic() >= self._next_sip:
            self._next_sip = time.monotonic() + 0.02
            self._x += 1
            self.send(encode_sip(MotorSIP(xpos_raw=self._x & 0xFFFF, battery_decivolts=125)))

    def handle(self, pkt: bytes) -> None:
        if self.mode == "silent":
            return
        if self.mode == "garbage":
            self.send(b"\x00\x01garbage\xfa\x00")
            return
        cmd = decode_command(pkt).command
        if not self.open:
            if cmd in (0, 1) and len(pkt) == 6 and not getattr(self, "_synced", False):
                self.send(pkt)
                if cmd == 1:
                    self._step1 = True
            elif cmd == 2 and getattr(self, "_step1", False):
                self.send(encode_identity(IDENT))
                self._synced = True
            elif cmd == 1 and getattr(self, "_synced", False):
                self.open = True
            else:
                self._step1 = False
        else:
            if cmd == Command.CLOSE:
                self.open = False
                self._synced = False
                self._step1 = False
                if self.mode == "stuck_open":
                    self.mode = "robot"
            elif cmd == Command.CONFIG:
                self.send(encode_config(ConfigPacket("Pioneer", "p3dx-sh", "RAW")))


def _wait_for_close(peer: RawPeer) -> None:
    """The peer polls every 10 ms: give it the time to read what close() just wrote."""
    end = time.monotonic() + 2.0
    while time.monotonic() < end and not (
        peer.received and decode_command(peer.received[-1]).command == Command.CLOSE
    ):
        time.sleep(0.01)


@pytest.fixture
def peer(request: pytest.FixtureRequest):
    p = RawPeer(getattr(request, "param", "robot"))
    yield p
    p.close()


def test_missing_device_fails_at_once() -> None:
    t0 = time.monotonic()
    with pytest.raises(TransportError) as err:
        p3dx.connect("/dev/does-not-exist-p3dx")
    assert time.monotonic() - t0 < 1.0
    msg = str(err.value)
    assert "/dev/does-not-exist-p3dx" in msg and "No such file" in msg


def test_refused_tcp_names_url() -> None:
    with pytest.raises(TransportError, match=r"socket://127\.0\.0\.1:1"):
        p3dx.connect("socket://127.0.0.1:1")


@pytest.mark.parametrize("peer", ["silent"], indirect=True)
def test_silent_pty_default_settings(peer: RawPeer) -> None:
    """No robot: ConnectError within 10 s naming port, every rate tried and the step."""
    t0 = time.monotonic()
    with pytest.raises(ConnectError) as err:
        p3dx.connect(peer.path)
    assert time.monotonic() - t0 < 10.0
    msg = str(err.value)
    assert isinstance(err.value, ConnectionTimeout) and isinstance(err.value, TimeoutError)
    assert peer.path in msg
    assert "9600, 38400, 115200, 19200, 57600 baud" in msg
    assert "SYNC0" in msg and "no reply" in msg
    # every path out sends the stop and CLOSE, even a failed connect
    _wait_for_close(peer)
    tail = [decode_command(p) for p in peer.received[-3:]]
    assert [(c.command, c.value) for c in tail] == [(11, 0), (21, 0), (2, 1)]


def test_connect_handshake_config_and_close(peer: RawPeer) -> None:
    with p3dx.connect(peer.path, step_timeout_s=0.2) as robot:
        assert robot.identity == IDENT
        assert robot.config is not None and robot.config.serial_number == "RAW"
        st = robot.wait_sip(1.0)
        assert st.battery_v == pytest.approx(12.5)
    _wait_for_close(peer)
    cmds = [decode_command(p) for p in peer.received]
    names = [c.name for c in cmds]
    assert names[:3] == ["PULSE", "OPEN", "CLOSE"]  # SYNC0/1/2 share these numbers
    assert names[-3:] == ["VEL", "RVEL", "CLOSE"]
    assert not peer.open


@pytest.mark.parametrize("peer", ["stuck_open"], indirect=True)
def test_stale_open_session_is_closed_and_restarted(peer: RawPeer) -> None:
    with p3dx.connect(peer.path) as robot:
        assert robot.client.stats.stale_closes >= 1
        robot.wait_sip(1.0)


@pytest.mark.parametrize("peer", ["no_sip"], indirect=True)
def test_open_without_sips_is_a_connect_error(peer: RawPeer) -> None:
    with pytest.raises(ConnectError, match="no SIP after OPEN"):
        p3dx.connect(peer.path, fallback_bauds=None)


@pytest.mark.parametrize("peer", ["garbage"], indirect=True)
def test_garbage_answers_time_out_with_step(peer: RawPeer) -> None:
    t = open_transport(peer.path)
    client = ArcosClient(t)
    s = ConnectSettings(fallback_bauds=(), step_timeout_s=0.1, tries_first=3)
    with pytest.raises(ConnectionTimeout, match=r"tried 9600 baud\): SYNC0 at 9600 baud") as err:
        client.connect(s)
    assert "not ARCOS packets" in str(err.value)
    assert any(n.startswith("last frames:") for n in err.value.__notes__)  # the ring buffer
    assert client.closed and t.closed
    assert client.stats.bytes_skipped > 0


def test_handshake_error_is_connect_error() -> None:
    assert issubclass(HandshakeError, ConnectError)


def test_bad_settings_raise_value_error() -> None:
    with pytest.raises(ValueError):
        ConnectSettings(baud=1234)
    with pytest.raises(ValueError):
        ConnectSettings(step_timeout_s=0)
    assert encode_command(Command.PULSE) == bytes.fromhex("fafb03000000")
