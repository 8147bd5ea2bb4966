"""The Deframer: any chunking, garbage, corruption, arbitrary bytes, bounded memory."""

from __future__ import annotations

import itertools
import random

from hypothesis import given, settings
from hypothesis import strategies as st

from p3dx.protocol import (
    MAX_BODY,
    MAX_PACKET,
    Command,
    Deframer,
    MotorSIP,
    encode_command,
    encode_packet,
    encode_sip,
)


@st.composite
def packets(draw: st.DrawFn) -> bytes:
    """A valid packet: a command, a SIP with up to 16 sonar readings, or any body."""
    kind = draw(st.sampled_from(["command", "sip", "body"]))
    if kind == "command":
        cmd = draw(st.integers(0, 255))
        arg = draw(st.none() | st.integers(-65535, 65535) | st.binary(max_size=40))
        return encode_command(cmd, arg)
    if kind == "sip":
        k = draw(st.integers(0, 16))
        sonar = tuple((draw(st.integers(0, 15)), draw(st.integers(0, 0xFFFF))) for _ in range(k))
        return encode_sip(
            MotorSIP(
                xpos_raw=draw(st.integers(0, 0xFFFF)),
                ypos_raw=draw(st.integers(0, 0xFFFF)),
                thpos_raw=draw(st.integers(-2048, 2047)),
                left_vel_mm_s=draw(st.integers(-1500, 1500)),
                right_vel_mm_s=draw(st.integers(-1500, 1500)),
                battery_decivolts=draw(st.integers(0, 255)),
                flags=draw(st.integers(0, 0xFFFF)),
                sonar=sonar,
                moving=draw(st.booleans()),
            )
        )
    return encode_packet(draw(st.binary(min_size=1, max_size=MAX_BODY)))


packet_lists = st.lists(packets(), min_size=1, max_size=12)
no_fa_garbage = st.binary(max_size=30).map(lambda b: b.replace(b"\xfa", b"\x00"))


def _run(chunks: list[bytes]) -> tuple[list[bytes], tuple[int, ...]]:
    d = Deframer()
    out: list[bytes] = []
    for c in chunks:
        out += d.feed(c)
        assert d.pending < MAX_PACKET
    out += d.flush()
    assert d.pending == 0
    return out, (d.bytes_skipped, d.bad_checksums, d.bad_lengths, d.packets, d.truncated)


def _split(data: bytes, cuts: list[int]) -> list[bytes]:
    points = sorted({c % (len(data) + 1) for c in cuts})
    bounds = [0, *points, len(data)]
    return [data[a:b] for a, b in itertools.pairwise(bounds)]


@given(packet_lists, st.lists(st.integers(0, 10_000), max_size=40))
def test_whole_random_splits_and_bytewise_agree(pkts: list[bytes], cuts: list[int]) -> None:
    stream = b"".join(pkts)
    whole, whole_counts = _run([stream])
    assert whole == pkts
    assert whole_counts[:3] == (0, 0, 0)
    split, split_counts = _run(_split(stream, cuts))
    bytewise, bytewise_counts = _run([stream[i : i + 1] for i in range(len(stream))])
    assert split == bytewise == pkts
    assert split_counts == bytewise_counts == whole_counts


@given(
    packet_lists,
    st.data(),
    st.lists(st.integers(0, 10_000), max_size=20),
)
def test_packets_between_garbage_without_fa_are_all_recovered(
    pkts: list[bytes], data: st.DataObject, cuts: list[int]
) -> None:
    gaps = [data.draw(no_fa_garbage) for _ in range(len(pkts) + 1)]
    stream = gaps[0] + b"".join(p + g for p, g in zip(pkts, gaps[1:], strict=True))
    whole, counts = _run([stream])
    assert whole == pkts
    split, split_counts = _run(_split(stream, cuts))
    assert split == pkts and split_counts == counts
    # every byte is accounted for: in a packet or skipped
    assert counts[0] == len(stream) - sum(map(len, pkts))


@given(st.lists(st.binary(max_size=600), max_size=20))
@settings(max_examples=300)
def test_arbitrary_bytes_never_raise_and_memory_stays_bounded(chunks: list[bytes]) -> None:
    d = Deframer()
    total = delivered = 0
    for c in chunks:
        out = d.feed(c)
        total += len(c)
        delivered += sum(map(len, out))
        assert d.pending < MAX_PACKET
        assert total == delivered + d.bytes_skipped + d.pending
        assert all(p[:2] == b"\xfa\xfb" and len(p) == p[2] + 3 for p in out)
    delivered += sum(map(len, d.flush()))
    assert total == delivered + d.bytes_skipped and d.pending == 0


@given(st.binary(min_size=1, max_size=4000).map(lambda b: b.replace(b"\x00", b"\xfa")))
def test_header_heavy_noise_stays_bounded(noise: bytes) -> None:
    d = Deframer()
    for i in range(0, len(noise), 97):
        d.feed(noise[i : i + 97])
        assert d.pending < MAX_PACKET


@given(packet_lists, st.data())
def test_one_corrupted_byte_costs_that_packet_only(pkts: list[bytes], data: st.DataObject) -> None:
    j = data.draw(st.integers(0, len(pkts) - 1), label="packet")
    pos = data.draw(st.integers(0, len(pkts[j]) - 1), label="byte")
    flip = data.draw(st.integers(1, 255), label="xor")
    bad = bytearray(pkts[j])
    bad[pos] ^= flip
    stream = b"".join(pkts[:j]) + bytes(bad) + b"".join(pkts[j + 1 :])
    out, (skipped, bad_checksums, bad_lengths, good, truncated) = _run([stream])
    assert out == pkts[:j] + pkts[j + 1 :]
    assert good == len(pkts) - 1
    # exactly the corrupted packet's bytes were thrown away, and it was counted
    assert skipped == len(pkts[j])
    if pos >= 2:
        assert bad_checksums + bad_lengths + truncated >= 1


def test_bad_length_resyncs_after_the_fa() -> None:
    good = encode_command(Command.VEL, 300)
    d = Deframer()
    assert d.feed(b"\xfa\xfb\x02" + good + b"\xfa\xfb\xfb" + good) == [good, good]
    assert d.bad_lengths == 2 and d.bytes_skipped == 6


def test_bad_checksum_packet_hiding_a_good_one_loses_nothing_else() -> None:
    inner = encode_command(Command.RVEL, -20)
    outer = bytearray(encode_packet(b"\x32" + inner + b"\x00\x00"))
    outer[-1] ^= 0xFF  # break the outer checksum
    d = Deframer()
    assert d.feed(bytes(outer)) == [inner]
    assert d.bad_checksums == 1 and d.packets == 1
    assert d.bytes_skipped == len(outer) - len(inner)


def test_header_split_across_feeds_and_trailing_fa_kept() -> None:
    good = encode_command(Command.ENABLE, 1)
    d = Deframer()
    assert d.feed(b"junk\xfa") == []
    assert d.pending == 1 and d.bytes_skipped == 4
    assert d.feed(good[1:]) == [good]
    assert d.feed(b"\xfa\xfa") == [] and d.pending == 1
    assert d.feed(good[1:]) == [good]


def test_flush_gives_up_on_a_partial_packet_and_rescans() -> None:
    good = encode_command(Command.STOP)
    d = Deframer()
    # a header with a large count and only part of a good packet behind it
    assert d.feed(b"\xfa\xfb\xf0\x00" + good[:4]) == []
    assert d.flush() == []
    assert d.truncated == 2 and d.pending == 0  # both partial headers given up
    assert d.feed(good[4:] + good) == [good]


def test_a_count_corrupted_upwards_does_not_hold_back_the_packets_behind_it() -> None:
    good = encode_command(Command.STOP)
    d = Deframer()
    # the large count would swallow the next ~240 bytes; the verified packet inside its
    # span shows the count is corrupt, so the good packet comes out at once
    assert d.feed(b"\xfa\xfb\xf0\x00" + good) == [good]
    assert d.bad_lengths == 1 and d.bytes_skipped == 4 and d.pending == 0


def test_sip_stream_with_corrupted_count_bytes_loses_only_those_sips() -> None:
    sips = [encode_command(Command.VEL, i) for i in range(20)]
    wire = bytearray()
    for i, pkt in enumerate(sips):
        raw = bytearray(pkt)
        if i % 5 == 2:
            raw[2] = 0xF9  # count corrupted upwards
        wire += raw
    d = Deframer()
    got: list[bytes] = []
    for i in range(0, len(wire), len(sips[0])):  # one packet's worth at a time, as a SIP cycle
        got += d.feed(wire[i : i + len(sips[0])])
    assert got == [p for i, p in enumerate(sips) if i % 5 != 2]


def test_reset_drops_pending_bytes() -> None:
    d = Deframer()
    d.feed(encode_command(Command.VEL, 1)[:5])
    d.reset()
    assert d.pending == 0 and d.bytes_skipped == 5
    assert d.feed(encode_command(Command.VEL, 1)) == [encode_command(Command.VEL, 1)]


def test_bytes_like_chunks() -> None:
    good = encode_command(Command.VEL, 7)
    d = Deframer()
    assert d.feed(bytearray(good[:4])) == []
    assert d.feed(memoryview(good[4:])) == [good]


def test_realistic_sip_stream_with_five_percent_garbage() -> None:
    rng = random.Random(7)
    sips = [
        encode_sip(
            MotorSIP(
                xpos_raw=i * 37 & 0xFFFF,
                ypos_raw=i * 11 & 0xFFFF,
                thpos_raw=i % 4096 - 2048,
                left_vel_mm_s=200,
                right_vel_mm_s=220,
                battery_decivolts=125,
                flags=0x1F,
                sonar=tuple((s, rng.randrange(5000)) for s in range(16)),
                moving=True,
                grip_state=0,
                anport=0,
                analog=0,
                digin=0xFF,
                digout=0,
                battery_x10_decivolts=125,
                charge_state=0,
                rotvel_decideg_s=11,
            )
        )
        for i in range(300)
    ]
    parts = []
    for s in sips:
        parts.append(s)
        parts.append(bytes(rng.randrange(256) for _ in range(rng.randrange(9))))
    stream = b"".join(parts)
    d = Deframer()
    out: list[bytes] = []
    for i in range(0, len(stream), 64):
        out += d.feed(stream[i : i + 64])
    out += d.flush()
    assert out == sips
