"""Robot packets: SIP, CONFIG, identity, ENCODER, IO; round trips, ARIA's optional-field rule."""

from __future__ import annotations

import dataclasses
import struct

import pytest
from hypothesis import given
from hypothesis import strategies as st

from p3dx.errors import FrameError, ProtocolError
from p3dx.protocol import (
    DECODERS,
    MAX_BODY,
    ConfigPacket,
    Deframer,
    EncoderPacket,
    Identity,
    IOPacket,
    MotorSIP,
    PacketType,
    RawPacket,
    decode_config,
    decode_encoder,
    decode_identity,
    decode_io,
    decode_packet,
    decode_sip,
    encode_command,
    encode_config,
    encode_encoder,
    encode_identity,
    encode_io,
    encode_packet,
    encode_sip,
)
from p3dx.protocol.sip import _CONFIG_FIELDS

U8, S8, U16, S16, U32 = (0, 255), (-128, 127), (0, 0xFFFF), (-32768, 32767), (0, 2**32 - 1)
HEAD = {
    "xpos_raw": U16,
    "ypos_raw": U16,
    "thpos_raw": S16,
    "left_vel_mm_s": S16,
    "right_vel_mm_s": S16,
    "battery_decivolts": U8,
    "stall_bumpers": U16,
    "control_raw": S16,
    "flags": U16,
    "compass_raw": U8,
}
OPTIONAL = {
    "grip_state": U8,
    "anport": U8,
    "analog": U8,
    "digin": U8,
    "digout": U8,
    "battery_x10_decivolts": U16,
    "charge_state": U8,
    "rotvel_decideg_s": S16,
    "fault_flags": U16,
    "latvel_mm_s": S16,
    "temperature_c": S8,
    "state_of_charge": S8,
    "uc_time_us": U32,
    "flags3": U32,
}
OPT_NAMES = list(OPTIONAL)
# how many optional fields may be present: 0, or the group of 5 plus 0..9 later fields
OPT_COUNTS = [0, *range(5, len(OPT_NAMES) + 1)]


def ints(r: tuple[int, int]) -> st.SearchStrategy[int]:
    return st.integers(*r)


@st.composite
def sips(draw: st.DrawFn, max_sonar: int = 16) -> MotorSIP:
    values: dict[str, object] = {name: draw(ints(r)) for name, r in HEAD.items()}
    k = draw(st.integers(0, max_sonar))
    values["sonar"] = tuple((draw(ints(U8)), draw(ints(U16))) for _ in range(k))
    values["moving"] = draw(st.booleans())
    n_opt = draw(st.sampled_from(OPT_COUNTS))
    for name in OPT_NAMES[:n_opt]:
        values[name] = draw(ints(OPTIONAL[name]))
    return MotorSIP(**values)  # type: ignore[arg-type]


OPT_SIZES = {"B": 1, "b": 1, "H": 2, "h": 2, "I": 4}
OPT_FMT = ["B", "B", "B", "B", "B", "H", "B", "h", "H", "h", "b", "b", "I", "I"]


@given(sips())
def test_sip_round_trip(sip: MotorSIP) -> None:
    wire = encode_sip(sip)
    n_opt = sum(getattr(sip, n) is not None for n in OPT_NAMES)
    payload_len = 19 + 3 * len(sip.sonar) + sum(OPT_SIZES[f] for f in OPT_FMT[:n_opt])
    assert wire[2] == payload_len + 3 and len(wire) == payload_len + 6
    assert wire[3] == (0x33 if sip.moving else 0x32)
    assert decode_sip(wire) == sip
    assert decode_packet(wire) == sip
    assert Deframer().feed(wire) == [wire]
    assert sip.field_count == 11 + n_opt


@given(sips(max_sonar=60))
def test_sip_with_many_sonar_readings(sip: MotorSIP) -> None:
    try:
        wire = encode_sip(sip)
    except FrameError:
        return  # too long for one packet: refused, not truncated
    assert decode_sip(wire) == sip


def test_sip_too_many_sonar_readings_is_refused() -> None:
    with pytest.raises(FrameError):
        encode_sip(MotorSIP(sonar=tuple((i % 16, 1000) for i in range(80))))


def _sip_packet(head: bytes, tail: bytes, sonar: bytes = b"", ptype: int = 0x32) -> bytes:
    return encode_packet(bytes([ptype]) + head + sonar + tail)


HEAD_ZERO = struct.pack("<HHhhhBHhHBB", 1, 2, 3, 4, 5, 125, 0, 0, 1, 0, 0)


def test_aria_rule_no_trailing_bytes_means_no_optional_fields() -> None:
    sip = decode_sip(_sip_packet(HEAD_ZERO, b""))
    assert all(getattr(sip, n) is None for n in OPT_NAMES)
    assert sip.field_count == 11


def test_aria_rule_group_of_five_then_field_by_field() -> None:
    sip = decode_sip(_sip_packet(HEAD_ZERO, bytes([1, 2, 3, 4, 5])))
    assert (sip.grip_state, sip.anport, sip.analog, sip.digin, sip.digout) == (1, 2, 3, 4, 5)
    assert sip.battery_x10_decivolts is None
    sip = decode_sip(_sip_packet(HEAD_ZERO, bytes([0] * 5) + b"\x7d\x00" + b"\x02"))
    assert sip.battery_x10_decivolts == 125 and sip.charge_state == 2
    assert sip.rotvel_decideg_s is None


@pytest.mark.parametrize("extra", [1, 2, 3, 4, 6, 9, 11, 13, 17, 18, 19, 21, 22, 23])
def test_sip_ending_inside_a_field_is_a_frame_error(extra: int) -> None:
    with pytest.raises(FrameError, match="ends inside"):
        decode_sip(_sip_packet(HEAD_ZERO, bytes(extra)))


@pytest.mark.parametrize("extra", [0, 5, 7, 8, 10, 12, 14, 15, 16, 20, 24])
def test_sip_field_boundaries_decode(extra: int) -> None:
    sip = decode_sip(_sip_packet(HEAD_ZERO, bytes(extra)))
    assert encode_sip(sip) == _sip_packet(HEAD_ZERO, bytes(extra))


def test_bytes_after_field_25_are_ignored() -> None:
    sip = decode_sip(_sip_packet(HEAD_ZERO, bytes(24) + b"\x99\x98\x97"))
    assert sip.flags3 == 0


def test_sip_short_or_wrong_packets() -> None:
    with pytest.raises(FrameError, match="fields 1-11"):
        decode_sip(encode_packet(b"\x32" + bytes(18)))
    head = HEAD_ZERO[:-1] + bytes([3])  # says 3 sonar readings
    with pytest.raises(FrameError, match="sonar"):
        decode_sip(_sip_packet(head, bytes(8)))
    with pytest.raises(FrameError, match="not a standard SIP"):
        decode_sip(_sip_packet(HEAD_ZERO, b"", ptype=0x30))
    with pytest.raises(FrameError):
        decode_sip(encode_command(11, 300))


def test_sonar_readings_decode_in_wire_order() -> None:
    head = HEAD_ZERO[:-1] + bytes([2])
    sonar = bytes([3]) + (1500).to_bytes(2, "little") + bytes([12]) + (5000).to_bytes(2, "little")
    sip = decode_sip(_sip_packet(head, b"", sonar))
    assert sip.sonar == ((3, 1500), (12, 5000))


@pytest.mark.parametrize(("name", "bounds"), sorted({**HEAD, **OPTIONAL}.items()))
def test_sip_field_ranges(name: str, bounds: tuple[int, int]) -> None:
    base = dict.fromkeys(OPT_NAMES, 0)
    MotorSIP(**{**base, name: bounds[0]})  # type: ignore[arg-type]
    MotorSIP(**{**base, name: bounds[1]})  # type: ignore[arg-type]
    for bad in (bounds[0] - 1, bounds[1] + 1, 1.5, "1"):
        with pytest.raises(ProtocolError, match=name):
            MotorSIP(**{**base, name: bad})  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "sonar",
    [[(0, 1)], ((0,),), ((0, 1, 2),), ((256, 0),), ((0, 65536),), ((0, -1),), ((0.5, 1),)],
)
def test_sip_bad_sonar(sonar: object) -> None:
    with pytest.raises(ProtocolError, match="sonar"):
        MotorSIP(sonar=sonar)  # type: ignore[arg-type]


def test_sip_optional_fields_must_be_contiguous() -> None:
    with pytest.raises(ProtocolError, match="contiguous"):
        MotorSIP(battery_x10_decivolts=125)
    with pytest.raises(ProtocolError, match="go together"):
        MotorSIP(grip_state=0, anport=0)
    group = dict.fromkeys(OPT_NAMES[:5], 0)
    with pytest.raises(ProtocolError, match="contiguous"):
        MotorSIP(**group, charge_state=0)  # type: ignore[arg-type]
    with pytest.raises(ProtocolError, match="moving"):
        MotorSIP(moving=1)  # type: ignore[arg-type]


def test_sip_bit_views() -> None:
    sip = MotorSIP(flags=0x21, stall_bumpers=(1 << 0) | (1 << 8) | (0b101 << 1) | (0b11 << 9))
    assert sip.motors_enabled and sip.estop_pressed and not sip.sonar_enabled
    assert sip.left_stalled and sip.right_stalled
    assert sip.rear_bumpers == 0b101 and sip.front_bumpers == 0b11
    assert not MotorSIP().left_stalled and not MotorSIP().right_stalled
    assert MotorSIP(flags=0x04).sonar_enabled


def test_sip_is_frozen_and_slotted() -> None:
    sip = MotorSIP()
    with pytest.raises(dataclasses.FrozenInstanceError):
        sip.xpos_raw = 1  # type: ignore[misc]
    assert not hasattr(sip, "__dict__")


# --- arbitrary bodies for every decoded type ---------------------------------------
@given(st.sampled_from(sorted(DECODERS)), st.binary(max_size=MAX_BODY - 1))
def test_known_types_decode_or_raise_frame_error(ptype: int, payload: bytes) -> None:
    wire = encode_packet(bytes([ptype]) + payload)
    try:
        decoded = decode_packet(wire)
    except ProtocolError:
        return
    assert not isinstance(decoded, RawPacket)


@given(st.integers(0, 255).filter(lambda t: t not in DECODERS), st.binary(max_size=50))
def test_unknown_types_are_raw(ptype: int, payload: bytes) -> None:
    assert decode_packet(encode_packet(bytes([ptype]) + payload)) == RawPacket(ptype, payload)


def test_decoder_table_is_read_only() -> None:
    assert set(DECODERS) == {0x02, 0x20, 0x32, 0x33, 0x90, 0xF0}
    with pytest.raises(TypeError):
        DECODERS[0x99] = decode_sip  # type: ignore[index]


def test_sync_echoes_are_raw() -> None:
    assert decode_packet(encode_command(0)) == RawPacket(PacketType.SYNC0, b"")
    assert decode_packet(encode_command(1)) == RawPacket(PacketType.SYNC1, b"")


# --- CONFIG ------------------------------------------------------------------------
latin1_text = st.text(st.characters(min_codepoint=1, max_codepoint=255), max_size=12)
KIND_RANGE = {"B": U8, "b": S8, "H": U16, "h": S16, "I": U32}


@st.composite
def configs(draw: st.DrawFn) -> ConfigPacket:
    n = draw(st.integers(0, len(_CONFIG_FIELDS)))
    values: dict[str, object] = {}
    for name, kind in _CONFIG_FIELDS[:n]:
        values[name] = draw(latin1_text) if kind == "s" else draw(ints(KIND_RANGE[kind]))
    return ConfigPacket(**values)  # type: ignore[arg-type]


def test_config_fields_match_the_dataclass() -> None:
    assert [f.name for f in dataclasses.fields(ConfigPacket)] == [n for n, _ in _CONFIG_FIELDS]
    assert len(_CONFIG_FIELDS) == 67


@given(configs())
def test_config_round_trip(cfg: ConfigPacket) -> None:
    wire = encode_config(cfg)
    assert wire[3] == 0x20
    assert decode_config(wire) == cfg
    assert decode_packet(wire) == cfg
    assert Deframer().feed(wire) == [wire]


def test_config_rules() -> None:
    with pytest.raises(ProtocolError, match="contiguous"):
        ConfigPacket(robot_class="Pioneer", serial_number="SIM")
    with pytest.raises(ProtocolError, match="four_mots"):
        ConfigPacket(robot_class="a", subclass="b", serial_number="c", four_mots=256)
    with pytest.raises(ProtocolError, match="NUL"):
        ConfigPacket(robot_class="a\x00b")
    with pytest.raises(ProtocolError, match="Latin-1"):
        ConfigPacket(robot_class="\u20ac")
    # a payload ending inside a numeric field: that field and the rest are absent (ARIA
    # reads them as 0 and carries on), the fields before it survive
    cut = decode_config(encode_packet(b"\x20a\x00b\x00c\x00\x01\x05"))
    assert cut.four_mots == 1 and cut.rot_vel_top_deg_s is None
    # strings run to the end of the payload when the NUL is missing (ARIA's bufToStr)
    assert decode_config(encode_packet(b"\x20Pioneer")) == ConfigPacket(robot_class="Pioneer")
    assert decode_config(encode_packet(b"\x20")) == ConfigPacket()
    with pytest.raises(FrameError, match="not CONFIG"):
        decode_config(encode_packet(b"\x21"))


# --- identity ----------------------------------------------------------------------
@given(latin1_text, latin1_text, latin1_text)
def test_identity_round_trip(name: str, cls: str, sub: str) -> None:
    ident = Identity(name, cls, sub)
    assert decode_identity(encode_identity(ident)) == ident


def test_identity_lenient_read_and_rules() -> None:
    assert decode_identity(encode_packet(b"\x02Robby\x00Pioneer")) == Identity(
        "Robby", "Pioneer", ""
    )
    assert decode_identity(encode_packet(b"\x02")) == Identity("", "", "")
    with pytest.raises(ProtocolError, match="NUL"):
        Identity("a\x00", "Pioneer", "p3dx")
    with pytest.raises(ProtocolError, match="str"):
        Identity(1, "Pioneer", "p3dx")  # type: ignore[arg-type]
    with pytest.raises(FrameError, match="identity"):
        decode_identity(encode_packet(b"\x03abc"))


# --- ENCODER -----------------------------------------------------------------------
@given(st.integers(-(2**31), 2**31 - 1), st.integers(-(2**31), 2**31 - 1))
def test_encoder_round_trip(left: int, right: int) -> None:
    enc = EncoderPacket(left, right)
    wire = encode_encoder(enc)
    assert wire[2] == 0x0B
    assert decode_encoder(wire) == enc == decode_packet(wire)


def test_encoder_rules() -> None:
    with pytest.raises(ProtocolError):
        EncoderPacket(2**31, 0)
    with pytest.raises(FrameError, match="8"):
        decode_encoder(encode_packet(b"\x90" + bytes(7)))


# --- IO ----------------------------------------------------------------------------
@given(
    st.lists(ints(U8), max_size=8).map(tuple),
    st.lists(ints(U8), max_size=8).map(tuple),
    st.lists(ints(U16), max_size=8).map(tuple),
)
def test_io_round_trip(di: tuple[int, ...], do: tuple[int, ...], an: tuple[int, ...]) -> None:
    io = IOPacket(di, do, an)
    assert decode_io(encode_io(io)) == io == decode_packet(encode_io(io))


def test_io_rules() -> None:
    assert decode_io(encode_packet(b"\xf0\x01\x07")) == IOPacket((7,), (), ())
    with pytest.raises(FrameError, match="analog"):
        decode_io(encode_packet(b"\xf0\x00\x00\x02\x01\x00"))
    with pytest.raises(ProtocolError):
        IOPacket((256,))
    with pytest.raises(ProtocolError):
        IOPacket([1])  # type: ignore[arg-type]
