"""Robot-to-client packets as frozen dataclasses in wire units, with decoders and encoders.

Layer: ``p3dx.protocol`` (sans-I/O). Covers the standard SIP (types 0x32/0x33, docs
§4.2), the SYNC2 identity reply (0x02, §2.2), CONFIG (0x20, §4.6), ENCODER (0x90, §4.7)
and IO (0xF0, §4.8). Field names carry their wire unit (``left_vel_mm_s``,
``battery_decivolts``); ``_raw`` marks values that need a per-robot factor from
:class:`p3dx.params.RobotParams`. Conversion to SI happens there, not here.

Every ``decode_*`` takes a whole packet (header to checksum), checks it, and raises
:class:`~p3dx.errors.FrameError` / :class:`~p3dx.errors.ChecksumError` for bad bytes.
Every dataclass validates its ranges on construction and raises
:class:`~p3dx.errors.ProtocolError` (a ``ValueError``) for values the wire cannot carry.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, TypeAlias

from p3dx.errors import FrameError, ProtocolError
from p3dx.protocol.codec import Buffer, _mutable_twin, encode_packet, unframe
from p3dx.protocol.constants import (
    FRONT_BUMPERS_MASK,
    REAR_BUMPERS_MASK,
    STALL_LEFT,
    STALL_RIGHT,
    Flags,
    PacketType,
)

_U8 = (0, 0xFF)
_S8 = (-0x80, 0x7F)
_U16 = (0, 0xFFFF)
_S16 = (-0x8000, 0x7FFF)
_U32 = (0, 0xFFFFFFFF)
_RANGE_OF = {"B": _U8, "b": _S8, "H": _U16, "h": _S16, "I": _U32}
_SIZE_OF = {"B": 1, "b": 1, "H": 2, "h": 2, "I": 4}

_SIP_STOPPED = int(PacketType.SIP_STOPPED)
_SIP_MOVING = int(PacketType.SIP_MOVING)
_MOTORS = int(Flags.MOTORS_ENABLED)
_ESTOP = int(Flags.ESTOP)
_SONARS = int(Flags.SONARS)


def _check_int(cls: str, name: str, value: object, lo: int, hi: int) -> None:
    if not isinstance(value, int) or not lo <= value <= hi:
        raise ProtocolError(f"{cls}.{name} must be an int in {lo}..{hi}, got {value!r}")


# --- standard SIP ---------------------------------------------------------------------
# Fields 1-11: XPOS YPOS THPOS LVEL RVEL BATTERY STALL CONTROL FLAGS COMPASS SONARCOUNT.
_SIP_HEAD = struct.Struct("<HHhhhBHhHBB")
_SIP_HEAD_FIELDS = (
    ("xpos_raw", "H"),
    ("ypos_raw", "H"),
    ("thpos_raw", "h"),
    ("left_vel_mm_s", "h"),
    ("right_vel_mm_s", "h"),
    ("battery_decivolts", "B"),
    ("stall_bumpers", "H"),
    ("control_raw", "h"),
    ("flags", "H"),
    ("compass_raw", "B"),
)
# Optional fields 12-25 in wire order. Fields 12-16 form ARIA's group of 5 (one unit).
_SIP_OPT_FIELDS = (
    ("grip_state", "B"),
    ("anport", "B"),
    ("analog", "B"),
    ("digin", "B"),
    ("digout", "B"),
    ("battery_x10_decivolts", "H"),
    ("charge_state", "B"),
    ("rotvel_decideg_s", "h"),
    ("fault_flags", "H"),
    ("latvel_mm_s", "h"),
    ("temperature_c", "b"),
    ("state_of_charge", "b"),
    ("uc_time_us", "I"),
    ("flags3", "I"),
)
_SIP_RANGES = tuple((n, *_RANGE_OF[f]) for n, f in _SIP_HEAD_FIELDS + _SIP_OPT_FIELDS)
_N_HEAD = len(_SIP_HEAD_FIELDS)
_N_OPT = len(_SIP_OPT_FIELDS)
# Decode units: unit 0 = the group of 5, then one unit per later field (10 units).
_UNIT_FORMATS = ("BBBBB", *(f for _, f in _SIP_OPT_FIELDS[5:]))
_UNIT_FIELDS = (5,) + (1,) * (len(_UNIT_FORMATS) - 1)
_N_UNITS = len(_UNIT_FORMATS)
_TAIL_STRUCTS = tuple(struct.Struct("<" + "".join(_UNIT_FORMATS[:k])) for k in range(_N_UNITS + 1))
_TAIL_ENDS = tuple(s.size for s in _TAIL_STRUCTS)  # bytes used by the first k units
_TAIL_NFIELDS = tuple(sum(_UNIT_FIELDS[:k]) for k in range(_N_UNITS + 1))
_MAX_SONAR_IN_PACKET = (247 - 1 - _SIP_HEAD.size) // 3
_SONAR_STRUCTS = tuple(struct.Struct("<" + "BH" * k) for k in range(_MAX_SONAR_IN_PACKET + 1))
_NONES = (None,) * _N_OPT


@dataclass(frozen=True, slots=True)
class MotorSIP:
    """The standard Server Information Packet, wire units.

    Positions wrap on the wire: ``xpos_raw``/``ypos_raw`` are uint16 (0..65535; use
    ``value & 0xFFFF`` for a negative position), ``thpos_raw`` is an int16 in THPOS units
    (4096 per turn). ``sonar`` holds ``(disc number, range_raw)`` pairs (0..255, 0..65535)
    in wire order. The optional trailing fields are ``None`` when the SIP stops before
    them; present ones form a contiguous run from field 12, and fields 12–16 (``grip_state``
    … ``digout``) come all together or not at all, as ARIA reads them. ``moving`` selects
    the packet type (0x33 moving, 0x32 stopped).

    Raises:
        ProtocolError: a value outside its wire range, a sonar entry that is not a pair,
            or optional fields that are not a contiguous run.
    """

    xpos_raw: int = 0
    ypos_raw: int = 0
    thpos_raw: int = 0
    left_vel_mm_s: int = 0
    right_vel_mm_s: int = 0
    battery_decivolts: int = 0
    stall_bumpers: int = 0
    control_raw: int = 0
    flags: int = 0
    compass_raw: int = 0
    sonar: tuple[tuple[int, int], ...] = ()
    moving: bool = False
    grip_state: int | None = None
    anport: int | None = None
    analog: int | None = None
    digin: int | None = None
    digout: int | None = None
    battery_x10_decivolts: int | None = None
    charge_state: int | None = None
    rotvel_decideg_s: int | None = None
    fault_flags: int | None = None
    latvel_mm_s: int | None = None
    temperature_c: int | None = None
    state_of_charge: int | None = None
    uc_time_us: int | None = None
    flags3: int | None = None

    def __post_init__(self) -> None:
        ranges = _SIP_RANGES
        for i in range(_N_HEAD):
            name, lo, hi = ranges[i]
            v = getattr(self, name)
            if v.__class__ is not int or not lo <= v <= hi:
                _check_int("MotorSIP", name, v, lo, hi)
        present = 0
        for i in range(_N_HEAD, _N_HEAD + _N_OPT):
            name, lo, hi = ranges[i]
            v = getattr(self, name)
            if v is None:
                continue
            if v.__class__ is not int or not lo <= v <= hi:
                _check_int("MotorSIP", name, v, lo, hi)
            if present != i - _N_HEAD:
                raise ProtocolError(
                    f"MotorSIP.{name} is set but an earlier optional field is None; "
                    "optional SIP fields must be a contiguous run from grip_state"
                )
            present += 1
        if 0 < present < 5:
            raise ProtocolError(
                "MotorSIP fields grip_state, anport, analog, digin, digout go together"
            )
        sonar = self.sonar
        if sonar.__class__ is not tuple:
            raise ProtocolError(f"MotorSIP.sonar must be a tuple of pairs, got {sonar!r}")
        for pair in sonar:
            if (
                pair.__class__ is not tuple
                or len(pair) != 2
                or pair[0].__class__ is not int
                or pair[1].__class__ is not int
                or not 0 <= pair[0] <= 0xFF
                or not 0 <= pair[1] <= 0xFFFF
            ):
                raise ProtocolError(
                    f"MotorSIP.sonar entries must be (disc 0..255, range 0..65535), got {pair!r}"
                )
        if self.moving.__class__ is not bool:
            raise ProtocolError(f"MotorSIP.moving must be a bool, got {self.moving!r}")

    # Bit-field views (wire semantics). SI conversions live in RobotParams.
    @property
    def packet_type(self) -> int:
        """0x33 when ``moving``, else 0x32."""
        return _SIP_MOVING if self.moving else _SIP_STOPPED

    @property
    def motors_enabled(self) -> bool:
        """FLAGS bit 0."""
        return bool(self.flags & _MOTORS)

    @property
    def estop_pressed(self) -> bool:
        """FLAGS bit 5: the red STOP button is pressed or not yet released."""
        return bool(self.flags & _ESTOP)

    @property
    def sonar_enabled(self) -> bool:
        """Any of FLAGS bits 1–4 (ARIA's ``areSonarsEnabledLegacy``)."""
        return bool(self.flags & _SONARS)

    @property
    def left_stalled(self) -> bool:
        """STALL bit 0."""
        return bool(self.stall_bumpers & STALL_LEFT)

    @property
    def right_stalled(self) -> bool:
        """STALL bit 8."""
        return bool(self.stall_bumpers & STALL_RIGHT)

    @property
    def rear_bumpers(self) -> int:
        """Bits 1–7 shifted down: bit i set = rear bumper switch i pressed."""
        return (self.stall_bumpers & REAR_BUMPERS_MASK) >> 1

    @property
    def front_bumpers(self) -> int:
        """Bits 9–15 shifted down: bit i set = front bumper switch i pressed."""
        return (self.stall_bumpers & FRONT_BUMPERS_MASK) >> 9

    @property
    def field_count(self) -> int:
        """How many of fields 1–25 the SIP carries (11 with no optional fields)."""
        n = 11
        for name, _ in _SIP_OPT_FIELDS:
            if getattr(self, name) is None:
                break
            n += 1
        return n


# Decoding builds MotorSIPs without re-validating: struct unpacking already guarantees
# every range and the optional run is contiguous by construction. A mutable twin of
# MotorSIP (same slots, same order) takes the values in its plain positional __init__ and
# then becomes a true MotorSIP by __class__ assignment (allowed between classes of the same
# slot layout): 1.5 us against 8.5 us for one slot setter call per field (bench/codec.py),
# and equal, hashable and frozen as any MotorSIP. Should an interpreter refuse the
# assignment, the slot setters are used.
_SIP_SETTERS: tuple[Callable[[MotorSIP, object], None], ...] = tuple(
    MotorSIP.__dict__[name].__set__ for name in MotorSIP.__dataclass_fields__
)


def _sip_twin() -> type | None:
    return _mutable_twin(MotorSIP)


_SIP_TWIN = _sip_twin()


def _trusted_sip(values: tuple[object, ...]) -> MotorSIP:
    twin = _SIP_TWIN
    if twin is not None:
        sip = twin(*values)
        sip.__class__ = MotorSIP
        return sip  # type: ignore[no-any-return]
    sip = object.__new__(MotorSIP)
    for setter, value in zip(_SIP_SETTERS, values, strict=True):
        setter(sip, value)
    return sip


def _units_for(rem: int) -> int:
    """Optional units a tail of ``rem`` bytes holds (ARIA: any bytes left -> the group of
    5; then each later field if any byte is left); ``~units`` when it ends inside one."""
    units = 0
    while units < _N_UNITS and _TAIL_ENDS[units + 1] <= rem:
        units += 1
    if units < _N_UNITS and rem > _TAIL_ENDS[units]:
        return ~units
    return units


#: _units_for by tail length (one lookup per SIP instead of a loop over the units).
_UNITS_FOR_REM = tuple(_units_for(rem) for rem in range(_TAIL_ENDS[-1] + 1))


_HEAD_SIZE = _SIP_HEAD.size
_N_REM = len(_UNITS_FOR_REM)
#: Layouts of the SIPs decoded so far, by ``payload length << 8 | sonar count``: one
#: struct for the whole payload, the end of its sonar values, the absent fields' Nones.
#: A robot sends one or two layouts, so a SIP is one dict look-up and one unpack.
_LAYOUTS: dict[int, tuple[struct.Struct, int, tuple[None, ...]]] = {}
_MAX_LAYOUTS = 64


def _decode_sip(ptype: int, payload: bytes) -> MotorSIP:
    return _decode_sip_at(ptype, payload, 0, len(payload))


def _decode_sip_at(ptype: int, buf: Buffer, start: int, n: int) -> MotorSIP:
    """Decode the SIP payload ``buf[start:start + n]`` (unpacked in place, not copied)."""
    if n >= _HEAD_SIZE and (ptype == _SIP_MOVING or ptype == _SIP_STOPPED):  # noqa: SIM109
        layout = _LAYOUTS.get((n << 8) | buf[start + _HEAD_SIZE - 1])
        if layout is not None:  # a layout seen before: what _decode_sip_layout() gives
            whole, end, nones = layout
            v = whole.unpack_from(buf, start)
            sip = _SIP_TWIN(  # type: ignore[misc]
                *v[:10], tuple(zip(v[11:end:2], v[12:end:2], strict=True)),
                ptype == _SIP_MOVING, *v[end:], *nones,
            )  # fmt: skip
            sip.__class__ = MotorSIP
            return sip  # type: ignore[no-any-return]
    return _decode_sip_layout(ptype, buf, start, n)


def _decode_sip_layout(ptype: int, buf: Buffer, start: int, n: int) -> MotorSIP:
    """The reference decode (every check), which notes each good layout in _LAYOUTS."""
    if ptype != _SIP_STOPPED and ptype != _SIP_MOVING:
        raise FrameError(f"packet type 0x{ptype:02X} is not a standard SIP (0x32/0x33)")
    head_size = _HEAD_SIZE
    if n < head_size:
        raise FrameError(f"SIP payload is {n} bytes; fields 1-11 need {head_size}")
    head = _SIP_HEAD.unpack_from(buf, start)
    k = head[10]
    off = head_size + 3 * k
    if off > n:
        raise FrameError(f"SIP says {k} sonar readings but only {n - head_size} bytes follow")
    if k:
        flat = _SONAR_STRUCTS[k].unpack_from(buf, start + head_size)
        sonar = tuple(zip(flat[0::2], flat[1::2], strict=True))
    else:
        sonar = ()
    rem = n - off
    if rem:
        units = _UNITS_FOR_REM[rem] if rem < _N_REM else _N_UNITS
        if units < 0:
            units = ~units
            name = _SIP_OPT_FIELDS[_TAIL_NFIELDS[units]][0]
            raise FrameError(f"SIP ends inside optional field {name} ({rem} trailing bytes)")
        tail = _TAIL_STRUCTS[units].unpack_from(buf, start + off) + _NONES[_TAIL_NFIELDS[units] :]
    else:
        units = 0
        tail = _NONES
    if _SIP_TWIN is not None and len(_LAYOUTS) < _MAX_LAYOUTS:
        fmt = _SIP_HEAD.format + "BH" * k + "".join(_UNIT_FORMATS[:units])
        _LAYOUTS[(n << 8) | k] = (
            struct.Struct(fmt), 11 + 2 * k, _NONES[_TAIL_NFIELDS[units] :],
        )  # fmt: skip
    return _trusted_sip((*head[:10], sonar, ptype == _SIP_MOVING, *tail))


def decode_sip(packet: Buffer, *, verified: bool = False) -> MotorSIP:
    """Decode a standard SIP (type 0x32 or 0x33).

    ``verified=True`` skips the framing and checksum check, for a packet that a
    :class:`~p3dx.protocol.Deframer` has just returned (it checked both): per-SIP work
    is then done once.

    Optional fields follow ARIA's rule: after the sonar block, any remaining
    byte means fields 12–16 are there (5 bytes together); each later field is there if
    at least one byte remains; bytes after field 25 are ignored. Absent fields are
    ``None``. The sonar count is read unsigned (soar, p2os).

    Raises:
        FrameError: not a 0x32/0x33 packet, a payload too short for fields 1–11 or for
            its sonar readings, or a SIP that ends part-way through an optional field
            (ARIA would read that field as 0 and mark the packet invalid).
        ChecksumError: bad checksum (not checked with ``verified``).
    """
    if verified:  # unpacked from the packet itself (no payload copy)
        return _decode_sip_at(packet[3], packet, 4, max(0, len(packet) - 6))
    ptype, payload = unframe(packet)
    return _decode_sip(ptype, payload)


def encode_sip(sip: MotorSIP) -> bytes:
    """Encode a SIP: fields 1–11, the sonar readings, then the optional fields that are set.

    Raises:
        FrameError: too many sonar readings for one packet (count over 249).
    """
    sonar = sip.sonar
    k = len(sonar)
    if k > _MAX_SONAR_IN_PACKET:
        raise FrameError(f"{k} sonar readings do not fit in one packet")
    parts = [
        bytes((_SIP_MOVING if sip.moving else _SIP_STOPPED,)),
        _SIP_HEAD.pack(
            sip.xpos_raw,
            sip.ypos_raw,
            sip.thpos_raw,
            sip.left_vel_mm_s,
            sip.right_vel_mm_s,
            sip.battery_decivolts,
            sip.stall_bumpers,
            sip.control_raw,
            sip.flags,
            sip.compass_raw,
            k,
        ),
    ]
    if k:
        parts.append(_SONAR_STRUCTS[k].pack(*[v for pair in sonar for v in pair]))
    if sip.grip_state is not None:
        values = []
        for name, _ in _SIP_OPT_FIELDS:
            v = getattr(sip, name)
            if v is None:
                break
            values.append(v)
        units = _TAIL_NFIELDS.index(len(values))
        parts.append(_TAIL_STRUCTS[units].pack(*values))
    return encode_packet(b"".join(parts))


# --- SYNC2 identity (type 0x02) -------------------------------------------------------
def _check_str(cls: str, name: str, value: object) -> None:
    if not isinstance(value, str):
        raise ProtocolError(f"{cls}.{name} must be a str, got {value!r}")
    if "\x00" in value:
        raise ProtocolError(f"{cls}.{name} must not contain NUL")
    try:
        value.encode("latin-1")
    except UnicodeEncodeError:
        raise ProtocolError(f"{cls}.{name} must be Latin-1 text, got {value!r}") from None


def _read_str(payload: bytes, off: int) -> tuple[str, int]:
    """ARIA's ``bufToStr``: bytes up to a NUL or the end; returns (text, next offset)."""
    end = payload.find(0, off)
    if end < 0:
        return payload[off:].decode("latin-1"), len(payload)
    return payload[off:end].decode("latin-1"), end + 1


@dataclass(frozen=True, slots=True)
class Identity:
    """The SYNC2 reply: robot name (FLASH), class (``Pioneer``), subclass (``p3dx-sh``).

    Raises:
        ProtocolError: a string holding NUL or non-Latin-1 characters.
    """

    name: str
    robot_class: str
    subclass: str

    def __post_init__(self) -> None:
        for f in ("name", "robot_class", "subclass"):
            _check_str("Identity", f, getattr(self, f))


def _decode_identity(ptype: int, payload: bytes) -> Identity:
    if ptype != PacketType.IDENTITY:
        raise FrameError(f"packet type 0x{ptype:02X} is not a SYNC2 identity (0x02)")
    off = 0
    out = []
    for _ in range(3):
        if off < len(payload):
            s, off = _read_str(payload, off)
        else:
            s = ""
        out.append(s)
    return Identity(*out)


def decode_identity(packet: Buffer) -> Identity:
    """Decode the SYNC2 reply (type 0x02): three NUL-terminated strings.

    Read as ARIA does: each string runs to a NUL or to the end of the payload; a string
    missing altogether comes back as ``""``.

    Raises:
        FrameError: not a type 0x02 packet, or bad framing. ChecksumError: bad checksum.
    """
    ptype, payload = unframe(packet)
    return _decode_identity(ptype, payload)


def encode_identity(identity: Identity) -> bytes:
    """Encode the SYNC2 reply: type 0x02, ``name\\0class\\0subclass\\0``.

    Raises:
        FrameError: the strings are too long for one packet.
    """
    payload = b"".join(
        s.encode("latin-1") + b"\x00"
        for s in (identity.name, identity.robot_class, identity.subclass)
    )
    return encode_packet(bytes((PacketType.IDENTITY,)) + payload)


# --- CONFIG (type 0x20) ---------------------------------------------------------------
_CONFIG_FIELDS: tuple[tuple[str, str], ...] = (
    ("robot_class", "s"),
    ("subclass", "s"),
    ("serial_number", "s"),
    ("four_mots", "B"),
    ("rot_vel_top_deg_s", "H"),
    ("trans_vel_top_mm_s", "H"),
    ("rot_accel_top_deg_s2", "H"),
    ("trans_accel_top_mm_s2", "H"),
    ("pwm_max", "H"),
    ("name", "s"),
    ("sip_cycle_ms", "B"),
    ("host_baud", "B"),
    ("aux1_baud", "B"),
    ("has_gripper", "H"),
    ("front_sonar", "H"),
    ("rear_sonar", "B"),
    ("low_battery_decivolts", "H"),
    ("rev_count", "H"),
    ("watchdog_ms", "H"),
    ("normal_mpacs", "B"),
    ("stall_val", "H"),
    ("stall_count_ms", "H"),
    ("joy_vel_mm_s", "H"),
    ("joy_rot_vel_deg_s", "H"),
    ("rot_vel_max_deg_s", "H"),
    ("trans_vel_max_mm_s", "H"),
    ("rot_accel_deg_s2", "H"),
    ("rot_decel_deg_s2", "H"),
    ("rot_kp", "H"),
    ("rot_kv", "H"),
    ("rot_ki", "H"),
    ("trans_accel_mm_s2", "H"),
    ("trans_decel_mm_s2", "H"),
    ("trans_kp", "H"),
    ("trans_kv", "H"),
    ("trans_ki", "H"),
    ("front_bumps", "B"),
    ("rear_bumps", "B"),
    ("has_charger", "B"),
    ("sonar_cycle_ms", "B"),
    ("auto_baud", "B"),
    ("has_gyro", "B"),
    ("drift_factor", "h"),
    ("aux2_baud", "B"),
    ("aux3_baud", "B"),
    ("ticks_mm", "H"),
    ("shutdown_voltage_decivolts", "H"),
    ("firmware_version", "s"),
    ("gyro_cw", "H"),
    ("gyro_ccw", "H"),
    ("kinematics_delay_ms", "B"),
    ("lat_vel_top_mm_s", "H"),
    ("lat_accel_top_mm_s2", "H"),
    ("lat_vel_max_mm_s", "H"),
    ("lat_accel_mm_s2", "H"),
    ("lat_decel_mm_s2", "H"),
    ("powerbot_charge_threshold", "H"),
    ("pdb_port", "B"),
    ("gyro_rate_limit", "H"),
    ("high_temperature_shutdown_c", "b"),
    ("power_bits", "H"),
    ("battery_type", "B"),
    ("state_of_charge_low", "H"),
    ("state_of_charge_shutdown", "H"),
    ("bootloader_version", "s"),
    ("config_flags", "I"),
    ("gyro_fw_version", "h"),
)
_CONFIG_STRUCTS = {k: struct.Struct("<" + k) for k in _SIZE_OF}


@dataclass(frozen=True, slots=True)
class ConfigPacket:
    """The CONFIG packet (type 0x20), fields in ARIA's reading order, wire units.

    Every field is optional because robots stop at different points (MobileSim after
    ``powerbot_charge_threshold``, soar reads up to ``trans_vel_max_mm_s``); absent fields
    are ``None`` and the present ones form a contiguous run from ``robot_class``. Baud
    fields are codes (see :data:`~p3dx.protocol.constants.BAUD_CODES`).

    Raises:
        ProtocolError: a value outside its wire range, a bad string, or a gap (a field set
            after one that is ``None``).
    """

    robot_class: str | None = None
    subclass: str | None = None
    serial_number: str | None = None
    four_mots: int | None = None
    rot_vel_top_deg_s: int | None = None
    trans_vel_top_mm_s: int | None = None
    rot_accel_top_deg_s2: int | None = None
    trans_accel_top_mm_s2: int | None = None
    pwm_max: int | None = None
    name: str | None = None
    sip_cycle_ms: int | None = None
    host_baud: int | None = None
    aux1_baud: int | None = None
    has_gripper: int | None = None
    front_sonar: int | None = None
    rear_sonar: int | None = None
    low_battery_decivolts: int | None = None
    rev_count: int | None = None
    watchdog_ms: int | None = None
    normal_mpacs: int | None = None
    stall_val: int | None = None
    stall_count_ms: int | None = None
    joy_vel_mm_s: int | None = None
    joy_rot_vel_deg_s: int | None = None
    rot_vel_max_deg_s: int | None = None
    trans_vel_max_mm_s: int | None = None
    rot_accel_deg_s2: int | None = None
    rot_decel_deg_s2: int | None = None
    rot_kp: int | None = None
    rot_kv: int | None = None
    rot_ki: int | None = None
    trans_accel_mm_s2: int | None = None
    trans_decel_mm_s2: int | None = None
    trans_kp: int | None = None
    trans_kv: int | None = None
    trans_ki: int | None = None
    front_bumps: int | None = None
    rear_bumps: int | None = None
    has_charger: int | None = None
    sonar_cycle_ms: int | None = None
    auto_baud: int | None = None
    has_gyro: int | None = None
    drift_factor: int | None = None
    aux2_baud: int | None = None
    aux3_baud: int | None = None
    ticks_mm: int | None = None
    shutdown_voltage_decivolts: int | None = None
    firmware_version: str | None = None
    gyro_cw: int | None = None
    gyro_ccw: int | None = None
    kinematics_delay_ms: int | None = None
    lat_vel_top_mm_s: int | None = None
    lat_accel_top_mm_s2: int | None = None
    lat_vel_max_mm_s: int | None = None
    lat_accel_mm_s2: int | None = None
    lat_decel_mm_s2: int | None = None
    powerbot_charge_threshold: int | None = None
    pdb_port: int | None = None
    gyro_rate_limit: int | None = None
    high_temperature_shutdown_c: int | None = None
    power_bits: int | None = None
    battery_type: int | None = None
    state_of_charge_low: int | None = None
    state_of_charge_shutdown: int | None = None
    bootloader_version: str | None = None
    config_flags: int | None = None
    gyro_fw_version: int | None = None

    def __post_init__(self) -> None:
        gap: str | None = None
        for name, kind in _CONFIG_FIELDS:
            v = getattr(self, name)
            if v is None:
                gap = gap or name
                continue
            if gap is not None:
                raise ProtocolError(
                    f"ConfigPacket.{name} is set but the earlier field {gap} is None; "
                    "CONFIG fields must be a contiguous run from robot_class"
                )
            if kind == "s":
                _check_str("ConfigPacket", name, v)
            else:
                _check_int("ConfigPacket", name, v, *_RANGE_OF[kind])

    @property
    def field_count(self) -> int:
        """How many of the 67 CONFIG fields are present."""
        n = 0
        for name, _ in _CONFIG_FIELDS:
            if getattr(self, name) is None:
                break
            n += 1
        return n


def _decode_config(ptype: int, payload: bytes) -> ConfigPacket:
    if ptype != PacketType.CONFIG:
        raise FrameError(f"packet type 0x{ptype:02X} is not CONFIG (0x20)")
    n = len(payload)
    off = 0
    values: dict[str, Any] = {}
    for name, kind in _CONFIG_FIELDS:
        if off >= n:
            break
        if kind == "s":
            values[name], off = _read_str(payload, off)
        else:
            st = _CONFIG_STRUCTS[kind]
            if off + st.size > n:
                break  # ARIA reads a cut-off field as 0 and carries on; we leave it None
            (values[name],) = st.unpack_from(payload, off)
            off += st.size
    return ConfigPacket(**values)


def decode_config(packet: Buffer) -> ConfigPacket:
    """Decode a CONFIG packet (type 0x20); fields past the end of the payload are ``None``.

    Strings run to a NUL or the end of the payload (ARIA's ``bufToStr``); bytes after the
    last known field are ignored.

    Raises:
        FrameError: not type 0x20 or bad framing (a payload that ends part-way through a
            numeric field is not an error: that field and the rest are ``None``).
        ChecksumError: bad checksum.
    """
    ptype, payload = unframe(packet)
    return _decode_config(ptype, payload)


def encode_config(config: ConfigPacket) -> bytes:
    """Encode a CONFIG packet with every field up to the last one that is set.

    Raises:
        FrameError: the fields do not fit in one packet.
    """
    parts = [bytes((PacketType.CONFIG,))]
    for name, kind in _CONFIG_FIELDS:
        v = getattr(config, name)
        if v is None:
            break
        if kind == "s":
            parts.append(v.encode("latin-1") + b"\x00")
        else:
            parts.append(_CONFIG_STRUCTS[kind].pack(v))
    return encode_packet(b"".join(parts))


# --- ENCODER (type 0x90) --------------------------------------------------------------
_ENCODER = struct.Struct("<ii")


@dataclass(frozen=True, slots=True)
class EncoderPacket:
    """Raw wheel encoder counts, int32 each.

    Raises:
        ProtocolError: a count outside the int32 range.
    """

    left_ticks: int
    right_ticks: int

    def __post_init__(self) -> None:
        for f in ("left_ticks", "right_ticks"):
            _check_int("EncoderPacket", f, getattr(self, f), -(2**31), 2**31 - 1)


def _decode_encoder(ptype: int, payload: bytes) -> EncoderPacket:
    if ptype != PacketType.ENCODER:
        raise FrameError(f"packet type 0x{ptype:02X} is not ENCODER (0x90)")
    if len(payload) < _ENCODER.size:
        raise FrameError(f"ENCODER payload is {len(payload)} bytes, needs 8")
    return EncoderPacket(*_ENCODER.unpack_from(payload))


def decode_encoder(packet: Buffer) -> EncoderPacket:
    """Decode an ENCODER packet (type 0x90): left then right count, int32 LE.

    Raises:
        FrameError: not type 0x90, bad framing, or fewer than 8 payload bytes.
        ChecksumError: bad checksum.
    """
    ptype, payload = unframe(packet)
    return _decode_encoder(ptype, payload)


def encode_encoder(enc: EncoderPacket) -> bytes:
    """Encode an ENCODER packet (type 0x90, count byte 0x0B)."""
    return encode_packet(
        bytes((PacketType.ENCODER,)) + _ENCODER.pack(enc.left_ticks, enc.right_ticks)
    )


# --- IO (type 0xF0) -------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class IOPacket:
    """The IO packet: digital inputs, digital outputs (bytes), analog (uint16).

    On a P3 (soar's reading) ``digital_inputs`` is (DIGIN, FRONTBUMPS, REARBUMPS, IRS) and
    ``digital_outputs`` is (DIGOUT,).

    Raises:
        ProtocolError: a byte outside 0..255, an analog value outside 0..65535, more than
            255 entries in one group, or a group that is not a tuple.
    """

    digital_inputs: tuple[int, ...] = ()
    digital_outputs: tuple[int, ...] = ()
    analog: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        for f, hi in (("digital_inputs", 0xFF), ("digital_outputs", 0xFF), ("analog", 0xFFFF)):
            group = getattr(self, f)
            if not isinstance(group, tuple) or len(group) > 255:
                raise ProtocolError(f"IOPacket.{f} must be a tuple of at most 255 ints")
            for v in group:
                _check_int("IOPacket", f, v, 0, hi)


def _decode_io(ptype: int, payload: bytes) -> IOPacket:
    if ptype != PacketType.IO:
        raise FrameError(f"packet type 0x{ptype:02X} is not IO (0xF0)")
    n = len(payload)
    off = 0
    groups: list[tuple[int, ...]] = []
    for label, size in (("digital inputs", 1), ("digital outputs", 1), ("analog", 2)):
        if off >= n:  # ARIA reads a missing count as 0
            groups.append(())
            continue
        count = payload[off]
        off += 1
        end = off + count * size
        if end > n:
            raise FrameError(f"IO packet says {count} {label} but the payload ends first")
        if size == 1:
            groups.append(tuple(payload[off:end]))
        else:
            groups.append(struct.unpack_from(f"<{count}H", payload, off))
        off = end
    return IOPacket(*groups)


def decode_io(packet: Buffer) -> IOPacket:
    """Decode an IO packet (type 0xF0); a group missing at the end reads as empty.

    Raises:
        FrameError: not type 0xF0, bad framing, or a group count larger than the bytes
            that follow. ChecksumError: bad checksum.
    """
    ptype, payload = unframe(packet)
    return _decode_io(ptype, payload)


def encode_io(io: IOPacket) -> bytes:
    """Encode an IO packet: each group as a count byte then its values.

    Raises:
        FrameError: the groups do not fit in one packet.
    """
    di, do, an = io.digital_inputs, io.digital_outputs, io.analog
    payload = (
        bytes((len(di), *di))
        + bytes((len(do), *do))
        + bytes((len(an),))
        + struct.pack(f"<{len(an)}H", *an)
    )
    return encode_packet(bytes((PacketType.IO,)) + payload)


# --- any robot packet -----------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class RawPacket:
    """A robot packet of a type this codec does not decode (e.g. sync echoes 0x00/0x01)."""

    packet_type: int
    payload: bytes


ServerPacket: TypeAlias = MotorSIP | ConfigPacket | Identity | EncoderPacket | IOPacket | RawPacket

DECODERS: Mapping[int, Callable[[int, bytes], ServerPacket]] = MappingProxyType(
    {
        int(PacketType.IDENTITY): _decode_identity,
        int(PacketType.CONFIG): _decode_config,
        _SIP_STOPPED: _decode_sip,
        _SIP_MOVING: _decode_sip,
        int(PacketType.ENCODER): _decode_encoder,
        int(PacketType.IO): _decode_io,
    }
)
"""Packet type -> decoder of ``(type, payload)``. Built once, read-only."""


def decode_packet(packet: Buffer) -> ServerPacket:
    """Decode any robot-to-client packet by its type byte (see :data:`DECODERS`).

    Types without a decoder (including the sync echoes 0x00 and 0x01) come back as
    :class:`RawPacket`.

    Raises:
        FrameError: bad framing, or a malformed packet of a known type.
        ChecksumError: bad checksum.
    """
    ptype, payload = unframe(packet)
    decoder = DECODERS.get(ptype)
    if decoder is None:
        return RawPacket(ptype, payload)
    return decoder(ptype, payload)


__all__ = [
    "DECODERS",
    "ConfigPacket",
    "EncoderPacket",
    "IOPacket",
    "Identity",
    "MotorSIP",
    "RawPacket",
    "ServerPacket",
    "decode_config",
    "decode_encoder",
    "decode_identity",
    "decode_io",
    "decode_packet",
    "decode_sip",
    "encode_config",
    "encode_encoder",
    "encode_identity",
    "encode_io",
    "encode_sip",
]
