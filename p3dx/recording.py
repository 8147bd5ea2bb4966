"""Wire captures: a JSON Lines tap writer, a reader, and a replay pacer (data layer).

Format (CONTRACTS.md, DESIGN.md §2): the first line is a header
``{"p3dx_capture": 1, "settings": {...}}``; then one object per packet on the wire,
``{"t": seconds, "dir": "tx" | "rx", "hex": "fa fb ...", "what": "VEL 300"}``. ``what`` is a
short human summary that readers ignore. RX bytes that did not frame as a valid packet
(garbage, corrupted packets) are recorded too, so the RX records together hold every byte
that arrived, in order.

Each line is flushed as it is written, so a killed run leaves a readable file whose worst
damage is a truncated last line; :func:`read_capture` then returns every record before it.
Parsing uses :mod:`json` only (no eval or pickle).

Replay follows python-can's split: :func:`read_capture` (reader) -> :func:`pace` (timing on an
injected clock) -> a sink the caller provides (a transport feeding a client, or a re-sender).
"""

from __future__ import annotations

import json
import logging
import math
import threading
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


def describe(
    direction: str, raw: bytes, packet: object | None = None, *, handshake: bool = False
) -> str:
    """A short label for a packet: ``"VEL -300"``, ``"SIP_MOVING"``, ``"unframed 12 B"``.

    With ``handshake`` (before the session's OPEN), the argument-less packets 0, 1 and 2
    are the sync steps, labelled ``SYNC0``/``SYNC1``/``SYNC2`` (not PULSE/OPEN/CLOSE).
    """
    if len(raw) < 6 or raw[:2] != b"\xfa\xfb" or raw[2] != len(raw) - 3:
        return f"unframed {len(raw)} B"
    code = raw[3]
    if handshake and len(raw) == 6 and code in (0, 1, 2):
        return f"SYNC{code}"
    if direction == "tx":
        try:
            name = Command(code).name
        except ValueError:
            name = f"cmd {code}"
        value = getattr(packet, "value", None)
        return f"{name} {value}" if isinstance(value, int) else name
    try:
        name = PacketType(code).name
    except ValueError:
        name = f"0x{code:02X}"
    return name if packet is not None else f"{name} (undecoded)"


class CaptureWriter:
    """A tap (``tap(direction, t_s, raw, packet)``) that appends JSON Lines to a file.

    Thread-safe: TX taps run on the caller's thread and RX taps on the reader thread.
    Every line is flushed at once. A write failure (disk full) is logged once and the
    writer stops writing rather than breaking the link.

    Args:
        target: a path (created or truncated) or an open text stream (not closed by us).
        settings: JSON-able run settings for the header (non-JSON values become strings).
        t0: time origin in the tap clock's seconds; ``None`` = the first packet's time.
    """

    def __init__(
        self,
        target: str | Path | IO[str],
        *,
        settings: Mapping[str, object] | None = None,
        t0: float | None = None,
    ) -> None:
        if isinstance(target, (str, Path)):
            self._file: IO[str] = open(target, "w", encoding="utf-8")  # noqa: SIM115
            self._owns = True
            self.path: Path | None = Path(target)
        else:
            self._file = target
            self._owns = False
            self.path = None
        self._lock = threading.Lock()
        self._t0 = t0
        self._closed = False
        self._failed = False
        self._handshake = True  # until the client's OPEN: packets 0/1/2 are SYNC0/1/2
        self.records = 0
        header = {"p3dx_capture": CAPTURE_VERSION, "settings": dict(settings or {})}
        self._write_line(json.dumps(header, default=str, sort_keys=True))

    def __call__(
        self, direction: str, t_s: float, raw: bytes, packet: object | None = None
    ) -> None:
        """Record one packet; ``direction`` is ``"tx"`` or ``"rx"``, ``t_s`` tap-clock s."""
        with self._lock:
            if self._closed or self._failed:
                return
            if self._t0 is None:
                self._t0 = t_s
            rec = {
                "t": round(t_s - self._t0, 6),
                "dir": direction,
                "hex": raw.hex(" "),
                "what": describe(direction, raw, packet, handshake=self._handshake),
            }
            if direction == "tx" and len(raw) > 6 and raw[3] == Command.OPEN:
                self._handshake = False
            self._write_line(json.dumps(rec))
            self.records += 1

    def _write_line(self, text: str) -> None:
        try:
            self._file.write(text + "\n")
            self._file.flush()
        except (OSError, ValueError) as exc:
            self._failed = True
            # a warning, not an error: the run goes on without its capture
            log.warning("capture write failed, capture stopped: %s", exc)

    def close(self) -> None:
        """Flush and close the file (if we opened it); idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._owns:
                try:
                    self._file.close()
                except OSError as exc:  # after a failed write, already said once
                    (log.debug if self._failed else log.warning)("closing capture: %s", exc)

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
        raise ValueError(f"'dir' must be \"tx\" or \"rx\", got {direction!r}")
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
    "Capture",
    "CaptureError",
    "CaptureRecord",
    "CaptureWriter",
    "describe",
    "pace",
    "read_capture",
    "write_records",
]
