"""The two trajectory-tracking laws: fuzzy gains (eqs. 3, 11) and tanh saturation (eq. 38).

Layer: controller (pure; SI units). Both share the structure
``[u, w] = C^-1(psi) ([xD', yD'] + [nu_x, nu_y])`` and differ only in the compensation
``nu``: ``k(vD, e) e`` with the fuzzy gains of :mod:`controller.fuzzy`, or
``l tanh(k e / l)`` for the baseline of Martins et al. (2008). ``pose`` is always the
wheel-axle centre ``(x m, y m, psi rad)``; the law moves the point ``a`` ahead of it.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol

from controller.fuzzy import FuzzyGains
from controller.geometry import Pose, check_a

#: The distance to the point of interest used by default (m); the paper does not state it.
DEFAULT_A = 0.15
#: The baseline's gain (1/s) and saturation (m/s) of the paper's section 4: l = RVmax - TVmax.
PAPER_TANH_K = 2.0
PAPER_TANH_L = 0.1

#: (x_d m, y_d m, xdot_d m/s, ydot_d m/s): a trajectory sample; Ref NamedTuples fit.
RefLike = tuple[float, float, float, float]


class TrackerOutput(NamedTuple):
    """One evaluation of a law: the commands first, then what a run log records.

    ``kx``/``ky`` are the gains in ``nu = k e`` (1/s); for the tanh law they are the
    effective gains ``nu / e`` (``k`` at zero error), so both laws log comparable numbers.
    """

    u_ref: float  # m/s
    omega_ref: float  # rad/s
    ex: float  # m, x_d - x of the point of interest
    ey: float  # m
    kx: float  # 1/s
    ky: float  # 1/s
    nu_x: float  # m/s, compensation
    nu_y: float  # m/s
    x_poi: float  # m
    y_poi: float  # m

    @property
    def error(self) -> float:
        """``|E| = sqrt(ex^2 + ey^2)`` (m), the tracking error of eqs. 39-40."""
        return math.hypot(self.ex, self.ey)


class Tracker(Protocol):
    """What the control loop needs from a law."""

    @property
    def a(self) -> float:
        """Distance from the axle centre to the point of interest (m)."""
        ...

    def evaluate(self, pose: Pose, ref: RefLike) -> TrackerOutput:
        """Commands and intermediate values for axle pose ``pose`` and reference ``ref``."""
        ...

    def command(self, pose: Pose, ref: RefLike) -> tuple[float, float]:
        """``(u_ref m/s, omega_ref rad/s)`` only."""
        ...

    def describe(self) -> dict[str, object]:
        """JSON-ready name and parameters, for summary.json."""
        ...


class _PointTracker:
    """What both laws share: eq. 11's structure ``[u, w] = C^-1(psi) ([xD', yD'] + nu)``.

    Subclasses give only the per-axis compensation ``_compensate(vD, e) -> (nu, k)``
    (m/s, 1/s); the point of interest, the errors and the inverse kinematics live here once.
    """

    __slots__ = ("_a",)

    def __init__(self, a: float) -> None:
        self._a = check_a(a)

    @property
    def a(self) -> float:
        """Distance from the axle centre to the point of interest (m)."""
        return self._a

    def _compensate(self, v_d: float, e: float) -> tuple[float, float]:
        raise NotImplementedError

    def evaluate(self, pose: Pose, ref: RefLike) -> TrackerOutput:
        """The law for axle pose ``(x, y, psi)`` and ``ref = (x_d, y_d, xdot_d, ydot_d)``."""
        x, y, psi = pose
        x_d, y_d, xdot_d, ydot_d = ref
        a = self._a
        c = math.cos(psi)
        s = math.sin(psi)
        xp = x + a * c
        yp = y + a * s
        ex = x_d - xp
        ey = y_d - yp
        nu_x, kx = self._compensate(xdot_d, ex)
        nu_y, ky = self._compensate(ydot_d, ey)
        vx = xdot_d + nu_x
        vy = ydot_d + nu_y
        # eq. 2: [u, w] = C^-1(psi) [vx, vy]
        u = c * vx + s * vy
        w = (c * vy - s * vx) / a
        return TrackerOutput(u, w, ex, ey, kx, ky, nu_x, nu_y, xp, yp)

    def command(self, pose: Pose, ref: RefLike) -> tuple[float, float]:
        """``(u_ref m/s, omega_ref rad/s)`` of :meth:`evaluate`."""
        out = self.evaluate(pose, ref)
        return out[0], out[1]


class FuzzyTracker(_PointTracker):
    """The paper's law (eq. 11): ``nu = k(vD, e) e`` per axis with the fuzzy gains.

    Args:
        gains: the designed gains (default: :meth:`FuzzyGains.paper`).
        a: distance to the point of interest (m), > 0.

    Raises:
        ValueError: ``a`` is not > 0.
    """

    __slots__ = ("_gain", "gains")

    def __init__(self, gains: FuzzyGains | None = None, a: float = DEFAULT_A) -> None:
        super().__init__(a)
        self.gains = FuzzyGains.paper() if gains is None else gains
        self._gain = self.gains.gain

    def __repr__(self) -> str:
        return f"FuzzyTracker(gains={self.gains!r}, a={self._a!r})"

    def describe(self) -> dict[str, object]:
        """``controller: fuzzy``, ``a_m``, the limits (m/s), eta (m) and a1..a6 (1/s)."""
        g = self.gains
        return {"controller": "fuzzy", "a_m": self._a, "t_vmax_m_s": g.t_vmax,
                "r_vmax_m_s": g.r_vmax, "v_pos_m_s": g.v_pos, "eta_m": list(g.eta),
                "gains_1_s": list(g.a)}  # fmt: skip

    def _compensate(self, v_d: float, e: float) -> tuple[float, float]:
        """``nu = k(vD, e) e`` with the fuzzy gain of eq. 12 (m/s, 1/s)."""
        k = self._gain(v_d, e)
        return k * e, k


class TanhTracker(_PointTracker):
    """The baseline of Martins et al. (2008), eq. 38: ``nu = l tanh(k e / l)`` per axis.

    Args:
        k: gain (1/s), > 0 (paper: 2).
        l: saturation (m/s), > 0; the paper uses ``RVmax - TVmax`` = 0.1.
        a: distance to the point of interest (m), > 0.

    Raises:
        ValueError: a parameter is not a finite number > 0.
    """

    __slots__ = ("_k_over_l", "k", "l")

    def __init__(
        self,
        k: float = PAPER_TANH_K,
        l: float = PAPER_TANH_L,  # noqa: E741
        a: float = DEFAULT_A,
    ) -> None:
        for name, value in (("k", k), ("l", l)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"tanh law: need {name} > 0 (got {name}={value!r})")
        self.k = float(k)
        self.l = float(l)
        self._k_over_l = self.k / self.l
        super().__init__(a)

    def __repr__(self) -> str:
        return f"TanhTracker(k={self.k!r}, l={self.l!r}, a={self._a!r})"

    def describe(self) -> dict[str, object]:
        """``controller: tanh``, ``a_m``, ``k_1_s`` and ``l_m_s``."""
        return {"controller": "tanh", "a_m": self._a, "k_1_s": self.k, "l_m_s": self.l}

    def _compensate(self, v_d: float, e: float) -> tuple[float, float]:
        """``nu = l tanh(k e / l)`` (eq. 38) and its effective gain ``nu / e`` (``k`` at 0)."""
        nu = self.l * math.tanh(self._k_over_l * e)
        return nu, (nu / e if e != 0.0 else self.k)


__all__ = [
    "DEFAULT_A",
    "PAPER_TANH_K",
    "PAPER_TANH_L",
    "FuzzyTracker",
    "RefLike",
    "TanhTracker",
    "Tracker",
    "TrackerOutput",
]
