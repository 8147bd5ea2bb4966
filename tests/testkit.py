"""Helpers several test files share: a raw-pty fake robot, polling, running ``p3dx``.

Not a test module (pytest collects only ``test_*.py``); test files import it by name, as
``from testkit import PtyRobot`` (pytest puts tests/ on ``sys.path``). Each helper is the
one copy of what two or more files had written out alike.
"""

from __future__ import annotations

import array
import contextlib
import fcntl
import os
import select
import subprocess
import sys
import termios
import threading
import time
from collections.abc import Callable
from pathlib import Path

from p3dx.protocol import Command, Deframer, MotorSIP, decode_command, encode_sip
from p3dx.recording import read_capture

ROOT = Path(__file__).resolve().parents[1]


def wait_for(cond: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    """Poll ``cond`` until it holds (True) or ``timeout_s`` s pass (False): a serve thread
    can be slow to read what was sent on a busy machine, so no fixed wait is enough."""
    end = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() >= end:
            return False
        time.sleep(0.005)
    return True


class PtyPeer:
    """The robot end of a pty, in bytes, on a thread: every 10 ms it reads what the client
    wrote, keeps each whole packet (in order, for the test) and hands it to :meth:`handle`,
    then calls :meth:`tick` (time to stream a SIP). Subclasses say how the robot answers."""

    def __init__(self, *, name: str = "p3dx-test-robot") -> None:
        self.master, slave = os.openpty()
        self.path = os.ttyname(slave)
        os.close(slave)
        self.received: list[bytes] = []
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._loops = 0  # reader loop passes: each handles all it read before the next
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    def start(self) -> None:
        """Start answering (a subclass calls this at the end of its ``__init__``)."""
        self._thread.start()

    def _run(self) -> None:
        d = Deframer()
        while not self._stop.is_set():
            r, _, _ = select.select([self.master], [], [], 0.01)
            if r:
                try:
                    chunk = os.read(self.master, 4096)
                except OSError:
                    chunk = b""
                for pkt in d.feed(chunk):
                    with self.lock:
                        self.received.append(pkt)
                    self.handle(pkt)
            self.tick()
            self._loops += 1

    def handle(self, pkt: bytes) -> None:
        """Answer one packet the client sent (default: say nothing)."""

    def tick(self) -> None:
        """Once per 10 ms poll, after the packets (default: nothing)."""

    def send(self, data: bytes) -> None:
        """Write to the client; a client that has gone is no error."""
        with contextlib.suppress(OSError):
            os.write(self.master, data)

    def count(self) -> int:
        """How many packets the client has sent so far."""
        with self.lock:
            return len(self.received)

    def since(self, n: int) -> list[bytes]:
        """The client's packets from the ``n``-th on."""
        with self.lock:
            return self.received[n:]

    def settle(self, timeout_s: float = 10.0) -> bool:
        """Wait until every byte written to the pty so far has been read and its packets kept
        (nothing unread on the master, then two whole reader passes): for a client that can
        no longer write (stopped, exited), :meth:`count` is then final. False on timeout."""

        def unread() -> int:
            buf = array.array("i", [0])
            fcntl.ioctl(self.master, termios.FIONREAD, buf, True)
            return buf[0]

        if not wait_for(lambda: unread() == 0, timeout_s):
            return False
        seen = self._loops
        return wait_for(lambda: self._loops >= seen + 2, timeout_s)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2)
        os.close(self.master)


class PtyRobot(PtyPeer):
    """A robot that does the handshake right: SYNC echoes, ``identity`` for SYNC2, SIPs
    every 100 ms once OPEN; with ``config`` it answers CONFIG with it and tracks ENABLE
    (SIPs then say whether the motors are on; without, they always say on)."""

    def __init__(self, identity: bytes, *, config: bytes | None = None) -> None:
        super().__init__()
        self._ident = identity
        self._config = config
        self._opened = False
        self._motors = config is None
        self._next_sip = 0.0
        self.start()

    def handle(self, pkt: bytes) -> None:
        cmd, bare = pkt[3], len(pkt) == 6
        if not self._opened and bare and cmd in (0, 1):
            os.write(self.master, pkt)
        elif not self._opened and bare and cmd == 2:
            os.write(self.master, self._ident)
        elif not self._opened and cmd == 1:
            self._opened, self._next_sip = True, time.monotonic()
        elif self._config is not None and self._opened and cmd == Command.CONFIG:
            os.write(self.master, self._config)
        elif self._config is not None and self._opened and cmd == Command.ENABLE and len(pkt) >= 9:
            self._motors = pkt[5] != 0

    def tick(self) -> None:
        if self._opened and time.monotonic() >= self._next_sip:
            self._next_sip += 0.1
            self.send(encode_sip(MotorSIP(battery_decivolts=130, flags=int(self._motors))))


def python(script: str, *args: str) -> subprocess.Popen[str]:
    """``python -c SCRIPT ARGS`` with this checkout importable, its stdout a text pipe."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        [sys.executable, "-c", script, *args], stdout=subprocess.PIPE, text=True, env=env
    )


def p3dx_argv() -> list[str]:
    """How to run ``p3dx``: the installed script beside this interpreter, else ``-m tools``."""
    script = Path(sys.executable).with_name("p3dx")
    return [str(script)] if script.exists() else [sys.executable, "-m", "tools"]


def run_p3dx(*args: str, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """``p3dx ARGS`` to its end, output captured as text."""
    return subprocess.run([*p3dx_argv(), *args], capture_output=True, text=True, timeout=timeout)


def one_line(proc: subprocess.CompletedProcess[str]) -> str:
    """The one line ``proc`` wrote on stderr (asserted: one line, no traceback)."""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    return lines[0]


def tx_commands(capture: Path) -> list[tuple[int, int | None]]:
    """(command, value) of every packet the client sent, in order, from a capture.jsonl."""
    out = []
    for r in read_capture(capture).records:
        if r.direction == "tx":
            c = decode_command(r.raw)
            out.append((int(c.command), c.value))
    return out
