"""Imperfect odometry for the software Pioneer: what its encoders make of its true motion.

Layer: ``p3dx.emulator`` (pure; randomness only from the seeded generator it is given).

Off by default: the emulator then reports its true pose (in the odometry frame), exactly.
With an :class:`OdometryErrors` model the robot keeps two poses. The **true** pose follows
the velocity dynamics (``model.py``); the **reported** pose (SIP XPOS/YPOS/THPOS, ENCODER
counts, what MOVE/HEAD servo on) is dead-reckoned, as ARCOS does it, from encoder counts
that are wrong in the ways real ones are (Borenstein & Feng 1996; Chong & Kleeman 1997):

- **per-wheel scale error** ``wheel_scale = (e_l, e_r)``: each wheel's encoder reads
  (1 + e) x its travel on the ground (effective radius off nominal; systematic).
  Their difference is Borenstein's Ed - 1 and makes a straight path look curved.
- **wheelbase error** ``track_scale`` = Borenstein's Eb: effective track / the nominal one
  (2 / DiffConvFactor, 357 mm). Odometry turns read Eb x the true turn (systematic).
- **wheel slip** (non-systematic): each wheel's reading gets a zero-mean error whose
  variance grows with the distance it rolled and with its acceleration,
  ``var = (slip_m + slip_accel_m_s2 * |a|) * |ds|`` (Chong & Kleeman's per-wheel model,
  variance proportional to distance, with a term for slip that grows with |a| in m/s²).
- **heading drift**: the reported heading walks by ``heading_drift_rad_per_m`` per metre
  rolled (systematic, + CCW) plus a random walk of ``heading_noise_rad_per_sqrt_m``
  sd per square-root metre (floor joints, caster shimmy). Nothing drifts at rest.
- **encoder quantisation**: odometry integrates whole ticks, ``ticks_per_mm`` per mm of
  wheel travel (0: none).

Presets (:data:`ODOMETRY_PRESETS`): ``realistic``, a calibrated P3-DX on a smooth floor;
where each number comes from is said at the preset. A TOML file with an ``[odometry]`` table
of the same field names (missing ones 0, ``track_scale`` 1) gives a custom model.
"""

from __future__ import annotations

import difflib
import math
import random
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from types import MappingProxyType

from p3dx.emulator.tomlfile import PresetFile, is_number
from p3dx.errors import ConfigError


@dataclass(frozen=True, slots=True)
class OdometryErrors:
    """One odometry error model (fields as in the module doc; SI units in the names)."""

    name: str
    wheel_scale: tuple[float, float] = (0.0, 0.0)
    track_scale: float = 1.0
    slip_m: float = 0.0
    slip_accel_m_s2: float = 0.0
    heading_drift_rad_per_m: float = 0.0
    heading_noise_rad_per_sqrt_m: float = 0.0
    ticks_per_mm: float = 0.0

    def __post_init__(self) -> None:
        """Each check is on one field and names it (a preset file's loader finds its line)."""
        if len(self.wheel_scale) != 2:
            raise ConfigError(f"odometry {self.name!r}: wheel_scale must be 2 numbers")
        for f in fields(self)[1:]:
            value = getattr(self, f.name)
            if not all(math.isfinite(v) for v in (value if isinstance(value, tuple) else (value,))):
                raise ConfigError(f"odometry {self.name!r}: {f.name} must be a finite number")
        if not all(-0.5 < e < 0.5 for e in self.wheel_scale):
            raise ConfigError(f"odometry {self.name!r}: wheel_scale must be > -0.5 and < 0.5")
        if not 0.5 < self.track_scale < 2.0:
            raise ConfigError(f"odometry {self.name!r}: track_scale must be > 0.5 and < 2")
        for key in ("slip_m", "slip_accel_m_s2", "heading_noise_rad_per_sqrt_m", "ticks_per_mm"):
            if getattr(self, key) < 0:
                raise ConfigError(f"odometry {self.name!r}: {key} must be >= 0")


ODOMETRY_PRESETS: Mapping[str, OdometryErrors] = MappingProxyType(
    {
        # A P3-DX whose odometry has been calibrated (ARCOS RevCount / DriftFactor / TicksMM,
        # or a UMBmark run), driving on a smooth indoor floor:
        # - wheel_scale: Borenstein & Feng (1996) found the systematic errors of commercial
        #   diff-drive robots dominated by the wheel-diameter ratio Ed and the wheelbase
        #   ratio Eb, and UMBmark calibration cutting the return error of its 4 m square
        #   about tenfold (to ~20 mm). Left for a calibrated robot: Ed = 1 - 4e-4 (0.04 mm on
        #   a 195 mm wheel, below a tyre's load-dependent compression).
        # - track_scale: the tyres' ~40 mm wide contact patches make the effective track
        #   uncertain by millimetres; after calibration 0.1 % remains (0.36 mm, a 360° turn
        #   read 0.36° off).
        # - slip: Chong & Kleeman's variance-per-distance model; 1 mm sd per wheel after
        #   4 m rolled (k = 2.5e-7 m) on a smooth floor, doubled at the FLASH 0.3 m/s².
        # - heading: 0.02° per sqrt(m) of random walk, no systematic drift (calibrated).
        # - ticks: TicksMM = 128 as the emulator's CONFIG says (a P3-DX's 500-line
        #   quadrature encoders on a 38.3:1 gearbox and 195 mm wheels give ~125 per mm).
        # Together (bench/odometry.py, 10 seeds, laser dynamics): on the paper's 42 s
        # figure eight (9.3 m) the reported pose ends 9 ± 5 mm from the true one and is at
        # most 15 ± 5 mm off, the 10-20 mm of odometry error issue 14 names; UMBmark gives
        # E_max,syst 64 mm with 22 mm scatter (the MOVE/DHEAD servo alone: 9 mm).
        "realistic": OdometryErrors(
            "realistic",
            wheel_scale=(2e-4, -2e-4),
            track_scale=1.001,
            slip_m=2.5e-7,
            slip_accel_m_s2=2.5e-7 / 0.3,
            heading_drift_rad_per_m=0.0,
            heading_noise_rad_per_sqrt_m=math.radians(0.02),
            ticks_per_mm=128.0,
        ),
    }
)

_OFF = ("none", "off", "perfect", "")


def load_odometry(spec: str | Path | OdometryErrors | None) -> OdometryErrors | None:
    """An :class:`OdometryErrors` from a preset name, a TOML file, or a ready object;
    ``None`` (or ``"none"``/``"off"``/``"perfect"``) means perfect odometry.

    The TOML file holds ``[odometry]`` with any of the field names (``wheel_scale`` a list
    of two) and an optional ``name``. Raises :class:`~p3dx.errors.ConfigError` (one line)
    for an unknown name, an unreadable file or bad values; a CLI converter can call this to
    validate ``--odometry``.
    """
    if spec is None or isinstance(spec, OdometryErrors):
        return spec
    text = str(spec)
    if text.lower() in _OFF:
        return None
    if text in ODOMETRY_PRESETS:
        return ODOMETRY_PRESETS[text]
    file = PresetFile.read(
        text,
        "odometry",
        f"unknown odometry {text!r}: use none, {', '.join(ODOMETRY_PRESETS)} or a .toml file",
    )
    known = [f.name for f in fields(OdometryErrors)]
    kw: dict[str, object] = {"name": file.path.stem}
    for key, value in file.table.items():
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1, cutoff=0.7)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise file.error(f"unknown key {key!r}{hint}", key)
        if key == "name":
            if not isinstance(value, str):
                raise file.error("name must be a string", key)
        elif key == "wheel_scale":
            if not (isinstance(value, list) and len(value) == 2 and all(map(is_number, value))):
                raise file.error("wheel_scale must be 2 numbers", key)
            value = (float(value[0]), float(value[1]))
        elif not is_number(value):
            raise file.error(f"{key} must be a number", key)
        else:
            value = float(value)
        kw[key] = value
    try:
        return OdometryErrors(**kw)  # type: ignore[arg-type]
    except ConfigError as exc:  # "odometry 'x': KEY must ...": the file names KEY's line
        reason = str(exc).removeprefix(f"odometry {kw['name']!r}: ")
        raise file.error(reason, reason.split()[0]) from None


class DeadReckoning:
    """The robot's own odometry from erroneous, quantised encoder counts (SI units).

    ``track_m`` is the nominal track (2 / DiffConvFactor). :meth:`step` takes one sub-step
    of the true motion; :attr:`pose` is the reported pose in the odometry frame,
    :attr:`left_m`/:attr:`right_m` the measured wheel travel (what ENCODER counts).
    """

    def __init__(self, errors: OdometryErrors, track_m: float, rng: random.Random) -> None:
        self.errors = errors
        self.track_m = track_m
        self._rng = rng
        self.pose = (0.0, 0.0, 0.0)
        self.left_m = 0.0  # measured wheel travel, before quantisation
        self.right_m = 0.0
        self._ticks = (0, 0)

    @property
    def true_track_m(self) -> float:
        """The effective track the true motion has (Eb x nominal)."""
        return self.track_m * self.errors.track_scale

    def reset(self, pose: tuple[float, float, float]) -> None:
        """SETO: the reported pose becomes ``pose``; the encoder counts go on."""
        self.pose = pose

    def ticks(self) -> tuple[int, int]:
        """Whole encoder ticks counted so far (left, right); with no quantisation, 1 µm."""
        per_m = (self.errors.ticks_per_mm or 1000.0) * 1000.0
        return (math.floor(self.left_m * per_m), math.floor(self.right_m * per_m))

    def step(self, d_left_m: float, d_right_m: float, a_left: float, a_right: float) -> float:
        """Count one sub-step's true wheel travel (m) at wheel accelerations (m/s²) and
        dead-reckon; returns the signed distance the odometry says the axle moved (m)."""
        e = self.errors
        rng = self._rng
        meas = []
        for d, a, scale in ((d_left_m, a_left, e.wheel_scale[0]),
                            (d_right_m, a_right, e.wheel_scale[1])):  # fmt: skip
            m = d * (1.0 + scale)
            var = (e.slip_m + e.slip_accel_m_s2 * abs(a)) * abs(d)
            if var > 0.0:
                m += rng.gauss(0.0, math.sqrt(var))
            meas.append(m)
        self.left_m += meas[0]
        self.right_m += meas[1]
        if e.ticks_per_mm > 0:
            t0 = self._ticks
            t1 = self.ticks()
            self._ticks = t1
            per_m = e.ticks_per_mm * 1000.0
            dl, dr = (t1[0] - t0[0]) / per_m, (t1[1] - t0[1]) / per_m
        else:
            dl, dr = meas
        ds = (dl + dr) / 2.0
        dth = (dr - dl) / self.track_m
        roll = (abs(d_left_m) + abs(d_right_m)) / 2.0
        dth += e.heading_drift_rad_per_m * roll
        if e.heading_noise_rad_per_sqrt_m > 0.0 and roll > 0.0:
            dth += rng.gauss(0.0, e.heading_noise_rad_per_sqrt_m * math.sqrt(roll))
        x, y, th = self.pose
        thm = th + dth / 2.0
        th1 = math.fmod(th + dth + math.pi, 2.0 * math.pi)
        th1 = th1 + 2.0 * math.pi if th1 <= 0.0 else th1
        self.pose = (x + ds * math.cos(thm), y + ds * math.sin(thm), th1 - math.pi)
        return ds


__all__ = ["ODOMETRY_PRESETS", "DeadReckoning", "OdometryErrors", "load_odometry"]
