"""The per-SIP fast paths give what their general formulations give (issue 18 point 2).

Each fast path (a whole-packet read, the struct checksum, the 9-byte command decode, the
in-place SIP decode, the on-time SIP of ``LostSips``, the SipEvent twin) is compared with
the reference it stands in for, on generated inputs.
"""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs

from controller.loop import LostSlots
from p3dx.client import LostSips, SipEvent, _new_event
from p3dx.errors import ProtocolError
from p3dx.protocol import (
    DecodedCommand,
    Deframer,
    MotorSIP,
    decode_command,
    decode_sip,
    encode_command,
    encode_sip,
)
from p3dx.protocol import sip as _sip
from p3dx.protocol.codec import _checksum_ok, _int_packet, checksum, encode_packet, unframe


def _checksum_ref(body: bytes) -> int:
    n = len(body)
    even = n & ~1
    total = ((sum(body[0:even:2]) << 8) + sum(body[1:even:2])) & 0xFFFF
    if n & 1:
        total ^= body[n - 1]
    return total


@given(hs.binary(min_size=0, max_size=400))
def test_checksum_is_the_byte_sum(body: bytes) -> None:
    assert checksum(body) == _checksum_ref(body)
    assert checksum(bytearray(body)) == _checksum_ref(body)


@given(hs.binary(min_size=1, max_size=247), hs.binary(max_size=8), hs.booleans())
def test_checksum_ok_in_a_buffer(body: bytes, before: bytes, corrupt: bool) -> None:
    pkt = bytearray(encode_packet(body))
    if corrupt:
        pkt[-1] ^= 0x01
    buf = bytearray(before) + pkt
    assert _checksum_ok(buf, len(before), len(buf)) is (not corrupt)


def _packets() -> hs.SearchStrategy[bytes]:
    good = hs.binary(min_size=1, max_size=247).map(encode_packet)

    def spoil(p: bytes, i: int, x: int) -> bytes:
        b = bytearray(p)
        b[i % len(b)] ^= x
        return bytes(b)

    bad = hs.builds(spoil, good, hs.integers(0, 300), hs.integers(1, 255))
    return hs.one_of(good, bad, hs.binary(max_size=260))


@settings(max_examples=300)
@given(hs.lists(_packets(), max_size=4))
def test_whole_takes_what_feed_returns_alone(chunks: list[bytes]) -> None:
    """_take_whole() takes a chunk iff feed() would return exactly it with nothing pending, and
    leaves the same counters; otherwise it changes nothing."""
    a, b = Deframer(), Deframer()
    for chunk in chunks:
        before = (a.pending, a.packets, a.checks, a.bytes_skipped, a._base)
        took = a._take_whole(chunk)
        if not took:
            assert (a.pending, a.packets, a.checks, a.bytes_skipped, a._base) == before
            out_a = a.feed(chunk)
        else:
            out_a = [chunk]
        out_b = b.feed(chunk)
        assert out_a == out_b
        if took:
            assert out_b == [chunk] and b.pending == 0
        assert _state(a) == _state(b)


def _state(d: Deframer) -> tuple[int, ...]:
    return (d.pending, d.packets, d.checks, d.bytes_skipped, d.bad_checksums, d.bad_lengths,
            d._base)  # fmt: skip


def _decode_command_ref(packet: bytes) -> object:
    cmd, payload = unframe(packet)
    n = len(payload)
    kind = payload[0] if n else None
    value = None
    if kind in (0x3B, 0x1B) and n >= 3:
        mag = payload[1] | (payload[2] << 8)
        value = mag if kind == 0x3B else -mag
    data = (payload[2 : 2 + payload[1]] if n >= 2 else b"") if kind == 0x2B else None
    return (cmd, kind, value, data, payload)


@settings(max_examples=400)
@given(
    hs.integers(0, 255),
    hs.sampled_from([0x3B, 0x1B, 0x2B, 0x00, 0xFF]),
    hs.integers(0, 255),
    hs.integers(0, 255),
    hs.integers(-1, 0xFFFF),
)
def test_decode_command_9_bytes_as_unframe(cmd: int, kind: int, lo: int, hi: int, cs: int) -> None:
    """Every 9-byte packet (right or wrong checksum) decodes, or fails, as before."""
    body = bytes((cmd, kind, lo, hi))
    pkt = encode_packet(body)
    if cs >= 0:
        pkt = pkt[:7] + bytes((cs >> 8, cs & 0xFF))
    try:
        ref = _decode_command_ref(pkt)
    except ProtocolError as exc:
        with pytest.raises(type(exc)):
            decode_command(pkt)
        return
    got = decode_command(pkt)
    assert dataclasses.astuple(got) == ref
    assert type(got) is DecodedCommand and hash(got) == hash(DecodedCommand(*ref))  # type: ignore[arg-type]
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.value = 0  # type: ignore[misc]
    assert got == decode_command(bytearray(pkt))


def _sips() -> hs.SearchStrategy[MotorSIP]:
    opt = hs.integers(0, 13)

    def build(xy: int, th: int, vel: int, flags: int, sonar: list[int], k: int) -> MotorSIP:
        tail = dict(
            grip_state=1, anport=2, analog=3, digin=4, digout=5, battery_x10_decivolts=130,
            charge_state=0, rotvel_decideg_s=-7, fault_flags=0, latvel_mm_s=0,
            temperature_c=25, state_of_charge=90, uc_time_us=12345, flags3=6,
        )  # fmt: skip
        names = list(tail)
        kept = {n: tail[n] for n in names[: (0 if k < 5 else k)]}
        return MotorSIP(
            xpos_raw=xy, ypos_raw=65535 - xy, thpos_raw=th, left_vel_mm_s=vel,
            right_vel_mm_s=-vel, flags=flags, compass_raw=xy & 0xFF,
            sonar=tuple((i, r) for i, r in enumerate(sonar)), moving=bool(flags & 1),
            **kept,  # type: ignore[arg-type]
        )  # fmt: skip

    return hs.builds(
        build,
        hs.integers(0, 65535),
        hs.integers(-32768, 32767),
        hs.integers(-2000, 2000),
        hs.integers(0, 0xFFFF),
        hs.lists(hs.integers(0, 65535), max_size=16),
        opt,
    )


@given(_sips(), hs.binary(max_size=3))
def test_verified_decode_is_the_checked_decode(sip: MotorSIP, extra: bytes) -> None:
    pkt = encode_sip(sip)
    got = decode_sip(pkt, verified=True)
    assert got == decode_sip(pkt) == sip
    assert type(got) is MotorSIP and hash(got) == hash(sip)
    with pytest.raises(dataclasses.FrozenInstanceError):
        got.flags = 0  # type: ignore[misc]
    # a payload that ends inside a field fails the same way on both paths
    bad = encode_packet(pkt[3:-2] + extra)
    try:
        ref = decode_sip(bad)
    except ProtocolError as exc:
        with pytest.raises(type(exc), match=str(exc)[:20]):
            decode_sip(bad, verified=True)
    else:
        assert decode_sip(bad, verified=True) == ref


def test_verified_decode_of_a_short_packet_fails() -> None:
    with pytest.raises(ProtocolError, match="payload is 0 bytes"):
        decode_sip(b"\xfa\xfb\x03\x32\x00", verified=True)


class _LostSipsRef:
    """LostSips.update before its on-time fast path (the reference)."""

    def __init__(self) -> None:
        self._slot: float | None = None
        self._prev_t = 0.0
        self._pending = 0
        self.lost = 0

    def update(self, t_s: float, cycle_s: float) -> int:
        slot = self._slot
        prev = self._prev_t
        self._prev_t = t_s
        if slot is None:
            self._slot = t_s
            return self.lost
        quarter = 0.25 * cycle_s
        k = math.floor((t_s - slot) / cycle_s + 0.25)
        if k >= 1:
            self.lost += self._pending
            self._pending = k - 1
            slot += k * cycle_s
        elif self._pending:
            self._pending -= 1
        else:
            slot = t_s
        if abs(t_s - slot) < quarter or (k == 1 and abs(t_s - prev - cycle_s) < quarter):
            slot = t_s
        self._slot = slot
        return self.lost


@settings(max_examples=300)
@given(
    hs.floats(0.0, 1e6),
    hs.sampled_from([0.1, 0.05, 0.2, 0.033]),
    hs.lists(
        hs.one_of(
            hs.floats(0.7, 1.3),  # near one cycle, around the fast path's edges
            hs.sampled_from([0.75, 0.8, 1.0, 1.2, 1.25]),
            hs.floats(0.0, 4.0),
        ),
        min_size=1,
        max_size=60,
    ),
)
def test_lost_sips_fast_path_counts_as_the_reference(
    t0: float, cycle: float, gaps: list[float]
) -> None:
    fast, ref = LostSips(), _LostSipsRef()
    t = t0
    assert fast.update(t, cycle) == ref.update(t, cycle)
    for g in gaps:
        t += g * cycle
        assert fast.update(t, cycle) == ref.update(t, cycle)
        assert (fast._slot, fast._pending, fast.unconfirmed) == (ref._slot, ref._pending,
                                                                 ref._pending)  # fmt: skip


def test_sip_event_twin_is_a_frozen_sip_event() -> None:
    sip = MotorSIP(flags=1)
    ev = _new_event(3, 1.5, 2.5, b"raw", sip)
    ref = SipEvent(3, 1.5, 2.5, b"raw", sip)
    assert type(ev) is SipEvent and ev == ref and hash(ev) == hash(ref) and ev.extra is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        ev.seq = 4  # type: ignore[misc]


@given(_sips())
def test_sip_layout_cache_decodes_as_the_checked_path(sip: MotorSIP) -> None:
    """The cached layout (one struct per payload length and sonar count) gives what the
    checked decode gives, and is used from the second SIP of a layout on."""
    pkt = encode_sip(sip)
    n = len(pkt) - 6
    _sip._LAYOUTS.pop((n << 8) | pkt[4 + 18], None)
    ref = _sip._decode_sip_layout(pkt[3], pkt, 4, n)  # the reference; notes the layout
    assert (n << 8) | pkt[4 + 18] in _sip._LAYOUTS
    got = _sip._decode_sip_at(pkt[3], pkt, 4, n)
    assert got == ref == sip and type(got) is MotorSIP
    assert dataclasses.astuple(got) == dataclasses.astuple(sip)


@settings(max_examples=200)
@given(
    hs.floats(0.0, 1e6),
    hs.sampled_from([0.1, 0.05, 0.2]),
    hs.lists(hs.one_of(hs.floats(0.7, 1.3), hs.floats(0.0, 4.0)), min_size=1, max_size=40),
)
def test_loop_lost_slots_fast_path_counts_as_the_reference(
    t0: float, cycle: float, gaps: list[float]
) -> None:
    fast, ref = LostSlots(), _LostSipsRef()
    t = t0
    assert fast.update(t, cycle) == ref.update(t, cycle)
    for g in gaps:
        t += g * cycle
        assert fast.update(t, cycle) == ref.update(t, cycle)
        assert fast.unconfirmed == ref._pending


@given(hs.integers(0, 255), hs.integers(-70000, 70000))
def test_int_packet_is_encode_command(cmd: int, arg: int) -> None:
    try:
        ref = encode_command(cmd, arg)
    except ProtocolError as exc:
        with pytest.raises(ProtocolError, match=str(exc)):
            _int_packet(cmd, arg)
        return
    assert _int_packet(cmd, arg) == ref == encode_packet(bytes((cmd,)) + ref[4:7])
