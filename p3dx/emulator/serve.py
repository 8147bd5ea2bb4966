"""Run an :class:`~p3dx.emulator.server.Emulator` on a pty or on TCP, with a clock.

Layer: ``p3dx.emulator`` (the I/O shell around the sans-I/O server). One thread per
server, named ``p3dx-emulator-pty`` / ``p3dx-emulator-tcp``, joined by
:meth:`EmulatorHandle.close`.

Clocks (DESIGN §5):

- ``"real"``: SIPs at absolute deadlines ``t0 + k·cycle``; a late wake-up skips the missed
  ticks (counted in ``counters.tick_overruns``) instead of sending them back to back. Each
  command applies at its arrival time: the model is advanced to it first. Set-points with no
  reply (PULSE, VEL, RVEL, STOP, VEL2) are kept with that time and applied in the next
  wake-up that needs the model, so a 10 Hz cycle runs its physics once
  (docs/emulator-pacing.md).
- a float ``N``: the same, N times faster (cycle ``0.1/N`` s of wall time).
- ``"lockstep"``: after each SIP the loop waits for the client's cycle to finish (an RVEL,
  VEL2, PULSE, STOP or CLOSE, or ``lockstep_timeout_s`` = 1 s after the SIP), then
  advances the model one cycle. Commands are answered as they arrive. A SIP dropped by a
  fault does not wait; while the link is cut the loop runs at one cycle per cycle of wall
  time. Emulated time stands still while no session is open. Runs repeat byte for byte
  when the client sends exactly one cycle end per SIP it receives, and only after it (a
  cycle end sent before the SIP it answers, e.g. together with OPEN, may land on either
  side of that SIP).

Serial-line realism on a pty (issue 8): the emulator keeps its own fd of the slave, so it
reads the termios speed the client set (pyserial's ``baudrate``) with ``tcgetattr``: on
every read of the client's bytes and when a packet starts on the line (never per byte; the
client may switch at any time, so no older look will do). When ``check_baud`` is on and
that speed differs from the robot's rate, bytes in both directions are lost (counted in
``baud_mismatch_bytes``), as on a real line at the wrong rate. A pty carries no wire time,
so bytes are judged at the client's speed when this thread reads them, with one exception:
a HOSTBAUD the client wrote at its old rate and then changed its rate (ARIA waits 10 ms) is
still heard if this thread, held up by the GIL or a busy CPU, reads it only after the
change (bytes up to the end of that HOSTBAUD are judged at the old rate, the rest at the
new one).

Rate at session end and autobaud (issue 14, docs/emulator-baud.md): the line goes back to
its start rate (the emulator's rate when it was served, 9600 for a fresh one) when a
session ends (CLOSE, a TCP client leaving or a cut TCP link), and, as the CONFIG's
AutoBaud = 2 says, a SYNC0 that arrives at another supported rate while no session is open
(or while the watchdog holds the robot: its host went silent) is answered at that rate.

Pacing (``pace``, default on in real time): byte k of a packet leaves no earlier than
``start + k`` byte times (10 bits each at the robot's rate, in emulated time), so a
16-sonar SIP (89 bytes) spans 93 ms at 9600 baud. A packet is written in a few bursts
spread evenly over its line time, at most ``_PACE_GRAIN_S`` (30 ms) apart, each carrying
the bytes due by then: the first byte at ``start`` (on the SIP's 100 ms schedule), the last
exactly at its line time, never a byte before its time. A SIP of up to 58 bytes is 3
writes at 9600 baud and 2 at 38400 and up (one per byte before issue 18, one per 8 ms
after its first round). A client sees gaps of at most 30 ms inside a packet, as through a
USB serial adapter (an FTDI chip's latency timer is 16 ms), well inside ARIA's 100 ms
packet-abandon time (docs/emulator-pacing.md). A cycle whose bytes would start more
than a quarter cycle late because the line is still busy (too much data for the rate, or
an earlier cycle sent late) is skipped (``line_busy_cycles``): the SIP schedule never
bunches up behind a late SIP. At most 2 KB wait unread on the client's side of a pty (a
serial driver's buffer): a client that opens it after a crashed one finds a few stale SIPs,
and later output is lost (``tx_dropped_bytes``).

Timed faults on the link (``delay``, ``split``) and pacing are emulated durations: at N x
they shrink N-fold in wall time with everything else, so a fault never looks like lost
SIPs to a client on the emulated clock.

TCP (issue 15): one client at a time. A connection with no session open (never
handshaken, or idle after CLOSE) is closed after ``handshake_timeout_s`` (5 s); a second
client is refused. Both get one ASCII line before the close (no 0xFA byte, so an ARCOS
deframer skips it), ``p3dx-emulator: refused: another session is open`` or
``p3dx-emulator: closed: no handshake within 5 s``, and the emulator logs it.

An in-process server shares the GIL with its client; Python's 5 ms switch interval can
then delay a tick by a few ms when the client computes. ``p3dx emulate`` in its own
process does not have that.
"""

from __future__ import annotations

import array
import contextlib
import errno
import fcntl
import logging
import math
import os
import select
import socket
import termios
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from types import MappingProxyType

from p3dx.emulator.server import Emulator, Output
from p3dx.errors import ConfigError, ProtocolError, TransportError
from p3dx.protocol import BAUD_TO_CODE, HEADER, Command, unframe

log = logging.getLogger(__name__)

ClockSpec = str | float
"""``"real"``, ``"lockstep"`` or a speed-up factor (``2.0`` = twice real time); checked at
run time (ConfigError), so a plain ``str`` from a CLI is fine."""

_BAUD_TO_TERMIOS = MappingProxyType(
    {
        9600: termios.B9600,
        19200: termios.B19200,
        38400: termios.B38400,
        57600: termios.B57600,
        115200: termios.B115200,
    }
)
_TERMIOS_TO_BAUD = MappingProxyType({v: k for k, v in _BAUD_TO_TERMIOS.items()})
_MAX_QUEUE_BYTES = 65536
_PTY_INPUT_LIMIT = 2048
_PACE_GRAIN_S = 0.030  # paced writes of one packet at most this far apart (wall s)
_MAX_START_LAG_CYCLES = 0.25  # a cycle starting later than this behind a busy line: skipped
_SYNC0 = HEADER + bytes((3, 0, 0, 0))  # SYNC0 (and PULSE): FA FB 03 00 00 00
_REFUSED = b"p3dx-emulator: refused: another session is open (one client at a time)\r\n"
_CLOSING_S = 1.0  # a refused or timed-out TCP client: its bytes are drained this long

# Commands a 10 Hz client sends between SIPs that have no reply: PULSE, VEL, RVEL, STOP,
# VEL2 (the serve loop may apply them late, at their arrival time: see _Runner._feed).
_SETPOINTS = frozenset(
    int(c) for c in (Command.PULSE, Command.VEL, Command.RVEL, Command.STOP, Command.VEL2)
)


def _setpoints_only(data: bytes) -> bool:
    """Whether ``data`` is whole ARCOS packets (by header and length) of set-point
    commands only; the checksums are the emulator's to judge when it applies them."""
    i, n = 0, len(data)
    while i < n:
        if n - i < 6 or data[i] != 0xFA or data[i + 1] != 0xFB:
            return False
        end = i + 3 + data[i + 2]
        if end > n or data[i + 3] not in _SETPOINTS:
            return False
        i = end
    return True


Tap = Callable[[str, float, bytes], None]
"""``tap(direction, t_monotonic, data)``: ``"tx"`` right after bytes are written to the
link, ``"rx"`` when bytes are read from it (before the emulator sees them)."""


def _hostbaud_prefix(data: bytes) -> int:
    """Length of the leading part of ``data`` that ends with a whole, valid HOSTBAUD packet
    (0 when there is none): what a client sent before it changed its own line rate."""
    end = 0
    i = data.find(HEADER)
    while 0 <= i <= len(data) - 3:
        n = data[i + 2] + 3
        if data[i + 3 : i + 4] == bytes((Command.HOSTBAUD,)) and i + n <= len(data):
            with contextlib.suppress(ProtocolError):
                unframe(data[i : i + n])
                end = i + n
        i = data.find(HEADER, i + 1)
    return end


def _parse_clock(clock: ClockSpec) -> tuple[bool, float]:
    """(lockstep, speed) from a clock spec. Raises ConfigError for anything else."""
    if clock == "lockstep":
        return True, 1.0
    if clock == "real":
        return False, 1.0
    if isinstance(clock, int | float) and not isinstance(clock, bool):
        speed = float(clock)
        if math.isfinite(speed) and 0.01 <= speed <= 1000.0:
            return False, speed
    raise ConfigError(f"clock must be 'real', 'lockstep' or a speed 0.01-1000, got {clock!r}")


@dataclass(slots=True)
class _Pending:
    due: float  # wall time the first byte may go
    data: bytes
    pos: int = 0
    start: float | None = None  # wall time transmission started (pacing)
    step: float = 0.0  # pacing: wall seconds between this packet's writes


class _Link:
    """The current connection: a pty master or a TCP socket, non-blocking."""

    def __init__(
        self, fd: int, *, sock: socket.socket | None = None, slave_fd: int | None = None
    ) -> None:
        self.fd = fd
        self.sock = sock
        self.slave_fd = slave_fd
        # Upper bound of the bytes unread on the client's side of the pty: the client only
        # ever lowers it, so FIONREAD is needed only when a write might pass the limit.
        self._unread_max = _PTY_INPUT_LIMIT

    def read(self) -> bytes | None:
        """Available bytes; None at EOF or a dead link."""
        try:
            data = self.sock.recv(4096) if self.sock is not None else os.read(self.fd, 4096)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO and self.sock is None:
                return b""  # pty with no slave open anywhere: nothing to read
            return None
        return data if data else None

    def write(self, data: bytes) -> int:
        """Write what fits now; returns the count (0 when the buffer is full).

        On a pty at most ``_PTY_INPUT_LIMIT`` bytes wait unread on the client's side, as
        in a serial driver's buffer, so a client that opens the port after a crashed one
        finds seconds of stale SIPs at most, not minutes.
        """
        try:
            if self.sock is not None:
                return self.sock.send(data)
            if self.slave_fd is not None:
                if self._unread_max + len(data) > _PTY_INPUT_LIMIT:
                    buf = array.array("i", [0])
                    fcntl.ioctl(self.slave_fd, termios.FIONREAD, buf, True)
                    self._unread_max = buf[0]
                room = _PTY_INPUT_LIMIT - self._unread_max
                if room <= 0:
                    return 0
                data = data[:room]
            n = os.write(self.fd, data)
            self._unread_max += n
            return n
        except (BlockingIOError, InterruptedError):
            return 0

    def client_baud(self) -> int | None:
        """The rate the client set on the pty (slave termios ospeed), or None (TCP)."""
        if self.slave_fd is None:
            return None
        try:
            speed = termios.tcgetattr(self.slave_fd)[5]
        except termios.error:
            return None
        return _TERMIOS_TO_BAUD.get(speed)


class _Runner:
    """The serve loop: one thread owning the link, the emulator and the clock."""

    def __init__(
        self,
        emulator: Emulator,
        *,
        kind: str,
        lockstep: bool,
        speed: float,
        lockstep_timeout_s: float,
        pace: bool,
        check_baud: bool,
        link: _Link | None = None,
        listener: socket.socket | None = None,
        handshake_timeout_s: float | None = None,
    ) -> None:
        self.emulator = emulator
        self.kind = kind
        self.lockstep = lockstep
        self.speed = speed
        self.lockstep_timeout_s = lockstep_timeout_s
        self.pace = pace
        self.check_baud = check_baud
        self.link = link
        self.listener = listener
        self.handshake_timeout_s = handshake_timeout_s
        self.queue: deque[_Pending] = deque()
        self.line_free_at = 0.0
        self._queued = False  # bytes enqueued since the last flush
        self._next_out: float | None = None  # wall time of the next write (last flush)
        self.stop = threading.Event()
        self.error: BaseException | None = None
        self.on_event: Callable[[str], None] | None = None
        self.taps: list[Tap] = []
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        # A pty's link never changes: its select list is built once.
        self._rlist = [self._wake_r] if link is None else [self._wake_r, link.fd]
        self._was_open = emulator.is_open
        self.start_baud_code = emulator.host_baud_code  # the line's rate between sessions
        self._rx_client_baud: int | None = None  # the client's speed at the last read
        self._idle_since: float | None = None  # TCP: connected with no session since then
        self._closing: list[tuple[socket.socket, float]] = []  # TCP: refused, being drained
        # real clocks: set-points not yet applied, with their emulated arrival time (s) and
        # the emulator's runtime controls then
        self._deferred: list[tuple[float, bytes, tuple[bool, bool, tuple[bool, bool]]]] = []
        self._wall0 = time.monotonic()
        self._sim0 = emulator.time_s
        self.thread = threading.Thread(target=self._main, name=f"p3dx-emulator-{kind}", daemon=True)

    # ---------------------------------------------------------------- time
    def sim_time(self) -> float:
        """Emulated seconds: the emulator's clock (lockstep) or scaled wall time."""
        if self.lockstep:
            return self.emulator.time_s
        return self._sim0 + (time.monotonic() - self._wall0) * self.speed

    def _sync(self) -> None:
        """Real clocks: the model up to now, the deferred set-points applied on the way."""
        if not self.lockstep:
            if self._deferred:
                self._run_deferred()
            dt = self.sim_time() - self.emulator.time_s
            if dt > 0:
                self.emulator.advance(dt)

    def _run_deferred(self) -> None:
        """Apply the set-points read since the last sync, each at its arrival time: the
        model is advanced to that time first, so the physics is what an immediate
        application gives, done in the next wake-up that needs the model anyway."""
        em = self.emulator
        deferred, self._deferred = self._deferred, []
        for t, data, controls in deferred:
            # the runtime controls as they were when the bytes came (one set since, e.g.
            # disconnect(), applies after them, as it would have without the deferral)
            with em.controls_as(controls):
                dt = t - em.time_s
                if dt > 0:
                    em.advance(dt)
                self._enqueue(em.feed_out(data))

    # ---------------------------------------------------------------- events
    def _event(self, text: str) -> None:
        log.info("%s", text)
        if self.on_event is not None:
            try:
                self.on_event(text)
            except Exception:  # a listener must not kill the server
                log.exception("emulator event listener failed")

    def _tap(self, direction: str, data: bytes) -> None:
        if not self.taps:
            return
        now = time.monotonic()
        for tap in list(self.taps):
            try:
                tap(direction, now, data)
            except Exception:  # a tap must not kill the server
                log.exception("emulator tap failed")

    # ---------------------------------------------------------------- line rate
    def _byte_s(self) -> float:
        """Wall seconds per paced byte (10 bits at the robot's rate, emulated), 0 unpaced."""
        return 10.0 / (self.emulator.baud * self.speed) if self.pace else 0.0

    def _line_backlog_s(self) -> float:
        """Seconds of paced output still ahead of the line (0 when idle or unpaced)."""
        if not self.pace:
            return 0.0
        byte_s = self._byte_s()
        now = time.monotonic()
        busy = max(0.0, self.line_free_at - now)
        for p in self.queue:
            if p.start is not None:
                busy = max(busy, p.start + len(p.data) * byte_s - now)
            else:
                busy += len(p.data) * byte_s
        return busy

    def _client_speed(self) -> int | None:
        """The client's termios speed now (None: TCP or unknown). Read when a packet starts
        and on every read (tens of times a second, never per byte): a cached value would
        judge a packet at the rate the client had before it switched."""
        link = self.link
        if link is None or link.slave_fd is None:
            return None
        return link.client_baud()

    def _baud_ok(self) -> bool:
        if not self.check_baud or self.link is None:
            return True
        client = self._client_speed()
        return client is None or client == self.emulator.baud

    def _set_rate(self, code: int, why: str) -> None:
        em = self.emulator
        if code != em.host_baud_code:
            old = em.baud
            em.host_baud_code = code
            self._event(f"line at {em.baud} baud (was {old}): {why}")

    def _autobaud_at(self, data: bytes, client_baud: int) -> int | None:
        """Where a SYNC0 the robot detects at the client's rate starts in ``data``, or None.

        AutoBaud = 2: the robot listens at every rate while no session is open, and while
        its watchdog holds it (the host went silent, e.g. crashed after a HOSTBAUD)."""
        em = self.emulator
        if client_baud not in BAUD_TO_CODE or not em.link_up:
            return None
        if em.is_open and not em.watchdog_tripped:
            return None
        i = data.find(_SYNC0)
        return None if i < 0 else i

    # ---------------------------------------------------------------- output
    def _enqueue(self, out: Output) -> None:
        now = time.monotonic()
        due = now
        for delay, chunk in out:
            due += delay / self.speed  # emulated seconds (fault delay, split) -> wall
            if chunk:
                self.queue.append(_Pending(due, chunk))
                self._queued = True
        queued = sum(len(p.data) - p.pos for p in self.queue)
        while queued > _MAX_QUEUE_BYTES and self.queue:
            dropped = self.queue.popleft()
            queued -= len(dropped.data) - dropped.pos
            self.emulator.counters.tx_dropped_bytes += len(dropped.data) - dropped.pos

    @staticmethod
    def _paced_wake(head: _Pending, byte_s: float, now: float) -> float:
        """When to write more of ``head``: its next write time after ``now``.

        A packet's writes are spread evenly over its line time, ``step`` apart (at most
        ``_PACE_GRAIN_S``), the last exactly at its last byte's time, never before the
        next byte is due: the loop wakes a few times per packet (3 for a 9600-baud SIP,
        2 at 38400 and up) rather than once per byte.
        """
        start: float = head.start  # type: ignore[assignment]
        t = start + head.pos * byte_s  # the next byte's time
        step = head.step
        if step > 0.0:
            grid = start + (math.floor((now - start) / step) + 1) * step
            t = max(t, min(grid, start + (len(head.data) - 1) * byte_s))
        return t

    def _maybe_flush(self) -> float | None:
        """:meth:`_flush` when bytes were enqueued or a write is due, else the next write
        time the last flush found (the loop runs this twice per wake-up)."""
        nxt = self._next_out
        if self._queued or (nxt is not None and time.monotonic() >= nxt):
            return self._flush()
        return nxt

    def _flush(self) -> float | None:
        """Write every byte that is due; return the wall time of the next one, or None
        (also kept as ``_next_out``)."""
        self._queued = False
        self._next_out = nxt = self._flush_due()
        return nxt

    def _flush_due(self) -> float | None:
        link = self.link
        queue = self.queue
        if link is None:
            queue.clear()
            return None
        if not queue:
            return None
        now = time.monotonic()
        byte_s = self._byte_s()
        while queue:
            head = queue[0]
            if head.due > now:
                return head.due
            if head.start is None:
                head.start = max(head.due, self.line_free_at) if byte_s else now
                if not self._baud_ok():
                    # Wrong rate on the line: the client gets no usable bytes.
                    self.emulator.counters.baud_mismatch_bytes += len(head.data)
                    queue.popleft()
                    continue
                if byte_s:
                    span = (len(head.data) - 1) * byte_s  # first to last byte, wall s
                    head.step = span / max(1, math.ceil(span / _PACE_GRAIN_S - 1e-9))
            end = len(head.data)
            if byte_s:
                end = min(end, int((now - head.start) / byte_s + 1e-6) + 1)
                if end <= head.pos:
                    return self._paced_wake(head, byte_s, now)
            try:
                n = link.write(head.data[head.pos : end])
            except OSError:
                # The peer went away between the select and the write (a TCP client
                # resetting, a pty torn down): end that connection, never the serve loop.
                self.emulator.counters.tx_dropped_bytes += sum(len(p.data) - p.pos for p in queue)
                queue.clear()
                if self.listener is not None:
                    self._drop_client("client left")
                return None
            if n == 0:
                # Buffer full (nobody reading): the bytes are lost, as on a serial line.
                self.emulator.counters.tx_dropped_bytes += len(head.data) - head.pos
                queue.popleft()
                continue
            if self.taps:
                self._tap("tx", head.data[head.pos : head.pos + n])
            head.pos += n
            if head.pos < len(head.data):
                if byte_s:
                    return self._paced_wake(head, byte_s, now)
                return now  # partial write: retry at once
            if byte_s:
                self.line_free_at = head.start + len(head.data) * byte_s
            queue.popleft()
        return None

    # ---------------------------------------------------------------- input
    def _read_link(self) -> None:
        link = self.link
        if link is None:
            return
        data = link.read()
        if data is None:
            self._drop_client("client left")
            return
        if not data:
            return
        client = self._client_speed() if self.check_baud else None
        before, self._rx_client_baud = self._rx_client_baud, client
        self._tap("rx", data)
        if before is not None and client != before:
            # The client changed its rate since the last read; a HOSTBAUD in these bytes
            # went out at the old rate (the client switches after it), the rest at the new.
            k = _hostbaud_prefix(data)
            if k:
                self._feed(data[:k], before)
                data = data[k:]
        self._feed(data, client)

    def _feed(self, data: bytes, client_baud: int | None) -> None:
        """Hand bytes the client sent at ``client_baud`` (None = unknown/TCP) to the robot,
        or count them lost when that is not the robot's rate (unless autobaud hears a
        SYNC0 in them: then the robot takes that rate from the SYNC0 on)."""
        if not data:
            return
        em = self.emulator
        if (
            not self.lockstep
            and em.is_open
            and (client_baud is None or client_baud == em.baud)
            and not em.rx_pending
            and _setpoints_only(data)
        ):
            # A 10 Hz client's VEL/RVEL (or PULSE) between SIPs: no reply to send, so the
            # model is not advanced for it now but at the next tick (or read that needs
            # it), from this arrival time: one physics pass per cycle, not two.
            self._deferred.append((self.sim_time(), data, em.controls()))
            return
        self._sync()
        if client_baud is not None and client_baud != em.baud:
            k = self._autobaud_at(data, client_baud)
            if k is None:
                em.counters.baud_mismatch_bytes += len(data)
                return
            em.counters.baud_mismatch_bytes += k
            self._set_rate(
                BAUD_TO_CODE[client_baud],
                f"autobaud: SYNC0 at {client_baud} baud"
                + (" (watchdog: the host went silent)" if em.is_open else ""),
            )
            data = data[k:]
        self._enqueue(em.feed_out(data))

    # ---------------------------------------------------------------- TCP clients
    def _accept(self) -> None:
        assert self.listener is not None
        try:
            sock, addr = self.listener.accept()
        except (BlockingIOError, InterruptedError):
            return
        if self.link is not None:
            self._event(
                f"refused a second client from {addr[0]}:{addr[1]}: another session "
                "is open (one client at a time)"
            )
            self._send_off(sock, _REFUSED)
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.link = _Link(sock.fileno(), sock=sock)
        self._idle_since = time.monotonic()
        self._event(f"client connected from {addr[0]}:{addr[1]}")

    def _send_off(self, sock: socket.socket, line: bytes) -> None:
        """Tell a TCP client why in one line, end our side, and drain its bytes for a while
        (closing a socket with unread input would reset it before the line is read)."""
        with contextlib.suppress(OSError):
            sock.setblocking(False)
            sock.send(line)
            sock.shutdown(socket.SHUT_WR)
        self._closing.append((sock, time.monotonic() + _CLOSING_S))

    def _drain_closing(self, ready: list[int]) -> None:
        now = time.monotonic()
        keep = []
        for sock, until in self._closing:
            done = now >= until
            if not done and sock.fileno() in ready:
                try:
                    done = not sock.recv(4096)
                except (BlockingIOError, InterruptedError):
                    pass
                except OSError:
                    done = True
            if done:
                with contextlib.suppress(OSError):
                    sock.close()
            else:
                keep.append((sock, until))
        self._closing = keep

    def _drop_client(self, reason: str, line: bytes | None = None) -> None:
        link = self.link
        if link is None or link.sock is None:
            return
        # Session and event first, socket second: once the client sees EOF the robot is
        # waiting and the disconnect has been reported.
        self._sync()  # what the client sent before it left is applied first
        self.emulator.end_session(reason)
        self.link = None
        self._idle_since = None
        self.queue.clear()
        self._event(f"client disconnected ({reason})")
        if line is not None:
            self._send_off(link.sock, line)
        else:
            with contextlib.suppress(OSError):
                link.sock.close()

    def _idle_deadline(self) -> float | None:
        """TCP: when a connection with no session open is closed (None: not now)."""
        if self._idle_since is None or self.handshake_timeout_s is None:
            return None
        return self._idle_since + self.handshake_timeout_s

    def _check_idle(self) -> None:
        deadline = self._idle_deadline()
        if deadline is not None and time.monotonic() >= deadline:
            t = self.handshake_timeout_s
            self._drop_client(
                f"no handshake within {t:g} s",
                f"p3dx-emulator: closed: no handshake within {t:g} s\r\n".encode(),
            )

    def _check_cut(self) -> None:
        """TCP: a cut link closes the connection (the next client starts a new session)."""
        if self.listener is not None and not self.emulator.link_up:
            if self.link is not None:
                self._drop_client("link cut by fault")
            else:
                self._sync()
                self.emulator.end_session("link cut with no client")

    # ---------------------------------------------------------------- the wait
    def _wait(self, deadline: float | None) -> None:
        """Block until input, the next due byte, ``deadline`` or close; handle what came.

        Per wake-up: one select, the writes that are due (flushed only when bytes were
        enqueued or a write time came), the input; nothing is rebuilt or re-read that
        cannot have changed.
        """
        wake = deadline
        next_out = self._maybe_flush()
        if next_out is not None and (wake is None or next_out < wake):
            wake = next_out
        listener = self.listener
        link = self.link
        if listener is None:
            rlist = self._rlist if link is not None else [self._wake_r]
        else:
            if self._idle_since is not None:
                idle = self._idle_deadline()
                if idle is not None and (wake is None or idle < wake):
                    wake = idle
            rlist = [self._wake_r, listener.fileno()]
            if link is not None:
                rlist.append(link.fd)
            if self._closing:
                rlist.extend(sock.fileno() for sock, _ in self._closing)
                drain = time.monotonic() + 0.1
                wake = drain if wake is None else min(wake, drain)
        timeout = None if wake is None else max(0.0, wake - time.monotonic())
        try:
            ready, _, _ = select.select(rlist, [], [], timeout)
        except InterruptedError:
            return
        if not ready and listener is None and self.queue:
            ready = self._paced_writes(rlist, deadline)
        if ready:
            if self._wake_r in ready:
                with contextlib.suppress(OSError):
                    os.read(self._wake_r, 64)
            if listener is not None:
                if self._closing:
                    self._drain_closing(ready)
                if listener.fileno() in ready:
                    self._accept()
            if link is not None and link.fd in ready:
                self._read_link()
        elif self._closing:
            self._drain_closing(ready)
        if listener is not None:
            self._check_cut()
        self._maybe_flush()
        self._check_session()
        if self._idle_since is not None:
            self._check_idle()

    def _paced_writes(self, rlist: list[int], deadline: float | None) -> list[int]:
        """A pty's paced packet between its writes: write what is due, wait for the next
        write, again, while nothing comes in and the next write is before ``deadline``.

        A paced wake-up is then one select and one write, not a pass of the whole loop
        (about a third of the emulator's CPU at 9600 baud went to those passes). Returns
        the fds that became readable (empty: back to the loop for the rest).
        """
        while True:
            nxt = self._maybe_flush()
            if nxt is None or self._queued or (deadline is not None and nxt >= deadline):
                return []
            timeout = nxt - time.monotonic()
            if timeout <= 0.0:
                return []  # due now (a partial write): the loop retries
            try:
                ready, _, _ = select.select(rlist, [], [], timeout)
            except InterruptedError:
                return []
            if ready:
                return ready

    def _check_session(self) -> None:
        """Report sessions opening and closing (the only 'connect' a pty can see); at a
        session's end the line goes back to its start rate (docs/emulator-baud.md)."""
        em = self.emulator
        now_open = em.is_open
        if now_open != self._was_open:
            self._was_open = now_open
            self._event("session opened" if now_open else "session closed")
            if self.link is not None and self.link.sock is not None:
                self._idle_since = None if now_open else time.monotonic()
            # Not while a new handshake is under way (a SYNC0 read together with the CLOSE
            # was heard at the current rate: autobaud keeps it).
            if not now_open and em.state == "waiting":
                self._set_rate(self.start_baud_code, "back at the start rate (session ended)")

    # ---------------------------------------------------------------- loops
    def _main(self) -> None:
        try:
            if self.lockstep:
                self._loop_lockstep()
            else:
                self._loop_real()
        except BaseException as exc:  # keep the error for close(); never die silently
            self.error = exc
            log.exception("emulator serve loop failed")

    def _loop_real(self) -> None:
        em = self.emulator
        period = em.cycle_s / self.speed
        max_lag = _MAX_START_LAG_CYCLES * period
        next_tick: float | None = None
        while not self.stop.is_set():
            self._wait(next_tick)
            if self.stop.is_set():
                break
            now = time.monotonic()
            if not em.is_open:
                next_tick = None
                continue
            if next_tick is None:
                next_tick = now + period
                continue
            if now >= next_tick:
                self._sync()
                out = em.tick_out()
                if out and self._line_backlog_s() > max_lag:
                    # The line is still busy with earlier cycles (too slow a baud rate for
                    # this much data, or a late cycle): skipped, not sent late behind them.
                    em.counters.line_busy_cycles += 1
                else:
                    self._enqueue(out)
                self._check_cut()
                next_tick += period
                if now >= next_tick:
                    missed = int((now - next_tick) / period) + 1
                    em.counters.tick_overruns += missed
                    next_tick += missed * period
        self._sync()  # set-points read since the last tick count (and show in the counters)

    def _loop_lockstep(self) -> None:
        em = self.emulator
        while not self.stop.is_set():
            if not em.is_open:
                self._wait(None)
                continue
            if not em.link_up:
                end = time.monotonic() + em.cycle_s
                while not self.stop.is_set() and time.monotonic() < end:
                    self._wait(end)
                em.tick_out()  # counted as lost; keeps the fault generators in step
                em.advance(em.cycle_s)
                continue
            em.take_cycle_end()
            out = em.tick_out()
            self._check_cut()
            if out:
                self._enqueue(out)
                deadline = time.monotonic() + self.lockstep_timeout_s + sum(d for d, _ in out)
                ended = False
                while not self.stop.is_set() and em.is_open:
                    self._wait(deadline)
                    ended = em.take_cycle_end() or ended
                    if (ended and not self.queue) or time.monotonic() >= deadline:
                        break
            else:
                self._wait(time.monotonic())  # poll input, never block
            if em.is_open:
                em.advance(em.cycle_s)

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> None:
        self.thread.start()

    def close(self) -> None:
        self.stop.set()
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")
        if self.thread.is_alive() and threading.current_thread() is not self.thread:
            self.thread.join(timeout=5.0)
        if self.link is not None and self.link.sock is not None:
            with contextlib.suppress(OSError):
                self.link.sock.close()
        for sock, _ in self._closing:
            with contextlib.suppress(OSError):
                sock.close()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)


class EmulatorHandle:
    """A running emulator: where to connect, its clock, and ``close()`` (idempotent).

    Attributes:
        emulator: the :class:`Emulator` (inspection, runtime fault controls).
        path: the pty slave path (pty servers), else None.
        address: ``(host, port)`` actually bound (TCP servers), else None.
        url: what :func:`p3dx.connect` takes (the path, or ``socket://host:port``).
    """

    def __init__(
        self,
        runner: _Runner,
        *,
        path: str | None = None,
        address: tuple[str, int] | None = None,
        fds: tuple[int, ...] = (),
        listener: socket.socket | None = None,
    ) -> None:
        self._runner = runner
        self.emulator = runner.emulator
        self.path = path
        self.address = address
        self.url = path if path is not None else f"socket://{address[0]}:{address[1]}"  # type: ignore[index]
        self._fds = fds
        self._listener = listener
        self._closed = False
        self._lock = threading.Lock()

    @property
    def lockstep(self) -> bool:
        """Whether this server runs the lockstep clock."""
        return self._runner.lockstep

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the serve loop, if any."""
        return self._runner.error

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` has run."""
        return self._closed

    def sim_time(self) -> float:
        """Seconds of emulated time (the lockstep clock, or scaled wall time)."""
        return self._runner.sim_time()

    def on_event(self, callback: Callable[[str], None] | None) -> None:
        """Call ``callback(text)`` on connects and disconnects (from the serve thread)."""
        self._runner.on_event = callback

    def add_tap(self, tap: Tap) -> None:
        """Call ``tap(direction, t_monotonic, data)`` for every chunk written ("tx") or
        read ("rx") on the link, from the serve thread (keep it quick)."""
        self._runner.taps.append(tap)

    def close(self) -> None:
        """Stop the loop, join its thread and close the pty or sockets. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._runner.close()
        if self._listener is not None:
            with contextlib.suppress(OSError):
                self._listener.close()
        for fd in self._fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        log.info("emulator stopped (%s)", self.url)

    def __enter__(self) -> EmulatorHandle:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"<EmulatorHandle {self.url} {'closed' if self._closed else 'running'}>"


def serve_pty(
    emulator: Emulator | None = None,
    *,
    clock: ClockSpec = "real",
    pace: bool | None = None,
    check_baud: bool = True,
    lockstep_timeout_s: float = 1.0,
) -> EmulatorHandle:
    """Serve ``emulator`` (default: a fresh :class:`Emulator`) on a new pty.

    The slave is in raw mode at the robot's rate; its path (``handle.path``, e.g.
    ``/dev/pts/7``) is what a client opens. ``pace`` (default: on for ``clock="real"``)
    paces output at the link rate; ``check_baud`` loses bytes while the client's termios
    speed differs from the robot's HOSTBAUD rate.

    Raises:
        ConfigError: a bad clock or timeout.
        TransportError: no pty could be made.
    """
    lockstep, speed = _parse_clock(clock)
    _check_timeout(lockstep_timeout_s)
    em = emulator if emulator is not None else Emulator()
    try:
        master, slave = os.openpty()
    except OSError as exc:
        raise TransportError(f"cannot create a pty: {exc.strerror}") from exc
    try:
        tty.setraw(slave)
        attrs = termios.tcgetattr(slave)
        attrs[4] = attrs[5] = _BAUD_TO_TERMIOS[em.baud]
        termios.tcsetattr(slave, termios.TCSANOW, attrs)
        os.set_blocking(master, False)
        path = os.ttyname(slave)
    except (OSError, termios.error) as exc:
        os.close(master)
        os.close(slave)
        raise TransportError(f"cannot set up the pty: {exc}") from exc
    runner = _Runner(
        em,
        kind="pty",
        lockstep=lockstep,
        speed=speed,
        lockstep_timeout_s=lockstep_timeout_s,
        pace=(not lockstep and speed == 1.0) if pace is None else pace,
        check_baud=check_baud,
        link=_Link(master, slave_fd=slave),
    )
    handle = EmulatorHandle(runner, path=path, fds=(master, slave))
    runner.start()
    log.info("emulator on pty %s (%s clock)", path, "lockstep" if lockstep else f"{speed:g}x")
    return handle


def serve_tcp(
    host: str = "127.0.0.1",
    port: int = 8101,
    *,
    emulator: Emulator | None = None,
    clock: ClockSpec = "real",
    lockstep_timeout_s: float = 1.0,
    handshake_timeout_s: float | None = 5.0,
) -> EmulatorHandle:
    """Serve ``emulator`` on TCP ``host:port`` (MobileSim's 8101; ``port=0`` picks one).

    One client at a time: a second connection gets the line ``p3dx-emulator: refused:
    another session is open (one client at a time)`` and is closed; when the client leaves
    its session ends (as CLOSE) and the server waits for the next one. A connection with no
    session open for ``handshake_timeout_s`` wall seconds (never handshaken, or idle after
    CLOSE) is closed the same way (``p3dx-emulator: closed: no handshake within 5 s``), so
    no idle connection holds the emulator; ``None`` keeps it forever.

    Raises:
        ConfigError: a bad clock, timeout or port number.
        TransportError: the address cannot be bound (in use, bad host).
    """
    lockstep, speed = _parse_clock(clock)
    _check_timeout(lockstep_timeout_s)
    if handshake_timeout_s is not None and not (
        isinstance(handshake_timeout_s, int | float)
        and math.isfinite(handshake_timeout_s)
        and 0 < handshake_timeout_s <= 3600
    ):
        raise ConfigError(
            f"handshake timeout must be in (0, 3600] s or None, got {handshake_timeout_s!r}"
        )
    if not isinstance(port, int) or not 0 <= port <= 65535:
        raise ConfigError(f"TCP port must be 0-65535, got {port!r}")
    em = emulator if emulator is not None else Emulator()
    try:
        listener = socket.create_server((host, port), reuse_port=False, backlog=4)
    except OSError as exc:
        # os.strerror: create_server's strerror adds "(while attempting to bind on ...)"
        reason = os.strerror(exc.errno) if exc.errno else str(exc)
        if exc.errno == errno.EADDRINUSE:
            other = port + 1 if port < 65535 else 0
            reason += f" (another emulator or MobileSim?); try another port: {host}:{other}"
        raise TransportError(f"cannot listen on {host}:{port}: {reason}") from exc
    listener.setblocking(False)
    bound = listener.getsockname()
    address = (str(bound[0]), int(bound[1]))
    runner = _Runner(
        em,
        kind="tcp",
        lockstep=lockstep,
        speed=speed,
        lockstep_timeout_s=lockstep_timeout_s,
        pace=False,
        check_baud=False,
        listener=listener,
        handshake_timeout_s=handshake_timeout_s,
    )
    handle = EmulatorHandle(runner, address=address, listener=listener)
    runner.start()
    log.info(
        "emulator on tcp %s:%d (%s clock)", *address, "lockstep" if lockstep else f"{speed:g}x"
    )
    return handle


def _check_timeout(value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and 0 < value <= 60):
        raise ConfigError(f"lockstep timeout must be in (0, 60] s, got {value!r}")


__all__ = ["ClockSpec", "EmulatorHandle", "Tap", "serve_pty", "serve_tcp"]
