"""Performance figures of a run: IAE and ITAE (eqs. 39-40) and peak speeds.

Layer: controller (pure numpy; SI units: s, m, m/s).

Quadrature: the trapezoidal rule over the samples as logged. The loop samples |E| at the
SIP instants, which are not evenly spaced when SIPs are lost or late; the trapezoid takes
the actual spacing, is exact for a piecewise-linear |E| and second-order for a smooth one,
and, unlike Simpson's rule, needs neither even spacing nor an even sample count. It also
makes the figures reproducible from log.csv alone, which the tests check. Window ends
that fall between samples are interpolated linearly; the window is clipped to the span of
the samples (nothing is extrapolated).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray


def _window(
    t: ArrayLike, y: ArrayLike, t1: float | None, t2: float | None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    ta = np.asarray(t, dtype=np.float64).ravel()
    ya = np.asarray(y, dtype=np.float64).ravel()
    if ta.shape != ya.shape:
        raise ValueError(f"t and |E| must have the same length (got {ta.size} and {ya.size})")
    if not (np.all(np.isfinite(ta)) and np.all(np.isfinite(ya))):
        raise ValueError("t and |E| must be finite")
    if ta.size and np.any(np.diff(ta) < 0):
        raise ValueError("sample times must not decrease")
    if t1 is not None and t2 is not None and t1 > t2:
        raise ValueError(f"need T1 <= T2 (got T1={t1!r}, T2={t2!r})")
    if ta.size == 0:
        return ta, ya
    lo = ta[0] if t1 is None else max(float(t1), float(ta[0]))
    hi = ta[-1] if t2 is None else min(float(t2), float(ta[-1]))
    if lo >= hi:
        return ta[:0], ya[:0]
    inside = (ta > lo) & (ta < hi)
    tw = np.concatenate(([lo], ta[inside], [hi]))
    yw = np.concatenate(([np.interp(lo, ta, ya)], ya[inside], [np.interp(hi, ta, ya)]))
    return tw, yw


def _trapezoid(t: NDArray[np.float64], y: NDArray[np.float64]) -> float:
    if t.size < 2:
        return 0.0
    return float(np.sum((y[1:] + y[:-1]) * np.diff(t)) / 2.0)


def iae(t: ArrayLike, e_abs: ArrayLike, t1: float | None = None, t2: float | None = None) -> float:
    """Eq. 39: ``integral_{T1}^{T2} |E(t)| dt`` (m s) from samples ``t`` (s) and ``|E|`` (m).

    ``t1``/``t2`` default to the first/last sample. Fewer than two samples in the window
    give 0.

    Raises:
        ValueError: lengths differ, values are not finite, times decrease,
            or ``t1 > t2``.
    """
    return _trapezoid(*_window(t, np.abs(np.asarray(e_abs, dtype=np.float64)), t1, t2))


def itae(t: ArrayLike, e_abs: ArrayLike, t1: float | None = None, t2: float | None = None) -> float:
    """Eq. 40: ``integral_{T1}^{T2} t |E(t)| dt`` (m s^2); same conventions as :func:`iae`.

    ``t`` is the run's time (s from the start), as in the paper.

    Raises:
        ValueError: as :func:`iae`.
    """
    ta = np.asarray(t, dtype=np.float64).ravel()
    ea = np.abs(np.asarray(e_abs, dtype=np.float64)).ravel()
    if ta.shape != ea.shape:
        raise ValueError(f"t and |E| must have the same length (got {ta.size} and {ea.size})")
    # the trapezoid of the samples t|E|, with the window ends interpolated in t|E| too, so
    # that the figure is additive over adjacent windows like the IAE
    return _trapezoid(*_window(ta, ta * ea, t1, t2))


def peak_speed(vx: ArrayLike, vy: ArrayLike) -> float:
    """``max sqrt(vx^2 + vy^2)`` (m/s) over samples of a velocity (0 for no samples).

    For the point of interest, ``(vx, vy) = C(psi) [u, w]`` (:func:`geometry.poi_velocity`),
    whose magnitude is ``sqrt(u^2 + (a w)^2)`` (see :func:`poi_speed`).

    Raises:
        ValueError: lengths differ.
    """
    x = np.asarray(vx, dtype=np.float64).ravel()
    y = np.asarray(vy, dtype=np.float64).ravel()
    if x.shape != y.shape:
        raise ValueError(f"vx and vy must have the same length (got {x.size} and {y.size})")
    return float(np.max(np.hypot(x, y))) if x.size else 0.0


def poi_speed(u: float, w: float, a: float) -> float:
    """Speed (m/s) of the point ``a`` m ahead of the axle for ``u`` m/s and ``w`` rad/s."""
    return math.hypot(u, a * w)


def peak_abs(values: ArrayLike) -> float:
    """``max |v|`` over samples (0 for none): a per-axis peak speed."""
    v = np.asarray(values, dtype=np.float64).ravel()
    return float(np.max(np.abs(v))) if v.size else 0.0


__all__ = ["iae", "itae", "peak_abs", "peak_speed", "poi_speed"]
