"""Wire captures: a JSON Lines tap writer, a reader, and a replay pacer (data layer).

Format (read back by controller.runfolder.load_capture): the first line is a header
``{"p3dx_capture": 1, "settings": {...}}``; then one object per packet on the wire,
``{"t": seconds, "dir": "tx" | "rx", "hex": "fa fb ...", "what": "VEL 300"}``. ``what`` is a
short human summary that readers ignore. RX bytes that did not frame as a valid packet
(garbage, corrupted packets) are recorded too, so the RX records together hold every byte
that arrived, in order.

Lines are handed to the OS by a writer thread every 0.1 s (never on the control path), so
a killed run leaves a readable file that lacks at most its last 0.1 s and whose worst damage
is a truncated last line; :func:`read_capture` then returns every record before it. Files
are bounded: ``max_bytes`` (default 512 MiB) and ``max_unframed_bytes`` for undecodable
input (default 256 KiB, the rest counted as ``"unrecorded"``).
Parsing uses :mod:`json` only (no eval or pickle).

Replay follows python-can's split: :func:`read_capture` (reader) -> :func:`pace` (timing on an
injected clock) -> a sink the caller provides (a transport feeding a client, or a re-sender).
"""

from __future__ import annotations

import atexit
import contextlib
import json
import logging
import math
import os
import threading
import time
import weakref
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Literal

from p3dx.errors import ProtocolError
from p3dx.protocol.constants import Command, PacketType

log = logging.getLogger(__name__)

CAPTURE_VERSION = 1
Direction = Literal["tx", "rx"]


class CaptureError(ProtocolError):
    """A capture line that cannot be read; ``line`` is 1-based, ``records`` those before it."""

    def __init__(self, message: str, *, line: int, records: tuple[CaptureRecord, ...] = ()):
        super().__init__(message)
        self.line = line
        self.records = records


@dataclass(frozen=True, slots=True)
class CaptureRecord:
    """One packet (or run of unframed RX bytes) as captured.

    ``t_s`` is seconds since the capture's time origin (the first packet unless the writer
    was given ``t0``); ``line`` is the 1-based line number in the file (0 if not from a file).
    """

    t_s: float
    direction: Direction
    raw: bytes
    line: int = 0


@dataclass(frozen=True, slots=True)
class Capture:
    """A capture file read back: header settings, records, and any tolerated bad last line."""

    settings: Mapping[str, Any]
    records: tuple[CaptureRecord, ...]
    truncated: str | None = None
    header: Mapping[str, Any] = field(default_factory=dict)

    def wire_bytes(self, direction: Direction) -> bytes:
        """Every byte recorded in one direction, in order (what went over the wire)."""
        return b"".join(r.raw for r in self.records if r.direction == direction)


#: Command and packet-type names by number (one dict look-up a packet, not an enum call).
_TX_NAMES: dict[int, str] = {int(c): c.name for c in Command}
_RX_NAMES: dict[int, str] = {int(t): t.name for t in PacketType}


def describe(
    direction: str, raw: bytes, packet: object | None = None, *, handshake: bool = False
) -> str:
    """A short label for a packet: ``"VEL -300"``, ``"SIP_MOVING"``, ``"unframed 12 B"``.

    With ``handshake`` (before the session's OPEN), the argument-less packets 0, 1 and 2
    are the sync steps, labelled ``SYNC0``/``SYNC1``/``SYNC2`` (not PULSE/OPEN/CLOSE).
    """
    n = len(raw)
    if n < 6 or raw[0] != 0xFA or raw[1] != 0xFB or raw[2] != n - 3:
        return f"unframed {n} B"
    code = raw[3]
    if handshake and n == 6 and code in (0, 1, 2):
        return f"SYNC{code}"
    if direction == "tx":
        name = _TX_NAMES.get(code) or f"cmd {code}"
        value = getattr(packet, "value", None)
        return f"{name} {value}" if isinstance(value, int) else name
    name = _RX_NAMES.get(code) or f"0x{code:02X}"
    return name if packet is not None else f"{name} (undecoded)"


def _plain(text: str) -> bool:
    """``text`` is the same inside JSON quotes (printable ASCII, no quote, no backslash)."""
    return text.isascii() and text.isprintable() and '"' not in text and "\\" not in text


def _record_line(t: float, direction: str, hexed: str, what: str) -> str:
    """``json.dumps({"t": t, "dir": direction, "hex": hexed, "what": what}) + "\\n"``,
    byte for byte, without building a dict and an encoder for every packet (the common
    case: a finite time and plain labels); anything else goes through :mod:`json`."""
    if type(t) is float and math.isfinite(t) and direction in ("tx", "rx") and _plain(what):
        return f'{{"t": {t!r}, "dir": "{direction}", "hex": "{hexed}", "what": "{what}"}}\n'
    return json.dumps({"t": t, "dir": direction, "hex": hexed, "what": what}) + "\n"


#: Default cap on a capture file's size (bytes); past it only the last records are kept.
DEFAULT_MAX_BYTES = 512 * 1024 * 1024
#: Default budget of undecodable RX bytes recorded in full; the rest are only counted.
DEFAULT_MAX_UNFRAMED_BYTES = 256 * 1024
#: Default period (s) at which the writer thread hands buffered lines to the OS.
DEFAULT_FLUSH_S = 0.1
_HOOKED_S = 1.0  # writer thread period while written() hooks flush every cycle
_TAIL_RECORDS = 32  # kept in memory past the size cap, written at close (the stop, CLOSE)

_live_writers: weakref.WeakSet[CaptureWriter] = weakref.WeakSet()


def _flush_all_at_exit() -> None:
    for w in list(_live_writers):
        with contextlib.suppress(Exception):
            w.flush()


atexit.register(_flush_all_at_exit)


def _writer_loop(ref: weakref.ref[CaptureWriter], period_s: float, wake: threading.Event) -> None:
    """The writer thread: every ``period_s`` hand the queued lines to the OS.

    Holds the writer only weakly between rounds, so a writer dropped without close() ends
    its thread too.
    """
    wait = period_s
    while True:
        wake.wait(wait)
        w = ref()
        if w is None or w._closed:
            return
        # while a client's written() hook keeps the file current, wake once a second
        recent = time.monotonic() - w._last_written < _HOOKED_S
        wait = _HOOKED_S if recent else period_s
        w.flush()
        del w


def _framed(raw: bytes) -> bool:
    return len(raw) >= 6 and raw[0] == 0xFA and raw[1] == 0xFB and raw[2] == len(raw) - 3


class CaptureWriter:
    """A tap (``tap(direction, t_s, raw, packet)``) that appends JSON Lines to a file.

    Off the control path: a tap call only queues the packet (a list append under a lock).
    The lines are formatted and handed to the OS with one ``write`` by :meth:`written`,
    which :class:`~p3dx.client.ArcosClient` calls right after each command has gone out
    (the end of a cycle), else by a writer thread ("p3dx-capture") every ``flush_s`` s
    (every 1 s while ``written`` keeps the file current). A killed process (SIGKILL) thus
    loses at most its last cycle, and anything the OS survives loses nothing. Pending
    lines are also written by :meth:`flush`, :meth:`close` and at interpreter exit.
    ``flush_s=0`` writes each line in the tap call (synchronous).

    Bounded: undecodable RX bytes are recorded in full up to ``max_unframed_bytes`` per
    capture; after that they are counted (:attr:`unrecorded_bytes`, and ``"unrecorded"``
    on the next RX line) but not written. The file stays under ``max_bytes``: once the
    next line would pass it (less a reserve for the tail), records are only counted
    (:attr:`records_unwritten`) and the last ones kept in memory, written by
    :meth:`close`, so the capture still ends with the session's stop and CLOSE.

    Thread-safe: TX taps run on the caller's thread and RX taps on the reader thread. A
    write failure (disk full) is logged once and the writer stops writing rather than
    breaking the link.

    Args:
        target: a path (created or truncated) or an open text stream (not closed by us).
        settings: JSON-able run settings for the header (non-JSON values become strings).
        t0: time origin in the tap clock's seconds; ``None`` = the first packet's time.
        max_bytes: size cap of the file in bytes (``None`` = unbounded).
        max_unframed_bytes: undecodable RX bytes recorded in full (``None`` = all).
        flush_s: s between hand-overs to the OS (0 = every line at once).
    """

    def __init__(
        self,
        target: str | Path | IO[str],
        *,
        settings: Mapping[str, object] | None = None,
        t0: float | None = None,
        max_bytes: int | None = DEFAULT_MAX_BYTES,
        max_unframed_bytes: int | None = DEFAULT_MAX_UNFRAMED_BYTES,
        flush_s: float = DEFAULT_FLUSH_S,
    ) -> None:
        if not (isinstance(flush_s, (int, float)) and math.isfinite(flush_s) and flush_s >= 0):
            raise ValueError(f"flush_s must be a number of seconds >= 0, got {flush_s!r}")
        for name, v in (("max_bytes", max_bytes), ("max_unframed_bytes", max_unframed_bytes)):
            if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 0):
                raise ValueError(f"{name} must be a byte count >= 0 or None, got {v!r}")
        self._fd: int | None = None
        self._file: IO[str] | None = None
        if isinstance(target, (str, Path)):
            self._fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
            self._owns = True
            self.path: Path | None = Path(target)
        else:
            self._file = target
            self._owns = False
            self.path = None
        self._lock = threading.Lock()  # the queue and the counters
        self._io_lock = threading.Lock()  # formatting and writing, in record order
        self._pending: list[tuple[float, str, bytes, object | None]] = []
        self._t0 = t0
        self._closed = False
        self._failed = False
        self._handshake = True  # until the client's OPEN: packets 0/1/2 are SYNC0/1/2
        self._flush_s = float(flush_s)
        self._max_bytes = max_bytes
        self._max_unframed = max_unframed_bytes
        self._unframed_written = 0
        self._unrecorded_pending = 0
        self._size = 0
        self._over = False
        self._tail: deque[str] = deque(maxlen=_TAIL_RECORDS)
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._last_written = -math.inf  # monotonic s of the last written() hook
        self.records = 0
        """Records handed to the writer (written, pending, or counted past the cap)."""
        self.records_unwritten = 0
        """Records not in the file because it reached ``max_bytes`` (the kept tail excluded
        once :meth:`close` wrote it)."""
        self.unrecorded_bytes = 0
        """Undecodable RX bytes past ``max_unframed_bytes``: counted, not written."""
        header = {"p3dx_capture": CAPTURE_VERSION, "settings": dict(settings or {})}
        with self._io_lock:
            self._emit(json.dumps(header, default=str, sort_keys=True) + "\n")
        _live_writers.add(self)

    def __call__(
        self, direction: str, t_s: float, raw: bytes, packet: object | None = None
    ) -> None:
        """Record one packet; ``direction`` is ``"tx"`` or ``"rx"``, ``t_s`` tap-clock s."""
        with self._lock:
            if self._closed or self._failed:
                return
            if self._t0 is None:
                self._t0 = t_s
            self._pending.append((t_s, direction, raw, packet))
            self.records += 1
            if self._thread is None and self._flush_s > 0:
                self._thread = threading.Thread(
                    target=_writer_loop,
                    args=(weakref.ref(self), self._flush_s, self._wake),
                    name="p3dx-capture",
                    daemon=True,
                )
                self._thread.start()
        if self._flush_s == 0:
            self.flush()

    def written(self) -> None:
        """The client's hook after each write went out: hand the cycle's lines to the OS.

        Runs on the thread that sent the command, after the command, so the file I/O is
        off the SIP -> command path and the writer thread can sleep (1 s) meanwhile.
        """
        self._last_written = time.monotonic()
        self.flush()

    def flush(self) -> None:
        """Hand every queued record to the OS now (one write); never raises."""
        with self._io_lock:
            with self._lock:
                batch, self._pending = self._pending, []
                t0 = self._t0
            if not batch or self._failed:
                return
            parts: list[str] = []
            size = self._size  # with the parts so far
            origin = t0 or 0.0
            # the size limit less its reserve, worked out once per batch, not per line
            mb = self._max_bytes
            limit = None if mb is None else mb - min(16 * 1024, mb // 4)
            line_of = self._line
            for t_s, direction, raw, packet in batch:
                line = line_of(t_s - origin, direction, raw, packet)
                if line is None:
                    continue
                if self._over:
                    self._tail.append(line)
                    self.records_unwritten += 1
                    continue
                if limit is not None and size + len(line) > limit:
                    self._over = True
                    log.warning(
                        "capture reached its size limit of %d bytes: only the last "
                        "records are kept from here on",
                        self._max_bytes,
                    )
                    self._tail.append(line)
                    self.records_unwritten += 1
                    continue
                parts.append(line)
                size += len(line)
            if parts:
                self._emit("".join(parts))

    def _line(self, dt: float, direction: str, raw: bytes, packet: object | None) -> str | None:
        t = round(dt, 6)
        n = len(raw)
        if (packet is not None and not self._handshake and type(t) is float and n >= 6
                and raw[0] == 0xFA and raw[1] == 0xFB and raw[2] == n - 3
                and not self._unrecorded_pending and t - t == 0.0):  # fmt: skip
            # the common case (a decoded packet of the open session): describe() and
            # _record_line() inlined, the same text (tests/test_recording_capture.py)
            code = raw[3]
            if direction == "tx":
                what = _TX_NAMES.get(code) or f"cmd {code}"
                value = getattr(packet, "value", None)
                if isinstance(value, int):
                    what = f"{what} {value}"
            elif direction == "rx":
                what = _RX_NAMES.get(code) or f"0x{code:02X}"
            else:
                what = ""
            if what:
                hexed = raw.hex(" ")
                return f'{{"t": {t!r}, "dir": "{direction}", "hex": "{hexed}", "what": "{what}"}}\n'
        what = describe(direction, raw, packet, handshake=self._handshake)
        if direction == "tx" and len(raw) > 6 and raw[3] == Command.OPEN:
            self._handshake = False
        if direction == "rx":
            if packet is None and not _framed(raw):
                limit = self._max_unframed
                if limit is not None and self._unframed_written + len(raw) > limit:
                    self.unrecorded_bytes += len(raw)
                    self._unrecorded_pending += len(raw)
                    return None
                self._unframed_written += len(raw)
            if self._unrecorded_pending:
                rec = {"t": t, "dir": direction, "hex": raw.hex(" "), "what": what,
                       "unrecorded": self._unrecorded_pending}  # fmt: skip
                self._unrecorded_pending = 0
                return json.dumps(rec) + "\n"
        return _record_line(t, direction, raw.hex(" "), what)

    def _emit(self, text: str) -> None:
        """Write ``text`` to the OS (caller holds ``_io_lock``)."""
        if self._failed:
            return
        try:
            if self._fd is not None:
                data = memoryview(text.encode("utf-8"))
                while data:
                    data = data[os.write(self._fd, data) :]
            else:
                assert self._file is not None
                self._file.write(text)
                self._file.flush()
            self._size += len(text)
        except (OSError, ValueError) as exc:
            self._failed = True
            # a warning, not an error: the run goes on without its capture
            log.warning("capture write failed, capture stopped: %s", exc)

    def close(self) -> None:
        """Write what is queued (and the kept tail), close the file if ours; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._wake.set()
        th = self._thread
        if th is not None and th is not threading.current_thread():
            th.join(timeout=5.0)
        self.flush()
        with self._io_lock:
            if self._tail:
                # the last records that fit under the cap (the session's stop and CLOSE)
                room = (self._max_bytes or 0) - self._size - 40  # 40: the count's room
                lines: list[str] = []
                for line in reversed(self._tail):
                    if len(line) > room:
                        break
                    lines.insert(0, line)
                    room -= len(line)
                self._tail.clear()
                self.records_unwritten -= len(lines)
                dropped = self.records_unwritten
                if lines:
                    if dropped > 0:
                        first = json.loads(lines[0])
                        first["unrecorded_records"] = dropped
                        lines[0] = json.dumps(first) + "\n"
                    self._emit("".join(lines))
            if self._owns and self._fd is not None:
                try:
                    os.close(self._fd)
                except OSError as exc:  # after a failed write, already said once
                    (log.debug if self._failed else log.warning)("closing capture: %s", exc)
                self._fd = None
        _live_writers.discard(self)

    def __del__(self) -> None:
        # dropped without close(): write what is queued and release the file
        if not getattr(self, "_closed", True):
            with contextlib.suppress(Exception):
                self._closed = True
                self._wake.set()
                self.flush()
                if self._owns and self._fd is not None:
                    os.close(self._fd)
                    self._fd = None

    def __enter__(self) -> CaptureWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _parse_record(obj: object, lineno: int) -> CaptureRecord:
    if not isinstance(obj, dict):
        raise ValueError("not a JSON object")
    t = obj.get("t")
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
        raise ValueError(f"'t' must be a finite number of seconds, got {t!r}")
    direction = obj.get("dir")
    if direction not in ("tx", "rx"):
        raise ValueError(f'\'dir\' must be "tx" or "rx", got {direction!r}')
    text = obj.get("hex")
    if not isinstance(text, str):
        raise ValueError(f"'hex' must be a string, got {text!r}")
    try:
        raw = bytes.fromhex(text)
    except ValueError as exc:
        raise ValueError(f"'hex' is not hex bytes: {exc}") from None
    return CaptureRecord(float(t), direction, raw, lineno)


def read_capture(source: str | Path | IO[str]) -> Capture:
    """Read a capture written by :class:`CaptureWriter`.

    A bad or truncated *last* line (a killed run) is tolerated: the records before it are
    returned and :attr:`Capture.truncated` says what was dropped. Blank lines are skipped.

    Raises:
        CaptureError: (a :class:`~p3dx.errors.ProtocolError`) a missing/bad header, or a bad
            line that is not the last one; the message starts with ``path:line:`` and
            ``.records`` holds the valid records before it.
        OSError: the file cannot be opened.
    """
    name = str(source) if isinstance(source, (str, Path)) else getattr(source, "name", "<capture>")
    if isinstance(source, (str, Path)):
        with open(source, "rb") as fh:
            blob = fh.read()
    else:
        text_in = source.read()
        blob = text_in.encode("utf-8") if isinstance(text_in, str) else bytes(text_in)
    lines = blob.split(b"\n")
    if lines and lines[-1] == b"":
        lines.pop()
    last = max((i for i, ln in enumerate(lines) if ln.strip()), default=-1)
    if last < 0:
        raise CaptureError(f"{name}:1: empty capture (no header line)", line=1)
    records: list[CaptureRecord] = []
    header: dict[str, Any] | None = None
    truncated: str | None = None
    for idx, bline in enumerate(lines):
        lineno = idx + 1
        if not bline.strip():
            continue
        try:
            obj = json.loads(bline.decode("utf-8"))
            if header is None:
                if not isinstance(obj, dict) or obj.get("p3dx_capture") != CAPTURE_VERSION:
                    raise ValueError(
                        f'not a p3dx capture header (expected {{"p3dx_capture": '
                        f"{CAPTURE_VERSION}, ...}})"
                    )
                settings = obj.get("settings", {})
                if not isinstance(settings, dict):
                    raise ValueError("header 'settings' must be an object")
                header = obj
                continue
            records.append(_parse_record(obj, lineno))
        except (ValueError, UnicodeDecodeError) as exc:
            reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            if header is None and isinstance(exc, json.JSONDecodeError | UnicodeDecodeError):
                # the first line is not even JSON: some other file (a log.csv, a bag, ...)
                reason = "not a p3dx capture.jsonl (its first line is not JSON)"
            if header is not None and idx == last:
                truncated = f"{name}:{lineno}: {reason}"
                log.warning("capture last line unreadable, dropped: %s", truncated)
                break
            raise CaptureError(
                f"{name}:{lineno}: {reason}", line=lineno, records=tuple(records)
            ) from None
    assert header is not None
    return Capture(
        settings=dict(header.get("settings", {})),
        records=tuple(records),
        truncated=truncated,
        header=header,
    )


def write_records(
    target: str | Path | IO[str],
    records: Iterable[CaptureRecord],
    *,
    settings: Mapping[str, object] | None = None,
) -> None:
    """Write records as a capture (e.g. a cut of a longer one); times are kept as given."""
    writer = CaptureWriter(target, settings=settings, t0=0.0)
    try:
        for r in records:
            writer(r.direction, r.t_s, r.raw, None)
    finally:
        writer.close()


def pace(
    records: Iterable[CaptureRecord],
    *,
    clock: Callable[[], float],
    sleep: Callable[[float], None],
    speed: float = 1.0,
) -> Iterator[CaptureRecord]:
    """Yield ``records`` at their recorded time offsets, on an injected clock.

    The first record is yielded at once; record ``k`` no earlier than
    ``start + (t_k - t_0) / speed`` by ``clock``. Late records are yielded immediately
    (no catch-up bursts are hidden: callers see the lateness via ``clock``). ``speed`` > 0;
    ``math.inf`` means as fast as possible. Raises ValueError for a bad ``speed``.
    """
    if not speed > 0:
        raise ValueError(f"speed must be > 0, got {speed}")
    start: float | None = None
    t_first = 0.0
    for rec in records:
        if start is None:
            start, t_first = clock(), rec.t_s
        elif math.isfinite(speed):
            due = start + (rec.t_s - t_first) / speed
            wait = due - clock()
            if wait > 0:
                sleep(wait)
        yield rec


__all__ = [
    "CAPTURE_VERSION",
    "DEFAULT_FLUSH_S",
    "DEFAULT_MAX_BYTES",
    "DEFAULT_MAX_UNFRAMED_BYTES",
    "Capture",
    "CaptureError",
    "CaptureRecord",
    "CaptureWriter",
    "describe",
    "pace",
    "read_capture",
    "write_records",
]
