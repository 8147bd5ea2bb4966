"""ARCOS framing and client commands: checksum, packets, command arguments, the deframer.

Layer: ``p3dx.protocol`` (sans-I/O). Bytes in, values out, and back; no ports, clocks,
threads or logging. Facts of the ARCOS wire format (framing, argument encoding,
checksum, how receivers resync). Raises only :class:`~p3dx.errors.ProtocolError`
subclasses for bad bytes or unencodable values (and ``TypeError`` for arguments of the
wrong Python type).
"""

from __future__ import annotations

import bisect
import dataclasses
import heapq
import struct
from collections import deque
from dataclasses import dataclass
from itertools import accumulate

from p3dx.errors import ChecksumError, FrameError, ProtocolError
from p3dx.protocol.constants import (
    HEADER,
    HEADER1,
    MAX_BODY,
    MAX_COUNT,
    MAX_STRING_ARG,
    MIN_COUNT,
    ArgType,
    Command,
)

_INT = int(ArgType.INT)
_NINT = int(ArgType.NINT)
_STR = int(ArgType.STR)
_SETO = int(Command.SETO)

Buffer = bytes | bytearray | memoryview
"""Any bytes-like object the codec accepts as input."""

#: ``_WORDS[k]`` unpacks k big-endian 16-bit words: the checksum's sum in one C call (the
#: same value as summing even and odd bytes apart: word = (hi << 8) + lo)
_WORDS = tuple(struct.Struct(f">{k}H") for k in range(MAX_BODY // 2 + 1))


def checksum(body: Buffer) -> int:
    """ARCOS checksum of ``body`` (the command/type byte through the last payload byte).

    Sum of big-endian 16-bit words modulo 2**16; an odd last byte is XORed into the low
    byte. Returns 0..65535; it goes on the wire high byte first.
    """
    n = len(body)
    total: int  # (the struct's words are ints; unpack_from is typed Any)
    if n <= MAX_BODY:  # (one struct call; see _WORDS)
        total = sum(_WORDS[n >> 1].unpack_from(body)) & 0xFFFF
    else:
        even = n & ~1
        total = ((sum(body[0:even:2]) << 8) + sum(body[1:even:2])) & 0xFFFF
    if n & 1:
        total ^= body[n - 1]
    return total


def encode_packet(body: Buffer) -> bytes:
    """Frame ``body`` (type/command byte + payload): header, count, body, checksum.

    Raises:
        FrameError: ``body`` is empty or longer than 247 bytes (count would pass 249).
    """
    n = len(body)
    if not 1 <= n <= MAX_BODY:
        raise FrameError(f"packet body must be 1..{MAX_BODY} bytes, got {n}")
    cs = checksum(body)
    return HEADER + bytes((n + 2,)) + bytes(body) + bytes((cs >> 8, cs & 0xFF))


def unframe(packet: Buffer) -> tuple[int, bytes]:
    """Check one whole packet and return ``(type_or_command_byte, payload)``.

    Raises:
        FrameError: no FA FB header, a count outside 3..249, or a length that does not
            match the count.
        ChecksumError: the checksum does not match the body.
    """
    n = len(packet)
    if n < MIN_COUNT + 3 or packet[0] != HEADER1 or packet[1] != 0xFB:
        raise FrameError(
            f"not an ARCOS packet (need FA FB + count, got {bytes(packet[:3]).hex(' ')})"
        )
    count = packet[2]
    if not MIN_COUNT <= count <= MAX_COUNT:
        raise FrameError(f"byte count {count} outside {MIN_COUNT}..{MAX_COUNT}")
    if n != count + 3:
        raise FrameError(f"byte count {count} says {count + 3} bytes, packet has {n}")
    body = packet[3 : n - 2]
    want = (packet[n - 2] << 8) | packet[n - 1]
    got = checksum(body)
    if got != want:
        raise ChecksumError(f"checksum {want:04X} on the wire, body sums to {got:04X}")
    return packet[3], bytes(body[1:])


def _int_packet(cmd: int, arg: int) -> bytes:
    """``encode_command(cmd, arg)`` for a command number known to be 0..255 and an int
    ``arg``: the same bytes and errors without its type tests (``Robot.set_velocity``'s VEL
    and RVEL, every cycle)."""
    if arg >= 0:
        sign, mag = _INT, arg
    else:
        sign, mag = _NINT, -arg
    if mag > 0xFFFF:
        raise ProtocolError(f"int argument must be within ±65535, got {arg}")
    # the one packet per cycle (VEL, RVEL): framed and summed inline, as encode_packet
    # would (body cmd sign lo hi: big-endian words (cmd, sign) + (lo, hi))
    lo, hi = mag & 0xFF, mag >> 8
    cs = (((cmd + lo) << 8) + sign + hi) & 0xFFFF
    return bytes((HEADER1, 0xFB, 6, cmd, sign, lo, hi, cs >> 8, cs & 0xFF))


def encode_command(cmd: int, arg: int | Buffer | None = None, *, nul: bool = False) -> bytes:
    """Encode a client command packet.

    Args:
        cmd: command number 0..255 (a :class:`Command` or a plain int).
        arg: ``None`` for no argument; an int -65535..65535, sent as a sign byte
            (0x3B / 0x1B) plus the unsigned magnitude LE; or bytes, sent as
            0x2B, a length byte and the bytes (at most 199, ARIA's limit).
        nul: for a bytes argument, append a NUL after the bytes as ARIA's ``comStr``
            does (not counted in the length byte).

    Raises:
        ProtocolError: ``cmd`` or ``arg`` out of range.
        TypeError: ``arg`` is not None, an int or bytes-like (a ``str`` must be encoded
            to bytes first).
    """
    if not isinstance(cmd, int) or not 0 <= cmd <= 255:
        raise ProtocolError(f"command number must be 0..255, got {cmd!r}")
    if arg is None:
        body = bytes((cmd,))
    elif isinstance(arg, int):
        return _int_packet(cmd, arg)
    elif isinstance(arg, bytes | bytearray | memoryview):
        data = bytes(arg)
        if len(data) > MAX_STRING_ARG:
            raise ProtocolError(
                f"string argument must be at most {MAX_STRING_ARG} bytes, got {len(data)}"
            )
        body = bytes((cmd, _STR, len(data))) + data + (b"\x00" if nul else b"")
    else:
        raise TypeError(f"command argument must be None, int or bytes, not {type(arg).__name__}")
    return encode_packet(body)


@dataclass(frozen=True, slots=True)
class DecodedCommand:
    """A client command as the robot side reads it (wire units).

    Attributes:
        command: the command number (compare with :class:`Command`).
        arg_type: the first payload byte (0x3B, 0x1B, 0x2B, or any stray byte), or
            ``None`` for a bare command.
        value: for 0x3B/0x1B with at least two value bytes, the signed value
            (±unsigned magnitude); ``None`` otherwise, e.g. p2os's ``SETO 0x3B``.
        data: for 0x2B, the length-prefixed bytes (clipped to the payload, so never
            read past it); an ARIA trailing NUL is not included. ``None`` otherwise.
        raw_payload: every byte after the command byte, as received.
    """

    command: int
    arg_type: int | None
    value: int | None
    data: bytes | None
    raw_payload: bytes

    @property
    def name(self) -> str:
        """The command's name (``"VEL"``), or ``"CMD<n>"`` for an unknown number."""
        try:
            return Command(self.command).name
        except ValueError:
            return f"CMD{self.command}"

    def int16_args(self) -> tuple[int, ...]:
        """The payload after the type byte read as consecutive signed int16 LE values.

        MobileSim's SETO form carries x, y, th this way. An odd trailing byte is ignored.
        """
        p = self.raw_payload
        return tuple(
            int.from_bytes(p[i : i + 2], "little", signed=True) for i in range(1, len(p) - 1, 2)
        )

    @property
    def seto_pose(self) -> tuple[int, int, int] | None:
        """For SETO with x, y, th (MobileSim form: type byte + three int16), the raw
        (x, y, th) in XPOS/YPOS/THPOS units; ``None`` for a plain SETO (reset to 0, 0, 0)."""
        if self.command != _SETO or len(self.raw_payload) < 7:
            return None
        x, y, th = self.int16_args()[:3]
        return x, y, th


def _mutable_twin(cls: type) -> type | None:
    """A mutable slots dataclass with ``cls``'s fields in the same order (same defaults),
    whose instances may become ``cls`` instances by ``__class__`` assignment; or None.

    A frozen dataclass's ``__init__`` sets each field with an ``object.__setattr__`` call;
    the twin's stores them directly (for MotorSIP, DecodedCommand and
    :class:`p3dx.client.SipEvent`, one per packet)."""
    fields = [
        (f.name, f.type, dataclasses.field(default=f.default))
        if f.default is not dataclasses.MISSING
        else (f.name, f.type)
        for f in dataclasses.fields(cls)
    ]
    twin = dataclasses.make_dataclass(
        f"_{cls.__name__}Builder", fields, slots=True, eq=False, repr=False, match_args=False
    )
    try:
        probe: object = object.__new__(twin)
        probe.__class__ = cls
    except TypeError:
        return None
    if twin.__slots__ != cls.__slots__:  # type: ignore[attr-defined]
        return None
    return twin


_COMMAND_TWIN = _mutable_twin(DecodedCommand)


def _int_command(cmd: int, kind: int, value: int, payload: bytes) -> DecodedCommand:
    """DecodedCommand(cmd, kind, value, None, payload), by its twin (see _mutable_twin)."""
    twin = _COMMAND_TWIN
    if twin is None:
        return DecodedCommand(cmd, kind, value, None, payload)
    dc = twin(cmd, kind, value, None, payload)
    dc.__class__ = DecodedCommand
    return dc  # type: ignore[no-any-return]


def decode_command(packet: Buffer) -> DecodedCommand:
    """Decode a client command packet, accepting every argument form ARIA, p2os and soar send.

    Bare commands, ints (0x3B/0x1B + magnitude), ARIA's ``int 1`` on OPEN/CLOSE/CONFIG,
    p2os's type byte with no value (``value`` is then ``None``), MobileSim's SETO with
    three int16s (see :attr:`DecodedCommand.seto_pose`), and strings with or without
    ARIA's trailing NUL. Never reads past the payload.

    Raises:
        FrameError: bad header, count or length.
        ChecksumError: bad checksum.
    """
    if (
        len(packet) == 9
        and packet[0] == HEADER1
        and packet[1] == 0xFB
        and packet[2] == 6
        and (packet[4] == _INT or packet[4] == _NINT)
        and (((packet[3] + packet[5]) << 8) + packet[4] + packet[6]) & 0xFFFF
        == (packet[7] << 8) | packet[8]
    ):
        # An int argument (VEL, RVEL: every cycle's commands, decoded for the TX taps):
        # unframe()'s checks and checksum for this one shape (words (cmd, sign) + (lo, hi))
        mag = packet[5] | (packet[6] << 8)
        return _int_command(
            packet[3], packet[4], mag if packet[4] == _INT else -mag, bytes(packet[4:7])
        )
    cmd, payload = unframe(packet)
    n = len(payload)
    if n == 0:
        return DecodedCommand(cmd, None, None, None, payload)
    kind = payload[0]
    value: int | None = None
    data: bytes | None = None
    if kind in (_INT, _NINT):
        if n >= 3:
            mag = payload[1] | (payload[2] << 8)
            value = mag if kind == _INT else -mag
    elif kind == _STR:
        data = payload[2 : 2 + payload[1]] if n >= 2 else b""
    return DecodedCommand(cmd, kind, value, data, payload)


def vel2_word(left_units: int, right_units: int) -> int:
    """ARIA's VEL2 argument: left wheel in the high byte, right in the low byte (§7.3).

    Args:
        left_units, right_units: wheel speeds in Vel2Divisor units (20 mm/s on a P3-DX),
            -128..128 each (ARIA's clamp; +128 goes out as 0x80 and reads back as -128).

    Returns:
        The word as a C ``short`` (-32768..32767), ready for :func:`encode_command`.

    Raises:
        ProtocolError: a value outside -128..128.
    """
    for name, v in (("left", left_units), ("right", right_units)):
        if not -128 <= v <= 128:
            raise ProtocolError(f"VEL2 {name} wheel must be -128..128 units, got {v}")
    word = ((left_units & 0xFF) << 8) + (right_units & 0xFF)
    return word - 0x10000 if word >= 0x8000 else word


def vel2_split(value: int) -> tuple[int, int]:
    """Split a decoded VEL2 value into signed ``(left_units, right_units)``, as MobileSim does.

    The value's low 16 bits are taken (so both ±magnitude forms work); right = signed low
    byte, left = signed high byte.
    """
    word = value & 0xFFFF
    lo = word & 0xFF
    hi = word >> 8
    return (hi - 256 if hi >= 128 else hi), (lo - 256 if lo >= 128 else lo)


def _checksum_ok(buf: bytearray, start: int, end: int) -> bool:
    """True if the framed packet ``buf[start:end]`` carries the right checksum."""
    blen = end - start - 5  # (one struct call on the buffer, no slice: see _WORDS)
    cs: int = sum(_WORDS[blen >> 1].unpack_from(buf, start + 3)) & 0xFFFF
    if blen & 1:
        cs ^= buf[end - 3]
    return cs == (buf[end - 2] << 8) | buf[end - 1]


class _Sums:
    """Prefix sums of a buffer's even- and odd-indexed bytes: any checksum in O(1).

    Built once per :meth:`Deframer.feed` call when that call checks many candidates (a
    header-dense stream), so the work stays linear in the input instead of O(count) per
    candidate.
    """

    __slots__ = ("buf", "even", "odd")

    def __init__(self, buf: bytearray) -> None:
        self.buf = buf
        self.even = list(accumulate(buf[0::2], initial=0))
        self.odd = list(accumulate(buf[1::2], initial=0))

    def ok(self, start: int, end: int) -> bool:
        buf = self.buf
        bs = start + 3
        blen = end - 2 - bs
        be = bs + (blen & ~1)
        ev, od = self.even, self.odd
        s_even = ev[(be + 1) >> 1] - ev[(bs + 1) >> 1]
        s_odd = od[be >> 1] - od[bs >> 1]
        hi, lo = (s_even, s_odd) if not bs & 1 else (s_odd, s_even)
        cs = ((hi << 8) + lo) & 0xFFFF
        if blen & 1:
            cs ^= buf[end - 3]
        return cs == (buf[end - 2] << 8) | buf[end - 1]


#: Candidate checksums in one feed() call before it switches to prefix sums.
_DIRECT_CHECKS = 8


class Deframer:
    """Incremental ARCOS deframer: bytes in, whole verified packets out (pymodbus style).

    ``feed(chunk)`` returns every complete packet (header to checksum, as ``bytes``) that
    the bytes so far contain, and keeps the remainder. It hunts for FA FB, trusts the count
    byte, and verifies the checksum. On a count outside 3..249 (``bad_lengths``) or a bad
    checksum (``bad_checksums``) it resyncs at the byte after that packet's FA, so a real
    packet hidden inside a bad one is still found. Memory is bounded: after each call at
    most one partial packet (< 252 bytes) is held. Counters: ``bytes_skipped`` (bytes that
    were not part of a good packet), ``packets`` (good packets), ``truncated`` (partial
    packets dropped by :meth:`flush`). ``feed`` never raises on any byte values.

    Cost is linear in the bytes fed, whatever they are and however they are chunked:
    each candidate header is checked at most once as the head (in O(1) once a call has
    checked a few: prefix sums) and at most once by the look-ahead for a packet hidden
    behind a too-long count, which resumes where it stopped across calls. ``checks``
    counts candidate checksum tests (for complexity tests).

    Invariant: bytes fed == bytes in returned packets + ``bytes_skipped`` + ``pending``.
    """

    __slots__ = (
        "_base",
        "_buf",
        "_la_hits",
        "_la_next",
        "_la_wait",
        "bad_checksums",
        "bad_lengths",
        "bytes_skipped",
        "checks",
        "packets",
        "truncated",
    )

    def __init__(self) -> None:
        self._buf = bytearray()
        self.bytes_skipped = 0
        self.bad_checksums = 0
        self.bad_lengths = 0
        self.packets = 0
        self.truncated = 0
        self.checks = 0
        # look-ahead memo, in absolute stream offsets (_base = offset of _buf[0])
        self._base = 0
        self._la_next = 0  # headers before this offset are classified
        self._la_wait: list[tuple[int, int]] = []  # (end, start) of incomplete candidates
        self._la_hits: deque[int] = deque()  # starts of verified complete candidates

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a packet (always < 252)."""
        return len(self._buf)

    def _take_whole(self, chunk: bytes | bytearray) -> bool:
        """Take ``chunk`` if it is exactly one good packet and nothing is pending (the
        usual read: one SIP); returns False, changing nothing, otherwise (then
        :meth:`feed` it). The same bookkeeping as :meth:`feed` would do for it, in one
        call per SIP instead of feed's list and loop."""
        n = len(chunk)
        if (
            n >= 6
            and not self._buf
            and chunk.startswith(HEADER)
            and chunk[2] + 3 == n
            and not self._la_hits
            and not self._la_wait
        ):
            if chunk[2] > MAX_COUNT:  # (n >= 6 already means a count >= MIN_COUNT)
                return False
            blen = n - 5  # _checksum_ok(chunk, 0, n) inlined
            cs = sum(_WORDS[blen >> 1].unpack_from(chunk, 3)) & 0xFFFF
            if blen & 1:
                cs ^= chunk[n - 3]
            if cs == (chunk[n - 2] << 8) | chunk[n - 1]:
                self.checks += 1
                self.packets += 1
                self._base += n
                return True
        return False

    def feed(self, chunk: Buffer) -> list[bytes]:
        """Add ``chunk`` and return the complete, checksum-verified packets now available."""
        buf = self._buf
        if not buf and not self._la_hits and not self._la_wait:
            # The usual case: the chunk is exactly one good packet (a SIP in one read).
            n = len(chunk)
            if (
                n >= 6
                and chunk[0] == HEADER1
                and chunk[1] == 0xFB
                and chunk[2] + 3 == n
                and MIN_COUNT <= chunk[2] <= MAX_COUNT
            ):
                self.checks += 1
                if _checksum_ok(chunk, 0, n):  # type: ignore[arg-type]
                    self.packets += 1
                    self._base += n
                    return [bytes(chunk)]
                self.checks -= 1  # counted again below
        buf += chunk
        out: list[bytes] = []
        n = len(buf)
        pos = 0
        skipped = bad_cs = bad_len = checks = 0
        find = buf.find
        sums: _Sums | None = None
        while True:
            i = find(HEADER, pos)
            if i < 0:
                # Keep a trailing FA: it may be the first half of the next header.
                keep = 1 if n > pos and buf[n - 1] == HEADER1 else 0
                skipped += n - pos - keep
                pos = n - keep
                break
            skipped += i - pos
            pos = i
            if n - pos < 3:
                break
            count = buf[pos + 2]
            if count < MIN_COUNT or count > MAX_COUNT:
                bad_len += 1
                skipped += 1
                pos += 1
                continue
            end = pos + count + 3
            if end > n:
                if self._verified_ahead(pos + 1, n):
                    # A whole verified packet starts inside the span this count claims, so
                    # the count byte is corrupt: drop it now rather than stall the stream
                    # until ~250 more bytes arrive (a 0.6 s hole in a 10 Hz SIP stream).
                    bad_len += 1
                    skipped += 1
                    pos += 1
                    continue
                break
            checks += 1
            if sums is None:
                if checks > _DIRECT_CHECKS:
                    sums = _Sums(buf)
                    good = sums.ok(pos, end)
                else:
                    good = _checksum_ok(buf, pos, end)
            else:
                good = sums.ok(pos, end)
            if not good:
                bad_cs += 1
                skipped += 1
                pos += 1
                continue
            out.append(bytes(buf[pos:end]))
            pos = end
        if pos:
            del buf[:pos]
            self._base += pos
        self.bytes_skipped += skipped
        self.bad_checksums += bad_cs
        self.bad_lengths += bad_len
        self.checks += checks
        self.packets += len(out)
        return out

    def _verified_ahead(self, start: int, n: int) -> bool:
        """True if a complete, checksum-valid packet starts in ``buf[start:n]``.

        Incremental across calls (the asked ``start`` only moves forward): every header is
        classified once (bad count; complete, then checked once; or waiting in a heap
        until the bytes it claims are in), so the look-ahead costs O(1) per header over
        the whole stream instead of a rescan of up to 250 bytes per call.
        """
        buf = self._buf
        base = self._base
        start_abs = base + start
        n_abs = base + n
        if self._la_next < start_abs:
            self._la_next = start_abs
        hits = self._la_hits
        while hits and hits[0] < start_abs:
            hits.popleft()
        wait = self._la_wait
        while wait and wait[0][0] <= n_abs:
            e, j = heapq.heappop(wait)
            if j >= start_abs:
                self.checks += 1
                if _checksum_ok(buf, j - base, e - base):
                    bisect.insort(hits, j)
        rel = self._la_next - base
        j = buf.find(HEADER, rel)
        while 0 <= j <= n - 6:
            c = buf[j + 2]
            if MIN_COUNT <= c <= MAX_COUNT:
                e = j + c + 3
                if e <= n:
                    self.checks += 1
                    if _checksum_ok(buf, j, e):
                        bisect.insort(hits, base + j)
                else:
                    heapq.heappush(wait, (base + e, base + j))
            j = buf.find(HEADER, j + 1)
        if n - 5 > rel:
            self._la_next = base + n - 5
        return bool(hits)

    def flush(self) -> list[bytes]:
        """Give up on any partial packet (call after a silence, as ARIA does after 100 ms).

        Drops the incomplete packet at the head of the buffer (counted in ``truncated``
        and ``bytes_skipped``), rescans what follows it, and repeats until nothing is
        pending. Returns the complete packets the rescans found.
        """
        out: list[bytes] = []
        buf = self._buf
        while buf:
            if buf.startswith(HEADER):
                self.truncated += 1
            del buf[:1]
            self._base += 1
            self.bytes_skipped += 1
            out.extend(self.feed(b""))
        return out

    def reset(self) -> None:
        """Drop pending bytes (counted as skipped) without touching the other counters."""
        self.bytes_skipped += len(self._buf)
        self._base += len(self._buf)
        self._buf.clear()
        self._la_next = self._base
        self._la_wait.clear()
        self._la_hits.clear()


__all__ = [
    "Buffer",
    "DecodedCommand",
    "Deframer",
    "checksum",
    "decode_command",
    "encode_command",
    "encode_packet",
    "unframe",
    "vel2_split",
    "vel2_word",
]
