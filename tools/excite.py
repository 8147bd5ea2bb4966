"""``p3dx excite``: a safe identification run (steps, ramps and chirps in u and w).

Layer: tools. The run is a :class:`controller.loop.ControlLoop` whose "law" is an
excitation schedule behind a box supervisor, so it inherits the loop's safety unchanged:
every way out (end, stale SIPs, lost link, e-stop, motors off, exceptions, Ctrl-C, SIGTERM)
first commands VEL 0 / RVEL 0, then the link closes with CLOSE. It records the usual run
folder (log.csv, capture.jsonl, summary.json) for ``p3dx identify``.

The schedule (:class:`Excitation`) exercises each equation of the velocity model alone and
then both together (θ3 couples w² into u, θ5 couples u·w into w): u steps, u ramps, w
steps, w ramps, u and w chirps, combined random (u, w) steps and combined chirps. Command
amplitudes stay at 85 % of ``--v-max``/``--w-max`` (the robot's gain can exceed 1) and the
chirps' slopes at 60 % of the robot's acceleration limits (from its CONFIG packet).

The supervisor (:class:`BoxGuard`) keeps the axle centre inside a square of side ``--box``
centred on the start pose (sides along the start heading): each cycle it predicts where the
robot would stop, for the measured and the commanded speed and turn rate (reaction time
plus a lag allowance, then braking at the deceleration limit, along the arc), and when that
point leaves the square less a margin it steers back toward the centre (forward or
backward, whichever needs less turning) until the robot is near the centre again.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from collections.abc import Mapping, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controller.laws import TrackerOutput
from controller.loop import (
    ControlLoop,
    CycleRow,
    RunResult,
    SignalGuard,
    StateLike,
    Terminated,
)
from p3dx.errors import P3dxError
from tools._common import (
    EMULATOR_OPTIONS,
    EXIT_FAILURE,
    EXIT_OK,
    EXIT_SIGINT,
    EXIT_SIGTERM,
    EXIT_USAGE,
    LINK_OPTIONS,
    LinkSettings,
    Option,
    StatusLine,
    UsageError,
    add_options,
    client_clock,
    emit,
    error_line,
    loop_logs_quiet,
    resolve,
    run_dir,
    start_emulator,
    to_bool,
    to_float,
    to_int,
    to_str,
)

log = logging.getLogger(__name__)

COMMAND = "excite"
#: Share of the run per phase, in order.
PHASES: tuple[tuple[str, float], ...] = (
    ("u steps", 0.08), ("u ramps", 0.06), ("w steps", 0.08), ("w ramps", 0.06),
    ("u chirp", 0.12), ("w chirp", 0.12), ("combined steps", 0.30), ("combined chirps", 0.18),
)  # fmt: skip
AMPLITUDE = 0.85  # of the velocity limits
SLOPE = 0.6  # of the acceleration limits, for ramps and chirps
STEP_HOLD_S = 1.5
CHIRP_F0_HZ = 0.05
CHIRP_F1_U_HZ = 1.0
CHIRP_F1_W_HZ = 1.5


# ------------------------------------------------------------------------- the schedule
def _triangle(x: float) -> float:
    """A unit triangle wave of period 4 (0 at 0, 1 at 1, 0 at 2, -1 at 3)."""
    x = x % 4.0
    return x if x < 1 else (2.0 - x if x < 3 else x - 4.0)


@dataclass(frozen=True)
class Excitation:
    """The nominal excitation command at run time t (s): ``at(t) -> (u m/s, w rad/s)``.

    Args:
        duration_s: run length, split over :data:`PHASES`.
        u_amp, w_amp: command amplitudes (m/s, rad/s).
        accel_m_s2, rot_accel_rad_s2: the robot's acceleration limits; ramps and chirps stay
            at :data:`SLOPE` of them.
        seed: for the random levels and hold times.

    Raises:
        ValueError: a non-positive duration, amplitude or acceleration.
    """

    duration_s: float
    u_amp: float
    w_amp: float
    accel_m_s2: float = 0.3
    rot_accel_rad_s2: float = math.radians(100.0)
    seed: int = 0
    _steps: Mapping[str, tuple[tuple[float, float, float], ...]] = field(
        default_factory=dict, repr=False, compare=False)
    _spans: Mapping[str, tuple[float, float]] = field(
        default_factory=dict, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("duration_s", "u_amp", "w_amp", "accel_m_s2", "rot_accel_rad_s2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"excitation: {name} must be finite and > 0, got {value!r}")
        rng = np.random.default_rng(self.seed)
        spans = {}
        t = 0.0
        for name, share in PHASES:
            spans[name] = (t, t + share * self.duration_s)
            t += share * self.duration_s
        object.__setattr__(self, "_spans", spans)
        steps: dict[str, tuple[tuple[float, float, float], ...]] = {}
        for name, (t0, t1) in spans.items():
            length = t1 - t0
            if name in ("u steps", "w steps"):
                n = max(2, round(length / STEP_HOLD_S))
                mags = rng.uniform(0.3, 1.0, n)
                signs = np.where(np.arange(n) % 2 == 0, 1.0, -1.0) * rng.choice([-1.0, 1.0])
                hold = length / n
                lv = mags * signs
                steps[name] = tuple((i * hold, float(v), 0.0) for i, v in enumerate(lv))
            elif name == "combined steps":
                out = []
                t = 0.0
                while t < length:
                    uv, wv = rng.uniform(-1.0, 1.0, 2)
                    out.append((t, float(uv), float(wv)))
                    t += float(rng.uniform(0.8, 2.0))
                steps[name] = tuple(out)
        object.__setattr__(self, "_steps", steps)

    def phases(self) -> dict[str, tuple[float, float]]:
        """Phase name -> (start s, end s)."""
        return dict(self._spans)

    def phase_at(self, t: float) -> str:
        """The phase name at run time ``t`` (``"done"`` after the end)."""
        for name, (t0, t1) in self._spans.items():
            if t0 <= t < t1:
                return name
        return "done"

    def _chirp(self, tau: float, length: float, f1: float, amp: float, slope: float,
               down: bool = False) -> float:
        """A logarithmic sweep from CHIRP_F0_HZ to ``f1`` (or back) whose slope stays
        below ``slope``.

        Where the amplitude is slope-limited it shrinks as the frequency rises, which adds
        ``a'·sin φ`` to the slope; with ``r = f'/(2π f²) = ln(f1/f0)/(2π f L)`` the total is
        at most ``a·2πf·√(1 + r²)``, so the limited amplitude is divided by that factor at
        the lowest limited frequency.
        """
        f0 = CHIRP_F0_HZ
        ratio = f1 / f0
        x = (length - tau) / length if down else tau / length
        grow = math.exp(x * math.log(ratio))  # ratio ** x
        f = f0 * grow
        cycles = f0 * length * (grow - 1.0) / math.log(ratio)
        phase = 2.0 * math.pi * (-cycles if down else cycles)
        f_lim = max(f0, slope / (2.0 * math.pi * amp))
        r = math.log(ratio) / (2.0 * math.pi * f_lim * length)
        a = min(amp, slope / (2.0 * math.pi * f * math.sqrt(1.0 + r * r)))
        return a * math.sin(phase)

    def _held(self, name: str, tau: float) -> tuple[float, float]:
        levels = self._steps[name]
        value = (0.0, 0.0)
        for start, uv, wv in levels:
            if start > tau:
                break
            value = (uv, wv)
        return value

    def at(self, t: float) -> tuple[float, float]:
        """``(u m/s, w rad/s)`` at run time ``t`` s; (0, 0) before 0 and after the end."""
        name = self.phase_at(t)
        if name == "done" or t < 0:
            return 0.0, 0.0
        t0, t1 = self._spans[name]
        tau, length = t - t0, t1 - t0
        ua, wa = self.u_amp, self.w_amp
        su, sw = SLOPE * self.accel_m_s2, SLOPE * self.rot_accel_rad_s2
        if name == "u steps":
            return ua * self._held(name, tau)[0], 0.0
        if name == "w steps":
            return 0.0, wa * self._held(name, tau)[0]
        if name == "u ramps":
            return ua * _triangle(tau * min(su, ua) / ua), 0.0
        if name == "w ramps":
            return 0.0, wa * _triangle(tau * min(sw, wa) / wa)
        if name == "u chirp":
            return self._chirp(tau, length, CHIRP_F1_U_HZ, ua, su), 0.0
        if name == "w chirp":
            return 0.0, self._chirp(tau, length, CHIRP_F1_W_HZ, wa, sw)
        if name == "combined steps":
            uv, wv = self._held(name, tau)
            return ua * uv, wa * wv
        # combined chirps: u sweeps up while w sweeps down, so u·w varies on its own.
        return (self._chirp(tau, length, 0.8 * CHIRP_F1_U_HZ, ua, su),
                self._chirp(tau, length, 0.8 * CHIRP_F1_W_HZ, wa, sw, down=True))

    def describe(self) -> dict[str, object]:
        """JSON-ready parameters and phase times."""
        return {
            "duration_s": self.duration_s, "u_amp_m_s": self.u_amp, "w_amp_rad_s": self.w_amp,
            "accel_m_s2": self.accel_m_s2, "rot_accel_rad_s2": self.rot_accel_rad_s2,
            "seed": self.seed,
            "phases": {k: [round(a, 3), round(b, 3)] for k, (a, b) in self.phases().items()},
        }


# ------------------------------------------------------------------------- the supervisor
def _wrap(angle: float) -> float:
    return math.atan2(math.sin(angle), math.cos(angle))


@dataclass
class BoxGuard:
    """Keeps the axle centre inside a square around the start pose (see the module doc).

    Args:
        side_m: the square's side (m).
        decel_m_s2: the robot's translational deceleration limit (m/s²).
        return_v_m_s, return_w_rad_s: speeds used to come back (m/s, rad/s).
        period_s: the SIP period (s), the reaction time.
        lag_s: allowance for the velocity lag before braking takes hold (s).
        margin_m: the predicted stop point must stay this far inside the square (m).

    Raises:
        ValueError: a non-positive size, speed or limit.
    """

    side_m: float
    decel_m_s2: float
    return_v_m_s: float
    return_w_rad_s: float
    period_s: float = 0.1
    lag_s: float = 0.6
    margin_m: float = 0.05
    mode: str = "excite"
    returns: int = 0
    _origin: tuple[float, float, float] | None = None
    _direction: float = 1.0

    def __post_init__(self) -> None:
        for name in ("side_m", "decel_m_s2", "return_v_m_s", "return_w_rad_s", "period_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"box guard: {name} must be finite and > 0, got {value!r}")
        if self.margin_m >= self.side_m / 4:
            raise ValueError(f"box guard: margin {self.margin_m} m too large for the box")

    @property
    def half_m(self) -> float:
        """Half the side (m)."""
        return self.side_m / 2.0

    def stop_distance(self, v: float) -> float:
        """Distance (m) to stop from speed ``v`` (m/s): reaction, lag, then braking."""
        v = abs(v)
        return v * (self.period_s + self.lag_s) + v * v / (2.0 * self.decel_m_s2)

    def local(self, x: float, y: float, psi: float) -> tuple[float, float, float]:
        """A pose in the start-pose frame (the first call sets the start pose)."""
        if self._origin is None:
            self._origin = (x, y, psi)
        x0, y0, p0 = self._origin
        c, s = math.cos(p0), math.sin(p0)
        dx, dy = x - x0, y - y0
        return c * dx + s * dy, -s * dx + c * dy, _wrap(psi - p0)

    def _inside(self, x: float, y: float, slack: float) -> bool:
        lim = self.half_m - slack
        return abs(x) <= lim and abs(y) <= lim

    def would_exit(self, x: float, y: float, psi: float, speeds: Sequence[float],
                   turns: Sequence[float]) -> bool:
        """True if stopping from any of ``speeds`` along any of ``turns`` leaves the square
        less the margin (local frame, m, rad, m/s, rad/s)."""
        for v in speeds:
            d = self.stop_distance(v)
            if d <= 0:
                continue
            t_d = d / abs(v)
            for w in turns:
                px, py, pp = x, y, psi
                n = 12
                h = t_d / n
                for _ in range(n):
                    pm = pp + 0.5 * w * h
                    px += v * math.cos(pm) * h
                    py += v * math.sin(pm) * h
                    pp += w * h
                    if not self._inside(px, py, self.margin_m):
                        return True
        return not self._inside(x, y, self.margin_m)

    def command(self, state: StateLike, nominal: tuple[float, float]) -> tuple[float, float]:
        """The command to send: ``nominal`` (u m/s, w rad/s), or a way back to the centre."""
        x, y, psi = self.local(state.x_m, state.y_m, state.theta_rad)
        v, w = state.v_m_s, state.omega_rad_s
        un, wn = nominal
        risky = self.would_exit(x, y, psi, (v, un), (w, wn))
        dist = math.hypot(x, y)
        if self.mode == "excite":
            if not risky:
                return nominal
            self.mode = "return"
            self.returns += 1
            bearing = _wrap(math.atan2(-y, -x) - psi)
            self._direction = 1.0 if abs(bearing) <= math.pi / 2 else -1.0
        elif dist < 0.35 * self.half_m and not risky:
            self.mode = "excite"
            return nominal
        bearing = _wrap(math.atan2(-y, -x) - psi)
        err = bearing if self._direction > 0 else _wrap(bearing - math.pi)
        if abs(err) > math.radians(100):
            self._direction = -self._direction
            err = _wrap(err - math.pi)
        w_cmd = max(-self.return_w_rad_s, min(self.return_w_rad_s, 2.0 * err))
        speed = min(self.return_v_m_s, 0.8 * dist)
        u_cmd = 0.0 if abs(err) > 0.5 else self._direction * speed * math.cos(err) ** 2
        return u_cmd, w_cmd


# ------------------------------------------------------------------------- the loop's law
class _StatePort:
    """The robot as a ``RobotPort`` that remembers the last state (the law needs v and w)."""

    def __init__(self, robot: Any) -> None:
        self.robot = robot
        self.latest: StateLike | None = None

    def wait_sip(self, timeout_s: float, /) -> StateLike:
        state: StateLike = self.robot.wait_sip(timeout_s)
        self.latest = state
        return state

    def set_velocity(self, v_m_s: float, omega_rad_s: float, /) -> tuple[float, float]:
        sent: tuple[float, float] = self.robot.set_velocity(v_m_s, omega_rad_s)
        return sent

    def stop(self) -> None:
        self.robot.stop()


class ExciteLaw:
    """The excitation schedule behind the box guard, as the control loop's law and reference.

    One object serves as both: ``at(t)`` (the loop's reference call) records the run time and
    returns the box centre as a still reference, and ``evaluate`` returns the guarded
    command. log.csv then holds the distance from the centre as the "error".
    """

    a = 0.0

    def __init__(self, excitation: Excitation, guard: BoxGuard, port: _StatePort,
                 v_max: float, w_max: float) -> None:
        self.excitation = excitation
        self.guard = guard
        self.port = port
        self.v_max = v_max
        self.w_max = w_max
        self.default_duration = excitation.duration_s
        self._t = 0.0
        self.return_cycles = 0

    def at(self, t: float) -> tuple[float, float, float, float]:
        """The reference: the box centre (odometry frame), standing still."""
        self._t = t
        origin = self.guard._origin
        return (origin[0], origin[1], 0.0, 0.0) if origin else (0.0, 0.0, 0.0, 0.0)

    def evaluate(self, pose: tuple[float, float, float], ref: Sequence[float]) -> TrackerOutput:
        """The guarded excitation command for the latest state."""
        state = self.port.latest
        nominal = self.excitation.at(self._t)
        if state is None:
            u, w = 0.0, 0.0
        else:
            u, w = self.guard.command(state, nominal)
        if self.guard.mode == "return":
            self.return_cycles += 1
        u = max(-self.v_max, min(self.v_max, u))
        w = max(-self.w_max, min(self.w_max, w))
        # Whole mm/s and deg/s toward zero, so the wire's rounding never exceeds a limit.
        u = math.trunc(u * 1000.0) / 1000.0
        w = math.radians(math.trunc(math.degrees(w)))
        x, y = pose[0], pose[1]
        cx, cy = (ref[0], ref[1]) if self.guard._origin else (x, y)
        return TrackerOutput(u, w, cx - x, cy - y, 0.0, 0.0, 0.0, 0.0, x, y)

    def command(self, pose: tuple[float, float, float], ref: Sequence[float]
                ) -> tuple[float, float]:
        """``(u m/s, w rad/s)`` only."""
        out = self.evaluate(pose, ref)
        return out.u_ref, out.omega_ref

    def describe(self) -> dict[str, object]:
        """JSON-ready, for summary.json."""
        g = self.guard
        return {"name": "excite", "excitation": self.excitation.describe(),
                "box": {"side_m": g.side_m, "margin_m": g.margin_m, "lag_s": g.lag_s,
                        "return_v_m_s": g.return_v_m_s, "return_w_rad_s": g.return_w_rad_s}}


# ------------------------------------------------------------------------- settings
_POS = to_float(lo=0.0, lo_open=True)

EXCITE_OPTIONS: tuple[Option, ...] = (
    Option("v_max", ("--v-max",), to_float(lo=0.0, hi=1.5, lo_open=True), 0.3,
           "translational speed limit of the run, m/s (never commanded beyond)",
           metavar="M_S"),
    Option("w_max", ("--w-max",), to_float(lo=0.0, hi=6.0, lo_open=True), 0.8,
           "rotational speed limit of the run, rad/s (never commanded beyond)",
           metavar="RAD_S"),
    Option("box", ("--box",), to_float(lo=0.5, hi=100.0), 2.0,
           "side of the square around the start pose the robot stays in, m", metavar="SIDE_M"),
    Option("duration", ("--duration",), to_float(lo=10.0, hi=3600.0), 90.0,
           "run length, s", metavar="S"),
    Option("seed", ("--seed",), to_int(lo=0), 0,
           "seed of the random step levels", metavar="N"),
    Option("stale", ("--stale",), to_float(lo=0.15, hi=10.0), 0.5,
           "stop and report when no SIP arrives for this long, s", metavar="S"),
    Option("out", ("--out",), to_str, None,
           "run directory (default: runs/<YYYYmmdd-HHMMSS>-excite/)", metavar="DIR"),
    Option("record", ("--record",), to_bool, True,
           "write capture.jsonl (identify needs it)", switch=True),
)  # fmt: skip

ALL_OPTIONS: tuple[Option, ...] = (*LINK_OPTIONS, *EMULATOR_OPTIONS, *EXCITE_OPTIONS)


@dataclass(frozen=True)
class ExciteSettings:
    """One excitation run (SI units)."""

    link: LinkSettings = field(default_factory=LinkSettings)
    v_max: float = 0.3
    w_max: float = 0.8
    box_m: float = 2.0
    duration_s: float = 90.0
    seed: int = 0
    stale_s: float = 0.5
    out: Path | None = None
    runs_base: Path = Path("runs")
    record: bool = True

    def describe(self) -> dict[str, object]:
        """JSON-ready, for summary.json and the capture header."""
        return {"command": "p3dx excite", "link": self.link.describe(),
                "v_max_m_s": self.v_max, "w_max_rad_s": self.w_max, "box_m": self.box_m,
                "duration_s": self.duration_s, "seed": self.seed, "stale_s": self.stale_s,
                "record": self.record}


def settings_from_args(
    args: argparse.Namespace, *, environ: Mapping[str, str] | None = None
) -> ExciteSettings:
    """CLI > environment > TOML > defaults. Raises UsageError for bad values."""
    v = resolve(args, COMMAND, ALL_OPTIONS, environ=environ)
    return ExciteSettings(
        link=LinkSettings.from_values(v), v_max=v["v_max"], w_max=v["w_max"], box_m=v["box"],
        duration_s=v["duration"], seed=v["seed"], stale_s=v["stale"],
        out=Path(v["out"]) if v["out"] else None, record=v["record"])


@dataclass(frozen=True)
class ExciteResult:
    """Exit code, one-line message, run directory, summary.json content, loop result."""

    exit_code: int
    message: str
    out_dir: Path | None
    summary: Mapping[str, Any] | None = None
    loop: RunResult | None = None


def _robot_limits(robot: Any) -> tuple[float, float, float]:
    """(decel m/s², accel m/s², rot accel rad/s²) from CONFIG, else the FLASH defaults."""
    cfg = getattr(robot, "config", None)

    def pick(name: str, default: float) -> float:
        value = getattr(cfg, name, None) if cfg is not None else None
        return float(value) if isinstance(value, int | float) and value > 0 else default

    decel = pick("trans_decel_mm_s2", 300.0) / 1000.0
    accel = pick("trans_accel_mm_s2", 300.0) / 1000.0
    racc = math.radians(min(pick("rot_accel_deg_s2", 100.0), pick("rot_decel_deg_s2", 100.0)))
    return decel, accel, racc


def plan(settings: ExciteSettings, *, decel: float, accel: float, rot_accel: float,
         port: _StatePort) -> ExciteLaw:
    """The schedule, guard and law for these settings and robot limits.

    The translational amplitude is lowered when the box is small, so that stopping from it
    takes at most 40 % of half the side.
    """
    half = settings.box_m / 2.0
    guard = BoxGuard(settings.box_m, decel, return_v_m_s=0.6 * AMPLITUDE * settings.v_max,
                     return_w_rad_s=0.6 * AMPLITUDE * settings.w_max,
                     margin_m=min(0.05, settings.box_m / 10))
    u_amp = AMPLITUDE * settings.v_max
    while u_amp > 0.02 and guard.stop_distance(u_amp) > 0.4 * half:
        u_amp *= 0.9
    exc = Excitation(settings.duration_s, u_amp, AMPLITUDE * settings.w_max, accel, rot_accel,
                     settings.seed)
    return ExciteLaw(exc, guard, port, settings.v_max, settings.w_max)


def _box_report(rows: Sequence[CycleRow], law: ExciteLaw) -> dict[str, object]:
    if not rows:
        return {}
    arr = np.array([(r.x_m, r.y_m, r.u_cmd_m_s, r.w_cmd_rad_s, r.u_meas_m_s, r.w_meas_rad_s)
                    for r in rows])
    origin = law.guard._origin or (float(arr[0, 0]), float(arr[0, 1]), 0.0)
    c, s = math.cos(origin[2]), math.sin(origin[2])
    dx, dy = arr[:, 0] - origin[0], arr[:, 1] - origin[1]
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    return {
        "max_abs_local_x_m": float(np.max(np.abs(lx))),
        "max_abs_local_y_m": float(np.max(np.abs(ly))),
        "peak_u_cmd_m_s": float(np.max(np.abs(arr[:, 2]))),
        "peak_w_cmd_rad_s": float(np.max(np.abs(arr[:, 3]))),
        "peak_u_meas_m_s": float(np.max(np.abs(arr[:, 4]))),
        "peak_w_meas_rad_s": float(np.max(np.abs(arr[:, 5]))),
        "returns_to_centre": law.guard.returns,
        "return_share": law.return_cycles / max(len(rows), 1),
    }


def run_excite(settings: ExciteSettings, *, status: StatusLine | None = None) -> ExciteResult:
    """One excitation run: connect (or start the built-in emulator), drive, write the files.

    Returns an :class:`ExciteResult`; robot and link failures are reported in it.

    Raises:
        UsageError: the run directory already holds a log.csv or cannot be made.
    """
    from controller.runlog import RunLog

    s = settings
    out = s.out or run_dir(s.runs_base, "excite")
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a directory")
    try:
        runlog = RunLog(out)
    except FileExistsError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"cannot create the run directory {out}: {exc.strerror or exc}") from None
    with SignalGuard() as guard:
        return _excite(s, out, runlog, guard, status)


def _excite(
    s: ExciteSettings, out: Path, runlog: Any, guard: SignalGuard, status: StatusLine | None
) -> ExciteResult:
    described = s.describe()
    loop_result: RunResult | None = None
    law: ExciteLaw | None = None
    code, message = EXIT_FAILURE, ""
    extra: dict[str, object] = {"files": {"log": "log.csv", "summary": "summary.json"}}
    handle: Any = None
    robot: Any = None
    t_wall = time.monotonic()

    def cycle(row: CycleRow) -> None:
        runlog.write(row)
        if status is not None:
            mode = law.guard.mode if law is not None else ""
            status.update(f"t {row.t_s:6.1f} s  pose ({row.x_m:+6.3f}, {row.y_m:+6.3f} m)  "
                          f"u {row.u_cmd_m_s:+5.3f} m/s  w {row.w_cmd_rad_s:+5.3f} rad/s  "
                          f"{mode}  battery {row.battery_v:4.1f} V")

    with ExitStack() as stack:
        stack.callback(runlog.close)
        try:
            link = s.link
            url = link.port
            if link.builtin:
                handle = stack.enter_context(start_emulator(link))
                url = handle.url
            if url is None:
                raise UsageError("no port to connect to")
            import p3dx

            capture = out / "capture.jsonl" if s.record else None
            robot = p3dx.connect(url, baud=link.baud, switch_baud=link.switch_baud,
                                 clock=client_clock(link, handle), capture=capture,
                                 capture_settings={"p3dx_excite": described},
                                 max_v_m_s=s.v_max, max_omega_rad_s=s.w_max)
            stack.enter_context(robot)
            if capture is not None:
                extra["files"] = {"log": "log.csv", "summary": "summary.json",
                                  "capture": "capture.jsonl"}
            decel, accel, racc = _robot_limits(robot)
            port = _StatePort(robot)
            law = plan(s, decel=decel, accel=accel, rot_accel=racc, port=port)
            robot.enable_motors()
            loop = ControlLoop(port, law, law, duration_s=s.duration_s, stale_s=s.stale_s,
                               on_cycle=cycle, signals=guard)
            described["loop"] = loop.settings()
            loop_result = loop.run()
            code, message = loop_result.exit_code, loop_result.detail
        except KeyboardInterrupt:
            guard.hold()
            code, message = EXIT_SIGINT, "interrupted (Ctrl-C) before the run started"
        except Terminated:
            guard.hold()
            code, message = EXIT_SIGTERM, "terminated (SIGTERM) before the run started"
        except P3dxError as exc:
            guard.hold()
            code, message = EXIT_FAILURE, " ".join(str(exc).split())
        except OSError as exc:
            guard.hold()
            code, message = EXIT_FAILURE, f"{type(exc).__name__}: {exc}"
        finally:
            guard.hold()  # from here on, signals wait until the robot is closed
            if robot is not None:
                _close_quietly(robot)
                try:
                    extra["robot_stats"] = robot.stats.as_dict()
                except Exception as exc:  # a nicety; never mask the reason
                    log.debug("no robot stats: %s", exc)
    if handle is not None:
        extra["emulator"] = {"clock": s.link.clock_name, "dynamics": s.link.dynamics,
                             "faults": s.link.faults, "seed": s.link.seed}
    if law is not None:
        extra["excite"] = _box_report(runlog.rows, law)
    extra["wall_time_s"] = round(time.monotonic() - t_wall, 3)
    first = guard.describe_first()
    if first is not None and code == EXIT_OK and guard.exit_code is not None:
        # a Ctrl-C / SIGTERM while stopping a completed run: reported once all is closed
        code, message = guard.exit_code, f"{message}, then {first} while stopping"
    extra["exit_code"] = code
    if loop_result is None:
        extra["exit"] = {"reason": message, "kind": "NOT_STARTED", "code": code,
                         "detail": message}
    summary: dict[str, Any] | None = None
    try:
        runlog.write_summary(loop_result, described, extra=extra)
        summary = json.loads(runlog.summary_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        text = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        if code == EXIT_OK:
            code, message = EXIT_FAILURE, f"{message}, but summary.json was not written: {text}"
        else:
            message = f"{message}; summary.json not written either: {text}"
    return ExciteResult(code, message, out, summary, loop_result)


def _close_quietly(robot: Any) -> None:
    # Under the SignalGuard no signal breaks in; an interrupt that does anyway is retried.
    for _ in range(3):
        try:
            robot.close()
            return
        except (KeyboardInterrupt, Terminated):
            continue
        except Exception as exc:
            log.debug("close: %s", exc)
            return


# ------------------------------------------------------------------------- the CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``p3dx excite``."""
    add_options(parser, ALL_OPTIONS)


def run(args: argparse.Namespace) -> int:
    """``p3dx excite``: returns 0, 1 (robot/link failure), 2 (usage), 130 or 143."""
    try:
        settings = settings_from_args(args)
    except UsageError as exc:
        return error_line(COMMAND, str(exc), EXIT_USAGE)
    status = StatusLine()
    try:
        with status, loop_logs_quiet(getattr(args, "verbose", 0)):
            result = run_excite(settings, status=status)
    except UsageError as exc:
        return error_line(COMMAND, str(exc), EXIT_USAGE)
    except Exception as exc:  # a bug: still one line, the details in the debug log
        log.debug("p3dx excite failed", exc_info=True)
        return error_line(COMMAND, f"internal error: {type(exc).__name__}: {exc}", EXIT_FAILURE)
    box = (result.summary or {}).get("excite") or {}
    line = f"excite: {result.message}"
    if box:
        line += (f"; stayed within ±{max(box['max_abs_local_x_m'], box['max_abs_local_y_m']):.2f}"
                 f" m of the start (box ±{settings.box_m / 2:g} m), "
                 f"{box['returns_to_centre']} returns to the centre")
    lines = [line]
    if result.out_dir is not None:
        lines.append(f"files: {result.out_dir}/  (next: p3dx identify {result.out_dir})")
    emit(lines)  # a reader that went away does not change the run's outcome
    if result.exit_code != EXIT_OK:
        emit([f"p3dx {COMMAND}: {result.message}"], sys.stderr)
    return result.exit_code


__all__ = [
    "ALL_OPTIONS",
    "BoxGuard",
    "Excitation",
    "ExciteLaw",
    "ExciteResult",
    "ExciteSettings",
    "add_arguments",
    "plan",
    "run",
    "run_excite",
    "settings_from_args",
]
