"""The SI-unit robot facade: ``p3dx.connect(url) -> Robot`` (robot layer, above the client).

Everything here is metres, radians, seconds and volts; the wire units of
:mod:`p3dx.protocol` are converted once, with :class:`~p3dx.params.RobotParams`, in the
reader thread's SIP hook, so odometry is unwrapped from every SIP in order even when the
caller skips some. :class:`Robot` fits ``controller.loop.RobotPort`` (``wait_sip``,
``set_velocity``, ``stop``).

Per SIP, in the same hook: the values outside the robot's physical envelope are flagged
(``RobotState.implausible``), a motion primitive in progress (:meth:`Robot.move`,
:meth:`Robot.turn`, :meth:`Robot.set_heading`) is judged, the command deadman is checked,
and the :meth:`Robot.on_state` callbacks run. No thread or timer of its own: the SIPs are
the clock.

Safety: motors start disabled on every connection (docs/arcos-protocol.md §2.1);
:meth:`Robot.enable_motors` confirms FLAGS bit 0 or raises saying why not. Motion is never
resent while the motors are off or the e-stop is pressed (:meth:`Robot.set_velocity` raises
instead, after one zero command), a nonzero command left unrenewed for ``command_timeout_s``
is stopped (the deadman), and :meth:`Robot.close` always commands VEL 0 / RVEL 0 before
CLOSE.

Lockstep emulator: each call that sends ends exactly one cycle (``set_velocity``, ``stop``
and the primitives; a waiting primitive answers each SIP with PULSE). A stop decided on the
reader thread (deadman, a primitive's timeout, a callback's ``stop()``) goes out before the
SIP is handed on, so a caller that answers each SIP itself must not answer that SIP again
(:attr:`Robot.deadman_seq`, ``Motion.state.sip_seq`` tell which it was); as the next SIP
may come before the caller wakes, wait for SIPs after the last one answered.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, NamedTuple

from p3dx.client import (
    FALLBACK_BAUDS,
    ArcosClient,
    ClientStats,
    Clock,
    ConnectSettings,
    SipEvent,
    Tap,
    describe_flags,
)
from p3dx.errors import (
    ConnectError,
    EStopError,
    LinkLostError,
    MotionCancelled,
    MotionError,
    MotionTimeout,
    MotorsDisabledError,
    NotConnectedError,
    ProtocolError,
    TransportError,
)
from p3dx.params import RobotParams, params_for, wrap_angle
from p3dx.protocol import (
    FRONT_BUMPERS_MASK,
    REAR_BUMPERS_MASK,
    STALL_LEFT,
    STALL_RIGHT,
    Command,
    ConfigPacket,
    Identity,
    MotorSIP,
    encode_command,
)
from p3dx.protocol.codec import _int_packet, _mutable_twin
from p3dx.recording import DEFAULT_MAX_BYTES, CaptureWriter
from p3dx.transport import open_transport

log = logging.getLogger(__name__)

NO_ECHO_MM = 5000
"""Sonar range (mm) at or beyond which a reading means "no echo" (soar's convention)."""

DEFAULT_COMMAND_TIMEOUT_S = 0.6
"""Command deadman (s): RosAria stops a robot whose ``cmd_vel`` is not refreshed this often."""

StateCallback = Callable[["RobotState"], object]
"""``callback(state)``: called on the reader thread for every SIP (see :meth:`Robot.on_state`)."""

_VEL0 = encode_command(Command.VEL, 0)
_RVEL0 = encode_command(Command.RVEL, 0)
_PULSE = encode_command(Command.PULSE)

#: A motion primitive is done when the robot is "still": SIP type 0x32 (not moving) and
#: speeds below these (m/s, rad/s; the wire's quanta are 1 mm/s and 0.1 deg/s).
STILL_V_M_S = 0.005
STILL_OMEGA_RAD_S = math.radians(1.0)
#: ... or speeds below those for this many SIPs in a row, whatever the SIP type says.
STILL_SIPS = 3
#: Still this long (s, SIP clock) but outside the tolerance: the robot stopped short.
STOPPED_SHORT_S = 1.0
#: A battery reading outside this (V) cannot come from the P3-DX's 12 V lead-acid pack
#: (about 10.5-13 V in use, up to ~14.7 V on the charger; the firmware cuts out near 11 V):
#: a sensor, firmware or line fault.
PLAUSIBLE_BATTERY_V = (6.0, 18.0)
#: Margin on the robot's Top speeds (CONFIG TransVelTop / RotVelTop, else the parameter
#: table's MaxVelocity / MaxRotVelocity) before a speed or a pose change is implausible.
PLAUSIBLE_MARGIN = 1.25
#: Pose change allowed on top of speed x time between SIPs (quantisation, jitter).
PLAUSIBLE_POS_SLACK_M = 0.02
PLAUSIBLE_TURN_SLACK_RAD = math.radians(2.0)
_TAU = math.tau
_C_VEL = int(Command.VEL)
_C_RVEL = int(Command.RVEL)
_PI = math.pi
_MINUS_PI = -math.pi
#: Default completion tolerances of the primitives (ARIA's are 40 mm and 3 degrees).
DEFAULT_TOL_M = 0.02
DEFAULT_TOL_RAD = math.radians(2.0)


@dataclass(frozen=True, slots=True)
class RobotState:
    """One SIP in SI units.

    Pose: ``x_m``, ``y_m`` (m) and ``theta_rad`` (normalised to (-pi, pi]) of the wheel-axle
    centre in the robot's odometry frame, unwrapped across XPOS/YPOS/THPOS roll-over;
    ``theta_cont_rad`` is the same heading without normalisation (turns accumulate).
    Speeds: ``v_m_s`` and ``omega_rad_s`` (ROTVEL when the SIP carries it, else from the
    wheels), ``left_m_s`` / ``right_m_s``. ``battery_v`` is the actual voltage (BATTERYX10
    when present, else BATTERY). ``sonar_m`` holds the latest range per disc in m (``None``:
    never read or no echo); ``sonar_new`` the discs this SIP updated. ``t_s`` is the
    receive time by the injected clock, ``rx_mono_s`` by ``time.monotonic``; ``sip_seq``
    counts SIPs of this session (gaps = SIPs the caller skipped, not lost SIPs).
    Optional SIP fields are ``None`` when the firmware does not send them.
    """

    t_s: float
    x_m: float
    y_m: float
    theta_rad: float
    v_m_s: float
    omega_rad_s: float
    left_m_s: float
    right_m_s: float
    battery_v: float
    motors_enabled: bool
    estop: bool
    stall_left: bool
    stall_right: bool
    moving: bool
    sonar_m: tuple[float | None, ...]
    sip_seq: int
    theta_cont_rad: float = 0.0
    rx_mono_s: float = 0.0
    flags: int = 0
    estall: bool = False
    sonar_enabled: bool = False
    sonar_new: tuple[int, ...] = ()
    front_bumpers: int = 0
    """Bits of the front bumper ring (switch 0 = bit 0)."""
    rear_bumpers: int = 0
    """Bits of the rear bumper ring (switch 0 = bit 0)."""
    control_rad: float = 0.0
    """Heading servo set-point relative to the current heading, (-pi, pi] (ARIA)."""
    compass_rad: float | None = None
    battery_12v_v: float = 0.0
    """The BATTERY field as sent (scaled to a 12 V battery on other packs)."""
    grip_state: int | None = None
    analog_v: float | None = None
    digin: int | None = None
    digout: int | None = None
    charge_state: int | None = None
    fault_flags: int | None = None
    lat_v_m_s: float | None = None
    temperature_c: int | None = None
    state_of_charge_pct: int | None = None
    implausible: tuple[str, ...] = ()
    """Why this SIP is outside the robot's physical envelope (empty when it is not): each
    entry starts with ``battery``, ``wheel speed``, ``rotation speed`` or ``odometry jump``.
    See :data:`PLAUSIBLE_BATTERY_V` and :data:`PLAUSIBLE_MARGIN`."""


def _state_builder() -> type | None:
    """A mutable twin of :class:`RobotState` (same slots, same order), or None.

    A frozen dataclass sets each of its 37 fields through ``object.__setattr__`` (5 µs per
    state, a third of the per-SIP work); the twin's plain ``__init__`` takes 0.5 µs, and its
    instance then becomes a true RobotState by ``__class__`` assignment (allowed between
    classes of the same slot layout), frozen from there on: equal, hashable and immutable as
    any RobotState. Should an interpreter refuse the assignment, RobotState() is used.
    """
    return _mutable_twin(RobotState)


_BUILDER: type = _state_builder() or RobotState
_FIELDS = (
    "t_s",
    "x_m",
    "y_m",
    "theta_rad",
    "v_m_s",
    "omega_rad_s",
    "left_m_s",
    "right_m_s",
    "battery_v",
    "motors_enabled",
    "estop",
    "stall_left",
    "stall_right",
    "moving",
    "sonar_m",
    "sip_seq",
    "theta_cont_rad",
    "rx_mono_s",
    "flags",
    "estall",
    "sonar_enabled",
    "sonar_new",
    "front_bumpers",
    "rear_bumpers",
    "control_rad",
    "compass_rad",
    "battery_12v_v",
    "grip_state",
    "analog_v",
    "digin",
    "digout",
    "charge_state",
    "fault_flags",
    "lat_v_m_s",
    "temperature_c",
    "state_of_charge_pct",
    "implausible",
)
if tuple(f.name for f in dataclasses.fields(RobotState)) != _FIELDS:  # Robot._convert's order
    raise RuntimeError("RobotState fields changed: update Robot._convert and _FIELDS")


@dataclass(slots=True)
class RobotStats(ClientStats):
    """Client counters plus the facade's: saturations and refused motion commands."""

    trans_saturations: int = 0
    rot_saturations: int = 0
    saturations: int = 0
    motion_refused: int = 0
    deadman_stops: int = 0
    """VEL 0 / RVEL 0 sent by the command deadman (``command_timeout_s``)."""
    state_callback_errors: int = 0
    """Exceptions raised by :meth:`Robot.on_state` callbacks (the reader carried on)."""
    implausible_sips: int = 0
    """SIPs with a value outside the robot's physical envelope (``RobotState.implausible``)."""

    def as_dict(self) -> dict[str, int]:
        """Plain dict (for summary.json)."""
        return dataclasses.asdict(self)


class Odometry:
    """Pure SIP-position tracker: absolute raw XPOS/YPOS/THPOS -> continuous pose (m, rad).

    The first SIP sets the pose (XPOS/YPOS read as signed ``odometry_wrap_bits``-bit
    values, 15 by default, which reads 15- and 16-bit firmware alike within ±16 m);
    later SIPs add the change from the previous one, unwrapped modulo 2**bits (ARIA's 15-bit
    mask and ±4096 rule, extended to half the range), and heading changes the short way
    round (4096 units per turn).
    """

    __slots__ = (
        "_acf", "_bits", "_dc", "_half", "_mod", "_p", "_prev", "dth_rad", "dx_m", "dy_m",
        "theta_cont_rad", "x_m", "y_m",
    )  # fmt: skip

    def __init__(self, params: RobotParams) -> None:
        self._p = params
        self._bits = params.odometry_wrap_bits
        self._mod = 1 << self._bits
        self._half = self._mod >> 1
        self._dc = params.dist_conv_mm_per_unit
        self._acf = params.angle_conv_rad_per_unit
        self._prev: tuple[int, int, int] | None = None
        self.x_m = 0.0
        self.y_m = 0.0
        self.theta_cont_rad = 0.0
        #: The last update's change (m, m, rad); 0 on the first SIP.
        self.dx_m = 0.0
        self.dy_m = 0.0
        self.dth_rad = 0.0

    def _signed(self, raw: int) -> int:
        mod = 1 << self._bits
        v = raw & (mod - 1)
        return v - mod if v >= mod >> 1 else v

    def update(self, xpos_raw: int, ypos_raw: int, thpos_raw: int) -> tuple[float, float, float]:
        """Feed one SIP's raw positions; returns ``(x_m, y_m, theta_cont_rad)``.

        (The arithmetic is :meth:`RobotParams.pos_delta_m` / ``heading_delta_rad`` inlined,
        operation for operation: it runs for every SIP.)
        """
        prev = self._prev
        if prev is None:
            p = self._p
            k = p.dist_conv_mm_per_unit / 1000.0
            self.x_m = self._signed(xpos_raw) * k
            self.y_m = self._signed(ypos_raw) * k
            self.theta_cont_rad = p.heading_rad(thpos_raw)
        else:
            mod = self._mod
            half = self._half
            dc = self._dc
            dx = (((xpos_raw - prev[0] + half) % mod) - half) * dc / 1000.0
            dy = (((ypos_raw - prev[1] + half) % mod) - half) * dc / 1000.0
            dth = (((thpos_raw - prev[2] + 2048) % 4096) - 2048) * self._acf
            # (the sums kept in locals for the result: the same floats, fewer loads)
            x = self.x_m = self.x_m + dx
            y = self.y_m = self.y_m + dy
            th = self.theta_cont_rad = self.theta_cont_rad + dth
            self.dx_m = dx
            self.dy_m = dy
            self.dth_rad = dth
            self._prev = (xpos_raw, ypos_raw, thpos_raw)
            return x, y, th
        self._prev = (xpos_raw, ypos_raw, thpos_raw)
        return self.x_m, self.y_m, self.theta_cont_rad


class _Envelope(NamedTuple):
    """What the robot can physically report, from CONFIG's Tops and the parameter table."""

    config: ConfigPacket | None
    battery_lo_dv: int  # 0.1 V
    battery_hi_dv: int
    wheel_raw: float  # |L VEL|, |R VEL| in wire units
    rotvel_dds: float  # |ROTVEL| in 0.1 deg/s
    speed_m_s: float  # pose change per s, per axis
    turn_rad_s: float  # heading change per s
    cycle_s: float  # SIP cycle


def _near_origin(p: RobotParams, sip: MotorSIP, tol_m: float, tol_rad: float) -> bool:
    """Whether a SIP's raw pose is within ``tol_m`` (x and y) and ``tol_rad`` of zero."""
    fresh = Odometry(p)
    x, y, th = fresh.update(sip.xpos_raw, sip.ypos_raw, sip.thpos_raw)
    return abs(x) <= tol_m and abs(y) <= tol_m and abs(wrap_angle(th)) <= tol_rad


def check_url(url: str) -> None:
    """Refuse a malformed ``socket://`` / ``rfc2217://`` URL with a clear message.

    (pyserial's own message for, e.g., a TCP port above 65535 is about its URL options.)

    Raises:
        TransportError: no host, or a TCP port that is not a number in 1-65535.
    """
    from urllib.parse import urlsplit

    scheme, sep, _ = url.partition("://")
    if not sep or scheme.lower() not in ("socket", "rfc2217"):
        return
    want = f"expected {scheme}://HOST:PORT with PORT in 1-65535"
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError:
        netloc = url[len(scheme) + 3 :].split("/", 1)[0].split("?", 1)[0]
        text = netloc.rpartition(":")[2]
        what = (
            f"TCP port {text} is out of range"
            if text.isdigit()
            else (f"{text!r} is not a TCP port")
        )
        raise TransportError(f"bad port URL {url}: {what} ({want})") from None
    if not parts.hostname:
        raise TransportError(f"bad port URL {url}: no host ({want})")
    if port is None:
        raise TransportError(f"bad port URL {url}: no TCP port ({want})")
    if not 1 <= port <= 65535:
        raise TransportError(f"bad port URL {url}: TCP port {port} is out of range ({want})")


def _check_limits(**limits: object) -> None:
    """Each must be None or a finite positive number. Raises ValueError naming it."""
    for name, v in limits.items():
        if v is not None and not (
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0
        ):
            raise ValueError(f"{name} must be a positive number or None, got {v!r}")


def _not_on_reader(name: str) -> None:
    """Refuse to block the reader thread (an on_state callback) waiting for SIPs it delivers."""
    if threading.current_thread().name == "p3dx-reader":
        raise RuntimeError(
            f"{name}: waiting on the reader thread (an on_state callback) would block the "
            "SIPs it waits for; pass wait=False there"
        )


def _profile_time(distance: float, v_max: float, accel: float) -> float:
    """Time (s) of a trapezoidal (or triangular) profile over ``distance`` from rest to rest."""
    if not (v_max > 0 and accel > 0) or math.isinf(v_max):
        return 10.0
    if distance >= v_max * v_max / accel:
        return distance / v_max + v_max / accel
    return 2.0 * math.sqrt(distance / accel)


def _floor(x: float) -> int:
    """floor(x), with infinity as the largest int16 (a wire argument cannot be larger)."""
    return math.floor(x) if math.isfinite(x) else 32767


def _limit(*candidates: float | int | None) -> float:
    """The smallest positive candidate (0 / None mean "not given")."""
    vals = [float(c) for c in candidates if c is not None and c > 0]
    return min(vals) if vals else math.inf


class Motion:
    """A motion primitive in progress or finished (from :meth:`Robot.move`, :meth:`Robot.turn`
    and :meth:`Robot.set_heading`).

    The reader thread judges it at every SIP: done when the robot is still (SIP type 0x32,
    speeds near 0) within the tolerance of the target, from the second SIP after the
    command on; failed when the e-stop is pressed or the motors go off, when it is still
    but outside the tolerance for :data:`STOPPED_SHORT_S` (stalled, blocked), or when
    ``timeout_s`` passes by the SIP clock (the robot is then sent VEL 0 / RVEL 0 first).
    A later motion command cancels it.

    Attributes:
        name: what was asked, e.g. ``"move(1.000 m)"``.
        start: the state the command was computed from.
        target: the goal in the odometry frame: the distance in m along the start heading
            (``move``), or the heading in rad, (-pi, pi] (``turn``, ``set_heading``), as the
            wire carries it (whole mm, whole degrees).
        tolerance: m or rad.
        timeout_s: the limit, s of SIP time from the command.
    """

    def __init__(
        self,
        robot: Robot,
        name: str,
        kind: str,
        start: RobotState,
        target: float,
        tolerance: float,
        timeout_s: float,
    ) -> None:
        self._robot = robot
        self.name = name
        self.kind = kind  # "move" (translation) or "turn" (rotation)
        self.start = start
        self.target = target
        self.tolerance = tolerance
        self.timeout_s = timeout_s
        self._c = math.cos(start.theta_rad)
        self._s = math.sin(start.theta_rad)
        self._sips = 0
        self._slow = 0  # consecutive SIPs with speeds near 0
        self._still_since: float | None = None
        self._done = threading.Event()
        self._state: RobotState | None = None
        self._error: BaseException | None = None

    # -- results --
    @property
    def done(self) -> bool:
        """True once finished, well or not (see :attr:`error`)."""
        return self._done.is_set()

    @property
    def error(self) -> BaseException | None:
        """Why it failed (MotionTimeout, MotionCancelled, MotionError, EStopError...), or
        None (running, or reached)."""
        return self._error

    @property
    def state(self) -> RobotState | None:
        """The state at which it finished (None while running)."""
        return self._state

    def remaining(self, st: RobotState) -> float:
        """Signed distance (m) or angle (rad, the short way) from ``st`` to the target."""
        if self.kind == "move":
            s0 = self.start
            return self.target - ((st.x_m - s0.x_m) * self._c + (st.y_m - s0.y_m) * self._s)
        return wrap_angle(self.target - st.theta_rad)

    def wait(self) -> RobotState:
        """Block until done; returns the final state.

        While waiting, each SIP is answered with a PULSE (it ends the cycle of a lockstep
        emulator and is harmless on a robot).

        Raises:
            MotionTimeout: not done within ``timeout_s`` (the robot was stopped first).
            MotionCancelled: a later ``set_velocity``, ``stop`` or primitive replaced it.
            MotionError: the robot stopped short of the target.
            EStopError / MotorsDisabledError: the e-stop, or the motors went off.
            LinkLostError, NotConnectedError: the link went down or the robot was closed.
            KeyboardInterrupt and the like pass through, after VEL 0 / RVEL 0.
        """
        _not_on_reader(self.name)
        robot = self._robot
        client = robot._client
        seq = self.start.sip_seq
        wait_s = max(1.0, float(getattr(client, "link_timeout_s", 2.0)) + 0.5)
        try:
            while not self._done.is_set():
                ev = client.wait_sip(wait_s, after=seq)
                seq = ev.seq
                if self._done.is_set():
                    break
                client.send_raw(_PULSE)
        except (LinkLostError, NotConnectedError) as exc:
            robot._abandon(self, exc)  # (the client stopped the robot as the link went)
            raise
        except BaseException as exc:  # Ctrl-C, SIGTERM...: stop first, then let it go on
            robot._abandon(self, exc, stop=True)
            raise
        return self._result()

    def _result(self) -> RobotState:
        if self._error is not None:
            raise self._error
        assert self._state is not None
        return self._state

    # -- judged on the reader thread (Robot._on_sip) --
    def _judge(self, st: RobotState) -> BaseException | bool:
        """True = reached, an exception = failed, False = still going."""
        if st.sip_seq <= self.start.sip_seq:
            return False
        self._sips += 1
        if st.estop:
            return EStopError(f"{self.name}: e-stop pressed (FLAGS bit 5); the robot stopped")
        if not st.motors_enabled:
            return MotorsDisabledError(f"{self.name}: the motors went off (FLAGS bit 0)")
        err = self.remaining(st)
        unit = "m" if self.kind == "move" else "deg"
        shown = err if self.kind == "move" else math.degrees(err)
        slow = abs(st.v_m_s) < STILL_V_M_S and abs(st.omega_rad_s) < STILL_OMEGA_RAD_S
        self._slow = self._slow + 1 if slow else 0
        # Still: stopped (SIP 0x32) with speeds near 0, or speeds near 0 for STILL_SIPS SIPs
        # (a servo creeping the last hundredths of a degree still reports 0x33).
        still = slow and (not st.moving or self._slow >= STILL_SIPS)
        if still and abs(err) <= self.tolerance and self._sips >= 2:
            return True
        elapsed = st.t_s - self.start.t_s
        if elapsed > self.timeout_s:
            return MotionTimeout(
                f"{self.name}: not done after {self.timeout_s:.3g} s ({shown:+.3f} {unit} to "
                "go); the robot was stopped"
            )
        if not still:
            self._still_since = None
        elif self._still_since is None:
            self._still_since = st.t_s
        elif st.t_s - self._still_since >= STOPPED_SHORT_S - 1e-6 and abs(err) > self.tolerance:
            return MotionError(
                f"{self.name}: the robot stopped {shown:+.3f} {unit} short of the target "
                f"(stalled or blocked? tolerance {self._tol_text()}); the robot was stopped"
            )
        return False

    def _tol_text(self) -> str:
        if self.kind == "move":
            return f"{self.tolerance:g} m"
        return f"{math.degrees(self.tolerance):g} deg"

    def _finish(self, st: RobotState | None, error: BaseException | None) -> None:
        if self._done.is_set():
            return
        self._state = st
        self._error = error
        self._done.set()

    def __repr__(self) -> str:
        what = "running" if not self.done else ("done" if self._error is None else "failed")
        return f"<Motion {self.name} {what}>"


class Robot:
    """A connected Pioneer in SI units (use :func:`connect` to make one).

    Args:
        client: an :class:`ArcosClient`, connected or not yet (``connect`` sets it up
            before the handshake so every SIP is converted).
        params: robot parameters; default from the SYNC2 subclass (``params_for``).
        max_v_m_s, max_omega_rad_s: user limits applied on top of the robot's CONFIG limits.
        command_timeout_s: the command deadman: when no motion command was given for this
            long (s, by the SIP clock) while one is in force, send VEL 0 / RVEL 0 (see
            :func:`connect`); ``None`` = off.
    """

    def __init__(
        self,
        client: ArcosClient,
        *,
        params: RobotParams | None = None,
        max_v_m_s: float | None = None,
        max_omega_rad_s: float | None = None,
        command_timeout_s: float | None = DEFAULT_COMMAND_TIMEOUT_S,
    ) -> None:
        _check_limits(
            max_v_m_s=max_v_m_s,
            max_omega_rad_s=max_omega_rad_s,
            command_timeout_s=command_timeout_s,
        )
        self._client = client
        self._params = params
        self._odo: Odometry | None = None
        self._sonar: list[float | None] = []
        # the last SIP's sonar readings and what they gave: (readings, sonar_m, sonar_new)
        self._sonar_last: tuple[
            tuple[tuple[int, int], ...], tuple[float | None, ...], tuple[int, ...]
        ] = ((), (), ())
        self._last_returned = 0
        self._zero_sent_while_off = False
        self._max_v = max_v_m_s
        self._max_w = max_omega_rad_s
        self._trans_sat = 0
        self._rot_sat = 0
        self._refused = 0
        self._captures: list[CaptureWriter] = []
        self._limits_cache: tuple[ConfigPacket | None, float, float] | None = None
        self._odo_reset_tol: tuple[float, float] | None = None  # SETO pending: (m, rad)
        self._odo_reset_seq: int | None = None  # the SIP at which it took effect
        # Command deadman: a nonzero VEL/RVEL is in force since the SIP time _cmd_t_s.
        self._cmd_timeout_s = None if command_timeout_s is None else float(command_timeout_s)
        self._cmd_lock = threading.Lock()  # orders motion commands against deadman stops
        self._cmd_armed = False
        self._cmd_t_s = 0.0
        self._deadman_stops = 0
        self._deadman_seq: int | None = None
        self._callbacks: tuple[StateCallback, ...] = ()
        self._callback_errors = 0
        self._factors: tuple[float, float, float, float, int] = (1.0, 1.0, 1.0, 1.0, 0)
        self._envelope: _Envelope | None = None
        self._prev_t_s: float | None = None
        self._implausible_sips = 0
        self._fault_callbacks: tuple[StateCallback, ...] = ()
        self._motion: Motion | None = None  # the primitive in progress (under _cmd_lock)
        # The last SIP converted (on the reader thread, maybe not yet published: inside an
        # on_state callback it is the SIP being delivered) and its raw THPOS.
        self._newest: tuple[RobotState, int] | None = None
        self._setv_mm_s: int | None = None  # SETV / SETRV sent (they replace CONFIG's max)
        self._setrv_deg_s: int | None = None
        client.set_sip_hook(self._on_sip)

    # --- identity and limits ---------------------------------------------------------
    @property
    def client(self) -> ArcosClient:
        """The wire-level session (taps, listeners, raw commands)."""
        return self._client

    @property
    def identity(self) -> Identity | None:
        """The SYNC2 reply: name, robot class, subclass."""
        return self._client.identity

    @property
    def config(self) -> ConfigPacket | None:
        """The decoded CONFIG packet, or None when the robot sent none."""
        return self._client.config

    @property
    def params(self) -> RobotParams:
        """The parameters in effect (from the subclass unless given)."""
        if self._params is None:
            ident = self._client.identity
            sub = ident.subclass if ident is not None else "p3dx-sh"
            self._params = params_for(sub)
        return self._params

    @property
    def baud(self) -> int:
        """The current line rate in bit/s."""
        return self._client.baud

    @property
    def url(self) -> str:
        """The port URL."""
        return self._client.url

    def _limits(self) -> tuple[float, float]:
        """(max_v_m_s, max_omega_rad_s), cached per CONFIG packet (hot path)."""
        cfg = self._client.config
        cached = self._limits_cache
        if cached is None or cached[0] is not cfg:
            cached = (cfg, self._compute_max_v(), self._compute_max_w())
            self._limits_cache = cached
        return cached[1], cached[2]

    @property
    def max_v_m_s(self) -> float:
        """Translational limit used by :meth:`set_velocity`, m/s (CONFIG, params, user)."""
        return self._limits()[0]

    @property
    def max_omega_rad_s(self) -> float:
        """Rotational limit used by :meth:`set_velocity`, rad/s (whole deg/s on the wire)."""
        return self._limits()[1]

    def _compute_max_v(self) -> float:
        p = self.params
        cfg = self._client.config
        robot = _limit(
            self._setv_mm_s if self._setv_mm_s is not None else (
                cfg.trans_vel_max_mm_s if cfg else None),
            cfg.trans_vel_top_mm_s if cfg else None,
            p.trans_vel_max_mm_s,
        )  # fmt: skip
        if math.isinf(robot):
            robot = p.max_velocity_mm_s
        return _limit(robot / 1000.0, self._max_v)

    def _compute_max_w(self) -> float:
        p = self.params
        cfg = self._client.config
        robot = _limit(
            self._setrv_deg_s if self._setrv_deg_s is not None else (
                cfg.rot_vel_max_deg_s if cfg else None),
            cfg.rot_vel_top_deg_s if cfg else None,
            p.rot_vel_max_deg_s,
        )  # fmt: skip
        if math.isinf(robot):
            robot = p.max_rot_velocity_deg_s
        return _limit(math.radians(robot), self._max_w)

    @property
    def stats(self) -> RobotStats:
        """Counters: SIPs received and lost (estimate), bad checksums, bytes skipped,
        keep-alives, saturations, refused motion commands."""
        c = self._client.stats
        fields = {f.name: getattr(c, f.name) for f in dataclasses.fields(ClientStats)}
        return RobotStats(
            **fields,
            trans_saturations=self._trans_sat,
            rot_saturations=self._rot_sat,
            saturations=self._trans_sat + self._rot_sat,
            motion_refused=self._refused,
            deadman_stops=self._deadman_stops,
            state_callback_errors=self._callback_errors,
            implausible_sips=self._implausible_sips,
        )

    @property
    def command_timeout_s(self) -> float | None:
        """The command deadman's limit in s (``None``: off)."""
        return self._cmd_timeout_s

    @property
    def deadman_seq(self) -> int | None:
        """``sip_seq`` of the SIP the deadman last answered with VEL 0 / RVEL 0 (None: never).

        For lockstep callers that answer each SIP themselves: that SIP's cycle has ended
        already, and the next SIP may arrive before the caller sees this one.
        """
        return self._deadman_seq

    @property
    def state(self) -> RobotState | None:
        """The latest state (without waiting), or None before the first SIP."""
        ev = self._client.latest_sip
        return ev.extra if ev is not None and isinstance(ev.extra, RobotState) else None

    # --- SIP hook (reader thread) --------------------------------------------------------
    def _on_sip(self, ev: SipEvent) -> RobotState:
        """Per SIP, before it is published: SI state, deadman, state callbacks."""
        st = self._convert(ev)
        self._newest = (st, ev.sip.thpos_raw)
        m = self._motion
        if m is not None:
            self._judge_motion(m, st)
        if self._cmd_armed:
            self._check_deadman(ev.t_s)
        callbacks = self._callbacks
        if st.implausible:
            callbacks = (*self._fault_callbacks, *callbacks)
        for fn in callbacks:
            try:
                fn(st)
            except Exception:
                self._callback_errors += 1
                if self._callback_errors <= 3:
                    log.exception("state callback %r raised (the reader carries on)", fn)
        return st

    def _check_deadman(self, t_s: float) -> None:
        """VEL 0 / RVEL 0 once when the motion command in force is ``command_timeout_s`` old.

        Runs on the reader thread at each SIP (the SIPs are the clock: 100 ms resolution, no
        timer thread). The keep-alive PULSE would otherwise feed the robot's own 2 s
        watchdog forever and leave it driving on a command nobody renews.
        """
        limit = self._cmd_timeout_s
        if limit is None:
            return
        # Not due yet, by a look without the lock (every SIP while a command is in force):
        # a command given meanwhile only makes _cmd_t_s newer and the age smaller, so the
        # locked look below would not be due either; when this one is, that one decides.
        if t_s - self._cmd_t_s < limit - 1e-6:
            return
        with self._cmd_lock:
            age = t_s - self._cmd_t_s
            if not self._cmd_armed or age < limit - 1e-6:
                return
            self._cmd_armed = False
            self._deadman_stops += 1
            self._deadman_seq = self._newest[0].sip_seq if self._newest is not None else None
            log.info(
                "%s: no motion command for %.2f s (command_timeout_s %g): VEL 0, RVEL 0",
                self.url,
                age,
                limit,
            )
            try:
                self._client.send_raw(_VEL0, _RVEL0)
            except (LinkLostError, NotConnectedError, TransportError) as exc:
                log.debug("%s: deadman stop not sent: %s", self.url, exc)

    def _judge_motion(self, m: Motion, st: RobotState) -> None:
        verdict = m._judge(st)
        if verdict is False:
            return
        with self._cmd_lock:
            if self._motion is not m:
                return  # cancelled meanwhile
            self._motion = None
            if verdict is True:
                log.info("%s: %s done", self.url, m.name)
                m._finish(st, None)
                return
            assert isinstance(verdict, BaseException)
            try:  # stop first, then report
                self._client.send_raw(_VEL0, _RVEL0)
            except (LinkLostError, NotConnectedError, TransportError) as exc:
                log.debug("%s: stop after %s not sent: %s", self.url, m.name, exc)
            log.info("%s: %s", self.url, verdict)
            m._finish(st, verdict)

    def _cancel_motion(self, by: str) -> None:
        """Cancel the primitive in progress (call with ``_cmd_lock`` held)."""
        m = self._motion
        if m is None:
            return
        self._motion = None
        log.info("%s: %s cancelled by %s", self.url, m.name, by)
        m._finish(self._newest_state(), MotionCancelled(f"{m.name} cancelled by {by}"))

    def _abandon(self, m: Motion, exc: BaseException, *, stop: bool = False) -> None:
        """End ``m`` with ``exc`` as its error; with ``stop``, VEL 0 / RVEL 0 first (if it
        was still the primitive in progress)."""
        with self._cmd_lock:
            if self._motion is m:
                self._motion = None
                if stop:
                    try:
                        self._client.send_raw(_VEL0, _RVEL0)
                    except (LinkLostError, NotConnectedError, TransportError) as err:
                        log.debug("%s: stop after %s not sent: %s", self.url, m.name, err)
            m._finish(self._newest_state(), exc)

    def _note_motion(self, moving: bool, by: str) -> None:
        """Record a motion command ``by`` (call with ``_cmd_lock`` held, just before sending):
        it cancels a primitive in progress and (re)arms or disarms the deadman."""
        if self._motion is not None:
            self._cancel_motion(by)
        self._cmd_armed = moving and self._cmd_timeout_s is not None
        if moving:  # stamped with the SIP this command answers (maybe not yet published)
            st = self._newest_state()
            self._cmd_t_s = st.t_s if st is not None else -math.inf

    # --- SIP conversion (reader thread) -------------------------------------------------
    def _convert(self, ev: SipEvent) -> RobotState:
        """One SIP -> :class:`RobotState` (reader thread, every SIP, in order).

        The conversions of :class:`~p3dx.params.RobotParams` inlined with factors fetched
        once, plain int bit tests for the flags (an IntFlag operation costs ~1 µs), the
        sonar in one pass: the same values, operation for operation.
        """
        sip: MotorSIP = ev.sip
        odo = self._odo
        if odo is None:
            p = self.params
            odo = self._odo = Odometry(p)
            self._sonar = [None] * p.sonar_num
            self._sonar_last = ((), tuple(self._sonar), ())
            self._factors = (
                p.range_conv_mm, p.vel_conv, p.diff_conv, p.angle_conv_rad_per_unit,
                p.sonar_num,
            )  # fmt: skip
        reset = self._odo_reset_tol
        if (
            reset is not None
            and self._odo_reset_seq is None
            and _near_origin(self.params, sip, *reset)
        ):
            odo = self._odo = Odometry(self.params)  # SETO took effect: unwrap afresh
            self._odo_reset_seq = ev.seq
        thpos = sip.thpos_raw
        x, y, th = odo.update(sip.xpos_raw, sip.ypos_raw, thpos)
        rc, vc, dfc, acf, n_sonar = self._factors
        readings = sip.sonar
        last = self._sonar_last
        if readings == last[0]:
            # the same readings as the last SIP: applying them again changes nothing
            sonar_m, sonar_new = last[1], last[2] if readings else ()
        else:
            sonar = self._sonar
            new = []
            for disc, rng in readings:
                if 0 <= disc < n_sonar:
                    sonar[disc] = None if rng >= NO_ECHO_MM else rng * rc / 1000.0
                    new.append(disc)
            sonar_new = tuple(new)
            sonar_m = tuple(sonar)
            self._sonar_last = (readings, sonar_m, sonar_new)
        lv = sip.left_vel_mm_s
        rv = sip.right_vel_mm_s
        rot = sip.rotvel_decideg_s
        omega = (rv - lv) / 2.0 * vc * dfc if rot is None else math.radians(rot / 10.0)
        batt12 = sip.battery_decivolts
        batt = sip.battery_x10_decivolts or batt12
        flags = sip.flags
        sb = sip.stall_bumpers
        compass = sip.compass_raw
        analog = sip.analog
        latvel = sip.latvel_mm_s
        # wrap_angle() inlined for the two angles (its very operations: two calls per SIP)
        theta = math.remainder(th, _TAU)
        if theta == _MINUS_PI:
            theta = _PI
        control = math.remainder((sip.control_raw - thpos) * acf, _TAU)
        if control == _MINUS_PI:
            control = _PI
        env = self._envelope
        if env is None or env.config is not self._client.config:
            env = self._envelope = self._make_envelope()
        bad: tuple[str, ...] = ()
        wheel = env.wheel_raw
        if (
            not env.battery_lo_dv <= batt <= env.battery_hi_dv
            or abs(lv) > wheel
            or abs(rv) > wheel
            or (rot is not None and abs(rot) > env.rotvel_dds)
            or ((odo.dx_m or odo.dy_m or odo.dth_rad) and self._jumped(odo, ev.t_s, env))
        ):
            bad = self._implausible(sip, odo, ev.t_s, env, ev.seq)
        self._prev_t_s = ev.t_s
        # positional, in field order (a keyword call costs 2 µs more; _FIELDS checks it)
        state = _BUILDER(
            ev.t_s,  # t_s
            x,  # x_m
            y,  # y_m
            theta,  # theta_rad
            (lv + rv) / 2.0 * vc / 1000.0,  # v_m_s
            omega,  # omega_rad_s
            lv * vc / 1000.0,  # left_m_s
            rv * vc / 1000.0,  # right_m_s
            batt / 10.0,  # battery_v
            flags & 1 != 0,  # motors_enabled
            flags & 0x20 != 0,  # estop
            sb & STALL_LEFT != 0,  # stall_left
            sb & STALL_RIGHT != 0,  # stall_right
            sip.moving,  # moving
            sonar_m,  # sonar_m
            ev.seq,  # sip_seq
            th,  # theta_cont_rad
            ev.rx_mono,  # rx_mono_s
            flags,  # flags
            flags & 0x40 != 0,  # estall
            flags & 0x1E != 0,  # sonar_enabled
            sonar_new,  # sonar_new
            (sb & FRONT_BUMPERS_MASK) >> 9,  # front_bumpers
            (sb & REAR_BUMPERS_MASK) >> 1,  # rear_bumpers
            control,  # control_rad
            None if compass in (0, 255) else math.radians(2.0 * compass),  # compass_rad
            batt12 / 10.0,  # battery_12v_v
            sip.grip_state,  # grip_state
            None if analog is None else analog * 5.0 / 255.0,  # analog_v
            sip.digin,  # digin
            sip.digout,  # digout
            sip.charge_state,  # charge_state
            sip.fault_flags,  # fault_flags
            None if latvel is None else latvel / 1000.0,  # lat_v_m_s
            sip.temperature_c,  # temperature_c
            sip.state_of_charge,  # state_of_charge_pct
            bad,  # implausible
        )
        if _BUILDER is not RobotState:
            state.__class__ = RobotState
        return state  # type: ignore[no-any-return]

    # --- plausibility (issue 15 point 7) -------------------------------------------------
    def _make_envelope(self) -> _Envelope:
        """The physical envelope for the CONFIG in force (recomputed when it changes)."""
        p = self.params
        cfg = self._client.config
        v_top = _limit(cfg.trans_vel_top_mm_s if cfg else None)
        if math.isinf(v_top):
            v_top = p.max_velocity_mm_s
        w_top = _limit(cfg.rot_vel_top_deg_s if cfg else None)
        if math.isinf(w_top):
            w_top = p.max_rot_velocity_deg_s
        k = PLAUSIBLE_MARGIN
        wheel_mm_s = k * max(v_top, math.radians(w_top) / p.diff_conv)
        cycle_ms = cfg.sip_cycle_ms if cfg is not None and cfg.sip_cycle_ms else 100
        lo, hi = PLAUSIBLE_BATTERY_V
        return _Envelope(
            cfg, round(lo * 10), round(hi * 10), wheel_mm_s / p.vel_conv, k * w_top * 10.0,
            wheel_mm_s / 1000.0, k * math.radians(w_top), cycle_ms / 1000.0,
        )  # fmt: skip

    def _jumped(self, odo: Odometry, t_s: float, env: _Envelope) -> bool:
        """Whether the pose moved further since the last SIP than the robot can (the time
        since it, at least one SIP cycle: SIPs queued up arrive close together)."""
        prev = self._prev_t_s
        dt = env.cycle_s if prev is None else max(env.cycle_s, t_s - prev)
        return (
            max(abs(odo.dx_m), abs(odo.dy_m)) > env.speed_m_s * dt + PLAUSIBLE_POS_SLACK_M
            or abs(odo.dth_rad) > env.turn_rad_s * dt + PLAUSIBLE_TURN_SLACK_RAD
        )

    def _implausible(
        self, sip: MotorSIP, odo: Odometry, t_s: float, env: _Envelope, seq: int
    ) -> tuple[str, ...]:
        """The reasons this SIP is outside the robot's physical envelope (rare path)."""
        out = []
        p = self.params
        batt = sip.battery_x10_decivolts or sip.battery_decivolts
        if not env.battery_lo_dv <= batt <= env.battery_hi_dv:
            out.append(
                f"battery {batt / 10.0:.1f} V outside {env.battery_lo_dv / 10:g}-"
                f"{env.battery_hi_dv / 10:g} V"
            )
        lv, rv = sip.left_vel_mm_s, sip.right_vel_mm_s
        if abs(lv) > env.wheel_raw or abs(rv) > env.wheel_raw:
            out.append(
                f"wheel speed L {p.wheel_m_s(lv):+.2f} R {p.wheel_m_s(rv):+.2f} m/s beyond "
                f"{env.wheel_raw * p.vel_conv / 1000.0:.2f} m/s"
            )
        rot = sip.rotvel_decideg_s
        if rot is not None and abs(rot) > env.rotvel_dds:
            out.append(
                f"rotation speed {rot / 10.0:+.0f} deg/s beyond {env.rotvel_dds / 10.0:.0f} deg/s"
            )
        if (odo.dx_m or odo.dy_m or odo.dth_rad) and self._jumped(odo, t_s, env):
            prev = self._prev_t_s
            dt = t_s - prev if prev is not None else env.cycle_s
            jump = math.hypot(odo.dx_m, odo.dy_m)
            out.append(
                f"odometry jump {jump:.3f} m, {math.degrees(odo.dth_rad):+.1f} deg in "
                f"{dt:.2f} s (beyond {env.speed_m_s:.2f} m/s, "
                f"{math.degrees(env.turn_rad_s):.0f} deg/s)"
            )
        if out:
            self._implausible_sips += 1
            if self._implausible_sips <= 3:
                log.warning("%s: implausible SIP %d: %s", self.url, seq, "; ".join(out))
        return tuple(out)

    def _state_of(self, ev: SipEvent) -> RobotState:
        st = ev.extra
        if not isinstance(st, RobotState):
            raise ProtocolError(f"SIP {ev.seq} could not be converted (see the log)")
        return st

    # --- reading ------------------------------------------------------------------------
    def wait_sip(self, timeout_s: float = 0.5) -> RobotState:
        """The next SIP not yet returned (the newest, if several arrived), in SI units.

        Waits up to ``timeout_s`` real seconds.

        Raises:
            LinkLostError: no SIP in time, or the link is gone (a TimeoutError).
            NotConnectedError: the robot was closed.
        """
        ev = self._client.wait_sip(timeout_s, after=self._last_returned)
        self._last_returned = ev.seq
        return self._state_of(ev)

    def on_state(self, callback: StateCallback) -> Callable[[], None]:
        """Call ``callback(state)`` with every SIP's :class:`RobotState`; returns a remover.

        It runs on the reader thread, in SIP order, before the state is published to
        :meth:`wait_sip` (so it also sees the SIPs a slow caller skips); keep it short, as
        the next SIP waits for it. An exception it raises is logged (the first three) and
        counted in ``stats.state_callback_errors``; the reader carries on. It may command
        the robot (``set_velocity``, ``stop``).
        """
        if not callable(callback):
            raise TypeError(f"callback must be callable, got {callback!r}")
        self._callbacks = (*self._callbacks, callback)

        def remove() -> None:
            self._callbacks = tuple(c for c in self._callbacks if c is not callback)

        return remove

    def on_implausible(self, callback: StateCallback) -> Callable[[], None]:
        """Call ``callback(state)`` for each SIP with a value outside the robot's physical
        envelope (``state.implausible`` says which); as :meth:`on_state` otherwise."""
        if not callable(callback):
            raise TypeError(f"callback must be callable, got {callback!r}")
        self._fault_callbacks = (*self._fault_callbacks, callback)

        def remove() -> None:
            self._fault_callbacks = tuple(c for c in self._fault_callbacks if c is not callback)

        return remove

    def states(self, timeout_s: float = 0.5) -> Iterator[RobotState]:
        """Iterate over the states of SIPs from now on (the newest each time; SIPs a slow
        consumer misses are skipped, see ``sip_seq``). Independent of :meth:`wait_sip`.

        Ends when the robot is closed.

        Raises:
            LinkLostError: no SIP within ``timeout_s`` real seconds, or the link is gone.
        """
        latest = self._client.latest_sip
        return self._iter_states(timeout_s, latest.seq if latest is not None else 0)

    def _iter_states(self, timeout_s: float, seq: int) -> Iterator[RobotState]:
        client = self._client
        while True:
            try:
                ev = client.wait_sip(timeout_s, after=seq)
            except NotConnectedError:
                return
            seq = ev.seq
            yield self._state_of(ev)

    # --- motors -------------------------------------------------------------------------
    def enable_motors(self, *, tries: int = 3, sips_per_try: int = 5) -> RobotState:
        """Send ENABLE 1 and confirm FLAGS bit 0 in a later SIP; returns that state.

        Each SIP while waiting is answered (ENABLE 1 with VEL 0 / RVEL 0, or PULSE), which
        keeps a lockstep emulator moving and is harmless on a robot; ENABLE 1 is resent every
        ``sips_per_try`` SIPs. The confirming SIP is also the next one :meth:`wait_sip`
        returns.

        Raises:
            EStopError: the red STOP button is pressed (FLAGS bit 5).
            MotorsDisabledError: the motors stayed off (names battery and stall state).
            LinkLostError: no SIPs.
        """
        client = self._client
        latest = client.latest_sip
        seq = latest.seq if latest is not None else 0
        vel0 = encode_command(Command.VEL, 0)
        rvel0 = encode_command(Command.RVEL, 0)
        enable = encode_command(Command.ENABLE, 1)
        pulse = encode_command(Command.PULSE)
        last: RobotState | None = None
        for attempt in range(max(1, tries)):
            # Zero set-points with it (firmware resumes old ones when motors come back);
            # RVEL last: exactly one cycle end per SIP keeps a lockstep run deterministic.
            with self._cmd_lock:
                self._note_motion(False, "enable_motors()")
                client.send_raw(vel0, enable, rvel0)
            for k in range(max(1, sips_per_try)):
                if k:
                    client.send_raw(pulse)
                ev = client.wait_sip(self._sip_wait_s(), after=seq)
                seq = ev.seq
                last = self._state_of(ev)
                if last.estop:
                    raise EStopError(
                        f"{self.url}: the e-stop (red STOP button) is pressed (FLAGS bit 5): "
                        "release it, then call enable_motors() again"
                    )
                if last.motors_enabled:
                    self._zero_sent_while_off = False
                    log.info("%s: motors enabled (attempt %d)", self.url, attempt + 1)
                    return last
        raise MotorsDisabledError(self._why_off(last, f"after {tries} ENABLE 1 commands"))

    def _sip_wait_s(self) -> float:
        """How long (real s) a wait inside a call waits for each SIP: the link timeout (at
        least 1 s). Only the link timeout says the link is gone; a shorter wait failed a
        starved process (a busy machine) whose SIPs were merely late."""
        return max(1.0, float(getattr(self._client, "link_timeout_s", 1.0)))

    def _why_off(self, st: RobotState | None, when: str) -> str:
        causes = ["the MOTORS button / motor power switch"]
        if st is not None:
            if st.stall_left or st.stall_right:
                wheels = " and ".join(
                    w for w, on in (("left", st.stall_left), ("right", st.stall_right)) if on
                )
                causes.append(f"a stalled {wheels} wheel")
            if st.estall:
                causes.append("E_STALL engaged")
            low = ""
            cfg = self._client.config
            if (
                cfg is not None
                and cfg.low_battery_decivolts
                and st.battery_v * 10 <= cfg.low_battery_decivolts
            ):
                low = " (below the robot's LowBattery alarm)"
            causes.append(f"the battery ({st.battery_v:.1f} V{low}; firmware cuts out near 11 V)")
            flags = describe_flags(st.flags)
        else:
            flags = "no SIP"
        return (
            f"{self.url}: motors stayed off {when} (FLAGS bit 0 is 0; {flags}): check "
            + ", ".join(causes)
        )

    def reset_odometry(
        self, *, sips: int = 10, tol_m: float = 0.005, settle_sips: int = 50
    ) -> RobotState:
        """SETO: make the current pose the origin, (0, 0, 0); returns the first state there.

        First waits (up to ``settle_sips`` SIPs) until the robot is at rest, so a robot still
        coasting from an earlier session does not carry that motion into the new origin.
        Then sends SETO and answers each SIP with PULSE (which also ends a lockstep
        emulator's cycle) until a SIP reports a pose within ``tol_m`` m and 2 degrees of
        zero, resending SETO every third SIP. At that SIP the client-side unwrapping starts
        afresh, so the reported pose is the robot's new one, (0, 0, 0), rather than the old
        pose plus roll-overs. That state is also the next one :meth:`wait_sip` returns.

        Raises:
            ProtocolError: no SIP near the origin after ``sips`` SIPs (SETO not honoured).
            LinkLostError, NotConnectedError: no session.
        """
        client = self._client
        latest = client.latest_sip
        seq = latest.seq if latest is not None else 0
        seto = encode_command(Command.SETO)
        pulse = encode_command(Command.PULSE)
        st = self.state
        for _ in range(max(0, settle_sips)):
            if st is not None and abs(st.v_m_s) < 1e-3 and abs(st.omega_rad_s) < 0.01:
                break
            client.send_raw(pulse)  # ends the cycle (lockstep); feeds the watchdog
            ev = client.wait_sip(self._sip_wait_s(), after=seq)
            seq = ev.seq
            st = self._state_of(ev)
        self._odo_reset_seq = None
        self._odo_reset_tol = (tol_m, math.radians(2.0))
        try:
            for k in range(max(1, sips)):
                if k % 3 == 0:
                    client.send_raw(seto, pulse)  # PULSE ends the cycle (lockstep)
                else:
                    client.send_raw(pulse)
                ev = client.wait_sip(self._sip_wait_s(), after=seq)
                seq = ev.seq
                st = self._state_of(ev)
                done = self._odo_reset_seq
                if done is not None and seq >= done:
                    log.info("%s: odometry reset (SETO) at SIP %d", self.url, seq)
                    return st
        finally:
            self._odo_reset_tol = None
        where = "no SIP" if st is None else f"({st.x_m:.3f} m, {st.y_m:.3f} m)"
        raise ProtocolError(
            f"{self.url}: the robot did not reset its odometry (SETO): the pose is still "
            f"{where} after {sips} SIPs"
        )

    def disable_motors(self) -> None:
        """VEL 0, RVEL 0, ENABLE 0. Raises LinkLostError / NotConnectedError."""
        with self._cmd_lock:
            self._note_motion(False, "disable_motors()")
            self._client.send_raw(_VEL0, _RVEL0, encode_command(Command.ENABLE, 0))

    def set_sonar(self, on: bool) -> None:
        """SONAR 1 / SONAR 0 (all arrays). Raises LinkLostError / NotConnectedError."""
        self._client.send(Command.SONAR, 1 if on else 0)

    # --- motion ---------------------------------------------------------------------------
    def set_velocity(self, v_m_s: float, omega_rad_s: float) -> tuple[float, float]:
        """Command translational ``v_m_s`` (m/s) and rotational ``omega_rad_s`` (rad/s).

        Clamped to the CONFIG limits (TransVelMax, RotVelMax) and the user limits, then
        quantised as the wire carries them (VEL whole mm/s, RVEL whole deg/s); VEL then
        RVEL go out back to back in one write. Saturations are counted in :attr:`stats`.

        Returns:
            ``(v, omega)`` actually sent, in m/s and rad/s.

        Raises:
            ValueError: a non-finite speed.
            EStopError / MotorsDisabledError: the latest SIP says the e-stop is pressed or
                the motors are off; the motion is NOT sent (one VEL 0 / RVEL 0 is sent the
                first time, so the robot does not resume it later). Zero speeds are
                always sent.
            LinkLostError, NotConnectedError: no session.
        """
        if not (math.isfinite(v_m_s) and math.isfinite(omega_rad_s)):
            raise ValueError(f"speeds must be finite, got v={v_m_s!r}, omega={omega_rad_s!r}")
        p = self.params
        vmax, wmax = self._limits()
        v = v_m_s
        w = omega_rad_s
        if abs(v) > vmax:
            self._trans_sat += 1
            v = math.copysign(vmax, v)
        if abs(w) > wmax:
            self._rot_sat += 1
            w = math.copysign(wmax, w)
        vel = p.vel_arg(v)
        if abs(vel) > vmax * 1000.0:
            vel = int(math.copysign(math.floor(vmax * 1000.0), vel))
        rvel = p.rvel_arg(w)
        wmax_deg = math.degrees(wmax)
        if abs(rvel) > wmax_deg + 1e-9:
            rvel = int(math.copysign(math.floor(wmax_deg + 1e-9), rvel))
        st = self.state
        if (vel or rvel) and st is not None and (st.estop or not st.motors_enabled):
            self._refuse_motion(st)
        # (vel and rvel are ints: encode_command's type tests skipped, the same bytes)
        packets = (_int_packet(_C_VEL, vel), _int_packet(_C_RVEL, rvel))
        with self._cmd_lock:
            self._note_motion(bool(vel or rvel), "set_velocity()")
            self._client.send_raw(*packets)
        return vel / 1000.0, math.radians(rvel)

    def _refuse_motion(self, st: RobotState) -> None:
        self._refused += 1
        if not self._zero_sent_while_off:
            self._zero_sent_while_off = True
            with self._cmd_lock:
                self._note_motion(False, "set_velocity() (refused)")
                self._client.send_raw(_VEL0, _RVEL0)
        if st.estop:
            raise EStopError(
                f"{self.url}: e-stop pressed (FLAGS bit 5): motion not sent; release the red "
                "STOP button and call enable_motors()"
            )
        raise MotorsDisabledError(
            self._why_off(st, "(motion not sent; call enable_motors() first)")
        )

    def stop(self) -> None:
        """VEL 0 then RVEL 0 (motors stay enabled). Raises LinkLostError / NotConnectedError."""
        with self._cmd_lock:
            self._note_motion(False, "stop()")
            self._client.send_raw(_VEL0, _RVEL0)

    # --- motion primitives ------------------------------------------------------------------
    def move(
        self,
        distance_m: float,
        *,
        wait: bool = True,
        timeout_s: float | None = None,
        tol_m: float = DEFAULT_TOL_M,
    ) -> Motion:
        """Drive ``distance_m`` (m, + forward) straight on with ARCOS MOVE.

        The robot runs its own trapezoidal profile at up to its TransVelMax
        (:meth:`set_max_speeds`) and its accelerations, so the robot's limits apply; the
        distance goes out in whole mm (at most 32.767 m; ARIA advises staying within 5 m).
        The rotation channel is left as it is (after a turn, the robot holds that heading).
        Done when the robot is still within ``tol_m`` of the target along the start heading.

        Args:
            wait: block until done (default); else return at once (see :class:`Motion`).
            timeout_s: SIP-clock limit; default twice the profile's time plus 5 s.

        Returns:
            The :class:`Motion`, finished if ``wait`` (its ``state`` is the final state).

        Raises:
            ValueError: a non-finite or too large distance, a bad tolerance or timeout.
            MotionTimeout, MotionCancelled, MotionError, EStopError, MotorsDisabledError:
                with ``wait``, as :meth:`Motion.wait` says.
            LinkLostError, NotConnectedError: no session.
        """
        if not math.isfinite(distance_m):
            raise ValueError(f"move: distance must be finite, got {distance_m!r}")
        mm = round(distance_m * 1000.0)
        if abs(mm) > 32767:
            raise ValueError(f"move: at most 32.767 m at a time (MOVE is int16 mm), got {mm} mm")
        _check_limits(tol_m=tol_m, timeout_s=timeout_s)
        if timeout_s is None:
            v, a = self._profile_limits("move")
            timeout_s = 2.0 * _profile_time(abs(mm) / 1000.0, v, a) + 5.0
        return self._start(
            f"move({mm / 1000.0:.3f} m)", "move", [encode_command(Command.MOVE, mm)],
            lambda st: mm / 1000.0, tol_m, timeout_s, wait,
        )  # fmt: skip

    def turn(
        self,
        angle_rad: float,
        *,
        wait: bool = True,
        timeout_s: float | None = None,
        tol_rad: float = DEFAULT_TOL_RAD,
    ) -> Motion:
        """Turn by ``angle_rad`` (rad, + CCW, at most pi either way) relative to the heading
        of the latest SIP, with ARCOS DHEAD (whole degrees).

        The robot's heading servo turns at up to its RotVelMax (:meth:`set_max_speeds`),
        the short way, and then holds the new heading. When the robot is still turning as
        this is called, the absolute target goes out as HEAD instead, so the robot and this
        judge agree on it. Done when the robot is still within ``tol_rad`` of the target.
        Arguments, result and errors as :meth:`move`.
        """
        if not math.isfinite(angle_rad):
            raise ValueError(f"turn: angle must be finite, got {angle_rad!r}")
        deg = round(math.degrees(angle_rad))
        if abs(deg) > 180:
            raise ValueError(
                f"turn: at most 180 degrees at a time (the heading servo takes the short way), "
                f"got {math.degrees(angle_rad):.1f}"
            )
        _check_limits(tol_rad=tol_rad, timeout_s=timeout_s)
        if timeout_s is None:
            w, a = self._profile_limits("turn")
            timeout_s = 2.0 * _profile_time(abs(math.radians(deg)), w, a) + 5.0
        st = self._latest_state()
        still = abs(st.omega_rad_s) < STILL_OMEGA_RAD_S
        if still:
            packets = [encode_command(Command.DHEAD, deg)]

            def target(st: RobotState) -> float:
                return wrap_angle(st.theta_rad + math.radians(deg))
        else:
            head, goal = self._head_arg(st.theta_rad + angle_rad)
            packets = [encode_command(Command.HEAD, head)]

            def target(st: RobotState) -> float:
                return goal

        return self._start(
            f"turn({math.degrees(angle_rad):.1f} deg)", "turn", packets, target, tol_rad,
            timeout_s, wait,
        )  # fmt: skip

    def set_heading(
        self,
        theta_rad: float,
        *,
        wait: bool = True,
        timeout_s: float | None = None,
        tol_rad: float = DEFAULT_TOL_RAD,
    ) -> Motion:
        """Turn to the absolute heading ``theta_rad`` (rad, odometry frame, + CCW from +x)
        with ARCOS HEAD (whole degrees), the short way, and hold it.

        HEAD takes the robot's own heading frame (its THPOS); the odometry frame of
        :class:`RobotState` is converted into it from the latest SIP, so the two may differ
        (they agree after :meth:`reset_odometry`, which resets the robot's too). Arguments,
        result and errors as :meth:`move`.
        """
        if not math.isfinite(theta_rad):
            raise ValueError(f"set_heading: heading must be finite, got {theta_rad!r}")
        _check_limits(tol_rad=tol_rad, timeout_s=timeout_s)
        st = self._latest_state()
        head, goal = self._head_arg(theta_rad)
        if timeout_s is None:
            w, a = self._profile_limits("turn")
            timeout_s = 2.0 * _profile_time(abs(wrap_angle(goal - st.theta_rad)), w, a) + 5.0
        return self._start(
            f"set_heading({math.degrees(wrap_angle(theta_rad)):.1f} deg)", "turn",
            [encode_command(Command.HEAD, head)], lambda st: goal, tol_rad, timeout_s, wait,
        )  # fmt: skip

    def set_max_speeds(
        self, v_m_s: float | None = None, omega_rad_s: float | None = None
    ) -> tuple[float, float]:
        """SETV / SETRV: the robot's TransVelMax (m/s) and RotVelMax (rad/s).

        They cap MOVE / HEAD / DHEAD profiles and VEL / RVEL on the robot; each is also
        capped by the robot's TransVelTop / RotVelTop (CONFIG) and by this Robot's user
        limits, and sent in whole mm/s and deg/s. ``None`` leaves one as it is. They apply
        to later commands, not to a motion in progress (ARCOS), and go back to the FLASH
        values when the session ends. :meth:`set_velocity` clamps to the new values.

        Returns:
            ``(max_v_m_s, max_omega_rad_s)`` now in force.

        Raises:
            ValueError: not a positive finite number.
            LinkLostError, NotConnectedError: no session.
        """
        _check_limits(v_m_s=v_m_s, omega_rad_s=omega_rad_s)
        cfg = self._client.config
        p = self.params
        packets = []
        if v_m_s is not None:
            top = _limit(cfg.trans_vel_top_mm_s if cfg else None, p.max_velocity_mm_s)
            user = self._max_v * 1000.0 if self._max_v is not None else math.inf
            mm = max(1, min(round(v_m_s * 1000.0), _floor(top), _floor(user)))
            if mm != round(v_m_s * 1000.0):
                log.info("%s: SETV %d mm/s (capped from %.0f)", self.url, mm, v_m_s * 1000.0)
            packets.append(encode_command(Command.SETV, mm))
        if omega_rad_s is not None:
            top = _limit(cfg.rot_vel_top_deg_s if cfg else None, p.max_rot_velocity_deg_s)
            user = math.degrees(self._max_w) if self._max_w is not None else math.inf
            want = round(math.degrees(omega_rad_s))
            deg = max(1, min(want, _floor(top), _floor(user + 1e-9)))
            if deg != want:
                log.info("%s: SETRV %d deg/s (capped from %d)", self.url, deg, want)
            packets.append(encode_command(Command.SETRV, deg))
        if packets:
            self._client.send_raw(*packets)
            if v_m_s is not None:
                self._setv_mm_s = mm
            if omega_rad_s is not None:
                self._setrv_deg_s = deg
            self._limits_cache = None
        return self._limits()

    def _user_caps(self) -> list[bytes]:
        """SETV / SETRV down to this Robot's user limits when the robot's own are higher:
        the robot runs MOVE / HEAD / DHEAD at its TransVelMax / RotVelMax, which knows
        nothing of ``max_v_m_s`` / ``max_omega_rad_s`` (call with ``_cmd_lock`` held)."""
        cfg = self._client.config
        out = []
        if self._max_v is not None:
            cur = self._setv_mm_s
            if cur is None:
                cur = cfg.trans_vel_max_mm_s if cfg is not None else None
            cap = max(1, math.floor(self._max_v * 1000.0 + 1e-9))
            if cur is None or cur <= 0 or cur > cap:
                out.append(encode_command(Command.SETV, cap))
                self._setv_mm_s = cap
        if self._max_w is not None:
            cur = self._setrv_deg_s
            if cur is None:
                cur = cfg.rot_vel_max_deg_s if cfg is not None else None
            cap = max(1, math.floor(math.degrees(self._max_w) + 1e-9))
            if cur is None or cur <= 0 or cur > cap:
                out.append(encode_command(Command.SETRV, cap))
                self._setrv_deg_s = cap
        if out:
            self._limits_cache = None
            log.info("%s: robot speed limits set to the user limits (SETV/SETRV)", self.url)
        return out

    def _newest_state(self) -> RobotState | None:
        newest = self._newest
        return newest[0] if newest is not None else self.state

    def _latest_state(self) -> RobotState:
        """The newest state converted: the SIP a command sent now answers (waits for one
        if there is none yet)."""
        newest = self._newest
        if newest is None:
            self._client.wait_sip(1.0)
            newest = self._newest
            if newest is None:
                raise ProtocolError(f"{self.url}: SIPs arrive but are not converted")
        return newest[0]

    def _head_arg(self, theta_odom: float) -> tuple[int, float]:
        """HEAD argument (whole degrees, robot frame) for an odometry-frame heading, and the
        odometry-frame heading it means."""
        newest = self._newest  # a (state, THPOS) pair of one SIP: the frames' offset
        if newest is not None:
            offset = wrap_angle(self.params.heading_rad(newest[1]) - newest[0].theta_rad)
        else:
            offset = 0.0
        head = round(math.degrees(wrap_angle(theta_odom + offset)))
        if head <= -180:
            head += 360
        return head, wrap_angle(math.radians(head) - offset)

    def _profile_limits(self, kind: str) -> tuple[float, float]:
        """(max speed, acceleration) of the robot's profile, SI: SETV/SETRV or CONFIG."""
        cfg = self._client.config
        p = self.params
        vmax, wmax = self._limits()
        if kind == "move":
            acc = _limit(
                cfg.trans_accel_mm_s2 if cfg else None,
                cfg.trans_decel_mm_s2 if cfg else None,
            )
            if math.isinf(acc):
                acc = p.no_config_trans_accel_mm_s2
            return vmax, acc / 1000.0
        acc = _limit(cfg.rot_accel_deg_s2 if cfg else None, cfg.rot_decel_deg_s2 if cfg else None)
        if math.isinf(acc):
            acc = p.no_config_rot_accel_deg_s2
        return wmax, math.radians(acc)

    def _start(
        self,
        name: str,
        kind: str,
        packets: list[bytes],
        target: Callable[[RobotState], float],
        tolerance: float,
        timeout_s: float,
        wait: bool,
    ) -> Motion:
        """Send a primitive's command (then PULSE: one lockstep cycle end) and track it."""
        if wait:
            _not_on_reader(name)
        st = self._latest_state()
        if st.estop or not st.motors_enabled:
            self._refuse_motion(st)
        with self._cmd_lock:
            st = self._latest_state()  # the newest, under the lock: the judge starts there
            old = self._motion
            pre: list[bytes] = []
            if old is not None and old.kind != kind:
                # the other channel: stop what the old primitive started there
                pre = [_VEL0 if old.kind == "move" else encode_command(Command.DHEAD, 0)]
            pre += self._user_caps()
            self._note_motion(False, name)  # cancels the old one; the deadman stands down
            m = Motion(self, name, kind, st, target(st), tolerance, timeout_s)
            self._motion = m
            log.info("%s: %s (timeout %.3g s)", self.url, name, timeout_s)
            try:
                self._client.send_raw(*pre, *packets, _PULSE)
            except BaseException as exc:
                self._motion = None
                m._finish(st, exc)
                raise
        if wait:
            m.wait()
        return m

    # --- taps and captures ----------------------------------------------------------------
    def add_tap(self, tap: Tap) -> Callable[[], None]:
        """Call ``tap(direction, t_s, raw, packet)`` on every packet; returns a remover."""
        return self._client.add_tap(tap)

    def record(
        self, target: str | Path | IO[str], *, settings: dict[str, object] | None = None
    ) -> CaptureWriter:
        """Start a JSON Lines capture of every packet from now on (closed by :meth:`close`)."""
        meta: dict[str, object] = {"url": self.url, "baud": self.baud}
        if self.identity is not None:
            meta["identity"] = dataclasses.asdict(self.identity)
        meta.update(settings or {})
        writer = CaptureWriter(target, settings=meta)
        self._client.add_tap(writer)
        self._captures.append(writer)
        return writer

    # --- lifecycle ----------------------------------------------------------------------------
    def close(self) -> None:
        """VEL 0, RVEL 0, (SONAR 0, VEL 0, RVEL 0), CLOSE; stop the reader; close the port.

        Idempotent. The captures are closed only once the client's close has finished: if
        an interrupt breaks into it, a second call still sends (and records) the stop and
        CLOSE.
        """
        try:
            self._client.close()
        finally:
            if self._client.close_done:
                for w in self._captures:
                    w.close()

    @property
    def closed(self) -> bool:
        """True once closed."""
        return self._client.closed

    def __enter__(self) -> Robot:
        if self._client.closed:
            raise NotConnectedError(f"{self.url}: robot is closed")
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        ident = self.identity
        who = f"{ident.name} ({ident.subclass})" if ident else "?"
        return f"<Robot {who} on {self.url} at {self.baud} baud>"


def connect(
    url: str,
    *,
    baud: int = 9600,
    timeout: float = 10.0,
    clock: Clock = time.monotonic,
    fallback_bauds: tuple[int, ...] | None = FALLBACK_BAUDS,
    switch_baud: int | None = 38400,
    link_timeout_s: float = 2.0,
    keepalive_s: float = 0.5,
    step_timeout_s: float = 0.3,
    params: RobotParams | None = None,
    max_v_m_s: float | None = None,
    max_omega_rad_s: float | None = None,
    command_timeout_s: float | None = DEFAULT_COMMAND_TIMEOUT_S,
    capture: str | Path | IO[str] | None = None,
    capture_settings: dict[str, object] | None = None,
    capture_max_bytes: int | None = DEFAULT_MAX_BYTES,
    lockstep: bool = False,
) -> Robot:
    """Open ``url``, handshake and return a :class:`Robot` (use it as a context manager).

    Args:
        url: ``/dev/ttyUSB0``, a pty path, ``socket://127.0.0.1:8101``, ``rfc2217://…``.
        baud: first line rate (bit/s); on a serial line ``fallback_bauds`` follow
            (``None`` or ``()`` = only ``baud``).
        timeout: cap on the whole handshake, real s.
        clock: stamps SIP receive times and capture lines (inject an emulator's
            ``sim_time`` in lockstep); timeouts always use real time.
        switch_baud: after CONFIG, switch to this rate with HOSTBAUD if the robot allows
            (AutoBaud 2, serial line), as ARIA does for the P3-DX (38400); reverts to the
            connect rate if the robot does not answer within 0.9 s; ``None`` = stay.
        link_timeout_s: no SIP this long = link lost (robot stopped, port closed).
        keepalive_s: PULSE after this long without sending.
        step_timeout_s: wait per handshake step.
        params: override the parameter table entry.
        max_v_m_s, max_omega_rad_s: user speed limits on top of the robot's.
        command_timeout_s: the command deadman, s (default 0.6, as RosAria): when a nonzero
            :meth:`Robot.set_velocity` is not followed by another motion command (or
            ``stop``) within this long, by the SIP clock, the robot is sent VEL 0 / RVEL 0,
            once (``stats.deadman_stops``, an INFO log line). Without it the keep-alive
            PULSE keeps the robot's own 2 s watchdog from ever firing, so a program that
            hangs or forgets leaves the robot driving. A 10 Hz loop that commands every
            SIP never trips it. ``None`` turns it off.
        capture: a path or text stream to record every packet to (JSON Lines), from the
            first SYNC0 on; closed with the robot.
        capture_max_bytes: the capture's size cap (:class:`p3dx.recording.CaptureWriter`'s
            ``max_bytes``: past it only the last records are kept; ``None`` = no cap).
        lockstep: ``url`` is a lockstep emulator (with ``clock`` its ``sim_time``): nothing
            is sent by the wall clock (no keep-alive PULSE, no stop after a pause), so a
            starved process cannot end one of its cycles early and the run's bytes do not
            depend on the machine's load. Ignored, with a warning, unless SYNC2 names the
            p3dx emulator.

    Raises:
        TransportError: the port cannot be opened (missing device at once, permission...).
        ConnectionTimeout / ConnectError / HandshakeError: no ARCOS robot, named step.
        ValueError: bad arguments.
    """
    _check_limits(
        max_v_m_s=max_v_m_s, max_omega_rad_s=max_omega_rad_s, command_timeout_s=command_timeout_s
    )
    settings = ConnectSettings(
        baud=baud,
        fallback_bauds=tuple(fallback_bauds or ()),
        step_timeout_s=step_timeout_s,
        total_timeout_s=timeout,
        switch_baud=switch_baud,
    )
    writer: CaptureWriter | None = None
    if capture is not None:
        meta: dict[str, object] = {"url": url, "baud": baud}
        meta.update(capture_settings or {})
        writer = CaptureWriter(capture, settings=meta, max_bytes=capture_max_bytes)
    deadline = time.monotonic() + timeout
    attempt = 0
    try:
        check_url(url)
    except BaseException:
        if writer is not None:
            writer.close()
        raise
    while True:
        attempt += 1
        try:
            transport = open_transport(url, baud=baud)
        except BaseException:
            if writer is not None:
                writer.close()
            raise
        client = ArcosClient(
            transport, clock=clock, link_timeout_s=link_timeout_s, keepalive_s=keepalive_s,
            lockstep=lockstep,
        )  # fmt: skip
        robot = Robot(
            client,
            params=params,
            max_v_m_s=max_v_m_s,
            max_omega_rad_s=max_omega_rad_s,
            command_timeout_s=command_timeout_s,
        )
        if writer is not None:
            client.add_tap(writer)
        try:
            client.connect(settings)
            break
        except ConnectError:
            # A TCP server that drops us before the handshake ends (MobileSim-style servers
            # take one client at a time; the previous one may not be gone yet): once more.
            retry = (
                attempt == 1
                and not transport.is_serial
                and client.link_lost is not None
                and client.identity is None
                and time.monotonic() + 0.3 < deadline
            )
            if not retry:
                if writer is not None:
                    writer.close()
                raise
            # INFO: if the retry works there is nothing to warn of; if not, its error says why
            log.info("%s closed the connection during the handshake: retrying once", url)
            time.sleep(0.2)
            settings = dataclasses.replace(
                settings, total_timeout_s=max(0.1, deadline - time.monotonic())
            )
        except BaseException:
            robot.close()
            if writer is not None:
                writer.close()
            raise
    if writer is not None:
        robot._captures.append(writer)
    return robot


__all__ = [
    "DEFAULT_COMMAND_TIMEOUT_S",
    "DEFAULT_TOL_M",
    "DEFAULT_TOL_RAD",
    "NO_ECHO_MM",
    "PLAUSIBLE_BATTERY_V",
    "PLAUSIBLE_MARGIN",
    "STILL_OMEGA_RAD_S",
    "STILL_SIPS",
    "STILL_V_M_S",
    "STOPPED_SHORT_S",
    "Motion",
    "Odometry",
    "Robot",
    "RobotState",
    "RobotStats",
    "StateCallback",
    "check_url",
    "connect",
]
