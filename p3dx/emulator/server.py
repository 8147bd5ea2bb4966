"""The robot side of ARCOS, sans-I/O: bytes in, reply bytes out, one SIP per cycle.

Layer: ``p3dx.emulator``; uses only ``p3dx.protocol``, ``p3dx.params`` and ``p3dx.errors``.
No ports, no clock: time enters only through :meth:`Emulator.advance` (emulated seconds),
so tests drive it with an explicit clock and the serve loop (``serve.py``) with a real,
scaled or lockstep one.

Behaviour follows docs/arcos-protocol.md §2.1–§2.7 and §9:

- **waiting** (stage 0): bytes until FA FB are ignored (ARIA's ``WMS2\\r``); SYNC0 is echoed.
- **handshake** (stages 1–3): SYNC1 is echoed after SYNC0; SYNC2 after SYNC1 is answered
  with the identity packet; a repeated SYNC is answered again; an out-of-order SYNC (SYNC1
  before SYNC0, SYNC2 before SYNC1, e.g. soar's CLOSE before syncing) restarts at stage 0
  with no reply. After the identity, command 1 is OPEN (bare or ``int 1``).
- **open**: commands 0/1/2 are PULSE/OPEN/CLOSE; a SIP (fields 1–23) is produced every
  :meth:`tick`, carrying only the sonar readings taken since the previous SIP (below);
  CLOSE (or a stray SYNC2) ends the session: SIPs stop, motors off, sonar
  off, working limits back to the FLASH defaults, back to waiting. The line rate a client
  sees goes back to its start rate when a session ends (CLOSE, a TCP client leaving):
  the serve layer (``serve.py``), which owns the line, resets ``host_baud_code``; this
  sans-I/O server alone leaves the code as HOSTBAUD set it, for its owner to reset
  (docs/emulator-baud.md).

Position commands: MOVE (mm, relative), HEAD (deg, absolute odometry heading), DHEAD (deg,
relative to the current heading) and DCHEAD (deg, relative to the last set-point) run the
ARCOS trapezoid of ``model.py``; ROTATE is RVEL (as ARIA and MobileSim treat it). A later
VEL/VEL2/STOP cancels a MOVE, a later RVEL/ROTATE/VEL2/STOP a heading. The SIP type is 0x33
("moving") while the wheels turn or a MOVE/HEAD is unfinished and 0x32 once it is done and
the robot is at rest, so one SIP tells a client a position command has completed; CONTROL
carries the heading set-point.

Sonar, as ARCOS fires it (Pioneer 3 manual, "Sonar"): every SonarCycle ms (FLASH 40 ms,
SONARCYCLE 2–120 ms) each enabled array fires its next disc in its polling sequence, all
arrays at once (default 1–8 for array 1 = discs 0–7, 9–16 for array 2 = discs 8–15). POLLING
re-sequences only the arrays whose sonar numbers (1–32) its string names, up to 16 each,
repeats allowed, unnamed discs silent; an empty string turns all sonar off (sequences
kept). SONAR 1/0 switches arrays on/off (bits 1–3 of the argument pick one array, 0 = all;
FLAGS bits 1–4 show them). A reading is the distance along the disc's axis to the first
wall of the room or map (``world.py``), in mm (RangeConvFactor 1); no wall within
SONAR_MAX_RANGE_MM (5000) reads 5000, ARCOS's "no echo". Each SIP carries the readings new
since the last SIP, in firing order, at most 32 (the oldest dropped); a dropped SIP loses
its readings, as a lost packet does on the real line. So at the defaults a P3-DX SIP
carries 4–6 readings, not all 16 (MobileSim's behaviour).

Motors start disabled in every session; motion commands while they are off (or while an
ESTOP brake is in progress) are dropped and counted, as MobileSim does. Watchdog: no packet
for ``watchdog_ms`` (2 s) while open ramps the robot to a stop at its deceleration; the
set-points are kept and resumed as soon as any packet arrives. Unknown commands are
ignored and counted; bad checksums and unframed bytes are counted by the deframer.
"""

from __future__ import annotations

import contextlib
import logging
import math
import random
import struct
import threading
from collections.abc import Iterator
from dataclasses import dataclass, fields, replace
from pathlib import Path
from types import MappingProxyType

from p3dx.emulator.faults import FaultPlan
from p3dx.emulator.model import Dynamics, Limits, RobotModel
from p3dx.emulator.odometry import OdometryErrors
from p3dx.emulator.world import World, world_from
from p3dx.errors import ConfigError, ProtocolError
from p3dx.params import RobotParams, params_for
from p3dx.protocol import (
    BAUD_CODES,
    HEADER,
    MAX_BODY,
    STALL_LEFT,
    STALL_RIGHT,
    Command,
    ConfigPacket,
    DecodedCommand,
    Deframer,
    EncoderPacket,
    Flags,
    Identity,
    IOPacket,
    MotorSIP,
    PacketType,
    decode_command,
    encode_config,
    encode_encoder,
    encode_identity,
    encode_io,
    encode_sip,
    vel2_split,
)

log = logging.getLogger(__name__)

# --- the emulated robot's FLASH (docs/dynamics.md §4; P3-DX stand-ins where unknown) -----
TRANS_VEL_TOP_MM_S = 1500
ROT_VEL_TOP_DEG_S = 360
TRANS_ACCEL_TOP_MM_S2 = 2000
ROT_ACCEL_TOP_DEG_S2 = 300
TRANS_VEL_MAX_MM_S = 750
ROT_VEL_MAX_DEG_S = 100
TRANS_ACCEL_MM_S2 = 300
ROT_ACCEL_DEG_S2 = 100
SONAR_MAX_RANGE_MM = 5000
SONAR_CYCLE_MS = 40  # FLASH SonarCycle: ms between firings of each array
SONAR_CYCLE_RANGE_MS = (2, 120)  # what SONARCYCLE accepts (Pioneer 3 manual)
MAX_SONAR_PER_SIP = 32  # readings kept for one SIP (MobileSim's Sim_MaxSonarReadingsPerSIP)
_DISCS_PER_ARRAY = 8
_MAX_SEQUENCE = 16  # sonar numbers per array in a POLLING sequence
TICKS_PER_MM = 128
DEFAULT_BATTERY_V = 13.0

# Commands that end a client's cycle in lockstep (DESIGN §5).
_CYCLE_END = frozenset({Command.RVEL, Command.VEL2, Command.PULSE, Command.STOP, Command.CLOSE})
# Motion commands: dropped while the motors are off, and while an ESTOP brake runs.
_MOTION = frozenset(
    {
        Command.VEL,
        Command.RVEL,
        Command.ROTATE,
        Command.VEL2,
        Command.MOVE,
        Command.HEAD,
        Command.DHEAD,
        Command.DCHEAD,
        Command.STOP,
    }
)
# Commands the emulator acts on (the rest count as unknown).
_HANDLED = frozenset(
    {
        Command.PULSE,
        Command.OPEN,
        Command.CLOSE,
        Command.ENABLE,
        Command.SETA,
        Command.SETV,
        Command.SETO,
        Command.MOVE,
        Command.ROTATE,
        Command.SETRV,
        Command.VEL,
        Command.HEAD,
        Command.DHEAD,
        Command.CONFIG,
        Command.ENCODER,
        Command.RVEL,
        Command.DCHEAD,
        Command.SETRA,
        Command.SONAR,
        Command.STOP,
        Command.DIGOUT,
        Command.VEL2,
        Command.POLLING,
        Command.IOREQUEST,
        Command.BUMPSTALL,
        Command.SONARCYCLE,
        Command.HOSTBAUD,
        Command.AUX1BAUD,
        Command.ESTOP,
        Command.ESTALL,
        Command.QSTOP,
        Command.ROTKP,
        Command.ROTKV,
        Command.ROTKI,
        Command.TRANSKP,
        Command.TRANSKV,
        Command.TRANSKI,
        Command.BATTEST,
    }
)
# PID commands (82-87) -> the CONFIG field they change (working values only).
_PID = MappingProxyType(
    {
        Command.ROTKP: "rot_kp",
        Command.ROTKV: "rot_kv",
        Command.ROTKI: "rot_ki",
        Command.TRANSKP: "trans_kp",
        Command.TRANSKV: "trans_kv",
        Command.TRANSKI: "trans_ki",
    }
)
# Known commands the emulator accepts with no effect on the motion (stored or ignored).
_NO_EFFECT = frozenset(
    {
        Command.SAY,
        Command.JOYINFO,
        Command.SOUNDTOG,
        Command.JOYDRIVE,
        Command.ADSEL,
        Command.MOVINGBLINK,
        Command.GYRO,
        Command.AUX2BAUD,
        Command.AUX3BAUD,
        Command.SETRVDIR,
    }
)


@dataclass(slots=True)
class Counters:
    """What the emulator saw and did; every fault it injects is counted here."""

    packets_in: int = 0
    bytes_in: int = 0
    bytes_skipped: int = 0
    bad_checksums: int = 0
    bad_lengths: int = 0
    commands: int = 0
    unknown_commands: int = 0
    ignored_commands: int = 0
    dropped_motion: int = 0
    malformed_args: int = 0
    sessions: int = 0
    sips: int = 0
    sips_dropped: int = 0
    sips_corrupted: int = 0
    garbage_bytes: int = 0
    packets_split: int = 0
    cycles_delayed: int = 0
    link_cuts: int = 0
    lost_while_cut: int = 0
    watchdog_trips: int = 0
    estop_presses: int = 0
    hostbaud_switches: int = 0
    hostbaud_ignored: int = 0
    tick_overruns: int = 0
    line_busy_cycles: int = 0
    tx_dropped_bytes: int = 0
    baud_mismatch_bytes: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters as a plain dict (for logs and summaries)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


Output = list[tuple[float, bytes]]
"""Timed output: ``(delay_s, chunk)`` pairs; wait ``delay_s`` real seconds, then write."""


def _flash_limits() -> Limits:
    return Limits(
        v_max_m_s=TRANS_VEL_MAX_MM_S / 1000.0,
        w_max_rad_s=math.radians(ROT_VEL_MAX_DEG_S),
        accel_m_s2=TRANS_ACCEL_MM_S2 / 1000.0,
        decel_m_s2=TRANS_ACCEL_MM_S2 / 1000.0,
        rot_accel_rad_s2=math.radians(ROT_ACCEL_DEG_S2),
        rot_decel_rad_s2=math.radians(ROT_ACCEL_DEG_S2),
        brake_m_s2=TRANS_ACCEL_TOP_MM_S2 / 1000.0,
        rot_brake_rad_s2=math.radians(ROT_ACCEL_TOP_DEG_S2),
    )


class Emulator:
    """A software Pioneer 3-DX: the ARCOS state machine, the physics model and the faults.

    Args (keyword-only):
        name: the robot name in the SYNC2 reply and CONFIG (FLASH; 1–40 Latin-1 chars).
        subclass: SYNC2/CONFIG subclass; picks the conversion factors (``p3dx-sh``: mm).
        dynamics: ``"laser"`` (default), ``"no-laser"``, ``"laut"``, ``"ideal"``, a TOML
            file path (``[dynamics] theta = [...]``) or a :class:`Dynamics`.
        pose: initial true pose (x m, y m, theta rad), axle centre, world frame.
        room: ``(width_m, height_m)`` of a rectangular room centred on the world origin for
            the sonar, or None (no walls: every reading is 5000 mm, no echo).
        world: walls for the sonar instead of ``room``: a :class:`~p3dx.emulator.world.World`
            or the path of a map file (format: ``world.py``, docs/emulator-map.md).
        odometry: imperfect odometry: None (default, perfect), ``"realistic"``, a TOML file
            (``[odometry]``) or an :class:`~p3dx.emulator.odometry.OdometryErrors`; the
            SIPs then report a dead-reckoned pose that drifts from the true one
            (:attr:`true_pose`, :attr:`true_odometry` against :attr:`odometry_pose`).
        faults: a :class:`FaultPlan` (or None for none).
        seed: seeds the fault generators (the plan's ``seed`` overrides it) and the
            odometry noise.
        sip_cycle_ms, watchdog_ms: SipCycle and Watchdog (FLASH; CONFIG reports them).
        battery_v: the battery voltage when nothing overrides it.

    Raises:
        ConfigError: a bad name, subclass, dynamics, odometry, room, map, pose or cycle;
            both a room and a map.
    """

    def __init__(
        self,
        *,
        name: str = "p3dx-emulator",
        subclass: str = "p3dx-sh",
        dynamics: str | Path | Dynamics = "laser",
        pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        room: tuple[float, float] | None = None,
        world: World | str | Path | None = None,
        odometry: str | Path | OdometryErrors | None = None,
        faults: FaultPlan | None = None,
        seed: int = 0,
        sip_cycle_ms: int = 100,
        watchdog_ms: int = 2000,
        battery_v: float = DEFAULT_BATTERY_V,
    ) -> None:
        if not isinstance(name, str) or not 0 < len(name) <= 40 or "\x00" in name:
            raise ConfigError(f"robot name must be 1-40 characters without NUL, got {name!r}")
        try:
            name.encode("latin-1")
        except UnicodeEncodeError:
            raise ConfigError(f"robot name must be Latin-1 text, got {name!r}") from None
        if not isinstance(subclass, str) or not subclass or "\x00" in subclass:
            raise ConfigError(f"bad robot subclass {subclass!r}")
        if not 20 <= sip_cycle_ms <= 255:
            raise ConfigError(f"SIP cycle must be 20-255 ms, got {sip_cycle_ms}")
        if not 100 <= watchdog_ms <= 65535:
            raise ConfigError(f"watchdog must be 100-65535 ms, got {watchdog_ms}")
        if room is not None and not (
            len(room) == 2 and all(math.isfinite(v) and v > 0 for v in room)
        ):
            raise ConfigError(f"room must be (width m, height m) > 0, got {room!r}")
        if len(pose) != 3 or not all(math.isfinite(v) for v in pose):
            raise ConfigError(
                f"pose must be three finite numbers (x m, y m, theta rad), got {pose!r}"
            )
        if not (math.isfinite(battery_v) and 0 <= battery_v <= 25.5):
            raise ConfigError(f"battery must be 0-25.5 V, got {battery_v!r}")
        self.name = name
        self.subclass = subclass
        self.params: RobotParams = params_for(subclass)
        self.faults = faults or FaultPlan()
        self.room = None if room is None else (float(room[0]), float(room[1]))
        self.world: World | None = world_from(self.room, world)
        self.sip_cycle_ms = int(sip_cycle_ms)
        self.watchdog_ms = int(watchdog_ms)
        self.default_battery_v = float(battery_v)
        seed = self.faults.seed if self.faults.seed is not None else seed
        self.model = RobotModel(
            dynamics,
            pose=(float(pose[0]), float(pose[1]), float(pose[2])),
            diff_conv_rad_s_per_mm_s=self.params.diff_conv,
            limits=_flash_limits(),
            odometry=odometry,
            seed=seed,
        )
        self.counters = Counters()
        self._rng_cycle = random.Random(f"p3dx-emulator/{seed}/cycle")
        self._rng_bytes = random.Random(f"p3dx-emulator/{seed}/bytes")
        self._rng_shape = random.Random(f"p3dx-emulator/{seed}/shape")
        self._deframer = Deframer()
        self.time_s = 0.0
        self._stage = 0  # 0 waiting, 1 after SYNC0, 2 after SYNC1, 3 after SYNC2
        self._open = False
        self._session_t0 = 0.0
        self._last_rx_s = 0.0
        self._watchdog_tripped = False
        self._cycle_end = False
        # Not reset here at CLOSE: the serve layer puts the line back to its start rate
        # when a session ends (docs/emulator-baud.md); E-stall is kept as on the robot.
        self.host_baud_code = 0
        self._estall = True
        # Runtime controls (set from any thread, under _controls_lock; applied by the serve
        # thread at its next feed, tick or advance).
        self._controls_lock = threading.Lock()
        self._manual_estop = False
        self._manual_stall = (False, False)
        self._manual_battery: float | None = None
        self._manual_cut = False
        self._estop_was = False
        self._cut_was = False
        self._snapshot()
        self._reset_session_settings()

    # ------------------------------------------------------------------ session state
    def _reset_session_settings(self) -> None:
        """FLASH defaults for all a session may change (docs/arcos-protocol.md §2.1, step 5)."""
        self.motors_enabled = False
        self.sonar_arrays: set[int] = set()
        self._encoder_stream = 0
        self._io_stream = 0
        self._battest_decivolts = 0
        self._bumpstall = 0
        self.digout = 0
        self._pid = {
            "rot_kp": 40,
            "rot_kv": 20,
            "rot_ki": 0,
            "trans_kp": 40,
            "trans_kv": 30,
            "trans_ki": 0,
        }
        self._sonar_cycle_ms = SONAR_CYCLE_MS
        n_arrays = -(-self.params.sonar_num // _DISCS_PER_ARRAY)
        self._sonar_seq: dict[int, list[int]] = {
            a: list(
                range((a - 1) * _DISCS_PER_ARRAY, min(a * _DISCS_PER_ARRAY, self.params.sonar_num))
            )
            for a in range(1, n_arrays + 1)
        }
        self._sonar_next = dict.fromkeys(self._sonar_seq, 0)
        self._sonar_due_s = self._sonar_cycle_ms / 1000.0  # s until the next firing
        self._sonar_new: list[tuple[int, int]] = []
        self._aux1_baud = 0
        self.model.reset_limits(_flash_limits())
        self.model.braking = False

    @property
    def state(self) -> str:
        """``"waiting"`` (for SYNC0), ``"handshake"`` (SYNC0 seen, not open) or ``"open"``."""
        if self._open:
            return "open"
        return "handshake" if self._stage else "waiting"

    @property
    def is_open(self) -> bool:
        """Whether a session is open (SIPs are produced)."""
        return self._open

    @property
    def rx_pending(self) -> int:
        """Bytes of an unfinished client packet held back (0: the next byte starts one)."""
        return self._deframer.pending

    @property
    def cycle_s(self) -> float:
        """The SIP cycle in emulated seconds."""
        return self.sip_cycle_ms / 1000.0

    @property
    def session_time_s(self) -> float:
        """Emulated seconds since the current session's OPEN (0 when not open)."""
        return self.time_s - self._session_t0 if self._open else 0.0

    @property
    def true_pose(self) -> tuple[float, float, float]:
        """Axle-centre pose (x m, y m, theta rad) in the world frame, floats."""
        return self._pose_snapshot

    @property
    def odometry_pose(self) -> tuple[float, float, float]:
        """The pose the SIPs report (x m, y m, theta rad, odometry frame), unrounded."""
        return self._odometry_snapshot

    @property
    def true_odometry(self) -> tuple[float, float, float]:
        """The true pose in the odometry frame: equal to :attr:`odometry_pose` with perfect
        odometry, and what to plot beside it (or take errors against) with an error model."""
        return self._true_odometry_snapshot

    @property
    def baud(self) -> int:
        """The host-link rate the robot is at now, in bits/s (HOSTBAUD during a session; back
        at the start rate after one when served, see the module docstring)."""
        return BAUD_CODES[self.host_baud_code]

    @property
    def estop_pressed(self) -> bool:
        """The red STOP button is held (runtime control or fault window)."""
        t = self.session_time_s
        return self._manual_estop or (self._open and any(w.active(t) for w in self.faults.estop))

    @property
    def link_up(self) -> bool:
        """False while the link is cut (:meth:`disconnect` or a ``disconnect`` window)."""
        t = self.session_time_s
        return not self._manual_cut and not (
            self._open and any(w.active(t) for w in self.faults.disconnect)
        )

    @property
    def watchdog_tripped(self) -> bool:
        """Whether the watchdog has stopped the robot (cleared by the next packet)."""
        return self._watchdog_tripped

    def take_cycle_end(self) -> bool:
        """True once after the client ended its cycle (RVEL, VEL2, PULSE, STOP or CLOSE)."""
        seen, self._cycle_end = self._cycle_end, False
        return seen

    # ------------------------------------------------------------------ runtime controls
    # These only set flags (safe from any thread); the effects apply at the next feed,
    # tick or advance, which the serve thread runs.
    def press_estop(self) -> None:
        """Press the red STOP button: motors disabled at once, FLAGS bit 5 set."""
        with self._controls_lock:
            self._manual_estop = True

    def release_estop(self) -> None:
        """Release the button; the motors stay disabled until ENABLE 1 (as on the robot)."""
        with self._controls_lock:
            self._manual_estop = False

    def stall(self, left: bool, right: bool) -> None:
        """Stall (True) or free (False) each wheel: it stops turning, stall bit 0/8 set."""
        with self._controls_lock:
            self._manual_stall = (bool(left), bool(right))

    def controls(self) -> tuple[bool, bool, tuple[bool, bool]]:
        """The runtime controls now: (e-stop pressed, link cut, (left, right) stalled)."""
        return (self._manual_estop, self._manual_cut, self._manual_stall)

    @contextlib.contextmanager
    def controls_as(self, controls: tuple[bool, bool, tuple[bool, bool]]) -> Iterator[None]:
        """Run the block with the runtime controls as they were (:meth:`controls`), then
        put back those set since.

        For the serve loop applying set-points late, at their arrival time: a control set
        after they arrived must not apply before them. The setters wait meanwhile.
        """
        with self._controls_lock:
            now = self.controls()
            self._manual_estop, self._manual_cut, self._manual_stall = controls
            try:
                yield
            finally:
                self._manual_estop, self._manual_cut, self._manual_stall = now

    def set_battery(self, volts: float | None) -> None:
        """Make the battery read ``volts`` (0–25.5 V); None goes back to the default.

        Raises:
            ConfigError: a voltage out of range.
        """
        if volts is not None and not (math.isfinite(volts) and 0 <= volts <= 25.5):
            raise ConfigError(f"battery must be 0-25.5 V, got {volts!r}")
        self._manual_battery = volts

    def disconnect(self) -> None:
        """Cut the link: nothing passes either way until :meth:`reconnect` (TCP: closed)."""
        with self._controls_lock:
            self._manual_cut = True

    def reconnect(self) -> None:
        """Restore a link cut by :meth:`disconnect`."""
        with self._controls_lock:
            self._manual_cut = False

    def end_session(self, reason: str) -> None:
        """End an open session as CLOSE does (the serve loop calls it when a TCP client
        leaves) and clear a manual link cut."""
        with self._controls_lock:
            self._manual_cut = False
        if self._open:
            log.info("session closed: %s", reason)
            self._close()
        self._stage = 0

    # ------------------------------------------------------------------ time
    def advance(self, dt_s: float) -> None:
        """Advance emulated time by ``dt_s`` seconds: physics, timed faults, watchdog.

        Raises:
            ValueError: a negative or non-finite ``dt_s``.
        """
        if not math.isfinite(dt_s) or dt_s < 0:
            raise ValueError(f"dt must be finite and >= 0, got {dt_s!r}")
        t = self.time_s
        end = t + dt_s
        is_open = self._open  # nothing in the loop opens or closes the session
        if not is_open and self.model.at_rest:
            t = self.time_s = end  # nothing can happen: skip ahead (an idle server for hours)
        firing = is_open and self._sonar_firing()  # no command can change it in here
        # Per 20 ms chunk (the hot path: ~6 chunks a SIP cycle), bound methods and the
        # watchdog time in locals; the same floats in the same order as attribute reads.
        apply_conditions, step = self._apply_conditions, self.model.step
        watchdog_s = self.watchdog_ms / 1000.0
        stop = end - 1e-12
        f = self.faults
        if t < stop and not (f.estop or f.disconnect or f.stall_left or f.stall_right):
            # No fault window: the conditions change only by the runtime controls, so they
            # are applied once here, not per chunk, and the chunks go to the model in one
            # call (split where the watchdog trips), the sonar firing between them.
            apply_conditions()
            if self.model._plain_vel:
                t = self._advance_chunks(t, end, firing, watchdog_s)
        while t < stop:
            apply_conditions()
            chunk = min(0.02, end - t)
            if firing:
                chunk = min(chunk, max(self._sonar_due_s, 0.0))
            if is_open and not self._watchdog_tripped:
                to_trip = self._last_rx_s + watchdog_s - t
                if to_trip <= 1e-12:
                    self._trip_watchdog()
                elif to_trip < chunk:
                    chunk = to_trip
            step(chunk)
            t = self.time_s = t + chunk
            if firing:
                due = self._sonar_due_s - chunk
                if due <= 1e-12:
                    self._fire_sonar()
                    due += self._sonar_cycle_ms / 1000.0
                self._sonar_due_s = due
        self.time_s = max(t, end)
        self._apply_conditions()
        self._snapshot()

    def _advance_chunks(self, t: float, end: float, firing: bool, watchdog_s: float) -> float:
        """:meth:`advance`'s chunk loop for a model in plain velocity mode and no fault
        window: the same chunks and floats, one model call per stretch (time s reached)."""
        stop = end - 1e-12
        tripped = not self._open or self._watchdog_tripped
        trip_at = self._last_rx_s + watchdog_s
        due = self._sonar_due_s
        cycle_s = self._sonar_cycle_ms / 1000.0
        dts: list[float] = []
        marks: list[int] = []
        while t < stop:
            chunk = min(0.02, end - t)
            if firing:
                chunk = min(chunk, max(due, 0.0))
            if not tripped:
                to_trip = trip_at - t
                if to_trip <= 1e-12:
                    # the stretch so far, then the trip (the model holds from here)
                    self.model._step_chunks(dts, marks, self._fire_sonar)
                    dts, marks = [], []
                    self._trip_watchdog()
                    tripped = True
                elif to_trip < chunk:
                    chunk = to_trip
            dts.append(chunk)
            t = t + chunk
            if firing:
                due = due - chunk
                if due <= 1e-12:
                    marks.append(len(dts) - 1)
                    due += cycle_s
        self.model._step_chunks(dts, marks, self._fire_sonar)
        self._sonar_due_s = due
        self.time_s = t
        return t

    def _snapshot(self) -> None:
        """Poses for other threads (one tuple each, replaced whole)."""
        m = self.model
        self._pose_snapshot = m.true_pose
        true_odometry = m.true_odometry()
        self._true_odometry_snapshot = true_odometry
        # perfect odometry reports exactly the true one (computed once)
        self._odometry_snapshot = true_odometry if m.odometry_errors is None else m.odometry()

    def _sonar_firing(self) -> bool:
        return any(self._sonar_seq.get(a) for a in self.sonar_arrays)

    def _fire_sonar(self) -> None:
        """One firing: each enabled array's next disc in its sequence reads its range."""
        pose = self.model.true_pose
        for a in sorted(self.sonar_arrays):
            seq = self._sonar_seq.get(a)
            if not seq:
                continue
            k = self._sonar_next[a] % len(seq)
            self._sonar_next[a] = k + 1
            disc = seq[k]
            self._sonar_new.append((disc, self.sonar_range_raw(disc, pose)))
        if len(self._sonar_new) > MAX_SONAR_PER_SIP:
            del self._sonar_new[:-MAX_SONAR_PER_SIP]

    def _trip_watchdog(self) -> None:
        self._watchdog_tripped = True
        self.model.hold = True
        self.counters.watchdog_trips += 1
        log.info("watchdog: no packet for %d ms, stopping", self.watchdog_ms)

    def _apply_conditions(self) -> None:
        """Apply e-stop, stall and link-cut state changes (runtime controls, fault windows)."""
        f = self.faults
        if self._open and (f.estop or f.disconnect or f.stall_left or f.stall_right):
            t = self.time_s - self._session_t0
            pressed = self._manual_estop or any(w.active(t) for w in f.estop)
            fl = any(w.active(t) for w in f.stall_left)
            fr = any(w.active(t) for w in f.stall_right)
            up = not self._manual_cut and not any(w.active(t) for w in f.disconnect)
        else:  # no fault window can be active (called per 20 ms of physics: kept cheap)
            pressed = self._manual_estop
            fl = fr = False
            up = not self._manual_cut
        if pressed and not self._estop_was:
            self.counters.estop_presses += 1
            self.motors_enabled = False
            self.model.emergency_stop()
            log.info("e-stop pressed")
        elif not pressed and self._estop_was:
            log.info("e-stop released (motors stay disabled until ENABLE 1)")
        self._estop_was = pressed
        self.model.stall_left = self._manual_stall[0] or fl
        self.model.stall_right = self._manual_stall[1] or fr
        if not up and not self._cut_was:
            self.counters.link_cuts += 1
            log.info("link cut")
        elif up and self._cut_was:
            log.info("link restored")
        self._cut_was = not up

    # ------------------------------------------------------------------ input
    def feed(self, data: bytes) -> bytes:
        """Take bytes from the client; return the reply bytes (echoes, identity, CONFIG…).

        Never raises on any input bytes.
        """
        return b"".join(chunk for _, chunk in self.feed_out(data))

    def feed_out(self, data: bytes) -> Output:
        """:meth:`feed` with the ``split`` fault applied: timed chunks for the serve loop."""
        replies = self.feed_packets(data)
        return self._shape(replies)

    def feed_packets(self, data: bytes) -> list[bytes]:
        """:meth:`feed`, one reply packet per list item (no shaping faults)."""
        self._apply_conditions()
        if not self.link_up:
            self.counters.lost_while_cut += len(data)
            return []
        self.counters.bytes_in += len(data)
        d = self._deframer
        packets = d.feed(data)
        c = self.counters
        c.bytes_skipped, c.bad_checksums, c.bad_lengths = (
            d.bytes_skipped,
            d.bad_checksums,
            d.bad_lengths,
        )
        out: list[bytes] = []
        for packet in packets:
            c.packets_in += 1
            try:
                cmd = decode_command(packet)
            except ProtocolError:  # cannot happen for a deframed packet; be safe
                c.malformed_args += 1
                continue
            out.extend(self._handle(cmd, packet))
        if packets:
            self._snapshot()
        return out

    def _handle(self, cmd: DecodedCommand, packet: bytes) -> list[bytes]:
        self._last_rx_s = self.time_s
        if self._watchdog_tripped:
            self._watchdog_tripped = False
            self.model.hold = False
            log.info("watchdog: packets again, resuming set-points")
        if self._open:
            return self._handle_open(cmd)
        return self._handle_sync(cmd, packet)

    def _handle_sync(self, cmd: DecodedCommand, packet: bytes) -> list[bytes]:
        n = cmd.command
        if n == 0:
            self._stage = 1
            return [packet]
        if n == 1:
            if self._stage == 3:
                self._start_session()
                return []
            if self._stage >= 1:
                self._stage = 2
                return [packet]
            return []
        if n == 2:
            if self._stage >= 2:
                self._stage = 3
                return [
                    encode_identity(Identity(self.name, self.params.robot_class, self.subclass))
                ]
            self._stage = 0
            return []
        self.counters.ignored_commands += 1
        return []

    def _start_session(self) -> None:
        self._reset_session_settings()
        self._open = True
        self._stage = 0
        self._session_t0 = self.time_s
        self._last_rx_s = self.time_s
        self._watchdog_tripped = False
        self.model.hold = False
        self.sonar_arrays = {1, 2, 3, 4}  # sonar on at OPEN, as ARIA expects
        self.counters.sessions += 1
        log.info("session opened (%s)", self.name)

    def _close(self) -> None:
        self._open = False
        self._stage = 0
        self._watchdog_tripped = False
        self._reset_session_settings()
        self.model.hold = False

    def _handle_open(self, cmd: DecodedCommand) -> list[bytes]:
        c = self.counters
        c.commands += 1
        n = _COMMAND_OF.get(cmd.command)  # Command(x), None when unknown: a dict look-up
        if n is None or (n not in _HANDLED and n not in _NO_EFFECT):
            c.unknown_commands += 1
            log.debug("command %d not emulated, ignored", cmd.command)
            return []
        if n in _CYCLE_END:
            self._cycle_end = True
        v = cmd.value
        if n in _MOTION:
            if not self.motors_enabled or self.model.braking:
                c.dropped_motion += 1
                return []
            if n != Command.STOP and v is None:
                c.malformed_args += 1
                return []
        m = self.model
        lim = m.limits
        if n == Command.PULSE:
            return []
        if n == Command.OPEN:
            return []
        if n == Command.CLOSE:
            log.info("session closed by the client")
            self._close()
            return []
        if n == Command.STOP:
            m.command_stop()
            return []
        if n == Command.ESTOP or n == Command.QSTOP:
            m.emergency_stop()
            return []
        if n == Command.CONFIG:
            return [encode_config(self.config_packet())]
        if n == Command.SETO:
            pose = cmd.seto_pose
            if pose is None:
                m.reset_odometry()
            else:
                p = self.params
                m.reset_odometry(
                    p.pos_m(pose[0] & 0xFFFF), p.pos_m(pose[1] & 0xFFFF), p.heading_rad(pose[2])
                )
            return []
        if n == Command.POLLING:
            self._polling(cmd.data)
            return []
        # Everything below needs an int argument.
        if v is None:
            if n in (Command.ENCODER, Command.IOREQUEST):
                v = 1
            elif n in _NO_EFFECT:
                return []
            else:
                c.malformed_args += 1
                return []
        if n == Command.VEL:
            m.command_velocity(v / 1000.0)
        elif n in (Command.RVEL, Command.ROTATE):
            m.command_rotation(math.radians(v))
        elif n == Command.VEL2:
            left, right = vel2_split(v)
            lmm, rmm = self.params.vel2_mm_s(left, right)
            m.command_wheels(lmm / 1000.0, rmm / 1000.0)
        elif n == Command.MOVE:
            m.command_move(v / 1000.0)
        elif n == Command.HEAD:
            m.command_heading(math.radians(v))
        elif n == Command.DHEAD:
            m.command_delta_heading(math.radians(v))
        elif n == Command.DCHEAD:
            m.command_delta_setpoint(math.radians(v))
        elif n == Command.ENABLE:
            if v and self.estop_pressed:
                c.ignored_commands += 1
                log.info("ENABLE 1 refused: e-stop pressed")
            elif v:
                self.motors_enabled = True
            else:
                self.motors_enabled = False
                m.command_stop()
        elif n == Command.SETV:
            if v:
                m.set_limits(replace(lim, v_max_m_s=min(abs(v), TRANS_VEL_TOP_MM_S) / 1000.0))
        elif n == Command.SETRV:
            if v:
                m.set_limits(replace(lim, w_max_rad_s=math.radians(min(abs(v), ROT_VEL_TOP_DEG_S))))
        elif n == Command.SETA:
            a = min(abs(v), TRANS_ACCEL_TOP_MM_S2) / 1000.0
            if v > 0:
                m.set_limits(replace(lim, accel_m_s2=a))
            elif v < 0:
                m.set_limits(replace(lim, decel_m_s2=a))
        elif n == Command.SETRA:
            a = math.radians(min(abs(v), ROT_ACCEL_TOP_DEG_S2))
            if v > 0:
                m.set_limits(replace(lim, rot_accel_rad_s2=a))
            elif v < 0:
                m.set_limits(replace(lim, rot_decel_rad_s2=a))
        elif n == Command.SONAR:
            array = (abs(v) >> 1) & 0x7
            chosen = {1, 2, 3, 4} if array == 0 else {array} if array <= 4 else set()
            if abs(v) & 1:
                self.sonar_arrays |= chosen
            else:
                self.sonar_arrays -= chosen
        elif n == Command.ENCODER:
            self._encoder_stream = max(0, v)
        elif n == Command.IOREQUEST:
            self._io_stream = max(0, v)
        elif n == Command.DIGOUT:
            word = v & 0xFFFF
            mask, value = word >> 8, word & 0xFF
            self.digout = (self.digout & ~mask & 0xFF) | (value & mask)
        elif n == Command.BUMPSTALL:
            self._bumpstall = v if 0 <= v <= 3 else self._bumpstall
        elif n == Command.ESTALL:
            self._estall = bool(v)
        elif n == Command.BATTEST:
            self._battest_decivolts = v if 0 <= v <= 255 else self._battest_decivolts
        elif n == Command.HOSTBAUD:
            self._hostbaud(v)
        elif n == Command.AUX1BAUD:
            self._aux1_baud = v if v in BAUD_CODES else self._aux1_baud
        elif n == Command.SONARCYCLE:
            lo, hi = SONAR_CYCLE_RANGE_MS
            if lo <= v <= hi:
                self._sonar_cycle_ms = v
                self._sonar_due_s = min(self._sonar_due_s, v / 1000.0)
            else:
                c.malformed_args += 1
        elif n in _PID and 0 <= v <= 0xFFFF:
            self._pid[_PID[n]] = v
        return []

    def _polling(self, data: bytes | None) -> None:
        """POLLING: re-sequence the arrays named in ``data`` (sonar numbers 1–32)."""
        if data is None:
            self.counters.malformed_args += 1
            return
        if not data:
            self.sonar_arrays = set()  # as SONAR 0; the sequences stay
            return
        seqs: dict[int, list[int]] = {}
        for number in data:
            disc = number - 1
            if not 0 <= disc < self.params.sonar_num:
                self.counters.malformed_args += 1
                continue
            seq = seqs.setdefault(disc // _DISCS_PER_ARRAY + 1, [])
            if len(seq) < _MAX_SEQUENCE:
                seq.append(disc)
        for a, seq in seqs.items():
            self._sonar_seq[a] = seq
            self._sonar_next[a] = 0

    def _hostbaud(self, code: int) -> None:
        if code not in BAUD_CODES:
            self.counters.malformed_args += 1
            return
        if self.faults.ignore_hostbaud:
            self.counters.hostbaud_ignored += 1
            log.info("HOSTBAUD %d ignored (fault)", code)
            return
        if code != self.host_baud_code:
            self.counters.hostbaud_switches += 1
            log.info("HOSTBAUD: %d -> %d baud", self.baud, BAUD_CODES[code])
        self.host_baud_code = code

    # ------------------------------------------------------------------ output
    def config_packet(self) -> ConfigPacket:
        """The CONFIG (0x20) reply with this robot's real Top and working limits."""
        lim = self.model.limits
        return ConfigPacket(
            robot_class=self.params.robot_class,
            subclass=self.subclass,
            serial_number="EMU00001",
            four_mots=0,
            rot_vel_top_deg_s=ROT_VEL_TOP_DEG_S,
            trans_vel_top_mm_s=TRANS_VEL_TOP_MM_S,
            rot_accel_top_deg_s2=ROT_ACCEL_TOP_DEG_S2,
            trans_accel_top_mm_s2=TRANS_ACCEL_TOP_MM_S2,
            pwm_max=500,
            name=self.name,
            sip_cycle_ms=self.sip_cycle_ms,
            host_baud=self.host_baud_code,
            aux1_baud=self._aux1_baud,
            has_gripper=0,
            front_sonar=1,
            rear_sonar=1,
            low_battery_decivolts=110,
            rev_count=16570,
            watchdog_ms=self.watchdog_ms,
            normal_mpacs=0,
            stall_val=400,
            stall_count_ms=100,
            joy_vel_mm_s=300,
            joy_rot_vel_deg_s=50,
            rot_vel_max_deg_s=round(math.degrees(lim.w_max_rad_s)),
            trans_vel_max_mm_s=round(lim.v_max_m_s * 1000.0),
            rot_accel_deg_s2=round(math.degrees(lim.rot_accel_rad_s2)),
            rot_decel_deg_s2=round(math.degrees(lim.rot_decel_rad_s2)),
            rot_kp=self._pid["rot_kp"],
            rot_kv=self._pid["rot_kv"],
            rot_ki=self._pid["rot_ki"],
            trans_accel_mm_s2=round(lim.accel_m_s2 * 1000.0),
            trans_decel_mm_s2=round(lim.decel_m_s2 * 1000.0),
            trans_kp=self._pid["trans_kp"],
            trans_kv=self._pid["trans_kv"],
            trans_ki=self._pid["trans_ki"],
            front_bumps=0,
            rear_bumps=0,
            has_charger=0,
            sonar_cycle_ms=self._sonar_cycle_ms,
            auto_baud=2,
            has_gyro=0,
            drift_factor=0,
            aux2_baud=0,
            aux3_baud=0,
            ticks_mm=TICKS_PER_MM,
            shutdown_voltage_decivolts=105,
            firmware_version="1.0",
            gyro_cw=0,
            gyro_ccw=0,
            kinematics_delay_ms=0,
            lat_vel_top_mm_s=0,
            lat_accel_top_mm_s2=0,
            lat_vel_max_mm_s=0,
            lat_accel_mm_s2=0,
            lat_decel_mm_s2=0,
            powerbot_charge_threshold=0,
            pdb_port=0,
            gyro_rate_limit=0,
            high_temperature_shutdown_c=-128,
            power_bits=0,
            battery_type=0,
            state_of_charge_low=0,
            state_of_charge_shutdown=0,
            bootloader_version="",
            config_flags=0,
            gyro_fw_version=0,
        )

    def battery_decivolts(self) -> int:
        """BATTERY as the SIP reports it: BATTEST, else a runtime or scripted value."""
        if self._battest_decivolts:
            return self._battest_decivolts
        volts = self._manual_battery
        if volts is None:
            volts = self.faults.battery_at(self.session_time_s)
        if volts is None:
            volts = self.default_battery_v
        return max(0, min(255, round(volts * 10.0)))

    def sonar_readings(self) -> tuple[tuple[int, int], ...]:
        """(disc, range) readings taken since the last SIP: what the next SIP carries."""
        return tuple(self._sonar_new)

    def sonar_range_raw(self, disc: int, pose: tuple[float, float, float] | None = None) -> int:
        """Disc ``disc``'s range at ``pose`` (default: the true pose) in SIP units (mm)."""
        x, y, th = self.model.true_pose if pose is None else pose
        sp = self.params.sonar_poses[disc]
        c, s = math.cos(th), math.sin(th)
        px = x + (c * sp.x_mm - s * sp.y_mm) / 1000.0
        py = y + (s * sp.x_mm + c * sp.y_mm) / 1000.0
        hit = None
        if self.world is not None:
            hit = self.world.ray_m(
                px, py, th + math.radians(sp.th_deg), SONAR_MAX_RANGE_MM / 1000.0
            )
        rng_mm = SONAR_MAX_RANGE_MM if hit is None else hit * 1000.0
        return min(0xFFFF, round(rng_mm / self.params.range_conv_mm))

    def sonar_scan(self) -> tuple[int, ...]:
        """Every disc's range now (SIP units), enabled or not: for tests and benches."""
        return tuple(self.sonar_range_raw(i) for i in range(self.params.sonar_num))

    def _sip_values(
        self,
    ) -> tuple[bool, tuple[int, ...], tuple[tuple[int, int], ...], tuple[int, ...]]:
        """The SIP's fields: (moving, fields 1-10, sonar pairs, fields 12-23), wire units.

        Shared by :meth:`sip` and :meth:`_sip_packet`, so the two cannot disagree.
        """
        m = self.model
        p = self.params
        ox, oy, oth = m.odometry()
        left, right = m.reported_wheel_speeds_m_s()
        lmm = max(-32768, min(32767, round(left * 1000.0 / p.vel_conv)))
        rmm = max(-32768, min(32767, round(right * 1000.0 / p.vel_conv)))
        th_raw = p.heading_raw(oth) & 0xFFF
        target = m.heading_setpoint
        control = th_raw if target is None else p.heading_raw(target) & 0xFFF
        flags = _MOTORS_BIT if self.motors_enabled else 0  # plain ints: once per SIP
        for a in self.sonar_arrays:
            flags |= 1 << a
        if self.estop_pressed:
            flags |= _ESTOP_BIT | (_ESTALL_BIT if self._estall else 0)
        stall = (STALL_LEFT if m.stall_left else 0) | (STALL_RIGHT if m.stall_right else 0)
        batt = self.battery_decivolts()
        rotvel = max(-32768, min(32767, round(math.degrees(m.reported_rotation_rad_s()) * 10.0)))
        head = (p.pos_raw(ox), p.pos_raw(oy), th_raw, lmm, rmm, batt, stall, control, flags, 0)
        # grip_state, anport, analog, digin, digout, battery_x10, charge_state, rotvel,
        # fault_flags, latvel, temperature, state_of_charge
        tail = (0, 0, 0, 0xFF, self.digout, batt, 0, rotvel, 0, 0, -128, 0)
        return bool(lmm or rmm or m.moving), head, self.sonar_readings(), tail

    def sip(self) -> MotorSIP:
        """The SIP for the current state: fields 1–23, 16-bit wrapped XPOS/YPOS, THPOS 0–4095."""
        moving, head, sonar, tail = self._sip_values()
        # (positional, in field order: mypy cannot count the fields of the two tuples)
        return MotorSIP(*head, sonar, moving, *tail)  # type: ignore[arg-type,call-arg]

    def _sip_packet(self) -> bytes:
        """``encode_sip(self.sip())``, the same bytes, in one struct pack per SIP (no
        dataclass, no validation: every field is clamped to its wire range above; any
        value that is not falls back to the checked path and its error)."""
        moving, head, sonar, tail = self._sip_values()
        k = len(sonar)
        st = _SIP_BODY_STRUCTS.get(k)
        if st is None:
            if k > MAX_SONAR_PER_SIP:
                return encode_sip(self.sip())
            st = _SIP_BODY_STRUCTS[k] = struct.Struct(
                "<B" + _SIP_HEAD_FORMAT + "BH" * k + _SIP_TAIL_FORMAT
            )
        try:
            body = st.pack(
                _SIP_MOVING if moving else _SIP_STOPPED,
                *head,
                k,
                *[v for pair in sonar for v in pair],
                *tail,
            )
        except struct.error:
            return encode_sip(self.sip())
        n = len(body)
        even = n & ~1  # codec.checksum, inline
        cs = ((sum(body[0:even:2]) << 8) + sum(body[1:even:2])) & 0xFFFF
        if n & 1:
            cs ^= body[n - 1]
        return b"".join((_SIP_PREFIX[n], body, bytes((cs >> 8, cs & 0xFF))))

    def encoder_packet(self) -> EncoderPacket:
        """Wheel encoder counts (TicksMM per mm of wheel travel), wrapped to int32."""

        def ticks(travel_m: float) -> int:
            t = round(travel_m * 1000.0 * TICKS_PER_MM) & 0xFFFFFFFF
            return t - (1 << 32) if t >= 1 << 31 else t

        return EncoderPacket(*(ticks(t) for t in self.model.encoder_travel_m()))

    def io_packet(self) -> IOPacket:
        """The IO packet: (DIGIN, FRONTBUMPS, REARBUMPS, IRS), (DIGOUT,), 8 analog zeros."""
        return IOPacket((0xFF, 0, 0, 0), (self.digout,), (0,) * 8)

    def tick(self) -> bytes:
        """The bytes of this SIP cycle (SIP, then ENCODER/IO packets), faults applied.

        Empty when no session is open or the link is cut. Call once per SIP cycle, after
        :meth:`advance`. Never raises.
        """
        return b"".join(chunk for _, chunk in self.tick_out())

    def tick_out(self) -> Output:
        """:meth:`tick` as timed chunks (``delay``/``split`` faults) for the serve loop."""
        self._apply_conditions()
        if not self._open:
            return []
        c = self.counters
        f = self.faults
        # Same number of draws every cycle, so one fault's rate never shifts another's.
        rnd = self._rng_cycle.random
        r_drop, r_corrupt, r_garbage, r_delay = rnd(), rnd(), rnd(), rnd()
        if not self.link_up or r_drop < f.drop:
            c.sips_dropped += 1
            self._sonar_new.clear()  # those readings went out with the lost SIP
            return []
        sip = bytearray(self._sip_packet())
        self._sonar_new.clear()
        c.sips += 1
        if r_corrupt < f.corrupt:
            pos = self._rng_bytes.randrange(3, len(sip))
            sip[pos] ^= self._rng_bytes.randrange(1, 256)
            c.sips_corrupted += 1
        packets: list[bytes] = []
        if r_garbage < f.garbage:
            n = self._rng_bytes.randrange(1, 17)
            packets.append(bytes(self._rng_bytes.choice(_GARBAGE_ALPHABET) for _ in range(n)))
            c.garbage_bytes += n
        packets.append(bytes(sip))
        if self._encoder_stream:
            packets.append(encode_encoder(self.encoder_packet()))
            if self._encoder_stream == 1:
                self._encoder_stream = 0
        if self._io_stream:
            packets.append(encode_io(self.io_packet()))
            if self._io_stream == 1:
                self._io_stream = 0
        out = self._shape(packets)
        if r_delay < f.delay and out:
            c.cycles_delayed += 1
            out[0] = (out[0][0] + f.delay_ms / 1000.0, out[0][1])
        return out

    def _shape(self, packets: list[bytes]) -> Output:
        out: Output = []
        split = self.faults.split
        for pkt in packets:
            r = self._rng_shape.random()
            if split and r < split and len(pkt) > 1:
                cut = 1 + int(self._rng_shape.random() * (len(pkt) - 1))
                out += [(0.0, pkt[:cut]), (0.002, pkt[cut:])]
                self.counters.packets_split += 1
            else:
                out.append((0.0, pkt))
        return out


_COMMAND_OF = MappingProxyType({int(c): c for c in Command})
_GARBAGE_ALPHABET = bytes(b for b in range(256) if b != 0xFA)
_MOTORS_BIT, _ESTOP_BIT, _ESTALL_BIT = (
    int(Flags.MOTORS_ENABLED),
    int(Flags.ESTOP),
    int(Flags.ESTALL),
)
_SIP_STOPPED, _SIP_MOVING = int(PacketType.SIP_STOPPED), int(PacketType.SIP_MOVING)
# encode_sip's layout (p3dx/protocol/sip.py): type, fields 1-11, (disc, range) pairs, then
# fields 12-23 (the 12 optional fields the emulator always sends); one Struct per count.
_SIP_HEAD_FORMAT = "HHhhhBHhHBB"
_SIP_TAIL_FORMAT = "BBBBBHBhHhbb"
_SIP_BODY_STRUCTS: dict[int, struct.Struct] = {}
_SIP_PREFIX = tuple(HEADER + bytes((n + 2,)) for n in range(MAX_BODY + 1))

__all__ = ["Counters", "Emulator", "Output"]
