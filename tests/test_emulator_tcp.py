"""The TCP emulator's one-client rule (issue 15 point 6): a connection with no session open
is closed after the handshake timeout, and a second client is told why it is refused.

Real sockets; every wait is a bounded poll (a busy machine only makes it slower).
"""

from __future__ import annotations

import select
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from testkit import wait_for

import p3dx
from p3dx.emulator import Emulator, EmulatorHandle, serve_tcp
from p3dx.errors import ConfigError, P3dxError
from p3dx.protocol import Command, Deframer, encode_command

pytestmark = pytest.mark.e2e
ROOT = Path(__file__).resolve().parents[1]
REFUSED = b"p3dx-emulator: refused: another session is open (one client at a time)\r\n"


def cmd(c: int, arg: int | None = None) -> bytes:
    return encode_command(c, arg)


def _connect(address: tuple[str, int]) -> socket.socket:
    return socket.create_connection(address, timeout=10)


def _until_eof(sock: socket.socket, timeout_s: float = 15.0) -> bytes:
    """Everything the emulator sends until it closes the connection."""
    data = bytearray()
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if not select.select([sock], [], [], end - time.monotonic())[0]:
            continue
        chunk = sock.recv(4096)
        if not chunk:
            return bytes(data)
        data += chunk
    raise AssertionError(f"the connection was not closed; got {bytes(data)!r}")


def _open_session(sock: socket.socket) -> Deframer:
    sock.sendall(cmd(0) + cmd(1) + cmd(2) + cmd(Command.OPEN))
    d = Deframer()
    end = time.monotonic() + 10
    while time.monotonic() < end:
        if select.select([sock], [], [], 1.0)[0] and any(
                p[3] in (0x32, 0x33) for p in d.feed(sock.recv(4096))):  # fmt: skip
            return d
    raise AssertionError("no SIP after OPEN")


def _serve(timeout_s: float | None) -> tuple[EmulatorHandle, list[str]]:
    events: list[str] = []
    h = serve_tcp(port=0, emulator=Emulator(dynamics="ideal"), handshake_timeout_s=timeout_s)
    h.on_event(events.append)
    return h, events


def test_idle_connection_is_closed_and_the_next_client_gets_in() -> None:
    h, events = _serve(0.3)
    with h:
        assert h.address is not None
        with _connect(h.address) as idle:  # connects, never says anything
            got = _until_eof(idle)
        assert got == b"p3dx-emulator: closed: no handshake within 0.3 s\r\n"
        assert any("no handshake within 0.3 s" in e for e in events), events
        assert h.emulator.counters.sessions == 0
        with _connect(h.address) as c:
            _open_session(c)
            assert h.emulator.is_open


def test_connection_idle_after_close_is_closed_too() -> None:
    h, _ = _serve(0.3)
    with h, _connect(h.address) as c:  # type: ignore[arg-type]
        _open_session(c)
        c.sendall(cmd(Command.CLOSE))
        assert wait_for(lambda: h.emulator.state == "waiting")
        got = _until_eof(c)
        assert got.endswith(b"p3dx-emulator: closed: no handshake within 0.3 s\r\n")


def test_an_open_session_is_never_timed_out() -> None:
    """The timer runs only while no session is open: a session longer than it carries on."""
    h, _ = _serve(0.2)
    with h, _connect(h.address) as c:  # type: ignore[arg-type]
        d = _open_session(c)
        sips = 0
        end = time.monotonic() + 1.0  # five handshake timeouts
        while time.monotonic() < end:
            if select.select([c], [], [], 0.2)[0]:
                chunk = c.recv(4096)
                assert chunk, "closed during an open session"
                sips += sum(p[3] in (0x32, 0x33) for p in d.feed(chunk))
            c.sendall(cmd(Command.PULSE))
        assert h.emulator.is_open and sips >= 3


def test_second_client_is_told_it_was_refused() -> None:
    h, events = _serve(None)
    with h, _connect(h.address) as first:  # type: ignore[arg-type]
        d = _open_session(first)
        with _connect(h.address) as second:  # type: ignore[arg-type]
            second.sendall(cmd(0))  # it may already be talking: still told, not reset
            assert _until_eof(second) == REFUSED
        assert any("refused a second client" in e and "another session is open" in e
                   for e in events), events  # fmt: skip
        # the first session is unaffected
        first.sendall(cmd(Command.PULSE))
        end = time.monotonic() + 5
        got = False
        while not got and time.monotonic() < end:
            if select.select([first], [], [], 0.5)[0]:
                got = any(p[3] in (0x32, 0x33) for p in d.feed(first.recv(4096)))
        assert got and h.emulator.is_open and h.emulator.counters.sessions == 1


def test_p3dx_client_refused_fails_at_once() -> None:
    h, _ = _serve(None)
    with h, _connect(h.address) as first:  # type: ignore[arg-type]
        _open_session(first)
        t0 = time.monotonic()
        with pytest.raises(P3dxError) as info:
            p3dx.connect(h.url)
        assert time.monotonic() - t0 < 30  # an error, not a hang (not a timing)
        # the emulator's own reason reaches the user, not "device disconnected"
        assert "refused: another session is open" in str(info.value), info.value
        assert "disconnected" not in str(info.value), info.value


def test_handshake_timeout_checks() -> None:
    for bad in (0, -1, float("nan"), 1e9):
        with pytest.raises(ConfigError):
            serve_tcp(port=0, handshake_timeout_s=bad)


def test_emulate_cli_handshake_timeout() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "tools", "emulate", "--tcp", "127.0.0.1:0",
         "--handshake-timeout", "0.3"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert proc.stdout is not None
        assert select.select([proc.stdout], [], [], 15)[0], "p3dx emulate printed nothing"
        url = proc.stdout.readline().strip()
        host, port = url.removeprefix("socket://").rsplit(":", 1)
        with _connect((host, int(port))) as idle:
            assert _until_eof(idle) == b"p3dx-emulator: closed: no handshake within 0.3 s\r\n"
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=10)
    assert proc.returncode == 0
    assert "client disconnected (no handshake within 0.3 s)" in err, err
    bad = subprocess.run(
        [sys.executable, "-m", "tools", "emulate", "--tcp", ":0", "--handshake-timeout", "-1"],
        cwd=ROOT, capture_output=True, text=True, timeout=30,
    )  # fmt: skip
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "--handshake-timeout" in bad.stderr
