"""Kinematics (eqs. 1-2) and the two laws (eqs. 11, 38), closed on an ideal kinematic
point integrated exactly with a 10 Hz zero-order hold."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.fuzzy import FuzzyGains
from controller.geometry import (
    axle_centre,
    c_inverse,
    c_matrix,
    check_a,
    inverse_kinematics,
    poi_velocity,
    point_of_interest,
)
from controller.laws import FuzzyTracker, TanhTracker, TrackerOutput
from controller.metrics import iae
from controller.trajectories import FigureEight, Line, Positioning, Trajectory

angles = st.floats(-20.0, 20.0)
distances = st.floats(0.01, 1.0)
speeds = st.floats(-2.0, 2.0)
coords = st.floats(-50.0, 50.0)


# --- geometry ------------------------------------------------------------------------------
@given(psi=angles, a=distances)
def test_c_times_c_inverse_is_identity(psi: float, a: float) -> None:
    assert np.allclose(c_matrix(psi, a) @ c_inverse(psi, a), np.eye(2), atol=1e-12)
    assert np.allclose(c_inverse(psi, a) @ c_matrix(psi, a), np.eye(2), atol=1e-12)


@given(psi=angles, a=distances, u=speeds, w=speeds)
def test_scalar_kinematics_match_the_matrices(psi: float, a: float, u: float, w: float) -> None:
    assert poi_velocity(psi, a, u, w) == pytest.approx(c_matrix(psi, a) @ [u, w], abs=1e-12)
    xdot, ydot = poi_velocity(psi, a, u, w)
    assert inverse_kinematics(psi, a, xdot, ydot) == pytest.approx((u, w), abs=1e-9)
    assert inverse_kinematics(psi, a, u, w) == pytest.approx(c_inverse(psi, a) @ [u, w], abs=1e-9)


@given(x=coords, y=coords, psi=angles, a=distances)
def test_point_of_interest_round_trip(x: float, y: float, psi: float, a: float) -> None:
    xp, yp = point_of_interest((x, y, psi), a)
    assert math.hypot(xp - x, yp - y) == pytest.approx(a)
    assert axle_centre(xp, yp, psi, a) == pytest.approx((x, y), abs=1e-9)


@pytest.mark.parametrize("bad", [0.0, -0.15, math.nan, math.inf])
def test_a_must_be_positive(bad: float) -> None:
    with pytest.raises(ValueError, match="a must be"):
        check_a(bad)
    with pytest.raises(ValueError, match="a must be"):
        FuzzyTracker(a=bad)
    with pytest.raises(ValueError, match="a must be"):
        TanhTracker(a=bad)


@pytest.mark.parametrize(("k", "l"), [(0.0, 0.1), (2.0, 0.0), (-1.0, 0.1), (math.nan, 0.1)])
def test_tanh_parameters_validated(k: float, l: float) -> None:  # noqa: E741
    with pytest.raises(ValueError, match="tanh law: need"):
        TanhTracker(k, l)


# --- the laws, one evaluation -----------------------------------------------------------------
@given(x=coords, y=coords, psi=angles, xd=coords, yd=coords, vx=speeds, vy=speeds)
def test_laws_follow_eq_3(
    x: float, y: float, psi: float, xd: float, yd: float, vx: float, vy: float
) -> None:
    g = FuzzyGains.paper()
    fuzzy, tanh = FuzzyTracker(g, 0.15), TanhTracker(2.0, 0.1, 0.15)
    pose, ref = (x, y, psi), (xd, yd, vx, vy)
    xp, yp = point_of_interest(pose, 0.15)
    ex, ey = xd - xp, yd - yp
    out = fuzzy.evaluate(pose, ref)
    assert isinstance(out, TrackerOutput)
    assert (out.ex, out.ey) == pytest.approx((ex, ey), abs=1e-9)
    assert (out.kx, out.ky) == (g.gain(vx, out.ex), g.gain(vy, out.ey))
    assert (out.nu_x, out.nu_y) == (out.kx * out.ex, out.ky * out.ey)
    want = inverse_kinematics(psi, 0.15, vx + out.nu_x, vy + out.nu_y)
    assert (out.u_ref, out.omega_ref) == pytest.approx(want, rel=1e-12, abs=1e-12)
    assert fuzzy.command(pose, ref) == (out.u_ref, out.omega_ref)
    assert out.error == pytest.approx(math.hypot(ex, ey), abs=1e-9)
    t_out = tanh.evaluate(pose, ref)
    nu = (0.1 * math.tanh(2.0 / 0.1 * t_out.ex), 0.1 * math.tanh(2.0 / 0.1 * t_out.ey))
    assert (t_out.nu_x, t_out.nu_y) == pytest.approx(nu, rel=1e-12, abs=1e-15)
    want = inverse_kinematics(psi, 0.15, vx + t_out.nu_x, vy + t_out.nu_y)
    assert (t_out.u_ref, t_out.omega_ref) == pytest.approx(want, rel=1e-12, abs=1e-12)
    assert tanh.command(pose, ref) == (t_out.u_ref, t_out.omega_ref)
    assert abs(t_out.nu_x) <= 0.1 and abs(t_out.nu_y) <= 0.1


def test_defaults_are_the_papers() -> None:
    f, t = FuzzyTracker(), TanhTracker()
    assert f.gains == FuzzyGains.paper() and f.a == 0.15
    assert (t.k, t.l, t.a) == (2.0, 0.1, 0.15)
    assert f.describe()["controller"] == "fuzzy" and t.describe()["controller"] == "tanh"


def test_at_the_target_the_commands_vanish() -> None:
    """Eq. 37: zero error and a fixed target give u = w = 0."""
    for law in (FuzzyTracker(), TanhTracker()):
        xp, yp = point_of_interest((1.0, 2.0, 0.7), 0.15)
        assert law.command((1.0, 2.0, 0.7), (xp, yp, 0.0, 0.0)) == pytest.approx(
            (0.0, 0.0), abs=1e-12
        )
        out = law.evaluate((1.0, 2.0, 0.7), (xp, yp, 0.0, 0.0))
        assert out.kx > 0 and out.ky > 0


# --- closed loop on an ideal kinematic point ----------------------------------------------------
def zoh_step(
    x: float, y: float, psi: float, u: float, w: float, dt: float
) -> tuple[float, float, float]:
    """The unicycle with constant (u, w) for dt, integrated exactly."""
    if abs(w) < 1e-12:
        return x + u * math.cos(psi) * dt, y + u * math.sin(psi) * dt, psi
    p2 = psi + w * dt
    return (
        x + u / w * (math.sin(p2) - math.sin(psi)),
        y - u / w * (math.cos(p2) - math.cos(psi)),
        p2,
    )


def simulate(
    law: FuzzyTracker | TanhTracker, traj: Trajectory, dt: float = 0.1
) -> tuple[list[float], list[float], list[float], list[float]]:
    """Returns times, |E|, per-step bound margin (bound - |vD + nu|) and peak poi speeds."""
    x = y = psi = 0.0
    ts, es, margins, speeds = [], [], [], []
    steps = round(traj.default_duration / dt)
    for i in range(steps + 1):
        t = i * dt
        ref = traj.at(t)
        out = law.evaluate((x, y, psi), ref)
        ts.append(t)
        es.append(out.error)
        for v_d, nu in ((ref.xdot_d, out.nu_x), (ref.ydot_d, out.nu_y)):
            if isinstance(law, FuzzyTracker):
                bound = law.gains.axis_speed_bound(v_d)  # Vpos at rest, RVmax at TVmax
            else:
                bound = abs(v_d) + law.l
            margins.append(bound - abs(v_d + nu))
        speeds.append(math.hypot(*poi_velocity(psi, law.a, out.u_ref, out.omega_ref)))
        x, y, psi = zoh_step(x, y, psi, out.u_ref, out.omega_ref, dt)
    return ts, es, margins, speeds


TRAJECTORIES = [Positioning(), Line(), FigureEight()]
LAWS = [FuzzyTracker, TanhTracker]


@pytest.mark.parametrize("traj", TRAJECTORIES, ids=lambda t: t.name)
@pytest.mark.parametrize("law_cls", LAWS, ids=lambda c: c.__name__)
def test_each_law_converges_and_keeps_the_speed_bound(traj: Trajectory, law_cls: type) -> None:
    law = law_cls()
    assert traj.peak_axis_speed(traj.default_duration) <= 0.3  # within TVmax, so bounds apply
    _, es, margins, _ = simulate(law, traj)
    eta1 = 0.025
    assert es[-1] < eta1
    assert max(es[-30:]) < eta1  # stays there over the last 3 s
    assert min(margins) >= -1e-12


def test_fig_7_peak_point_of_interest_speeds() -> None:
    """Positioning to (2, 3): per-axis saturation at Vpos (fuzzy) and l (tanh) gives about
    0.3 sqrt 2 and 0.1 sqrt 2 (paper: 0.426 and 0.142 m/s on the real robot)."""
    _, _, _, fuzzy = simulate(FuzzyTracker(), Positioning())
    _, _, _, tanh = simulate(TanhTracker(), Positioning())
    assert max(fuzzy) == pytest.approx(0.3 * math.sqrt(2), rel=1e-6) and max(fuzzy) <= 0.43
    assert max(tanh) == pytest.approx(0.1 * math.sqrt(2), rel=1e-6) and max(tanh) <= 0.15


@pytest.mark.parametrize("traj", TRAJECTORIES, ids=lambda t: t.name)
def test_fuzzy_iae_below_tanh_iae(traj: Trajectory) -> None:
    """Table 2's ordering holds for the kinematic point too."""
    ts, ef, _, _ = simulate(FuzzyTracker(), traj)
    _, et, _, _ = simulate(TanhTracker(), traj)
    assert iae(ts, ef) < iae(ts, et)


@settings(max_examples=30)
@given(
    xd=st.floats(-3, 3),
    yd=st.floats(-3, 3),
    psi0=st.floats(-math.pi, math.pi),
    a=st.floats(0.05, 0.5),
)
def test_positioning_converges_from_anywhere(xd: float, yd: float, psi0: float, a: float) -> None:
    law = FuzzyTracker(a=a)
    x, y, psi = 0.0, 0.0, psi0
    for _ in range(600):
        u, w = law.command((x, y, psi), (xd, yd, 0.0, 0.0))
        x, y, psi = zoh_step(x, y, psi, u, w, 0.1)
    xp, yp = point_of_interest((x, y, psi), a)
    assert math.hypot(xd - xp, yd - yp) < 0.025
