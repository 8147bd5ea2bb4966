"""IAE and ITAE (eqs. 39-40) by the trapezoidal rule, and peak speeds."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.metrics import iae, itae, peak_abs, peak_speed, poi_speed


def test_closed_forms() -> None:
    t = np.linspace(0.0, 10.0, 101)
    assert iae(t, np.ones_like(t)) == pytest.approx(10.0)
    assert itae(t, np.ones_like(t)) == pytest.approx(50.0)
    assert iae(t, 2 * t) == pytest.approx(100.0)  # exact for piecewise-linear |E|
    assert iae(t, -t) == pytest.approx(50.0)  # |E| taken
    assert itae(t, t) == pytest.approx(1000 / 3, rel=1e-3)


def test_window_interpolates_its_ends() -> None:
    t = [0.0, 1.0, 2.0, 3.0]
    e = [0.0, 1.0, 2.0, 3.0]
    assert iae(t, e, 0.5, 2.5) == pytest.approx((2.5**2 - 0.5**2) / 2)
    assert iae(t, e, -5.0, 10.0) == iae(t, e)  # clipped to the samples
    assert iae(t, e, 1.0, 1.0) == 0.0
    assert itae(t, e, 2.0, 3.0) == pytest.approx((2 * 2 + 3 * 3) / 2)


def test_uneven_spacing_from_lost_sips() -> None:
    t = [0.0, 0.1, 0.2, 0.5, 0.6]
    e = [1.0, 1.0, 1.0, 1.0, 1.0]
    assert iae(t, e) == pytest.approx(0.6)
    assert iae(t, e) == pytest.approx(float(np.trapezoid(e, t)))


def test_degenerate_inputs() -> None:
    assert iae([], []) == 0.0
    assert iae([1.0], [3.0]) == 0.0
    with pytest.raises(ValueError, match="same length"):
        iae([0, 1], [1])
    with pytest.raises(ValueError, match="same length"):
        itae([0, 1], [1])
    with pytest.raises(ValueError, match="must not decrease"):
        iae([0, 2, 1], [1, 1, 1])
    with pytest.raises(ValueError, match="finite"):
        itae([0, 1], [1, math.nan])
    with pytest.raises(ValueError, match="T1 <= T2"):
        iae([0, 1], [1, 1], 1.0, 0.5)


@given(
    steps=st.lists(st.floats(0.01, 1.0), min_size=2, max_size=40),
    data=st.data(),
)
def test_additive_over_split_windows(steps: list[float], data: st.DataObject) -> None:
    t = np.cumsum([0.0, *steps])
    e = data.draw(st.lists(st.floats(0, 10), min_size=t.size, max_size=t.size))
    mid = data.draw(st.floats(float(t[0]), float(t[-1])))
    for f in (iae, itae):
        whole = f(t, e)
        assert f(t, e, None, mid) + f(t, e, mid, None) == pytest.approx(whole, rel=1e-9, abs=1e-9)
        assert whole >= 0


def test_peaks() -> None:
    assert peak_speed([0.3, 0.0], [0.3, 0.4]) == pytest.approx(max(0.3 * math.sqrt(2), 0.4))
    assert peak_speed([], []) == 0.0
    assert peak_abs([0.1, -0.5, 0.2]) == 0.5
    assert poi_speed(0.3, 2.0, 0.15) == pytest.approx(math.hypot(0.3, 0.3))
    with pytest.raises(ValueError, match="same length"):
        peak_speed([1.0], [])
