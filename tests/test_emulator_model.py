"""The emulator's physics: velocity dynamics, ARCOS limits, position servos, stalls."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from p3dx.emulator.model import PRESETS, Dynamics, Limits, RobotModel, load_dynamics
from p3dx.errors import ConfigError

FAST = Limits(
    accel_m_s2=2.0,
    decel_m_s2=2.0,
    rot_accel_rad_s2=math.radians(300),
    rot_decel_rad_s2=math.radians(300),
)


def _time_to(model: RobotModel, attr: str, level: float, dt: float = 0.001) -> float:
    t = 0.0
    while getattr(model, attr) < level:
        model.step(dt)
        t += dt
        assert t < 10.0
    return t


@pytest.mark.parametrize("name", ["laser", "no-laser", "laut"])
def test_vel_step_reaches_63_percent_in_tau(name: str) -> None:
    m = RobotModel(name, limits=FAST)
    m.command_velocity(0.2)
    steady = 0.2 * m.dynamics.gain_u
    t63 = _time_to(m, "u_m_s", (1 - math.exp(-1)) * steady)
    assert t63 == pytest.approx(m.dynamics.tau_u_s, rel=0.10)
    m.step(5.0)
    assert m.u_m_s == pytest.approx(steady, rel=1e-3)


@pytest.mark.parametrize("name", ["laser", "no-laser", "laut"])
def test_steady_turn_rate_is_the_model_fraction(name: str) -> None:
    m = RobotModel(name)
    m.command_rotation(math.radians(30))
    t63 = _time_to(m, "w_rad_s", (1 - math.exp(-1)) * math.radians(30) * m.dynamics.gain_w)
    m.step(5.0)
    assert m.w_rad_s / math.radians(30) == pytest.approx(1 / PRESETS[name].theta[5], rel=1e-3)
    # Accel-limited at first (100 deg/s2), so the 63 % point comes a little later than tau.
    assert t63 >= m.dynamics.tau_w_s * 0.9


def test_laser_preset_turns_at_93_percent() -> None:
    assert PRESETS["laser"].gain_w == pytest.approx(0.929, abs=1e-3)
    assert PRESETS["laser"].tau_u_s == pytest.approx(0.261, abs=1e-3)


def test_ideal_follows_the_trapezoid_exactly() -> None:
    m = RobotModel("ideal")
    m.command_velocity(0.6)
    m.step(1.0)  # 0.3 m/s2 default
    assert m.u_m_s == pytest.approx(0.3)
    m.step(1.0)
    assert m.u_m_s == pytest.approx(0.6)
    assert m.x_m == pytest.approx(0.15 + 0.45)
    m.command_velocity(-0.3)
    m.step(3.0)  # decel 0.6 -> 0 in 2 s, then accel to -0.3 in 1 s
    assert m.u_m_s == pytest.approx(-0.3)


@pytest.mark.parametrize("name", ["laser", "ideal", "no-laser"])
def test_command_clamped_to_trans_vel_max(name: str) -> None:
    m = RobotModel(name)
    m.command_velocity(5.0)
    m.command_rotation(10.0)
    peak_u = peak_w = 0.0
    for _ in range(200):
        m.step(0.05)
        peak_u, peak_w = max(peak_u, abs(m.u_m_s)), max(peak_w, abs(m.w_rad_s))
    assert peak_u <= 0.75 + 1e-12
    assert peak_w <= math.radians(100) + 1e-12


@settings(max_examples=40, deadline=None)
@given(
    cmds=st.lists(st.tuples(st.floats(-2, 2), st.floats(-4, 4)), min_size=1, max_size=8),
    name=st.sampled_from(["laser", "no-laser", "laut", "ideal"]),
    accel=st.floats(0.05, 2.0),
    decel=st.floats(0.05, 2.0),
)
def test_accelerations_never_exceed_limits(
    cmds: list[tuple[float, float]], name: str, accel: float, decel: float
) -> None:
    lim = Limits(
        accel_m_s2=accel, decel_m_s2=decel, rot_accel_rad_s2=accel * 2, rot_decel_rad_s2=decel * 2
    )
    m = RobotModel(name, limits=lim)
    h = m.substep_s
    biggest = max(accel, decel)
    for v, w in cmds:
        m.command_velocity(v)
        m.command_rotation(w)
        for _ in range(60):
            u0, w0 = m.u_m_s, m.w_rad_s
            m.step(h)
            assert abs(m.u_m_s - u0) <= biggest * h * (1 + 1e-9) + 1e-4
            assert abs(m.w_rad_s - w0) <= 2 * biggest * h * (1 + 1e-9) + 1e-4
            # Growing |u| never faster than accel, shrinking never faster than decel.
            if abs(m.u_m_s) > abs(u0) and u0 * m.u_m_s >= 0:
                assert abs(m.u_m_s) - abs(u0) <= accel * h * (1 + 1e-9) + 1e-12


def test_move_and_head_reach_their_targets() -> None:
    for name in ("ideal", "laser"):
        m = RobotModel(name)
        m.command_move(1.0)
        m.step(8.0)
        assert m.x_m == pytest.approx(1.0, abs=0.01)
        assert m.stopped
        m.command_heading(math.radians(90))
        m.step(6.0)
        assert m.odometry()[2] == pytest.approx(math.radians(90), abs=math.radians(1))
        m.command_delta_heading(math.radians(-180))
        m.step(8.0)
        assert abs(m.odometry()[2]) == pytest.approx(math.radians(90), abs=math.radians(1))


def test_odometry_reset_keeps_true_pose() -> None:
    m = RobotModel("ideal", pose=(1.0, 2.0, math.pi / 2))
    assert m.odometry() == pytest.approx((0.0, 0.0, 0.0))
    m.command_velocity(0.3)
    m.step(2.0)  # ramps to 0.3 in 1 s: 0.15 + 0.3 = 0.45 m along +y (true)
    assert m.true_pose == pytest.approx((1.0, 2.45, math.pi / 2))
    assert m.odometry() == pytest.approx((0.45, 0.0, 0.0))
    m.reset_odometry(5.0, -1.0, 1.0)
    assert m.odometry() == pytest.approx((5.0, -1.0, 1.0))
    m.step(1.0)
    ox, oy, _ = m.odometry()
    assert (ox, oy) == pytest.approx((5.0 + 0.3 * math.cos(1.0), -1.0 + 0.3 * math.sin(1.0)))


def test_stalled_wheel_does_not_turn() -> None:
    m = RobotModel("ideal")
    m.command_velocity(0.4)
    m.stall_left = True
    m.step(2.0)
    left, right = m.wheel_speeds_m_s()
    assert left == 0.0 and right > 0.0
    assert m.w_rad_s > 0.0  # pivots about the stalled left wheel
    m.stall_left = m.stall_right = True
    m.step(0.1)
    assert m.stopped


def test_emergency_stop_brakes_at_top_deceleration() -> None:
    m = RobotModel("laser")
    m.command_velocity(0.7)
    m.step(4.0)
    m.emergency_stop()
    assert m.braking
    m.step(0.1)
    assert m.u_m_s == pytest.approx(0.7 * m.dynamics.gain_u - 0.2, abs=0.02)
    m.step(0.5)
    assert m.stopped and not m.braking


def test_hold_stops_and_resumes_setpoints() -> None:
    m = RobotModel("ideal")
    m.command_velocity(0.3)
    m.step(2.0)
    m.hold = True
    m.step(1.5)
    assert m.stopped
    m.hold = False
    m.step(2.0)
    assert m.u_m_s == pytest.approx(0.3)


def test_load_dynamics_from_toml(tmp_path: Path) -> None:
    f = tmp_path / "fit.toml"
    f.write_text('[dynamics]\nname = "my-p3dx"\ntheta = [0.3, 0.25, 0, 1.0, 0, 1.05]\n')
    d = load_dynamics(f)
    assert d.name == "my-p3dx" and d.theta == (0.3, 0.25, 0.0, 1.0, 0.0, 1.05)
    assert RobotModel(str(f)).dynamics == d
    f.write_text("[dynamics]\ntheta = [0.3, 0.25, 0, 1.0, 0, 1.05]\n")
    assert load_dynamics(str(f)).name == "fit"


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("[dynamics]\ntheta = [1, 2, 3]\n", "6 numbers"),
        ("[dynamics]\ntheta = [0, 1, 0, 1, 0, 1]\n", "> 0"),
        ("[other]\nx = 1\n", "no [dynamics]"),
        ("theta = [", "not valid TOML"),
        ('[dynamics]\ntheta = [1, 1, 0, 1, 0, "a"]\n', "6 numbers"),
    ],
)
def test_bad_dynamics_files_give_one_line(tmp_path: Path, text: str, needle: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=r"bad\.toml") as info:
        load_dynamics(f)
    assert needle in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("# fit\n[dynamics]\ntheta = [1, 2, 3\nname = 'x'\n", ":4: not valid TOML: unclosed array"),
        ("[dynamics]\nname = 'x'\n\ntheta = [1, 2, 3]\n", ":4: theta must be a list of 6 numbers"),
        ("[dynamics]\ntheta = [0.2, 0.2, 0, -1, 0, 1]\n", ":2: theta4 must be > 0, got -1"),
        ("[dynamics]\ntheta = [0.2, 0.2, 0, nan, 0, 1]\n", ":2: theta must be 6 finite numbers"),
        ("x = 1\n[dynamics]\ntheta = [0.2, 0.2, 0, 1, 0, 1]\nname = 3\n", ":4: name must be"),
        ("[dynamics]\ntheta = " + "[" * 5000 + "\n", "not valid TOML (nested too deeply)"),
    ],
)
def test_a_bad_dynamics_file_names_its_line(tmp_path: Path, text: str, says: str) -> None:
    """``FILE:LINE: reason``: the line of the TOML syntax error or of the key that is wrong."""
    f = tmp_path / "mybot.toml"
    f.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_dynamics(f)
    message = str(info.value)
    assert str(f) in message and says in message, message
    assert message.startswith(f"{f}{says}") or not says.startswith(":"), message
    assert "\n" not in message


def test_a_dynamics_fifo_is_refused_at_once(tmp_path: Path) -> None:
    import os

    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    with pytest.raises(ConfigError, match="not a regular file"):
        load_dynamics(fifo)


def test_unknown_dynamics_names() -> None:
    with pytest.raises(ConfigError, match="unknown dynamics 'fast'"):
        load_dynamics("fast")
    with pytest.raises(ConfigError, match="cannot read"):
        load_dynamics("/nonexistent/x.toml")
    with pytest.raises(ConfigError):
        Dynamics("x", (1.0, 1.0, 0.0, 1.0, 0.0, math.nan))


def test_bad_arguments_raise_value_error() -> None:
    m = RobotModel()
    with pytest.raises(ValueError):
        m.step(-1.0)
    with pytest.raises(ValueError):
        m.command_velocity(math.inf)
    with pytest.raises(ValueError):
        RobotModel(pose=(0.0, math.nan, 0.0))


_STATE = ("u_m_s", "w_rad_s", "x_m", "y_m", "theta_rad", "left_travel_m", "right_travel_m",
          "path_m")  # fmt: skip


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(["laser", "no-laser", "laut"]),
    commands=st.lists(
        st.tuples(st.floats(-0.9, 0.9), st.floats(-2.0, 2.0), st.floats(0.0, 0.3), st.booleans()),
        min_size=1,
        max_size=12,
    ),
)
def test_velocity_mode_loop_gives_the_same_floats_as_one_substep_at_a_time(
    name: str, commands: list[tuple[float, float, float, bool]]
) -> None:
    """step() runs velocity mode in one loop over local variables (the emulator's hot path);
    every float must equal the sub-step by sub-step integration, bit for bit, or lockstep
    byte streams would change."""
    fast, slow = RobotModel(name, pose=(0.1, -0.2, 3.0)), RobotModel(name, pose=(0.1, -0.2, 3.0))
    for v, w, dt, hold in commands:
        for m in (fast, slow):
            m.command_velocity(v)
            m.command_rotation(w)
            m.hold = hold
        fast.step(dt)
        if dt > 0.0 and not slow.at_rest:
            n = max(1, math.ceil(dt / slow.substep_s - 1e-9))
            for _ in range(n):
                slow._substep(dt / n)
        assert [getattr(fast, a) for a in _STATE] == [getattr(slow, a) for a in _STATE]


def test_the_bench_cruise_reaches_a_fixed_point_of_the_floats() -> None:
    """bench/emulator.py's client holds VEL 100 mm/s, RVEL 5 deg/s: within 10 s the
    velocities stop changing, bit for bit (the case the velocity loop's reuse is for), and
    the pose goes on matching the sub-step by sub-step integration."""
    fast, slow = RobotModel("laser"), RobotModel("laser")
    for m in (fast, slow):
        m.command_velocity(0.1)
        m.command_rotation(math.radians(5.0))
    seen = []
    for _ in range(600):
        fast._step_chunks([0.02] * 5)
        for _ in range(20):
            slow._substep(0.005)
        seen.append((fast.u_m_s, fast.w_rad_s))
    assert len(set(seen[-100:])) == 1
    assert [getattr(fast, a) for a in _STATE] == [getattr(slow, a) for a in _STATE]


@settings(max_examples=25, deadline=None)
@given(
    name=st.sampled_from(["laser", "no-laser", "laut"]),
    slow_limits=st.booleans(),
    cruises=st.lists(
        st.tuples(
            st.floats(-0.9, 0.9) | st.sampled_from([0.0, 0.1, -0.75]),
            st.floats(-2.0, 2.0) | st.sampled_from([0.0, 0.0872, -1.745]),
            st.floats(9.0, 14.0),
            st.sampled_from([0.02, 0.013, 0.1]),
            st.booleans(),
        ),
        min_size=1,
        max_size=3,
    ),
)
def test_a_long_cruise_gives_the_floats_of_one_substep_at_a_time(
    name: str, slow_limits: bool, cruises: list[tuple[float, float, float, float, bool]]
) -> None:
    """A constant command held for 9-14 s brings the velocities to a fixed point of the
    floats, where the velocity loop reuses the last sub-step's stages (only the pose moves
    on): every float, the sign of a zero included, must equal the sub-step by sub-step
    integration, through the fixed point and out of it at the next command."""
    limits = Limits(accel_m_s2=0.1, decel_m_s2=0.2) if slow_limits else None
    fast = RobotModel(name, pose=(0.1, -0.2, 3.0), limits=limits)
    slow = RobotModel(name, pose=(0.1, -0.2, 3.0), limits=limits)
    for v, w, seconds, dt, hold in cruises:
        for m in (fast, slow):
            m.command_velocity(v)
            m.command_rotation(w)
            m.hold = hold
        for _ in range(round(seconds / dt)):
            fast.step(dt)
            if dt > 0.0 and not slow.at_rest:
                n = max(1, math.ceil(dt / slow.substep_s - 1e-9))
                for _ in range(n):
                    slow._substep(dt / n)
        assert [getattr(fast, a).hex() for a in _STATE] == [getattr(slow, a).hex() for a in _STATE]


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(["laser", "no-laser", "laut"]),
    slow_limits=st.booleans(),
    stretches=st.lists(
        st.tuples(
            st.floats(-0.9, 0.9),
            st.floats(-2.0, 2.0),
            st.booleans(),
            st.lists(st.sampled_from([0.0, 0.001, 0.005, 0.0137, 0.02, 0.04]), max_size=8),
            st.sets(st.integers(0, 7)),
        ),
        min_size=1,
        max_size=8,
    ),
)
def test_step_chunks_gives_the_floats_of_one_step_per_chunk(
    name: str, slow_limits: bool, stretches: list[tuple[float, float, bool, list[float], set[int]]]
) -> None:
    """The emulator hands a whole advance's chunks to the model in one call, the sonar
    firing between them (on_mark): every float, and the state each mark sees, must equal
    one step() per chunk, or lockstep byte streams would change. Zero chunks and a robot
    coming to rest (where step() skips) are included, and slow limits saturate often."""
    limits = Limits(accel_m_s2=0.1, decel_m_s2=0.2) if slow_limits else None
    fused = RobotModel(name, pose=(0.3, 0.1, -2.0), limits=limits)
    ref = RobotModel(name, pose=(0.3, 0.1, -2.0), limits=limits)
    for v, w, hold, dts, mark_set in stretches:
        for m in (fused, ref):
            m.command_velocity(v)
            m.command_rotation(w)
            m.hold = hold
        marks = sorted(i for i in mark_set if i < len(dts))
        seen: list[list[float]] = []

        def mark(seen: list[list[float]] = seen) -> None:
            seen.append([getattr(fused, a) for a in _STATE])

        fused._step_chunks(dts, marks, mark)
        expected = []
        for i, dt in enumerate(dts):
            ref.step(dt)
            if i in marks:
                expected.append([getattr(ref, a) for a in _STATE])
        assert seen == expected
        assert [getattr(fused, a) for a in _STATE] == [getattr(ref, a) for a in _STATE]


def test_a_subnormal_command_gives_the_floats_of_one_substep_at_a_time() -> None:
    """RVEL 2.2e-313 rad/s (through the Python API): a stage's dw * h / 2 is subnormal,
    where halving after the product rounds twice; the velocity loop and the sub-step must
    still agree bit for bit."""
    fast, slow = (
        RobotModel("laser", pose=(0.1, -0.2, 3.0)),
        RobotModel("laser", pose=(0.1, -0.2, 3.0)),
    )
    for m in (fast, slow):
        m.command_velocity(0.0)
        m.command_rotation(2.2250738585e-313)
    for _ in range(42):
        fast.step(0.1)
        for _ in range(20):
            slow._substep(0.1 / 20)
    assert [getattr(fast, a).hex() for a in _STATE] == [getattr(slow, a).hex() for a in _STATE]
