"""ARCOS session: handshake, one reader thread, write lock, keep-alive, taps (client layer).

:class:`ArcosClient` speaks wire units (it hands :class:`~p3dx.protocol.MotorSIP` objects
up); :mod:`p3dx.robot` turns them into SI. The client takes an already-open
:class:`~p3dx.transport.Transport` (it never opens ports itself) and:

* connects as docs/arcos-protocol.md §2 describes: flush, SYNC0/1/2 with per-step timeouts
  and bounded retries; a SIP where an echo was expected means a session left open by an
  earlier client, which is CLOSEd before starting over; on a serial line, a fallback over
  baud rates (CLOSE at each, for a robot left at another rate); SYNC2 identity; OPEN;
  CONFIG with retries inside a 1 s budget (absent CONFIG is not fatal); optionally a
  HOSTBAUD switch (§2.3 step 5) with revert if the robot does not answer;
* runs ONE reader thread ("p3dx-reader") that deframes, decodes, calls taps and listeners
  (their exceptions are logged and counted apart from I/O errors), publishes the latest SIP
  behind a condition, sends a PULSE when nothing was sent for ``keepalive_s``, and declares
  the link lost when no SIP arrived for ``link_timeout_s`` (or on an I/O error): it then
  commands VEL 0 / RVEL 0 / CLOSE, closes the port and wakes waiters with LinkLostError;
* keeps a per-instance ring buffer of the last frames, attached as a note to errors;
* ``close()``: VEL 0, RVEL 0, then SONAR 0 and VEL 0, RVEL 0 again (if sonar was on),
  CLOSE, join the thread, close the port. Idempotent; used by ``__exit__`` and on every
  failure path of ``connect``.

Time: the injected ``clock`` stamps taps and SIP receive times (inject the lockstep
emulator's sim time to get emulated time); every timeout uses real ``time.monotonic``.

Lockstep emulator (DESIGN §5): it advances one cycle per "cycle end" (RVEL, VEL2, PULSE,
STOP, CLOSE). The client's own waits (CONFIG, enable, baud switch) send exactly one cycle
end per SIP they consume, a frame lost to a bad checksum is answered with PULSE (ARIA runs
its cycle anyway when the SIP does not come), and ``close()`` lets the SIP of a preceding
``stop()`` arrive first. Callers keep to the same rule (one RVEL per SIP), and a lockstep
session gives the same capture, byte for byte and time stamp for time stamp, every run.
With ``lockstep=True`` nothing is sent by the wall clock either, so a starved process (a
busy machine, a slow callback) cannot end a cycle early: no keep-alive PULSE (any PULSE
ends a cycle), no stop after a "pause" (a starved reader looks paused), and the SYNC,
OPEN, CONFIG and baud-switch waits answer replies and SIPs, not timers (the emulator waits
for the client anyway, up to its own lockstep timeout).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import queue
import select
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace

from p3dx.errors import (
    ConnectError,
    ConnectionTimeout,
    HandshakeError,
    LinkLostError,
    NotConnectedError,
    P3dxError,
    ProtocolError,
    TransportError,
)
from p3dx.protocol import (
    BAUD_CODES,
    BAUD_TO_CODE,
    Command,
    ConfigPacket,
    Deframer,
    Flags,
    Identity,
    MotorSIP,
    PacketType,
    decode_command,
    decode_config,
    decode_identity,
    decode_sip,
    encode_command,
)
from p3dx.protocol.codec import _mutable_twin
from p3dx.transport import Transport

log = logging.getLogger(__name__)

Clock = Callable[[], float]
"""Returns seconds; only differences matter (``time.monotonic`` or an emulator's sim time)."""
Tap = Callable[[str, float, bytes, object | None], None]
"""``tap(direction, t_s, raw, packet)``: every packet in ("rx") and out ("tx")."""
Listener = Callable[[float, bytes, object | None], None]
"""``listener(t_s, raw, decoded)`` for packets of the types it was registered for."""

#: ARIA's order for a robot left at another rate (docs/arcos-protocol.md §2.3 step 2).
FALLBACK_BAUDS: tuple[int, ...] = (9600, 38400, 115200, 19200, 57600)
_SIP_CYCLE_S = 0.1
#: SYNC2's robot name from the p3dx emulator (``p3dx.emulator.Emulator``): ``lockstep`` only
#: applies to it
_EMULATOR_NAME = "p3dx-emulator"
_PULSE = encode_command(Command.PULSE)
_CONFIG = encode_command(Command.CONFIG, 1)
_CLOSE = encode_command(Command.CLOSE, 1)
_STOP_PACKETS = encode_command(Command.VEL, 0) + encode_command(Command.RVEL, 0)
_SONAR_OFF = encode_command(Command.SONAR, 0)
_SYNC = tuple(encode_command(c) for c in (Command.SYNC0, Command.SYNC1, Command.SYNC2))
_SONAR_FLAGS = int(Flags.SONARS)  # a plain int: an IntFlag operation costs a Python call
_T_SIP_STOPPED = int(PacketType.SIP_STOPPED)
_T_SIP_MOVING = int(PacketType.SIP_MOVING)
_T_CONFIG = int(PacketType.CONFIG)
_T_IDENTITY = int(PacketType.IDENTITY)
_T_RESET = int(PacketType.RESET)
_T_RESET_DATA = int(PacketType.RESET_DATA)
_C_SONAR = int(Command.SONAR)
_DEBUG = logging.DEBUG
_HAS_POLL = hasattr(select, "poll")


def _read_failure(exc: Exception) -> str:
    """Why a read ended the link, without the port's name (the error adds it once): the
    transport's "link closed by the other end (...)" as it is, anything else as a failed
    read."""
    text = str(exc)
    if text.startswith("cannot read from ") and ": " in text:
        text = text.split(": ", 1)[1]
    return text if text.startswith("link ") else f"read failed: {text}"


def _is_sip_type(ptype: int) -> bool:
    """ARIA counts any (type & 0xF0) == 0x30 as a SIP; only 0x32/0x33 decode as one."""
    return (ptype & 0xF0) == 0x30


class _PipeGate:
    """A thread's wake-up pipe for :meth:`ArcosClient.wait_sip` (one per waiting thread).

    The reader wakes a waiter with ``os.write``, which gives the GIL up *before* the system
    call: a waiter woken on the reader's CPU preempts it there and finds the GIL free. A
    plain lock release keeps the GIL until the reader's next blocking call, so that waiter
    would block once more, on the GIL (a second wake-up per SIP, and latency). The fds
    live as long as the object: a reader still holding a popped gate keeps it alive.
    """

    __slots__ = ("__weakref__", "_poll", "_r", "_w")

    def __init__(self) -> None:
        r, w = os.pipe()
        os.set_blocking(r, False)
        os.set_blocking(w, False)
        self._r, self._w = r, w
        self._poll = select.poll()
        self._poll.register(r, select.POLLIN)

    def wait(self, timeout_s: float) -> None:
        """Block until :meth:`open` or ``timeout_s`` s; a wake-up left over from an earlier
        wait returns at once (the caller looks again)."""
        if self._poll.poll(timeout_s * 1000.0):
            try:  # noqa: SIM105 (per SIP: no context manager)
                os.read(self._r, 64)
            except OSError:
                pass

    def open(self) -> None:
        """Wake the thread waiting on this gate (never raises)."""
        try:  # noqa: SIM105 (the reader's hot path: no context manager)
            os.write(self._w, b"!")
        except OSError:  # full (a wake-up is pending anyway)
            pass

    def __del__(self) -> None:
        for fd in (self._r, self._w):
            with contextlib.suppress(OSError):
                os.close(fd)


class _LockGate:
    """The same with a lock (no ``select.poll``): released by the waker."""

    __slots__ = ("_lock",)

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._lock.acquire()

    def wait(self, timeout_s: float) -> None:
        self._lock.acquire(True, timeout_s)

    def open(self) -> None:
        with contextlib.suppress(RuntimeError):
            self._lock.release()


_GATES = threading.local()


def _thread_gate() -> _PipeGate | _LockGate:
    """The calling thread's gate (made on its first wait)."""
    if not _HAS_POLL:
        return _LockGate()
    gate: _PipeGate | None = getattr(_GATES, "gate", None)
    if gate is None:
        gate = _GATES.gate = _PipeGate()
    return gate


@dataclass(frozen=True, slots=True)
class ConnectSettings:
    """How hard :meth:`ArcosClient.connect` tries (all times in real seconds).

    Attributes:
        baud: the first rate to try (bit/s).
        fallback_bauds: further rates on a serial line (``()`` = none); ignored on TCP.
        step_timeout_s: wait for each SYNC echo / reply.
        tries_first: SYNC attempts without a reply at the first rate before moving on.
        tries_fallback: the same at each fallback rate.
        total_timeout_s: hard cap on the whole handshake (ConnectionTimeout after it).
        config_budget_s: how long after OPEN to wait for the CONFIG reply (resent every
            200 ms); without it the client goes on with the parameter table.
        open_pause_s: pause between the SYNC2 reply and OPEN (ARIA waits one cycle; a
            robot needs none, so the default is 0).
        max_stale_closes: stale sessions closed before giving up (robot keeps streaming).
        switch_baud: after CONFIG with AutoBaud 2 on a serial line, switch to this rate with
            HOSTBAUD (docs/arcos-protocol.md §2.3 step 5); ``None`` = stay at the connect rate.
        switch_timeout_s: revert to the old rate when no packet arrives this soon.
    """

    baud: int = 9600
    fallback_bauds: tuple[int, ...] = FALLBACK_BAUDS
    step_timeout_s: float = 0.3
    tries_first: int = 3
    tries_fallback: int = 2
    total_timeout_s: float = 10.0
    config_budget_s: float = 1.0
    open_pause_s: float = 0.0
    max_stale_closes: int = 3
    switch_baud: int | None = None
    switch_timeout_s: float = 0.9

    def __post_init__(self) -> None:
        for name in ("step_timeout_s", "total_timeout_s", "config_budget_s", "switch_timeout_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {v!r}")
        if self.tries_first < 1 or self.tries_fallback < 1:
            raise ValueError("tries_first and tries_fallback must be >= 1")
        for b in (self.baud, *self.fallback_bauds):
            if b not in BAUD_TO_CODE:
                raise ValueError(f"baud {b} is not a Pioneer rate {tuple(BAUD_CODES.values())}")
        if self.switch_baud is not None and self.switch_baud not in BAUD_TO_CODE:
            raise ValueError(
                f"switch_baud {self.switch_baud} is not a Pioneer rate {tuple(BAUD_CODES.values())}"
            )

    def plan(self, serial_line: bool) -> tuple[int, ...]:
        """The rates to try in order: the first, then the fallbacks not yet listed."""
        if not serial_line:
            return (self.baud,)
        out = [self.baud]
        out.extend(b for b in self.fallback_bauds if b not in out)
        return tuple(out)


class LostSips:
    """Lost SIPs from elapsed time against SIPs received (one SIP per ``cycle_s`` slot).

    Each SIP takes the next slot of the robot's schedule, or a later one when it comes
    more than 3/4 of a cycle after its predecessor's slot; the slots skipped count as lost
    only once the *next* SIP confirms them. A SIP that comes within a quarter cycle of the
    slot already given (the on-time successor of a late SIP, or SIPs queued up and
    delivered in a burst) fills a skipped slot instead. So a late SIP followed by an on-time
    one is no loss, and a dropped SIP is one. The schedule follows the robot's clock: it is
    re-anchored on a SIP within a quarter cycle of its slot, one cycle (+-1/4) after its
    predecessor, or earlier than its slot (SIPs are late, never early: the first ones were
    late), so clock drift is no loss either. A loss just before the session ends
    (no later SIP to confirm it) is not counted in :attr:`lost`; :attr:`unconfirmed` has it.
    ``controller.loop.LostSlots`` is the same rule for the control loop (the layering keeps
    controller from importing p3dx; a test pins the two to the same counts).
    """

    __slots__ = ("_pending", "_prev_t", "_slot", "lost")

    def __init__(self) -> None:
        self._slot: float | None = None  # the schedule time of the last SIP's slot (s)
        self._prev_t = 0.0  # when the last SIP came (s)
        self._pending = 0  # slots skipped before the last SIP, not yet confirmed
        self.lost = 0
        """Confirmed lost SIPs."""

    def update(self, t_s: float, cycle_s: float) -> int:
        """Account for one SIP received at ``t_s`` (s); returns :attr:`lost`."""
        slot = self._slot
        prev = self._prev_t
        self._prev_t = t_s
        if slot is None:
            self._slot = t_s
            return self.lost
        if not self._pending and 0.8 * cycle_s < t_s - slot < 1.2 * cycle_s:
            # The usual SIP, one cycle after the last slot: below, k == 1 and the SIP is
            # within a quarter cycle of the next slot, so nothing is lost and the SIP is
            # the slot (the margins of 0.05 cycle are far above float rounding)
            self._slot = t_s
            return self.lost
        quarter = 0.25 * cycle_s
        k = math.floor((t_s - slot) / cycle_s + 0.25)
        if k >= 1:
            self.lost += self._pending
            self._pending = k - 1
            slot += k * cycle_s
        elif self._pending:
            self._pending -= 1  # fills a slot its predecessor skipped: not lost after all
        else:
            slot = t_s  # early for the next slot: the schedule is earlier than thought
        if abs(t_s - slot) < quarter or (k == 1 and abs(t_s - prev - cycle_s) < quarter):
            slot = t_s
        self._slot = slot
        return self.lost

    @property
    def unconfirmed(self) -> int:
        """Slots skipped before the last SIP, not (yet) confirmed lost by a later one."""
        return self._pending


@dataclass(frozen=True, slots=True)
class SipEvent:
    """One SIP as received: session sequence number, times and the decoded packet.

    ``t_s`` is by the injected clock, ``rx_mono`` by ``time.monotonic`` (for latency);
    ``extra`` is what the SIP hook (the Robot's SI conversion) returned, if any.
    """

    seq: int
    t_s: float
    rx_mono: float
    raw: bytes
    sip: MotorSIP
    extra: object | None = None


_set_extra = SipEvent.__dict__["extra"].__set__  # the slot's setter (not frozen __setattr__)
# One SipEvent per SIP: built by its mutable twin (plain slot stores instead of one
# object.__setattr__ call per field), then made a true (frozen) SipEvent
_EVENT_TWIN = _mutable_twin(SipEvent)


def _new_event(seq: int, t_s: float, rx_mono: float, raw: bytes, sip: MotorSIP) -> SipEvent:
    twin = _EVENT_TWIN
    if twin is None:
        return SipEvent(seq, t_s, rx_mono, raw, sip)
    ev = twin(seq, t_s, rx_mono, raw, sip)
    ev.__class__ = SipEvent
    return ev  # type: ignore[no-any-return]


@dataclass(slots=True)
class ClientStats:
    """Counters of one session (a snapshot copy is returned by :attr:`ArcosClient.stats`)."""

    sips: int = 0
    sips_lost: int = 0
    rx_packets: int = 0
    tx_packets: int = 0
    bad_checksums: int = 0
    bad_lengths: int = 0
    bytes_skipped: int = 0
    decode_errors: int = 0
    callback_errors: int = 0
    keepalives: int = 0
    stale_closes: int = 0
    config_requests: int = 0
    baud_switches: int = 0
    baud_reverts: int = 0


@dataclass(frozen=True, slots=True)
class Frame:
    """A ring-buffer entry: direction, clock time (s), raw bytes."""

    direction: str
    t_s: float
    raw: bytes

    def __str__(self) -> str:
        return f"{self.t_s:.3f} {self.direction} {self.raw.hex(' ')}"


@dataclass(slots=True)
class _Handshake:
    """Mutable handshake bookkeeping for the error message."""

    bauds_tried: list[int] = field(default_factory=list)
    step: str = "SYNC0"
    detail: str = "no reply"


class ArcosClient:
    """One ARCOS session over a transport (wire units; see the module docstring).

    Args:
        transport: an open transport (the client closes it on :meth:`close`).
        clock: stamps taps and SIP receive times (default ``time.monotonic``).
        link_timeout_s: no SIP for this long (real s) after OPEN = link lost.
        keepalive_s: send PULSE when nothing was sent for this long (real s; ARIA: 0.5).
        ring_size: frames kept for error reports.
        read_timeout_s: longest reader wait on a transport that cannot be woken (one
            without ``wakeup``); others wait for data or the next deadline.
        pause_stop_s: a pause of the process (SIGSTOP) longer than this, with nothing sent
            meanwhile, makes the first packet out VEL 0 / RVEL 0 instead of a keep-alive.
        lockstep: the robot is a lockstep emulator: nothing goes out by the wall clock (no
            keep-alive, no stop after a pause, no SYNC sent again after 0.3 s; see the
            module docstring). From SYNC2 on only honoured when it names the p3dx emulator:
            a robot keeps the keep-alive and the stop after a pause.
    """

    def __init__(
        self,
        transport: Transport,
        *,
        clock: Clock = time.monotonic,
        link_timeout_s: float = 2.0,
        keepalive_s: float = 0.5,
        ring_size: int = 32,
        read_timeout_s: float = 0.05,
        pause_stop_s: float = 0.5,
        lockstep: bool = False,
    ) -> None:
        if not (link_timeout_s > 0 and keepalive_s > 0 and read_timeout_s > 0 and pause_stop_s > 0):
            raise ValueError(
                "link_timeout_s, keepalive_s, read_timeout_s and pause_stop_s must be > 0"
            )
        self._t = transport
        self._clock = clock
        self.link_timeout_s = float(link_timeout_s)
        self.keepalive_s = float(keepalive_s)
        self.lockstep = bool(lockstep)
        self._read_timeout_s = float(read_timeout_s)
        # A pause longer than pause_stop_s shows as a wake-up at least pause_stop_s / 2 late
        # when no wait is longer than pause_stop_s / 2.
        self._pause_late_s = float(pause_stop_s) / 2.0
        self._wake = getattr(transport, "wakeup", None)
        can_wake = bool(getattr(transport, "can_wake", False)) and callable(self._wake)
        self._wait_cap_s = (
            min(self._pause_late_s, 1.0)
            if can_wake
            else min(self._read_timeout_s, self._pause_late_s)
        )
        # a real-time clock: a serial line's wire time is worth waiting for (see the nap)
        self._real_clock = clock in (time.monotonic, time.perf_counter, time.time)
        self._trickle = False  # the line delivers a partial packet a byte or two at a time
        self._deframer = Deframer()
        self._rx_pending = bytearray()  # bytes fed but not yet reported to taps
        # (direction, t_s, raw) tuples: a Frame is built only when someone asks
        self._ring: deque[tuple[str, float, bytes]] = deque(maxlen=max(1, ring_size))
        self._taps: list[Tap] = []
        self._written_hooks: list[Callable[[], None]] = []
        self._listeners: dict[int, list[Listener]] = {}
        self._sip_hook: Callable[[SipEvent], object] | None = None
        self._write_lock = threading.Lock()
        # SIP waiters: one gate each (a pipe, or a lock without poll); the reader opens them
        self._waiters: list[_PipeGate | _LockGate] = []
        self._stop = threading.Event()
        # _stop.is_set() as a plain attribute (set just before _stop): the reader tests it
        # several times per SIP, and Event.is_set is a Python call
        self._stopping = False
        self._close_lock = threading.Lock()
        self._reader: threading.Thread | None = None
        self._hs_queue: queue.Queue[bytes] | None = None
        self._config_event = threading.Event()
        self._latest: SipEvent | None = None
        self._notify = False  # a SIP was published, its waiters not woken yet
        self._reads_done: int | None = None  # transport reads handled (switch_baud)
        self._seq = 0
        self._lost = LostSips()
        self._cycle_for: tuple[ConfigPacket | None, float] | None = None
        self._last_sip_mono = 0.0
        self._last_tx_mono = time.monotonic()
        self._last_rx_mono = time.monotonic()
        self._opened = False
        self._pre_open_tail = b""  # the last bytes received before OPEN (see _refusal)
        self._closed = False
        self._close_sent = False
        self._close_done = False
        self._stop_seq: int | None = None  # SIP count when the last write was VEL 0 + RVEL 0
        self._link_lost: str | None = None
        self._sonar_on = False
        self._stats = ClientStats()
        self.identity: Identity | None = None
        self.config: ConfigPacket | None = None
        self.bauds_tried: tuple[int, ...] = ()

    # --- properties -------------------------------------------------------------------
    @property
    def url(self) -> str:
        """The transport's URL."""
        return self._t.url

    @property
    def baud(self) -> int:
        """Current local line rate in bit/s."""
        return self._t.baud

    @property
    def transport(self) -> Transport:
        """The underlying transport (for diagnostics; do not read from it)."""
        return self._t

    @property
    def is_open(self) -> bool:
        """True between a successful OPEN and close / link loss."""
        return self._opened and not self._closed and self._link_lost is None

    @property
    def link_lost(self) -> str | None:
        """Why the link was declared lost, or None while it is fine."""
        return self._link_lost

    @property
    def closed(self) -> bool:
        """True once :meth:`close` ran."""
        return self._closed

    @property
    def stats(self) -> ClientStats:
        """A snapshot of the session counters (deframer counters merged in)."""
        d = self._deframer
        return replace(
            self._stats,
            bad_checksums=d.bad_checksums,
            bad_lengths=d.bad_lengths,
            bytes_skipped=d.bytes_skipped,
        )

    @property
    def latest_sip(self) -> SipEvent | None:
        """The most recent SIP of this session, or None before the first."""
        return self._latest

    def last_frames(self) -> tuple[Frame, ...]:
        """The last frames in and out (oldest first), for bug reports."""
        return tuple(Frame(*f) for f in tuple(self._ring))

    # --- taps, listeners, hook ------------------------------------------------------------
    def add_tap(self, tap: Tap) -> Callable[[], None]:
        """Call ``tap`` for every packet in and out; returns a function that removes it.

        TX taps run just before the bytes are written, on the writer's thread; RX taps on
        the reader thread. Unframed RX bytes (garbage, corrupted packets) are tapped with
        ``packet=None``, so RX taps see every byte that arrived, in order.

        A tap with a ``written()`` method gets it called right after each write has
        gone out (on the writer's thread): the place for a recorder to do its file I/O,
        after the command, not before it (:class:`~p3dx.recording.CaptureWriter`).
        """
        self._taps = [*self._taps, tap]
        self._update_written_hooks()

        def remove() -> None:
            self._taps = [t for t in self._taps if t is not tap]
            self._update_written_hooks()

        return remove

    def _update_written_hooks(self) -> None:
        hooks = (getattr(t, "written", None) for t in self._taps)
        self._written_hooks = [h for h in hooks if callable(h)]

    def _after_write(self) -> None:
        for hook in self._written_hooks:
            try:
                hook()
            except Exception:
                self._stats.callback_errors += 1
                if self._stats.callback_errors <= 3:
                    log.exception("tap hook %r raised (I/O continues)", hook)

    def add_listener(self, types: int | Iterable[int], fn: Listener) -> Callable[[], None]:
        """Call ``fn(t_s, raw, decoded)`` on the reader thread for packets of ``types``."""
        wanted = (types,) if isinstance(types, int) else tuple(types)
        for ptype in wanted:
            self._listeners = {**self._listeners, ptype: [*self._listeners.get(ptype, []), fn]}

        def remove() -> None:
            self._listeners = {k: [f for f in v if f is not fn] for k, v in self._listeners.items()}

        return remove

    def set_sip_hook(self, hook: Callable[[SipEvent], object] | None) -> None:
        """Run ``hook(event)`` on the reader thread for every SIP, in order, before it is
        published; its result is :attr:`SipEvent.extra` (the Robot's SI state)."""
        self._sip_hook = hook

    # --- sending ----------------------------------------------------------------------
    def send(self, command: int, arg: int | bytes | None = None) -> None:
        """Encode and send one command. Raises LinkLostError, NotConnectedError,
        ProtocolError (argument out of range)."""
        self.send_raw(encode_command(command, arg))

    def send_raw(self, *packets: bytes) -> None:
        """Write already-encoded packets back to back in one write (e.g. VEL then RVEL).

        Raises:
            LinkLostError: the link was declared lost (the robot was already told to stop).
            NotConnectedError: the client was closed.
            TransportError: the write failed (the link is then declared lost too).
        """
        if self._closed:
            raise NotConnectedError(f"{self.url}: client is closed")
        if self._link_lost is not None:
            raise LinkLostError(self._lost_text())
        self._write(packets)

    def _write(self, packets: Sequence[bytes]) -> None:
        with self._write_lock:
            tr = self._t
            if tr.closed:
                raise LinkLostError(f"{self.url}: port is closed ({self._link_lost or 'closed'})")
            t = self._clock()
            ring = self._ring
            taps = self._taps
            for p in packets:
                ring.append(("tx", t, p))
                if p[3] == _C_SONAR and len(p) >= 9:
                    self._sonar_on = p[5] != 0 or p[6] != 0
                if taps:
                    try:
                        decoded: object | None = decode_command(p)
                    except ProtocolError:
                        decoded = None
                    self._call_taps(taps, "tx", t, p, decoded)
            # The SIP count this write answers, read before the bytes go: the SIP that
            # answers a stop may be counted by the reader before the write call returns
            # (a lockstep emulator replies at once), and close() then waited for one more
            # SIP than the robot would send.
            seq = self._seq
            data = b"".join(packets)
            try:
                tr.write(data)
            except TransportError as exc:
                self._declare_lost(f"write failed: {exc}", locked=True)
                raise
            self._stats.tx_packets += len(packets)
            self._last_tx_mono = time.monotonic()
            # (two packets: their join is their concatenation)
            self._stop_seq = seq if len(packets) == 2 and data == _STOP_PACKETS else None
            if log.isEnabledFor(_DEBUG):
                log.debug("tx %s", " | ".join(p.hex(" ") for p in packets))
        if self._written_hooks:
            self._after_write()

    def _call_taps(
        self, taps: Sequence[Tap], direction: str, t: float, raw: bytes, decoded: object | None
    ) -> None:
        for tap in taps:
            try:
                tap(direction, t, raw, decoded)
            except Exception:
                self._stats.callback_errors += 1
                if self._stats.callback_errors <= 3:
                    log.exception("tap %r raised (I/O continues)", tap)

    # --- connecting -----------------------------------------------------------------------
    def connect(self, settings: ConnectSettings | None = None) -> None:
        """Handshake, OPEN, CONFIG (and an optional baud switch); start the session.

        On any failure the client is closed (VEL 0, RVEL 0, CLOSE, port closed) before the
        error propagates.

        Raises:
            ConnectionTimeout: no robot answered (names port, rates tried, failing step).
            HandshakeError: something answered, but not as ARCOS does.
            ConnectError: OPEN produced no SIPs, or the link went down before OPEN.
            TransportError: the port failed.
            NotConnectedError: the client was already used or closed.
        """
        s = settings or ConnectSettings()
        if self._closed or self._reader is not None:
            raise NotConnectedError(f"{self.url}: connect() may be called once per client")
        try:
            try:
                self._connect(s)
            except LinkLostError as exc:
                if self._opened:
                    raise
                refusal = self._refusal()
                if refusal:
                    raise ConnectError(f"{self.url}: {refusal}") from exc
                raise ConnectError(
                    f"{self.url}: the link went down during the handshake ({self._link_lost})"
                ) from exc
        except BaseException as exc:
            if isinstance(exc, P3dxError):
                self._note_frames(exc)
            self.close()
            raise

    def _connect(self, s: ConnectSettings) -> None:
        deadline = time.monotonic() + s.total_timeout_s
        plan = s.plan(self._t.is_serial)
        hs = _Handshake()
        self._hs_queue = queue.Queue()
        self._t.reset_input()
        self._reader = threading.Thread(target=self._run_reader, name="p3dx-reader", daemon=True)
        self._reader.start()
        identity: Identity | None = None
        for i, baud in enumerate(plan):
            if self._t.is_serial and self._t.baud != baud:
                self._t.set_baud(baud)
            hs.bauds_tried.append(baud)
            self.bauds_tried = tuple(hs.bauds_tried)
            if i > 0:
                # a robot left open (or mid-handshake) at this rate: close it first
                self._write([_CLOSE])
                self._drain(0.05)
            tries = s.tries_first if i == 0 else s.tries_fallback
            identity = self._sync_at(baud, tries, s, deadline, hs)
            if identity is not None:
                break
        if identity is None:
            rates = ", ".join(str(b) for b in hs.bauds_tried)
            junk = self._deframer.bytes_skipped
            seen = (
                f"; {junk} bytes arrived that were not ARCOS packets (another device, or a "
                "rate not tried?)"
                if junk
                else ""
            )
            raise ConnectionTimeout(
                f"no ARCOS robot answered on {self.url} (tried {rates} baud): {hs.step} "
                f"failed: {hs.detail}{seen}; check the port name, the cable and that the "
                "robot is on"
            )
        self.identity = identity
        if self.lockstep and identity.name != _EMULATOR_NAME:
            # a robot needs its keep-alive and the stop after a pause: safety first
            log.warning("%s: lockstep asked for, but %r is not the p3dx emulator: ignored",
                        self.url, identity.name)  # fmt: skip
            self.lockstep = False
        log.info(
            "%s: synced at %d baud: %s / %s / %s",
            self.url,
            self._t.baud,
            identity.name,
            identity.robot_class,
            identity.subclass,
        )
        if s.open_pause_s > 0:
            time.sleep(s.open_pause_s)
        self._drain(0.0)
        self._hs_queue = None
        self._open_session(s, deadline)
        if s.switch_baud is not None:
            self.switch_baud(s.switch_baud, timeout_s=s.switch_timeout_s)

    def _sync_at(
        self, baud: int, tries: int, s: ConnectSettings, deadline: float, hs: _Handshake
    ) -> Identity | None:
        """Run SYNC0/1/2 at the current rate; the identity, or None after ``tries`` misses."""
        step = 0
        misses = 0
        replies = 0
        # lockstep: a starved reader's echo is late, not missing (a SYNC sent again would be
        # wall time in the capture), so the wait stretches to the link timeout, as for the
        # SIPs after OPEN; but only once this rate has answered, or bytes have come that the
        # reader has not handed over yet: a silent port (or a robot at another rate) costs
        # the short step, as without lockstep, and the other rates are still tried
        step_s = s.step_timeout_s
        long_s = max(step_s, self.link_timeout_s) if self.lockstep else step_s
        while misses < tries and replies < 30:
            if time.monotonic() >= deadline:
                raise ConnectionTimeout(
                    f"connect to {self.url} gave up after {s.total_timeout_s} s "
                    f"(tried {', '.join(map(str, hs.bauds_tried))} baud; at SYNC{step})"
                )
            hs.step = f"SYNC{step} at {baud} baud"
            deframed = self._deframer.packets
            self._write([_SYNC[step]])
            pkt = self._next_hs_packet(min(step_s, max(0.0, deadline - time.monotonic())))
            waited_s = step_s
            if pkt is None and long_s > step_s and (replies or self._deframer.packets != deframed):
                pkt = self._next_hs_packet(
                    min(long_s - step_s, max(0.0, deadline - time.monotonic()))
                )
                waited_s = long_s
            if pkt is None:
                misses += 1
                hs.detail = f"no reply within {waited_s:g} s ({misses} tries)"
                step = 0
                continue
            replies += 1
            ptype = pkt[3]
            if _is_sip_type(ptype):
                self._stats.stale_closes += 1
                if self._stats.stale_closes > s.max_stale_closes:
                    raise HandshakeError(
                        f"{self.url}: the robot keeps streaming SIPs after "
                        f"{s.max_stale_closes} CLOSE commands"
                    )
                log.warning("%s: robot still open from an earlier session: closing it", self.url)
                self._close_stale()
                step = 0
                continue
            if step < 2 and ptype == step and len(pkt) == 6:
                step += 1
                continue
            if step == 2 and ptype == PacketType.IDENTITY and len(pkt) > 6:
                try:
                    return decode_identity(pkt)
                except ProtocolError as exc:
                    hs.detail = f"bad SYNC2 identity packet: {exc}"
                    step = 0
                    continue
            if step > 0 and ptype == step - 1 and len(pkt) == 6:
                continue  # a late duplicate echo of the previous step: ignore it
            hs.detail = f"unexpected reply type 0x{ptype:02X} to SYNC{step}"
            step = 0
            self._drain(0.05)
        return None

    def _next_hs_packet(self, timeout_s: float) -> bytes | None:
        q = self._hs_queue
        assert q is not None
        try:
            return q.get(timeout=max(0.0, timeout_s))
        except queue.Empty:
            self._raise_if_lost()
            return None

    def _drain(self, window_s: float) -> None:
        """Discard handshake packets for ``window_s`` s (and whatever is queued)."""
        q = self._hs_queue
        if q is None:
            return
        end = time.monotonic() + window_s
        while True:
            try:
                q.get(timeout=max(0.0, end - time.monotonic()))
            except queue.Empty:
                if time.monotonic() >= end:
                    return

    def _close_stale(self) -> None:
        """CLOSE a session left open; for 200 ms answer every further SIP with CLOSE."""
        self._write([_CLOSE])
        end = time.monotonic() + 0.2
        while (left := end - time.monotonic()) > 0:
            pkt = self._next_hs_packet(left)
            if pkt is not None and _is_sip_type(pkt[3]):
                self._write([_CLOSE])
        self._drain(0.0)

    def _open_session(self, s: ConnectSettings, deadline: float) -> None:
        """OPEN, then wait for SIPs and the CONFIG reply.

        Each SIP is answered from this thread (CONFIG request and/or PULSE): harmless on a
        robot, and it ends each cycle of a lockstep emulator at once, in a fixed order, so
        connecting is fast and deterministic there.
        """
        self._opened = True
        self._last_sip_mono = time.monotonic()
        if self._wake is not None:
            self._wake()  # the reader's deadlines now include link loss and keep-alive
        # CONFIG right behind OPEN, in the same write (the vendor SDK asks 2 ms after OPEN):
        # the reply comes while we wait for the first SIP instead of a cycle later.
        self._write([encode_command(Command.OPEN, 1), _CONFIG])
        self._stats.config_requests += 1
        t_open = time.monotonic()
        try:
            # (lockstep: the first SIP comes whenever this process gets to read it; OPEN
            # again would be wall time in the capture)
            first_s = max(0.5, self.link_timeout_s - 1.0) if self.lockstep else 0.5
            ev = self.wait_sip(first_s)
        except LinkLostError:
            self._raise_if_lost()
            log.info("%s: no SIP %g s after OPEN: sending OPEN again", self.url, first_s)
            self._write([encode_command(Command.OPEN, 1)])
            # (longer with a longer link timeout: a starved process's SIPs are only late;
            # 1 s, as ever, with the default 2 s)
            second_s = max(1.0, self.link_timeout_s - 1.0)
            try:
                ev = self.wait_sip(second_s)
            except LinkLostError:
                self._raise_if_lost()
                raise ConnectError(
                    f"{self.url}: the robot answered the handshake at {self._t.baud} baud "
                    f"but sent no SIP after OPEN ({first_s + second_s:g} s, OPEN sent twice)"
                ) from None
        # Per SIP without a reply yet: a short wait for it, then PULSE to end the cycle and
        # CONFIG again on the next SIP. The reply thus arrives while a lockstep emulator
        # still waits for us, so its time stamp (and the whole capture) is the same on
        # every run.
        asked = True
        for _ in range(10):
            if self.config is not None:
                break
            now = time.monotonic()
            left = s.config_budget_s - (now - t_open)
            if left <= 0 or now >= deadline:
                break
            if not asked:
                self._write([_CONFIG])
                self._stats.config_requests += 1
            asked = False
            # (lockstep: no timer's PULSE may end a cycle; the reply is on its way anyway)
            wait_s = left if self.lockstep else min(0.2, left)
            if self._config_event.wait(wait_s) and self.config is not None:
                break
            self._raise_if_lost()
            self._write([_PULSE])
            try:
                ev = self.wait_sip(max(0.05, left), after=ev.seq)
            except LinkLostError:
                self._raise_if_lost()
                break
        if self.config is None:
            log.warning(
                "%s: no CONFIG reply within %.1f s: using the parameter table's limits",
                self.url,
                s.config_budget_s,
            )

    # --- HOSTBAUD switch (issue 8) ----------------------------------------------------------
    def switch_baud(self, target: int, *, timeout_s: float = 0.9) -> bool:
        """Switch the line to ``target`` bit/s with HOSTBAUD (docs/arcos-protocol.md §2.3 step 5).

        Only on a serial line and when CONFIG reported AutoBaud 2; otherwise nothing is done.
        Procedure: right after a SIP, HOSTBAUD code, 10 ms, change the local rate, 10 ms,
        PULSE, then PULSE every 100 ms (or per SIP) until a SIP arrived at the new rate
        (two when a byte was on its way at the switch: that SIP may still come in whole
        at the old rate); none within
        ``timeout_s`` = revert to the old rate (the session carries on there). Returns True
        when the line is at ``target`` afterwards.

        Raises:
            ValueError: ``target`` is not a Pioneer rate.
            LinkLostError: the link was lost meanwhile.
        """
        if target not in BAUD_TO_CODE:
            raise ValueError(f"baud {target} is not a Pioneer rate {tuple(BAUD_CODES.values())}")
        old = self._t.baud
        if target == old:
            return True
        if not self._t.is_serial:
            log.info("%s: not a serial line, no baud switch", self.url)
            return False
        cfg = self.config
        auto = getattr(cfg, "auto_baud", None) if cfg is not None else None
        if auto != 2:
            log.info("%s: CONFIG AutoBaud is %r (not 2): staying at %d baud", self.url, auto, old)
            return False
        # Go right after a SIP, so no packet is in flight at the old rate (drain, as ARIA).
        # A lockstep emulator sends nothing after a SIP until the client ends its cycle.
        latest = self._latest
        fresh = latest is not None and (self.lockstep or time.monotonic() - latest.rx_mono <= 0.02)
        if not fresh:
            with contextlib.suppress(LinkLostError):
                self.wait_sip(0.3, after=self._seq)
        self._write([encode_command(Command.HOSTBAUD, BAUD_TO_CODE[target])])
        time.sleep(0.01)
        with self._write_lock:
            self._t.set_baud(target)
            quiet = self._line_quiet()
        time.sleep(0.01)
        seq = self._seq
        start = time.monotonic()
        self._write([_PULSE])
        # A SIP whose first byte was already in when the rate changed may still arrive
        # whole at the old rate (an emulator on a pty sends a packet at the rate it began
        # at): then two SIPs. When no byte was anywhere on the way, the first SIP is proof.
        need = 1 if quiet else 2
        got = 0
        # Lockstep: PULSE per SIP only (one sent on a timer would end a cycle early), and
        # the longest budget that still reverts before the reader's link timeout (which
        # counts from the last SIP at the old rate): a starved process still switches.
        budget_s = max(timeout_s, self.link_timeout_s - 0.5) if self.lockstep else timeout_s
        while (left := budget_s - (time.monotonic() - start)) > 0:
            try:
                seq = self.wait_sip(left if self.lockstep else min(0.1, left), after=seq).seq
                got += 1
            except LinkLostError:
                self._raise_if_lost()
                if self.lockstep:
                    continue
            if got >= need:
                self._stats.baud_switches += 1
                log.info("%s: switched to %d baud", self.url, target)
                return True
            self._write([_PULSE])
        with self._write_lock:
            self._t.set_baud(old)
        self._stats.baud_reverts += 1
        self._last_sip_mono = time.monotonic()
        log.warning(
            "%s: no answer at %d baud within %.1f s: back at %d baud",
            self.url,
            target,
            timeout_s,
            old,
        )
        self._write([_PULSE])
        return False

    def _line_quiet(self) -> bool:
        """True when no received byte is anywhere between the OS and the deframer.

        Checked right after the local rate changed: then every later byte arrived at the
        new rate. Order matters: the OS queue first; a read that took bytes before that
        counts itself first (``read_calls``) and is done only once its bytes are deframed.
        """
        waiting = getattr(self._t, "in_waiting", None)
        reads = getattr(self._t, "read_calls", None)
        if waiting is None or reads is None:
            return False
        try:
            if waiting() != 0:
                return False
        except (TransportError, OSError, TypeError, AttributeError):
            return False
        done = getattr(self._t, "read_calls", None) == self._reads_done
        return done and not self._deframer.pending

    # --- waiting ------------------------------------------------------------------------------
    def wait_sip(self, timeout_s: float, *, after: int = 0) -> SipEvent:
        """The newest SIP with ``seq > after``; waits up to ``timeout_s`` real seconds.

        Raises:
            LinkLostError: none arrived in time, or the link is lost (a TimeoutError).
            NotConnectedError: the client is closed.
        """
        end = 0.0
        gate: _PipeGate | _LockGate | None = None
        waiters = self._waiters
        while True:
            # The look (at the call, and after each wake-up: the usual one is the SIP
            # awaited), before any gate is registered; the conditions are looked at again,
            # one by one, once it is.
            latest = self._latest
            if (
                latest is not None
                and latest.seq > after
                and not self._closed
                and (self._link_lost is None)
            ):
                return latest
            if gate is None:
                end = time.monotonic() + max(0.0, timeout_s)
                gate = _thread_gate()  # (the thread's own: the same one on every round)
            # Register first, then look: a SIP published after the look opens this gate
            # (the reader takes the list after publishing), so no wake-up is lost.
            waiters.append(gate)
            if self._closed:
                self._drop_gate(gate)
                raise NotConnectedError(f"{self.url}: client is closed")
            if self._link_lost is not None:
                self._drop_gate(gate)
                raise LinkLostError(self._lost_text())
            latest = self._latest
            if latest is not None and latest.seq > after:
                self._drop_gate(gate)
                return latest
            left = end - time.monotonic()
            if left <= 0:
                self._drop_gate(gate)
                age = time.monotonic() - self._last_sip_mono
                raise LinkLostError(
                    f"{self.url}: no SIP within {timeout_s:.3g} s (last one {age:.2f} s ago)"
                )
            gate.wait(left)
            self._drop_gate(gate)  # (gone already when the waker took it)

    def _drop_gate(self, gate: _PipeGate | _LockGate) -> None:
        """Take a waiter's gate off the list (unless a waker took it meanwhile)."""
        waiters = self._waiters
        if gate not in waiters:  # the usual case after a wake-up: no exception raised
            return
        try:  # noqa: SIM105 (contextlib.suppress costs two Python calls per SIP)
            waiters.remove(gate)
        except ValueError:  # taken by the waker meanwhile
            pass

    def _raise_if_lost(self) -> None:
        if self._link_lost is not None:
            raise LinkLostError(self._lost_text())
        if self._closed:
            raise NotConnectedError(f"{self.url}: client is closed")

    # --- the reader thread -----------------------------------------------------------------------
    def _run_reader(self) -> None:
        """Read, deframe, publish; keep-alive and link-loss checks on their own deadlines.

        The reader sleeps in one ``read`` until data arrives or the next deadline is due
        (keep-alive, link timeout, abandoning a partial packet), at most ``_wait_cap_s``:
        a 10 Hz SIP stream costs one wake-up per SIP. A wake-up much later than planned
        means the process was paused (SIGSTOP, a suspended laptop): if a keep-alive is
        then due, the first packet out is VEL 0 / RVEL 0, not PULSE, because a robot
        resumes its old set-points on any packet.
        """
        t = self._t
        read = t.read
        mono = time.monotonic
        cap = self._wait_cap_s
        pause_late = self._pause_late_s
        buf = self._deframer._buf  # its length is Deframer.pending (a property call)
        whole = self._deframer._take_whole
        prev = mono()
        napped = False
        try:
            while not self._stopping:
                wait = self._next_wait(prev, cap)
                if self._notify:
                    self._wake_waiters()
                try:
                    chunk = read(4096, wait)
                except TransportError as exc:
                    if not self._stopping:
                        self._declare_lost(_read_failure(exc))
                    return
                now = mono()
                late = now - prev - wait > pause_late
                prev = now
                if late and self._stop_after_pause(now):
                    return
                if chunk:
                    self._last_rx_mono = now
                    if self._opened and not self._rx_pending and whole(chunk):
                        # _on_bytes()'s usual case, without its call: one whole packet
                        raw = chunk if chunk.__class__ is bytes else bytes(chunk)
                        self._on_packet(raw, self._clock(), now)
                    else:
                        self._on_bytes(chunk, now)
                    if buf or self._trickle:  # (the nap only looks at a partial packet)
                        napped = self._nap_for_rest_of_packet(len(chunk), napped)
                    else:
                        napped = False
                else:
                    napped = False
                    if buf and now - self._last_rx_mono > 0.1:
                        # ARIA abandons a packet after 100 ms without bytes
                        self._on_packets(self._deframer.flush(), now)
                        self._report_skipped(now)
                self._reads_done = getattr(t, "read_calls", None)  # every byte read is handled
                if not self._opened or self._stopping:
                    continue
                if now - self._last_sip_mono > self.link_timeout_s:
                    self._declare_lost(f"no SIP for {self.link_timeout_s:.3g} s")
                    return
                if (now - self._last_tx_mono >= self.keepalive_s and not self._closed
                        and not self.lockstep):  # fmt: skip
                    # (never while closing: the tail must stay VEL 0, RVEL 0, CLOSE; never in
                    # lockstep: a PULSE ends the emulator's cycle, and this one is wall-timed)
                    try:
                        self._write([_PULSE])
                        self._stats.keepalives += 1
                    except (TransportError, LinkLostError):
                        return
        except Exception:  # a bug here must not leave a silent, half-dead session
            log.exception("reader thread crashed")
            self._declare_lost("reader thread crashed (see log)")

    def _next_wait(self, now: float, cap: float) -> float:
        """Seconds until the reader's next deadline (``cap`` at most, 0 if one is due)."""
        # (min() written out as comparisons: the same values, fewer calls per SIP)
        due = now + cap
        if self._deframer._buf:  # Deframer.pending
            d = self._last_rx_mono + 0.1 + 1e-3
            if d < due:
                due = d
        if self._opened and not self._stopping:
            d = self._last_sip_mono + self.link_timeout_s + 1e-3
            if d < due:
                due = d
            if not self._closed and not self.lockstep:
                d = self._last_tx_mono + self.keepalive_s
                if d < due:
                    due = d
        d = due - now
        return d if d > 0.0 else 0.0

    def _stop_after_pause(self, now: float) -> bool:
        """The reader woke far later than planned: the process was paused.

        If the pause outlasted the keep-alive period (nothing sent since), the set-points
        the robot holds are stale: VEL 0 / RVEL 0 go out now, before any data is handed on
        and before any keep-alive. Returns True when the reader must end (write failed).
        """
        if not self._opened or self._closed or self._stopping or self.lockstep:
            return False  # (lockstep: the emulator waits for us; a starved reader looks paused)
        if now - self._last_tx_mono < self.keepalive_s:
            return False
        log.info(
            "%s: the process was paused (%.2f s without sending): stopping the robot",
            self.url,
            now - self._last_tx_mono,
        )
        try:
            self._write([_STOP_PACKETS[:9], _STOP_PACKETS[9:]])
        except (TransportError, LinkLostError):
            return True
        return False

    def _nap_for_rest_of_packet(self, chunk_len: int, napped: bool) -> bool:
        """On a serial line whose bytes come one at a time, sleep while the rest of a
        partial packet is still on the wire; returns True when it slept.

        At 9600 baud a SIP trickles in over ~90 ms, byte by byte; waking for each byte costs
        CPU for nothing. We wake a little before its last byte can arrive (90 % of the
        remaining wire time, at most 20 ms at a time), so the latency is unchanged. Only
        when the line trickles (a read of one or two bytes, or the first read after a nap
        on a line that trickled): a sender that writes in bursts (the emulator on a pty,
        which writes the bytes that are due every few ms) holds bytes back that are already
        "on the wire", so the wire time left would be overestimated and the nap would
        oversleep the last byte. Never on an injected (emulated) clock either: there the
        line has no real-time rate to wait for.
        """
        pending = self._deframer.pending
        if pending < 3 or not self._t.is_serial or not self._real_clock:
            self._trickle = False
            return False
        if chunk_len <= 2:
            self._trickle = True
        elif not napped:
            self._trickle = False  # several bytes at once without a nap: a burst
        if not self._trickle:
            return False
        count = self._rx_pending[-pending + 2]
        need = count + 3 - pending
        if need <= 1:
            return False
        nap = min(0.02, 0.9 * (need - 1) * 10.0 / max(1, self._t.baud))
        if nap <= 0.001:
            return False
        if self._notify:
            self._wake_waiters()
        self._stop.wait(nap)
        return True

    def _refusal(self) -> str | None:
        """The server's own reason for closing a link before OPEN, if it sent one.

        A p3dx emulator serving another client answers a TCP connection with one ASCII
        line (``p3dx-emulator: refused: another session is open ...``) and closes; without
        this the user would read "link went down" and retry into the same refusal.
        """
        tail = getattr(self._t, "dropped_tail", b"") + self._pre_open_tail
        at = tail.rfind(b"p3dx-emulator: ")
        if at < 0:
            return None
        line = tail[at:].split(b"\n", 1)[0].decode("ascii", "replace").strip()
        return line.removeprefix("p3dx-emulator: ") or None

    def _on_bytes(self, chunk: bytes, now: float) -> None:
        if not self._opened:  # the bytes before OPEN: keep the last few (see _refusal)
            self._pre_open_tail = (self._pre_open_tail + chunk)[-256:]
        d = self._deframer
        if not self._rx_pending and d._take_whole(chunk):
            # The usual case: the chunk is exactly one good packet (a SIP in one read), as
            # feed() would return it, without its list
            raw = chunk if chunk.__class__ is bytes else bytes(chunk)
            self._on_packet(raw, self._clock(), now)
            return
        bad = d.bad_checksums
        if not self._rx_pending:
            packets = d.feed(chunk)
            if len(packets) == 1 and not d.pending and len(packets[0]) == len(chunk):
                # The usual case: the chunk is exactly one good packet (a SIP in one read)
                self._on_packet(packets[0], self._clock(), now)
                return
            self._rx_pending += chunk
        else:
            self._rx_pending += chunk
            packets = d.feed(chunk)
        self._on_packets(packets, now)
        self._report_skipped(now)
        if d.bad_checksums != bad and self._opened and not self._stopping and not (self._closed):
            # Most likely a SIP lost to line noise. ARIA runs its cycle anyway when the SIP
            # does not come; a PULSE is the least we can send (it only feeds the watchdog),
            # and it ends the cycle of a lockstep emulator, which waits for the client.
            with contextlib.suppress(TransportError, LinkLostError):
                self._write([_PULSE])

    def _report_skipped(self, now: float) -> None:
        """Tap the bytes the deframer discarded (everything before its pending tail)."""
        extra = len(self._rx_pending) - self._deframer.pending
        if extra > 0:
            junk = bytes(self._rx_pending[:extra])
            del self._rx_pending[:extra]
            t = self._clock()
            self._ring.append(("rx", t, junk))
            if self._taps:
                self._call_taps(self._taps, "rx", t, junk, None)

    def _on_packets(self, packets: list[bytes], now: float) -> None:
        if not packets:
            return
        t = self._clock()
        for raw in packets:
            i = self._rx_pending.find(raw)
            if i > 0:
                junk = bytes(self._rx_pending[:i])
                self._ring.append(("rx", t, junk))
                if self._taps:
                    self._call_taps(self._taps, "rx", t, junk, None)
            if i >= 0:
                del self._rx_pending[: i + len(raw)]
            self._on_packet(raw, t, now)

    def _on_packet(self, raw: bytes, t: float, now: float) -> None:
        self._stats.rx_packets += 1
        self._ring.append(("rx", t, raw))
        if log.isEnabledFor(_DEBUG):
            log.debug("rx %s", raw.hex(" "))
        ptype = raw[3]
        decoded: object | None = None
        hsq = self._hs_queue
        try:
            if (ptype == _T_SIP_MOVING or ptype == _T_SIP_STOPPED) and self._opened:  # noqa: SIM109
                decoded = decode_sip(raw, verified=True)  # the deframer checked it
            elif ptype == _T_CONFIG:
                decoded = decode_config(raw)
            elif ptype == _T_IDENTITY and len(raw) > 6:
                decoded = decode_identity(raw)
        except ProtocolError as exc:
            self._stats.decode_errors += 1
            # counted in stats (and reported by the tools): not one log line per packet
            log.info("undecodable 0x%02X packet (%s): %s", ptype, exc, raw.hex(" "))
        taps = self._taps
        if taps:
            self._call_taps(taps, "rx", t, raw, decoded)
        is_sip = decoded.__class__ is MotorSIP
        if not is_sip:  # a SIP of the open session skips these (the one packet per cycle)
            if hsq is not None and not self._opened:
                hsq.put(raw)
            if isinstance(decoded, ConfigPacket):
                self.config = decoded
                self._config_event.set()
        for fn in self._listeners.get(ptype, ()):
            try:
                fn(t, raw, decoded)
            except Exception:
                self._stats.callback_errors += 1
                if self._stats.callback_errors <= 3:
                    log.exception("listener %r raised (I/O continues)", fn)
        if is_sip:
            self._publish_sip(raw, decoded, t, now)  # type: ignore[arg-type]
        elif ptype in (_T_RESET, _T_RESET_DATA) and self._opened:
            self._declare_lost(f"robot reported a controller reset (0x{ptype:02X})")

    def _sip_cycle_s(self) -> float:
        """The SIP period (s): CONFIG's SipCycle when known, else 100 ms (cached per CONFIG)."""
        cfg = self.config
        cached = self._cycle_for
        if cached is not None and cached[0] is cfg:
            return cached[1]
        cycle = _SIP_CYCLE_S
        sip_cycle_ms = getattr(cfg, "sip_cycle_ms", None) if cfg is not None else None
        if isinstance(sip_cycle_ms, int) and sip_cycle_ms > 0:
            cycle = sip_cycle_ms / 1000.0
        self._cycle_for = (cfg, cycle)
        return cycle

    def _publish_sip(self, raw: bytes, sip: MotorSIP, t: float, now: float) -> None:
        st = self._stats
        st.sips += 1
        cached = self._cycle_for  # _sip_cycle_s()'s cache looked at here (once per SIP)
        if cached is not None and cached[0] is self.config:
            cycle = cached[1]
        else:
            cycle = self._sip_cycle_s()
        st.sips_lost = self._lost.update(t, cycle)
        self._last_sip_mono = now
        if not self._sonar_on and sip.flags & _SONAR_FLAGS:
            self._sonar_on = True
        seq = self._seq = self._seq + 1
        event = _new_event(seq, t, now, raw, sip)
        hook = self._sip_hook
        if hook is not None:
            try:
                extra = hook(event)
            except Exception:
                st.callback_errors += 1
                log.exception("SIP hook raised (I/O continues)")
            else:
                _set_extra(event, extra)  # the same frozen event, completed before publishing
        # Waiters are woken just before the reader blocks again (_wake_waiters): woken now,
        # they would only wait for the GIL this thread still holds (a second wake-up).
        self._latest = event
        self._notify = True

    def _wake_waiters(self) -> None:
        """Wake the threads waiting for a SIP (the reader calls this right before it blocks).

        Each waiter's gate is opened with the GIL released (:class:`_PipeGate`), the last
        thing before the reader's ``poll``: a waiter woken while the reader still holds the
        GIL (or a condition's lock) would only block again (a second wake-up per SIP).
        """
        self._notify = False
        waiters = self._waiters
        # Only the waiters there now: one that registers meanwhile looks after registering,
        # so it sees this SIP (or waits for the next); waking it again and again would
        # ping-pong with it (the gate gives the GIL up).
        for _ in range(len(waiters)):
            try:
                gate = waiters.pop(0)
            except IndexError:  # taken meanwhile
                return
            gate.open()

    def _lost_text(self) -> str:
        """What a :class:`LinkLostError` says: the port and why, "link lost" said once."""
        reason = self._link_lost or "closed"
        if reason.startswith("link "):  # "link closed by the other end (...)"
            return f"{self.url}: {reason}"
        return f"{self.url}: link lost ({reason})"

    def _declare_lost(self, reason: str, *, locked: bool = False) -> None:
        """Mark the link lost, try to stop the robot, close the port, wake every waiter."""
        if self._link_lost is not None or self._closed:
            return
        self._link_lost = reason
        # INFO: the caller gets LinkLostError with the reason; saying it twice is noise
        log.info("%s: link lost: %s; stopping the robot and closing the port", self.url, reason)
        if not locked:
            self._write_lock.acquire()
        try:
            if not self._t.closed:
                t = self._clock()
                stop = (_STOP_PACKETS[:9], _STOP_PACKETS[9:], _CLOSE)
                for p in stop:
                    self._ring.append(("tx", t, p))
                    if self._taps:
                        self._call_taps(self._taps, "tx", t, p, decode_command(p))
                with contextlib.suppress(TransportError):
                    self._t.write(b"".join(stop))
                self._close_sent = True
                self._t.close()
        finally:
            if not locked:
                self._write_lock.release()
        self._stopping = True
        self._stop.set()
        self._config_event.set()
        self._wake_waiters()

    # --- closing -------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop, switch the sonar off, stop again, CLOSE; join the reader; close the port.

        On the wire: VEL 0, RVEL 0 first (stop before anything else); then, if the sonar
        was on, SONAR 0 followed by VEL 0, RVEL 0 again; then CLOSE, so the last packets
        are always VEL 0, RVEL 0, CLOSE. After each stop it waits for one more SIP (at most
        0.2 s of session time each, see ``_wait_newer``), and no keep-alive PULSE is sent
        meanwhile. Idempotent, never raises for a dead link (the writes are best effort
        then). If an interrupt (Ctrl-C) breaks into it, calling it again sends the stop and
        CLOSE again (:attr:`close_done` tells).
        """
        with self._close_lock:
            self._closed = True  # no new commands (nor keep-alives) from here on
            if self._close_done:
                return
            if not self._close_sent:
                if not self._t.closed:
                    try:
                        self._send_close_sequence()
                    except (TransportError, LinkLostError) as exc:
                        log.debug("%s: stop/CLOSE not sent: %s", self.url, exc)
                # only reached when not interrupted: a Ctrl-C above lets a second close()
                # send the stop and CLOSE again
                self._close_sent = True
            self._stopping = True
            self._stop.set()
            if self._wake is not None:
                self._wake()  # the reader may be waiting for its next deadline
            reader = self._reader
            if reader is not None and reader is not threading.current_thread():
                reader.join(timeout=2.0)
                if reader.is_alive():
                    log.error("%s: reader thread did not stop", self.url)
            with self._write_lock:
                self._t.close()
            if self._rx_pending and self._taps:  # a partial packet left at the end
                self._call_taps(self._taps, "rx", self._clock(), bytes(self._rx_pending), None)
            self._rx_pending.clear()
            self._config_event.set()
            self._wake_waiters()
            self._close_done = True

    @property
    def close_done(self) -> bool:
        """True once :meth:`close` ran to its end (the port is closed)."""
        return self._close_done

    def _send_close_sequence(self) -> None:
        live = self._opened and self._link_lost is None
        if live and self._stop_seq is not None:
            # Already stopped (stop(); close()): let its SIP come first, so a lockstep run
            # ends the same way every time.
            self._wait_newer(self._stop_seq, 0.2)
        stop = [_STOP_PACKETS[:9], _STOP_PACKETS[9:]]
        seq = self._seq
        self._closing_write(stop)
        if live:
            # One SIP after the stop (<= 0.2 s): the robot took it, and the end of a
            # lockstep run is deterministic.
            self._wait_newer(seq, 0.2)
        if self._sonar_on:
            seq = self._seq
            self._closing_write([_SONAR_OFF, *stop])
            if live:
                self._wait_newer(seq, 0.2)
        self._closing_write([_CLOSE])

    def _wait_newer(self, seq: int, timeout_s: float) -> None:
        """Wait for a SIP newer than ``seq``: at most ``timeout_s`` of session time (the
        injected clock: the robot's, or a lockstep emulator's, which stands still until
        that SIP comes) and at most ``link_timeout_s`` real seconds (no SIP for that long:
        the link is gone). With the default clock both are real time and ``timeout_s``
        applies; in lockstep a starved process (a loaded machine) still waits for the SIP,
        so the end of the capture is the same every run."""
        t0 = self._clock()
        end = time.monotonic() + max(timeout_s, self.link_timeout_s)
        while self._seq <= seq and self._link_lost is None:
            gate = _thread_gate()
            self._waiters.append(gate)
            left = end - time.monotonic()
            if (self._seq > seq or self._link_lost is not None or left <= 0
                    or self._clock() - t0 >= timeout_s - 1e-9):  # fmt: skip
                self._drop_gate(gate)
                return
            gate.wait(min(left, timeout_s))
            self._drop_gate(gate)

    def _closing_write(self, packets: list[bytes]) -> None:
        with self._write_lock:
            if self._t.closed:
                return
            t = self._clock()
            for p in packets:
                self._ring.append(("tx", t, p))
                if self._taps:
                    self._call_taps(self._taps, "tx", t, p, decode_command(p))
            self._t.write(b"".join(packets))
            self._stats.tx_packets += len(packets)
            self._last_tx_mono = time.monotonic()
        if self._written_hooks:
            self._after_write()

    def _note_frames(self, exc: BaseException) -> None:
        frames = self.last_frames()[-8:]
        if frames:
            exc.add_note("last frames:\n  " + "\n  ".join(str(f) for f in frames))

    def __enter__(self) -> ArcosClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if not getattr(self, "_closed", True) and getattr(self, "_opened", False):
            log.warning("ArcosClient for %s was never closed", getattr(self._t, "url", "?"))

    def __repr__(self) -> str:
        state = (
            "closed"
            if self._closed
            else f"lost ({self._link_lost})"
            if self._link_lost
            else "open"
            if self._opened
            else "not connected"
        )
        return f"<ArcosClient {self.url} {state}>"


def describe_flags(flags: int) -> str:
    """Human text for a FLAGS word (``"motors on, sonar 1-4, e-stop"``)."""
    parts = ["motors on" if flags & Flags.MOTORS_ENABLED else "motors off"]
    sonar = [str(i + 1) for i in range(4) if flags & (Flags.SONAR_ARRAY1 << i)]
    if sonar:
        parts.append("sonar " + ",".join(sonar))
    if flags & Flags.ESTOP:
        parts.append("e-stop pressed")
    if flags & Flags.ESTALL:
        parts.append("e-stall engaged")
    return ", ".join(parts)


__all__ = [
    "FALLBACK_BAUDS",
    "ArcosClient",
    "ClientStats",
    "Clock",
    "ConnectSettings",
    "Frame",
    "Listener",
    "LostSips",
    "SipEvent",
    "Tap",
    "describe_flags",
]
