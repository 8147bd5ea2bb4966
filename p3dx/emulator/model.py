"""Pure physics of the software Pioneer: velocity dynamics, ARCOS limits, unicycle pose.

Layer: ``p3dx.emulator`` (no I/O, no clock: time only enters through :meth:`RobotModel.step`).

The plant is the velocity-input model of docs/dynamics.md §1.1 (Martins/De La Cruz/Carelli)::

    du/dt = (θ3/θ1)·w² − (θ4/θ1)·u + u_ref/θ1
    dw/dt = −(θ5/θ2)·u·w − (θ6/θ2)·w + w_ref/θ2

with the limits of Martins' simulator block (§1.2): the derivatives are saturated at the
SETA/SETRA acceleration (while |v| grows) or deceleration (while it shrinks) before
integration, and |u|, |w| never grow past the TransVelMax/RotVelMax in force when the
current command was given. ``u_ref``/``w_ref`` are the ARCOS set-points: the last VEL/RVEL
(or the output of the MOVE/HEAD position servo), clamped to TransVelMax/RotVelMax.

Position commands (MOVE, HEAD, DHEAD, DCHEAD) follow a trapezoidal plan (``profile.py``) at
the SETV/SETRV speed and SETA/SETRA accelerations in force when they were given. The servo
asks for the plan's speed plus a position correction, ``v* + k·(p* − p)`` (k = 10 /s), and
sets the velocity set-point that reaches it through the velocity dynamics within one 5 ms
sub-step (their exact discrete inverse; ``ideal``: the set-point itself). So the wheels
follow the trapezoid as the firmware's own position loop makes them, limits and couplings
still apply, and the robot comes to rest at the target. An axis is "moving" until the plan
has ended, the error is inside the finish tolerance (0.5 mm, 0.05°) and the wheels are at
rest; the servo then holds the position (a later RVEL's coupling into u, θ3·w², is held
off) until a VEL, VEL2 or STOP (translation) or RVEL/ROTATE (rotation) cancels it.
The distance a MOVE has gone is measured along the path from the robot's own (odometry)
speed, as the firmware counts encoder ticks.

The ``ideal`` preset has no dynamics: each velocity follows its set-point exactly along the
ARCOS trapezoid (accelerating at SETA/SETRA, no lag, unity gain), which makes test
expectations exact. An e-stop brake always uses that ideal ramp at the Top deceleration.

Integration: fixed sub-steps of at most ``substep_s`` (5 ms) inside each ``step(dt)``,
classical RK4 for the dynamic presets (set-points held per sub-step), exact ramps for
``ideal``. Units are SI throughout (m, rad, s); the server converts the wire's mm and deg.
"""

from __future__ import annotations

import math
import random
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

from p3dx.emulator.odometry import DeadReckoning, OdometryErrors, load_odometry
from p3dx.emulator.profile import Trapezoid, plan_trapezoid
from p3dx.emulator.tomlfile import PresetFile, is_number
from p3dx.errors import ConfigError

# Velocities below these with a zero set-point count as stopped (snapped to exactly 0), so an
# exponentially decaying plant reports "stopped" (SIP type 0x32) in finite time.
_STOP_EPS_M_S = 1e-4
_STOP_EPS_RAD_S = 1e-4
# MOVE/HEAD finish tolerances.
_MOVE_DONE_M = 0.0005
_HEAD_DONE_RAD = math.radians(0.05)
# A position axis whose error grows past these (a stall, a held watchdog) is re-planned from
# where it is, instead of chasing a reference it has fallen far behind.
_REPLAN_M = 0.05
_REPLAN_RAD = math.radians(3.0)
# Position gain of the MOVE/HEAD servo (1/s): a position error decays as exp(-k·t).
_POS_GAIN = 10.0


@dataclass(frozen=True, slots=True)
class Dynamics:
    """A named parameter set θ1..θ6 of the velocity model; ``theta=None`` means ideal.

    Units (docs/dynamics.md §1.1): θ1, θ2 [s]; θ3 [s·m/rad²]; θ4 [–]; θ5 [s/m]; θ6 [–].
    """

    name: str
    theta: tuple[float, float, float, float, float, float] | None

    def __post_init__(self) -> None:
        if self.theta is None:
            return
        if len(self.theta) != 6 or not all(math.isfinite(t) for t in self.theta):
            raise ConfigError(f"dynamics {self.name!r}: theta must be 6 finite numbers")
        t1, t2, _, t4, _, t6 = self.theta
        if min(t1, t2, t4, t6) <= 0:
            raise ConfigError(
                f"dynamics {self.name!r}: theta1, theta2, theta4 and theta6 must be > 0"
            )

    @property
    def ideal(self) -> bool:
        """True for the no-dynamics preset."""
        return self.theta is None

    @property
    def tau_u_s(self) -> float:
        """Translational time constant θ1/θ4 in s (0 for ideal)."""
        return 0.0 if self.theta is None else self.theta[0] / self.theta[3]

    @property
    def tau_w_s(self) -> float:
        """Rotational time constant θ2/θ6 in s (0 for ideal)."""
        return 0.0 if self.theta is None else self.theta[1] / self.theta[5]

    @property
    def gain_u(self) -> float:
        """Steady-state u/u_ref = 1/θ4 when w = 0 (1 for ideal)."""
        return 1.0 if self.theta is None else 1.0 / self.theta[3]

    @property
    def gain_w(self) -> float:
        """Steady-state w/w_ref = 1/θ6 when u = 0 (1 for ideal)."""
        return 1.0 if self.theta is None else 1.0 / self.theta[5]


PRESETS: Mapping[str, Dynamics] = MappingProxyType(
    {
        # Martins' P3-DX with SICK laser (docs/dynamics.md §1.3, source A).
        "laser": Dynamics("laser", (0.2604, 0.2509, -0.000499, 0.9965, 0.00263, 1.0768)),
        "no-laser": Dynamics("no-laser", (0.5338, 0.2168, -0.0134, 0.9560, -0.0843, 1.0590)),
        "laut": Dynamics("laut", (0.2183, 0.1918, -0.0050, 0.9993, -0.0279, 1.0142)),
        "ideal": Dynamics("ideal", None),
    }
)


def load_dynamics(spec: str | Path | Dynamics) -> Dynamics:
    """A :class:`Dynamics` from a preset name, a TOML file path, or a ready object.

    The TOML file holds ``[dynamics]`` with ``theta = [θ1, …, θ6]`` and an optional ``name``
    (what ``p3dx identify`` writes). Raises :class:`~p3dx.errors.ConfigError` (one line) for
    an unknown name, an unreadable file or bad values.
    """
    if isinstance(spec, Dynamics):
        return spec
    text = str(spec)
    if text in PRESETS:
        return PRESETS[text]
    file = PresetFile.read(
        text,
        "dynamics",
        f"unknown dynamics {text!r}: use one of {', '.join(PRESETS)} or a .toml file",
    )
    theta = file.table.get("theta")
    if not (isinstance(theta, list) and len(theta) == 6 and all(is_number(t) for t in theta)):
        raise file.error("theta must be a list of 6 numbers", "theta")
    name = file.table.get("name", file.path.stem)
    if not isinstance(name, str):
        raise file.error("name must be a string", "name")
    t = tuple(float(v) for v in theta)
    try:
        return Dynamics(name, (t[0], t[1], t[2], t[3], t[4], t[5]))
    except ConfigError as exc:  # the file's line says where; the reason says which θ
        bad = (f"theta{i + 1} must be > 0, got {t[i]:g}" for i in (0, 1, 3, 5) if t[i] <= 0)
        reason = next(bad, str(exc).removeprefix(f"dynamics {name!r}: "))
        raise file.error(reason, "theta") from None


@dataclass(frozen=True, slots=True)
class Limits:
    """Working motion limits in SI (the FLASH defaults of docs/dynamics.md §4).

    ``brake_*`` is the e-stop deceleration (the Top acceleration values).
    """

    v_max_m_s: float = 0.75
    w_max_rad_s: float = math.radians(100.0)
    accel_m_s2: float = 0.3
    decel_m_s2: float = 0.3
    rot_accel_rad_s2: float = math.radians(100.0)
    rot_decel_rad_s2: float = math.radians(100.0)
    brake_m_s2: float = 2.0
    rot_brake_rad_s2: float = math.radians(300.0)


def _wrap(angle: float) -> float:
    """Angle normalised to (-pi, pi]."""
    a = math.fmod(angle + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


def _ramp(v: float, target: float, accel: float, decel: float, h: float) -> float:
    """Move ``v`` toward ``target`` for ``h`` s: ``accel`` while |v| grows, else ``decel``."""
    diff = target - v
    if diff == 0.0:
        return v
    growing = v == 0.0 or (diff > 0.0) == (v > 0.0)
    rate = accel if growing else decel
    step = rate * h
    if not growing and abs(v) < step and abs(diff) > abs(v):
        # Crossing zero: spend part of the step decelerating, the rest accelerating.
        rest = h - abs(v) / decel if decel > 0 else 0.0
        nv = math.copysign(min(abs(target), accel * rest), diff)
        return nv
    if abs(diff) <= step:
        return target
    return v + math.copysign(step, diff)


def _sat(d: float, v: float, accel: float, decel: float) -> float:
    """Saturate a derivative ``d`` of velocity ``v`` at ``accel`` (|v| growing) or ``decel``."""
    lim = accel if (v == 0.0 or (d > 0.0) == (v > 0.0)) else decel
    if d > lim:
        return lim
    if d < -lim:
        return -lim
    return d


class RobotModel:
    """The robot's motion: ARCOS set-points and limits, velocity dynamics and true pose.

    State (SI): true pose ``x_m``, ``y_m``, ``theta_rad`` (axle centre, world frame,
    theta in (-pi, pi]), velocities ``u_m_s``, ``w_rad_s``, an odometry frame reset by
    :meth:`reset_odometry`, and integrated wheel travel for the encoder counts. With an
    ``odometry`` error model (``odometry.py``; a preset name, a TOML path or an
    :class:`~p3dx.emulator.odometry.OdometryErrors`, seeded by ``seed``) the reported pose
    :meth:`odometry` is dead-reckoned from erroneous encoders and drifts from
    :meth:`true_odometry`; MOVE and HEAD then servo on the reported one, as ARCOS does.
    Raises ``ValueError`` for non-finite commands or ``dt < 0``.
    """

    def __init__(
        self,
        dynamics: str | Path | Dynamics = "laser",
        *,
        pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        diff_conv_rad_s_per_mm_s: float = 0.0056,
        limits: Limits | None = None,
        substep_s: float = 0.005,
        odometry: str | Path | OdometryErrors | None = None,
        seed: int = 0,
    ) -> None:
        if not all(math.isfinite(p) for p in pose):
            raise ValueError(f"initial pose must be finite, got {pose!r}")
        if not (0.0 < substep_s <= 0.005) or diff_conv_rad_s_per_mm_s <= 0:
            raise ValueError("substep_s must be in (0, 0.005] and diff_conv > 0")
        self.dynamics = load_dynamics(dynamics)
        self.diff_conv = diff_conv_rad_s_per_mm_s
        self.limits = limits or Limits()
        self.substep_s = substep_s
        self.x_m, self.y_m, self.theta_rad = float(pose[0]), float(pose[1]), _wrap(pose[2])
        self.u_m_s = 0.0
        self.w_rad_s = 0.0
        self.left_travel_m = 0.0
        self.right_travel_m = 0.0
        # Odometry frame: odom = odom0 + R(odom_th0 - true_th0)·(p - p0).
        self._odom0 = (0.0, 0.0, 0.0)
        self._true0 = (self.x_m, self.y_m, self.theta_rad)
        # Imperfect odometry (odometry.py): the reported pose is dead-reckoned from
        # erroneous encoder counts; None = perfect (the true pose in the odometry frame).
        self.odometry_errors = load_odometry(odometry)
        self._dr: DeadReckoning | None = None
        self._eb = 1.0  # effective / nominal track of the true motion (Borenstein's Eb)
        if self.odometry_errors is not None:
            self._dr = DeadReckoning(
                self.odometry_errors,
                2.0 / (1000.0 * self.diff_conv),
                random.Random(f"p3dx-emulator/{seed}/odometry"),
            )
            self._eb = self.odometry_errors.track_scale
        # Set-points. Translation: "vel" (v_cmd) or "move" (a plan along the path from
        # _move_start_m to _move_target_m, _move_t s into it); rotation: "vel" (w_cmd) or
        # "head" (a plan from _head_start to _head_target, odometry headings).
        self._trans_mode = "vel"
        self._v_cmd = 0.0
        self.path_m = 0.0  # signed distance driven along the path (odometry), for MOVE
        self._move_start_m = 0.0
        self._move_target_m = 0.0
        self._move_plan: Trapezoid | None = None
        self._move_t = 0.0
        self._rot_mode = "vel"
        self._w_cmd = 0.0
        self._head_start = 0.0
        self._head_target = 0.0
        self._head_plan: Trapezoid | None = None
        self._head_t = 0.0
        self._v_cap = self.limits.v_max_m_s
        self._w_cap = self.limits.w_max_rad_s
        self.hold = False  # watchdog / motors off: set-points kept, effective refs 0
        self.braking = False  # e-stop: brake at Top deceleration until both speeds are 0
        self.stall_left = False
        self.stall_right = False

    # ------------------------------------------------------------------ commands (SI)
    def _finite(self, value: float) -> float:
        if not math.isfinite(value):
            raise ValueError(f"command must be finite, got {value!r}")
        return float(value)

    def command_velocity(self, v_m_s: float) -> None:
        """VEL: translational set-point, clamped to ±TransVelMax."""
        cap = self.limits.v_max_m_s
        self._trans_mode = "vel"
        self._v_cmd = max(-cap, min(cap, self._finite(v_m_s)))
        self._v_cap = cap

    def command_rotation(self, w_rad_s: float) -> None:
        """RVEL/ROTATE: rotational set-point, clamped to ±RotVelMax."""
        cap = self.limits.w_max_rad_s
        self._rot_mode = "vel"
        self._w_cmd = max(-cap, min(cap, self._finite(w_rad_s)))
        self._w_cap = cap

    def command_move(self, distance_m: float) -> None:
        """MOVE: travel ``distance_m`` (+ forward) along the path on a trapezoid at up to
        TransVelMax, TransAccel/TransDecel, and stop there."""
        d = self._finite(distance_m)
        self._trans_mode = "move"
        self._v_cap = self.limits.v_max_m_s
        self._move_start_m = self.path_m
        self._move_target_m = self.path_m + d
        self._plan_move()

    def _plan_move(self) -> None:
        lim = self.limits
        self._move_start_m = self.path_m
        self._move_plan = plan_trapezoid(
            self._move_target_m - self.path_m,
            self.u_m_s,
            self._v_cap,
            lim.accel_m_s2,
            lim.decel_m_s2,
        )
        self._move_t = 0.0

    def command_heading(self, theta_odom_rad: float) -> None:
        """HEAD: turn to an absolute odometry heading (the short way) on a trapezoid at up
        to RotVelMax, RotAccel/RotDecel, then hold it."""
        self._rot_mode = "head"
        self._head_target = _wrap(self._finite(theta_odom_rad))
        self._w_cap = self.limits.w_max_rad_s
        self._plan_head()

    def _plan_head(self) -> None:
        lim = self.limits
        self._head_start = self.odometry()[2]
        self._head_plan = plan_trapezoid(
            _wrap(self._head_target - self._head_start),
            self.w_rad_s,
            self._w_cap,
            lim.rot_accel_rad_s2,
            lim.rot_decel_rad_s2,
        )
        self._head_t = 0.0

    def command_delta_heading(self, delta_rad: float) -> None:
        """DHEAD: turn by ``delta_rad`` (+ CCW) relative to the current heading."""
        self.command_heading(self.odometry()[2] + self._finite(delta_rad))

    def command_delta_setpoint(self, delta_rad: float) -> None:
        """DCHEAD: turn by ``delta_rad`` relative to the last heading set-point."""
        base = self._head_target if self._rot_mode == "head" else self.odometry()[2]
        self.command_heading(base + self._finite(delta_rad))

    def command_wheels(self, left_m_s: float, right_m_s: float) -> None:
        """VEL2: wheel speeds, broken into translation and rotation (then the usual limits)."""
        left, right = self._finite(left_m_s), self._finite(right_m_s)
        self.command_velocity((left + right) / 2.0)
        self.command_rotation((right - left) / 2.0 * 1000.0 * self.diff_conv)

    def command_stop(self) -> None:
        """STOP: zero set-points; slow down at the normal deceleration."""
        self.command_velocity(0.0)
        self.command_rotation(0.0)

    def emergency_stop(self) -> None:
        """ESTOP: zero set-points and brake at the Top deceleration until stopped."""
        self.command_stop()
        self.braking = not self.stopped

    def set_limits(self, limits: Limits) -> None:
        """New working limits; they apply to later commands, not to a motion in progress."""
        self.limits = limits

    def reset_limits(self, limits: Limits) -> None:
        """Limits back to ``limits`` and every set-point cleared (session end)."""
        self.limits = limits
        self.command_stop()
        self.hold = False

    def reset_odometry(self, x_m: float = 0.0, y_m: float = 0.0, theta_rad: float = 0.0) -> None:
        """SETO: the odometry pose becomes (x, y, theta) here; the true pose is unchanged."""
        self._odom0 = (self._finite(x_m), self._finite(y_m), _wrap(self._finite(theta_rad)))
        self._true0 = (self.x_m, self.y_m, self.theta_rad)
        if self._dr is not None:
            self._dr.reset(self._odom0)
        if self._rot_mode == "head":
            self._rot_mode, self._w_cmd = "vel", 0.0

    # ------------------------------------------------------------------ observation
    @property
    def true_pose(self) -> tuple[float, float, float]:
        """Axle-centre pose in the world frame: (x m, y m, theta rad in (-pi, pi])."""
        return (self.x_m, self.y_m, self.theta_rad)

    def odometry(self) -> tuple[float, float, float]:
        """The pose the robot reports: (x m, y m, theta rad) in the odometry frame.

        Dead-reckoned from the erroneous encoders when an odometry error model is set,
        else exactly :meth:`true_odometry`.
        """
        if self._dr is not None:
            return self._dr.pose
        return self.true_odometry()

    def true_odometry(self) -> tuple[float, float, float]:
        """The true pose expressed in the odometry frame (what perfect odometry reports),
        to compare with :meth:`odometry` point by point."""
        ox, oy, oth = self._odom0
        tx, ty, tth = self._true0
        rot = oth - tth
        c, s = math.cos(rot), math.sin(rot)
        dx, dy = self.x_m - tx, self.y_m - ty
        return (ox + c * dx - s * dy, oy + s * dx + c * dy, _wrap(self.theta_rad + rot))

    def wheel_speeds_m_s(self) -> tuple[float, float]:
        """True (left, right) wheel ground speeds in m/s: v ∓ w·Eb / DiffConvFactor."""
        dw = self.w_rad_s / self.diff_conv / 1000.0 * self._eb
        return (self.u_m_s - dw, self.u_m_s + dw)

    def reported_wheel_speeds_m_s(self) -> tuple[float, float]:
        """(left, right) wheel speeds as the encoders read them (per-wheel scale error)."""
        left, right = self.wheel_speeds_m_s()
        if self.odometry_errors is None:
            return left, right
        el, er = self.odometry_errors.wheel_scale
        return left * (1.0 + el), right * (1.0 + er)

    def reported_rotation_rad_s(self) -> float:
        """The turn rate the encoders imply ((R - L) over the nominal track), rad/s."""
        if self.odometry_errors is None:
            return self.w_rad_s
        left, right = self.reported_wheel_speeds_m_s()
        return (right - left) / 2.0 * 1000.0 * self.diff_conv

    def encoder_travel_m(self) -> tuple[float, float]:
        """(left, right) wheel travel the encoders have counted, m (ENCODER packets)."""
        if self._dr is None:
            return (self.left_travel_m, self.right_travel_m)
        return (self._dr.left_m, self._dr.right_m)

    @property
    def heading_setpoint(self) -> float | None:
        """The HEAD servo's target odometry heading in rad, or None in velocity mode."""
        return self._head_target if self._rot_mode == "head" else None

    @property
    def stopped(self) -> bool:
        """Both velocities exactly zero."""
        return self.u_m_s == 0.0 and self.w_rad_s == 0.0

    @property
    def move_done(self) -> bool:
        """No MOVE in progress: velocity mode, or the plan has ended and the distance is
        within the finish tolerance (the servo then only holds the position)."""
        if self._trans_mode != "move":
            return True
        plan = self._move_plan
        ended = plan is None or self._move_t >= plan.duration
        return ended and abs(self._move_target_m - self.path_m) < _MOVE_DONE_M

    @property
    def heading_done(self) -> bool:
        """No HEAD turn in progress: velocity mode, or the plan has ended and the heading is
        within the finish tolerance of its set-point (the servo then only holds it)."""
        if self._rot_mode != "head":
            return True
        plan = self._head_plan
        ended = plan is None or self._head_t >= plan.duration
        return ended and abs(_wrap(self._head_target - self.odometry()[2])) < _HEAD_DONE_RAD

    @property
    def moving(self) -> bool:
        """What SIP type 0x33 reports: wheels turning, or a MOVE/HEAD not yet finished.

        False (0x32) means the last position command is done and the robot is at rest, so a
        client can judge a MOVE/HEAD complete from one SIP.
        """
        return not (self.stopped and self.move_done and self.heading_done)

    @property
    def at_rest(self) -> bool:
        """Stopped with nothing to do (zero set-points, no MOVE/HEAD): time changes nothing."""
        if self.u_m_s != 0.0 or self.w_rad_s != 0.0 or self.braking:
            return False
        if self.hold:
            return True
        trans_idle = (self._v_cmd == 0.0) if self._trans_mode == "vel" else self.move_done
        rot_idle = (self._w_cmd == 0.0) if self._rot_mode == "vel" else self.heading_done
        return trans_idle and rot_idle

    # ------------------------------------------------------------------ integration
    def _servo_ref(
        self, v_target: float, v0: float, tau_gain: tuple[float, float], bias: float, h: float
    ) -> float:
        """The set-point that brings an axis from ``v0`` to ``v_target`` in one sub-step.

        ``tau_gain`` is (θ1, θ4) or (θ2, θ6), ``bias`` the coupling term the dynamics add
        (θ3·w², −θ5·u·w). Exact for the linear part with the set-point held over ``h``:
        v(h) = r/θ4 + (v0 − r/θ4)·E with E = exp(−θ4·h/θ1), r = u_ref + bias.
        """
        t_lag, t_gain = tau_gain
        e = math.exp(-t_gain * h / t_lag)
        return t_gain * (v_target - v0 * e) / (1.0 - e) - bias

    def _refs(self, h: float) -> tuple[float, float, bool, bool]:
        """Effective set-points (u_ref, w_ref) for the next sub-step of ``h`` s, and per
        axis whether it is being brought to rest (so a last tiny speed may snap to 0).

        Velocity mode: the VEL/RVEL set-points. Position mode: the speed the plan has at the
        end of the sub-step plus a position correction ``k·(p* − p)``, turned into the
        set-point that reaches it through the velocity dynamics (see the module doc).
        """
        th = self.dynamics.theta
        frozen = self.hold or self.braking
        u_ref, w_ref = self._v_cmd, self._w_cmd
        rest_u, rest_w = u_ref == 0.0, w_ref == 0.0
        if self._trans_mode == "move":
            if frozen:
                self._move_plan = None  # re-plan from wherever it is when released
            elif self._move_plan is None or abs(self._move_err()) > _REPLAN_M:
                self._plan_move()
            plan = self._move_plan
            if plan is not None:
                e = self._move_err()
                self._move_t += h
                if self._move_t - h >= plan.duration and abs(e) < _MOVE_DONE_M:
                    v_t = 0.0  # on target: come to rest and hold (re-engages if pushed off)
                else:
                    v_t = plan.at(self._move_t)[1] + _POS_GAIN * e
                rest_u = v_t == 0.0
                u_ref = (
                    v_t
                    if th is None
                    else self._servo_ref(
                        v_t, self.u_m_s, (th[0], th[3]), th[2] * self.w_rad_s**2, h
                    )
                )
        if self._rot_mode == "head":
            if frozen:
                self._head_plan = None
            elif self._head_plan is None or abs(self._head_err()) > _REPLAN_RAD:
                self._plan_head()
            plan = self._head_plan
            if plan is not None:
                e = self._head_err()
                self._head_t += h
                if self._head_t - h >= plan.duration and abs(e) < _HEAD_DONE_RAD:
                    w_t = 0.0
                else:
                    w_t = plan.at(self._head_t)[1] + _POS_GAIN * e
                rest_w = w_t == 0.0
                w_ref = (
                    w_t
                    if th is None
                    else self._servo_ref(
                        w_t, self.w_rad_s, (th[1], th[5]), -th[4] * self.u_m_s * self.w_rad_s, h
                    )
                )
        if frozen:
            return 0.0, 0.0, True, True
        return u_ref, w_ref, rest_u, rest_w

    def _move_err(self) -> float:
        """MOVE reference position minus the distance driven (m); 0 without a plan."""
        plan = self._move_plan
        if plan is None:
            return 0.0
        return self._move_start_m + plan.at(self._move_t)[0] - self.path_m

    def _head_err(self) -> float:
        """HEAD reference heading minus the odometry heading (rad); 0 without a plan."""
        plan = self._head_plan
        if plan is None:
            return 0.0
        return _wrap(self._head_start + plan.at(self._head_t)[0] - self.odometry()[2])

    def _derivs(
        self, u: float, w: float, th: float, u_ref: float, w_ref: float
    ) -> tuple[float, float, float, float, float]:
        t1, t2, t3, t4, t5, t6 = self.dynamics.theta  # type: ignore[misc]
        lim = self.limits
        du = _sat((t3 * w * w - t4 * u + u_ref) / t1, u, lim.accel_m_s2, lim.decel_m_s2)
        dw = _sat(
            (-t5 * u * w - t6 * w + w_ref) / t2, w, lim.rot_accel_rad_s2, lim.rot_decel_rad_s2
        )
        return du, dw, u * math.cos(th), u * math.sin(th), w

    def _substep(self, h: float) -> None:
        # The hot path of the emulator (20 sub-steps per SIP cycle): the RK4 stages and
        # the wheel speeds are written out inline with no calls or tuples, each expression
        # in the order _derivs/_sat/wheel_speeds_m_s give it, so every float is the same.
        u0, w0, th0 = self.u_m_s, self.w_rad_s, self.theta_rad
        dw0 = w0 / self.diff_conv / 1000.0 * self._eb
        left0, right0 = u0 - dw0, u0 + dw0
        if self._trans_mode == "vel" and self._rot_mode == "vel":
            if self.hold or self.braking:
                u_ref, w_ref, rest_u, rest_w = 0.0, 0.0, True, True
            else:
                u_ref, w_ref = self._v_cmd, self._w_cmd
                rest_u, rest_w = u_ref == 0.0, w_ref == 0.0
        else:
            u_ref, w_ref, rest_u, rest_w = self._refs(h)
        lim = self.limits
        theta = self.dynamics.theta
        if self.braking or theta is None:
            if self.braking:
                u1 = _ramp(u0, 0.0, lim.brake_m_s2, lim.brake_m_s2, h)
                w1 = _ramp(w0, 0.0, lim.rot_brake_rad_s2, lim.rot_brake_rad_s2, h)
            else:
                u1 = _ramp(u0, u_ref, lim.accel_m_s2, lim.decel_m_s2, h)
                w1 = _ramp(w0, w_ref, lim.rot_accel_rad_s2, lim.rot_decel_rad_s2, h)
            # Pose: exact for a linear velocity change is overkill; the trapezoid rule is
            # second order and matches the ramp.
            um, wm = (u0 + u1) / 2.0, (w0 + w1) / 2.0
            thm = th0 + wm * h / 2.0
            dx, dy, dth = um * math.cos(thm) * h, um * math.sin(thm) * h, wm * h
        else:
            t1, t2, t3, t4, t5, t6 = theta
            acc, dec = lim.accel_m_s2, lim.decel_m_s2
            racc, rdec = lim.rot_accel_rad_s2, lim.rot_decel_rad_s2
            cos, sin = math.cos, math.sin
            # stage 1 at (u0, w0, th0)
            du1 = (t3 * w0 * w0 - t4 * u0 + u_ref) / t1
            a = acc if (u0 == 0.0 or (du1 > 0.0) == (u0 > 0.0)) else dec
            du1 = a if du1 > a else -a if du1 < -a else du1
            dw1 = (-t5 * u0 * w0 - t6 * w0 + w_ref) / t2
            a = racc if (w0 == 0.0 or (dw1 > 0.0) == (w0 > 0.0)) else rdec
            dw1 = a if dw1 > a else -a if dw1 < -a else dw1
            # stage 2
            # x * (h / 2), not (x * h) / 2: the same but where x * h / 2 is subnormal,
            # and then the halving rounds twice (the velocity loop's hh = h / 2)
            hh = h / 2
            u2, w2, th2 = u0 + du1 * hh, w0 + dw1 * hh, th0 + w0 * hh
            du2 = (t3 * w2 * w2 - t4 * u2 + u_ref) / t1
            a = acc if (u2 == 0.0 or (du2 > 0.0) == (u2 > 0.0)) else dec
            du2 = a if du2 > a else -a if du2 < -a else du2
            dw2 = (-t5 * u2 * w2 - t6 * w2 + w_ref) / t2
            a = racc if (w2 == 0.0 or (dw2 > 0.0) == (w2 > 0.0)) else rdec
            dw2 = a if dw2 > a else -a if dw2 < -a else dw2
            # stage 3
            u3, w3, th3 = u0 + du2 * hh, w0 + dw2 * hh, th0 + w2 * hh
            du3 = (t3 * w3 * w3 - t4 * u3 + u_ref) / t1
            a = acc if (u3 == 0.0 or (du3 > 0.0) == (u3 > 0.0)) else dec
            du3 = a if du3 > a else -a if du3 < -a else du3
            dw3 = (-t5 * u3 * w3 - t6 * w3 + w_ref) / t2
            a = racc if (w3 == 0.0 or (dw3 > 0.0) == (w3 > 0.0)) else rdec
            dw3 = a if dw3 > a else -a if dw3 < -a else dw3
            # stage 4
            u4, w4, th4 = u0 + du3 * h, w0 + dw3 * h, th0 + w3 * h
            du4 = (t3 * w4 * w4 - t4 * u4 + u_ref) / t1
            a = acc if (u4 == 0.0 or (du4 > 0.0) == (u4 > 0.0)) else dec
            du4 = a if du4 > a else -a if du4 < -a else du4
            dw4 = (-t5 * u4 * w4 - t6 * w4 + w_ref) / t2
            a = racc if (w4 == 0.0 or (dw4 > 0.0) == (w4 > 0.0)) else rdec
            dw4 = a if dw4 > a else -a if dw4 < -a else dw4
            u1 = u0 + (du1 + 2 * du2 + 2 * du3 + du4) * h / 6.0
            w1 = w0 + (dw1 + 2 * dw2 + 2 * dw3 + dw4) * h / 6.0
            dx = (
                (u0 * cos(th0) + 2 * (u2 * cos(th2)) + 2 * (u3 * cos(th3)) + u4 * cos(th4))
                * h
                / 6.0
            )
            dy = (
                (u0 * sin(th0) + 2 * (u2 * sin(th2)) + 2 * (u3 * sin(th3)) + u4 * sin(th4))
                * h
                / 6.0
            )
            dth = (w0 + 2 * w2 + 2 * w3 + w4) * h / 6.0
            um = (u0 + u1) / 2.0
            # Velocities never grow past the cap in force when the command was given.
            if abs(u1) > self._v_cap and abs(u1) > abs(u0):
                u1 = math.copysign(max(self._v_cap, abs(u0)), u1)
            if abs(w1) > self._w_cap and abs(w1) > abs(w0):
                w1 = math.copysign(max(self._w_cap, abs(w0)), w1)
            if rest_u and abs(u1) < _STOP_EPS_M_S:
                u1 = 0.0
            if rest_w and abs(w1) < _STOP_EPS_RAD_S:
                w1 = 0.0
        if self.stall_left or self.stall_right:
            u1, w1, dx, dy, dth = self._apply_stall(u1, w1, dx, dy, dth, th0, h)
            um = u1
        self.u_m_s, self.w_rad_s = u1, w1
        self.x_m += dx
        self.y_m += dy
        a = math.fmod(th0 + dth + math.pi, 2.0 * math.pi)  # _wrap, inline
        if a <= 0.0:
            a += 2.0 * math.pi
        self.theta_rad = a - math.pi
        dw1 = w1 / self.diff_conv / 1000.0 * self._eb
        left, right = u1 - dw1, u1 + dw1
        d_left, d_right = (left0 + left) / 2.0 * h, (right0 + right) / 2.0 * h
        self.left_travel_m += d_left
        self.right_travel_m += d_right
        if self._dr is None:
            self.path_m += um * h
        else:
            self.path_m += self._dr.step(d_left, d_right, (left - left0) / h, (right - right0) / h)
        if self.braking and u1 == 0.0 and w1 == 0.0:
            self.braking = False

    def _apply_stall(
        self, u: float, w: float, dx: float, dy: float, dth: float, th0: float, h: float
    ) -> tuple[float, float, float, float, float]:
        """A stalled wheel does not turn: re-derive (u, w) and the pose step from the wheels."""
        dw = w / self.diff_conv / 1000.0 * self._eb
        left, right = u - dw, u + dw
        if self.stall_left:
            left = 0.0
        if self.stall_right:
            right = 0.0
        u = (left + right) / 2.0
        w = (right - left) / 2.0 * 1000.0 * self.diff_conv / self._eb
        thm = th0 + w * h / 2.0
        return u, w, u * math.cos(thm) * h, u * math.sin(thm) * h, w * h

    def step(self, dt: float) -> None:
        """Advance the model by ``dt`` seconds (set-points held), in sub-steps.

        Raises ``ValueError`` for a negative or non-finite ``dt``.
        """
        if not math.isfinite(dt) or dt < 0:
            raise ValueError(f"dt must be finite and >= 0, got {dt!r}")
        if dt == 0.0 or self.at_rest:
            return
        if self._plain_vel:
            self._vel_chunks((dt,))  # the common case, in one loop
            return
        n = max(1, math.ceil(dt / self.substep_s - 1e-9))
        h = dt / n
        for _ in range(n):
            self._substep(h)

    @property
    def _plain_vel(self) -> bool:
        """Velocity mode on a dynamic preset, perfect odometry, no brake, no stall: the case
        :meth:`_vel_chunks` integrates with the state in local variables."""
        return (
            self._dr is None
            and self.dynamics.theta is not None
            and self._trans_mode == "vel"
            and self._rot_mode == "vel"
            and not (self.braking or self.stall_left or self.stall_right)
        )

    def _step_chunks(
        self,
        dts: Sequence[float],
        marks: Sequence[int] = (),
        on_mark: Callable[[], None] | None = None,
    ) -> None:
        """``step(dt)`` for each ``dt`` of ``dts`` in turn, calling ``on_mark()`` after
        chunk ``i`` for each ``i`` in ``marks`` (increasing): the same floats as those calls.

        For :meth:`Emulator.advance`, whose chunks (20 ms, split at sonar firings and the
        watchdog) are finite and >= 0 by construction: one call per advance, not one per
        chunk (the per-call set-up was about half of the physics' CPU in real time).
        ``on_mark`` sees the state as ``step`` would have left it and must not change the
        model's mode (it fires the sonar).
        """
        if self._plain_vel:
            self._vel_chunks(dts, marks, on_mark)
            return
        k, mark = 0, marks[0] if marks else -1
        for i, dt in enumerate(dts):
            self.step(dt)
            if i == mark:
                on_mark()  # type: ignore[misc]
                k += 1
                mark = marks[k] if k < len(marks) else -1

    def _vel_chunks(
        self,
        dts: Sequence[float],
        marks: Sequence[int] = (),
        on_mark: Callable[[], None] | None = None,
    ) -> None:
        """:meth:`_step_chunks` when :attr:`_plain_vel`: each chunk's sub-steps of
        :meth:`_substep`, the same floats, with the state in local variables for the whole
        call instead of attributes per sub-step (and ``step``'s at-rest skip per chunk)."""
        t1, t2, t3, t4, t5, t6 = self.dynamics.theta  # type: ignore[misc]
        nt5 = -t5  # (-t5) * u: the same negation, once per call
        lim = self.limits
        acc, dec = lim.accel_m_s2, lim.decel_m_s2
        racc, rdec = lim.rot_accel_rad_s2, lim.rot_decel_rad_s2
        # |d| within both limits is never saturated whichever applies: one comparison
        # skips the choice of limit for most sub-steps (the same floats, NaN included)
        m_acc, m_racc = min(acc, dec), min(racc, rdec)
        if self.hold:
            u_ref, w_ref, rest_u, rest_w = 0.0, 0.0, True, True
        else:
            u_ref, w_ref = self._v_cmd, self._w_cmd
            rest_u, rest_w = u_ref == 0.0, w_ref == 0.0
        v_cap, w_cap = self._v_cap, self._w_cap
        dc, eb = self.diff_conv, self._eb
        cos, sin, fmod, copysign = math.cos, math.sin, math.fmod, math.copysign
        pi = math.pi
        two_pi = 2.0 * pi
        substep_s, ceil = self.substep_s, math.ceil
        u, w, th = self.u_m_s, self.w_rad_s, self.theta_rad
        x, y = self.x_m, self.y_m
        lt, rt, path = self.left_travel_m, self.right_travel_m, self.path_m
        dwh = w / dc / 1000.0 * eb
        left0, right0 = u - dwh, u + dwh
        k, mark = 0, marks[0] if marks else -1
        mu = mw = mh = mu_sign = mw_sign = math.nan  # the fixed point's key: none yet
        memo: tuple[float, ...] = ()
        left_step = right_step = 0.0
        for i, dt in enumerate(dts):
            if dt == 0.0 or (u == 0.0 and w == 0.0 and rest_u and rest_w):
                n = 0  # step's skips: no time, or at rest (time changes nothing)
            else:
                n = max(1, ceil(dt / substep_s - 1e-9))
                h = dt / n
                # x * (h / 2), as _substep has it (halving h is exact; halving x * h is not
                # where that is subnormal), and 2.0 * x == 2 * x: fewer operations
                hh = h / 2
            for _ in range(n):
                u0, w0, th0 = u, w, th
                if (
                    u0 == mu
                    and w0 == mw
                    and h == mh
                    and (u0 or copysign(1.0, u0) == mu_sign)
                    and (w0 or copysign(1.0, w0) == mw_sign)
                ):
                    # The velocity stages depend on (u0, w0, h) and the set-points only, not
                    # on the pose: a sub-step that starts where the last one did (a cruise at
                    # a constant command ends in such a fixed point of the floats) has the
                    # same stages and the same new velocities; only the pose moves on.
                    u2, w2, u3, w3, u4, w4, u_raw, u, w, left_step, right_step = memo
                    fixed = True
                else:
                    du1 = (t3 * w0 * w0 - t4 * u0 + u_ref) / t1
                    if not -m_acc <= du1 <= m_acc:
                        a = acc if (u0 == 0.0 or (du1 > 0.0) == (u0 > 0.0)) else dec
                        du1 = a if du1 > a else -a if du1 < -a else du1
                    dw1 = (nt5 * u0 * w0 - t6 * w0 + w_ref) / t2
                    if not -m_racc <= dw1 <= m_racc:
                        a = racc if (w0 == 0.0 or (dw1 > 0.0) == (w0 > 0.0)) else rdec
                        dw1 = a if dw1 > a else -a if dw1 < -a else dw1
                    u2, w2 = u0 + du1 * hh, w0 + dw1 * hh
                    du2 = (t3 * w2 * w2 - t4 * u2 + u_ref) / t1
                    if not -m_acc <= du2 <= m_acc:
                        a = acc if (u2 == 0.0 or (du2 > 0.0) == (u2 > 0.0)) else dec
                        du2 = a if du2 > a else -a if du2 < -a else du2
                    dw2 = (nt5 * u2 * w2 - t6 * w2 + w_ref) / t2
                    if not -m_racc <= dw2 <= m_racc:
                        a = racc if (w2 == 0.0 or (dw2 > 0.0) == (w2 > 0.0)) else rdec
                        dw2 = a if dw2 > a else -a if dw2 < -a else dw2
                    u3, w3 = u0 + du2 * hh, w0 + dw2 * hh
                    du3 = (t3 * w3 * w3 - t4 * u3 + u_ref) / t1
                    if not -m_acc <= du3 <= m_acc:
                        a = acc if (u3 == 0.0 or (du3 > 0.0) == (u3 > 0.0)) else dec
                        du3 = a if du3 > a else -a if du3 < -a else du3
                    dw3 = (nt5 * u3 * w3 - t6 * w3 + w_ref) / t2
                    if not -m_racc <= dw3 <= m_racc:
                        a = racc if (w3 == 0.0 or (dw3 > 0.0) == (w3 > 0.0)) else rdec
                        dw3 = a if dw3 > a else -a if dw3 < -a else dw3
                    u4, w4 = u0 + du3 * h, w0 + dw3 * h
                    du4 = (t3 * w4 * w4 - t4 * u4 + u_ref) / t1
                    if not -m_acc <= du4 <= m_acc:
                        a = acc if (u4 == 0.0 or (du4 > 0.0) == (u4 > 0.0)) else dec
                        du4 = a if du4 > a else -a if du4 < -a else du4
                    dw4 = (nt5 * u4 * w4 - t6 * w4 + w_ref) / t2
                    if not -m_racc <= dw4 <= m_racc:
                        a = racc if (w4 == 0.0 or (dw4 > 0.0) == (w4 > 0.0)) else rdec
                        dw4 = a if dw4 > a else -a if dw4 < -a else dw4
                    u = u_raw = u0 + (du1 + 2.0 * du2 + 2.0 * du3 + du4) * h / 6.0
                    w = w0 + (dw1 + 2.0 * dw2 + 2.0 * dw3 + dw4) * h / 6.0
                    if abs(u) > v_cap and abs(u) > abs(u0):
                        u = copysign(max(v_cap, abs(u0)), u)
                    if abs(w) > w_cap and abs(w) > abs(w0):
                        w = copysign(max(w_cap, abs(w0)), w)
                    if rest_u and abs(u) < _STOP_EPS_M_S:
                        u = 0.0
                    if rest_w and abs(w) < _STOP_EPS_RAD_S:
                        w = 0.0
                    dwh = w / dc / 1000.0 * eb
                    left, right = u - dwh, u + dwh
                    left_step, right_step = (left0 + left) / 2.0 * h, (right0 + right) / 2.0 * h
                    fixed = u == u0 and w == w0 and left == left0 and right == right0
                    left0, right0 = left, right
                    if fixed:
                        # a fixed point: the next sub-step from here, at this h, is the same
                        mu, mw, mh = u0, w0, h
                        mu_sign, mw_sign = copysign(1.0, u0), copysign(1.0, w0)
                        memo = (u2, w2, u3, w3, u4, w4, u_raw, u, w, left_step, right_step)
                # the pose (the stages' headings from th0, which moves on at a fixed point)
                th2, th3, th4 = th0 + w0 * hh, th0 + w2 * hh, th0 + w3 * h
                x += (
                    (u0 * cos(th0) + 2.0 * (u2 * cos(th2)) + 2.0 * (u3 * cos(th3)) + u4 * cos(th4))
                    * h
                    / 6.0
                )
                y += (
                    (u0 * sin(th0) + 2.0 * (u2 * sin(th2)) + 2.0 * (u3 * sin(th3)) + u4 * sin(th4))
                    * h
                    / 6.0
                )
                dth = (w0 + 2.0 * w2 + 2.0 * w3 + w4) * h / 6.0
                path += (u0 + u_raw) / 2.0 * h
                a = fmod(th0 + dth + pi, two_pi)
                if a <= 0.0:
                    a += two_pi
                th = a - pi
                lt += left_step
                rt += right_step
            if i == mark:
                self.u_m_s, self.w_rad_s, self.theta_rad = u, w, th
                self.x_m, self.y_m = x, y
                self.left_travel_m, self.right_travel_m, self.path_m = lt, rt, path
                on_mark()  # type: ignore[misc]
                k += 1
                mark = marks[k] if k < len(marks) else -1
        self.u_m_s, self.w_rad_s, self.theta_rad = u, w, th
        self.x_m, self.y_m = x, y
        self.left_travel_m, self.right_travel_m, self.path_m = lt, rt, path
