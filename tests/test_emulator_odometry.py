"""Imperfect odometry (issue 14 point 3): off by default, seeded, each error term doing
what it says, the true pose kept apart from the reported one, the loader's errors.

Driven with raw command bytes on the sans-I/O server and its explicit clock.
"""

from __future__ import annotations

import math
import random
import statistics
from pathlib import Path

import pytest

from p3dx.emulator import Emulator
from p3dx.emulator.odometry import (
    ODOMETRY_PRESETS,
    DeadReckoning,
    OdometryErrors,
    load_odometry,
)
from p3dx.errors import ConfigError
from p3dx.protocol import Command, Deframer, MotorSIP, decode_encoder, decode_sip, encode_command

TRACK_M = 2.0 / (1000.0 * 0.0056)  # nominal track from DiffConvFactor


def cmd(c: int, arg: int | bytes | None = None) -> bytes:
    return encode_command(c, arg)


class Drive:
    def __init__(self, **kw: object) -> None:
        self.em = Emulator(**kw)  # type: ignore[arg-type]
        self.em.feed(cmd(0) + cmd(1) + cmd(2))
        self.em.feed(cmd(Command.OPEN) + cmd(Command.ENABLE, 1) + cmd(Command.SONAR, 0))
        self.d = Deframer()
        self.raw = bytearray()

    def step(self, *commands: bytes) -> MotorSIP:
        self.em.feed(b"".join(commands) or cmd(Command.PULSE))
        self.em.advance(self.em.cycle_s)
        out = self.em.tick()
        self.raw += out
        return [decode_sip(p) for p in self.d.feed(out) if p[3] in (0x32, 0x33)][-1]

    def until_done(self) -> None:
        for _ in range(400):
            if not self.step().moving:
                return
        raise AssertionError("still moving")

    def drive(self, v_mm_s: int, w_deg_s: int, cycles: int) -> None:
        for _ in range(cycles):
            self.step(cmd(Command.VEL, v_mm_s), cmd(Command.RVEL, w_deg_s))
        self.step(cmd(Command.STOP))
        self.until_done()


def _model(**kw: object) -> OdometryErrors:
    return OdometryErrors("test", **kw)  # type: ignore[arg-type]


# ---------------------------------------------------------------------- off by default
def test_default_odometry_is_the_truth() -> None:
    d = Drive()
    assert d.em.model.odometry_errors is None
    d.drive(400, 15, 60)
    em = d.em
    assert em.odometry_pose == em.true_odometry == em.model.true_odometry()
    assert em.true_pose == pytest.approx(em.true_odometry)  # frames coincide at pose 0


def test_realistic_keeps_true_and_reported_apart_and_is_seeded() -> None:
    def run(seed: int) -> tuple[bytes, tuple[float, float, float], tuple[float, float, float]]:
        d = Drive(odometry="realistic", seed=seed)
        d.drive(300, 20, 100)
        d.drive(300, -20, 100)
        return bytes(d.raw), d.em.odometry_pose, d.em.true_odometry

    raw0, odo0, true0 = run(0)
    assert run(0) == (raw0, odo0, true0)  # same seed, same bytes
    raw1, odo1, _ = run(1)
    assert raw1 != raw0 and odo1 != odo0
    err = math.hypot(odo0[0] - true0[0], odo0[1] - true0[1])
    assert 0.0005 < err < 0.05  # ~6 m driven: mm to cm, not zero, not metres
    # The SIP reports the dead-reckoned pose, not the true one.
    sip = decode_sip(next(p for p in reversed(Deframer().feed(raw0)) if p[3] in (0x32, 0x33)))
    assert sip.xpos_raw == round(odo0[0] * 1000) & 0xFFFF


# ---------------------------------------------------------------------- each term
def test_wheel_scale_curves_a_straight_path_and_scales_distance() -> None:
    d = Drive(odometry=_model(wheel_scale=(0.01, 0.02)), dynamics="ideal")
    d.drive(500, 0, 40)
    x, y, th = d.em.true_pose
    assert y == 0.0 and th == 0.0  # truly straight
    ox, _, oth = d.em.odometry_pose
    assert ox == pytest.approx(x * 1.015, rel=1e-3)
    assert oth == pytest.approx(x * 0.01 / TRACK_M, rel=1e-2)  # (e_r - e_l) per m / track
    left, right = d.em.model.encoder_travel_m()
    assert (left, right) == pytest.approx((x * 1.01, x * 1.02), rel=1e-9)


def test_track_scale_misreads_turns_and_head_turns_short() -> None:
    d = Drive(odometry=_model(track_scale=1.05), dynamics="ideal")
    d.step(cmd(Command.HEAD, 90))
    d.until_done()
    assert math.degrees(d.em.odometry_pose[2]) == pytest.approx(90, abs=0.1)
    assert math.degrees(d.em.true_pose[2]) == pytest.approx(90 / 1.05, abs=0.1)


def test_systematic_heading_drift_only_while_rolling() -> None:
    d = Drive(odometry=_model(heading_drift_rad_per_m=0.01), dynamics="ideal")
    d.drive(500, 0, 40)
    x = d.em.true_pose[0]
    assert d.em.odometry_pose[2] == pytest.approx(0.01 * x, rel=1e-6)
    before = d.em.odometry_pose
    for _ in range(20):
        d.step()
    assert d.em.odometry_pose == before  # nothing drifts at rest


def test_slip_variance_grows_with_distance_and_acceleration() -> None:
    def spread(d_m: float, accel: float, n: int = 4000) -> float:
        rng = random.Random(7)
        errs = []
        for _ in range(n):
            dr = DeadReckoning(_model(slip_m=1e-6, slip_accel_m_s2=1e-5), TRACK_M, rng)
            dr.step(d_m, d_m, accel, accel)
            errs.append(dr.left_m - d_m)
        return statistics.pvariance(errs)

    assert spread(0.01, 0.0) == pytest.approx(1e-6 * 0.01, rel=0.1)
    assert spread(0.04, 0.0) == pytest.approx(4e-6 * 0.01, rel=0.1)
    assert spread(0.01, 0.5) == pytest.approx((1e-6 + 0.5e-5) * 0.01, rel=0.1)


def test_heading_noise_is_a_random_walk_per_metre() -> None:
    rng = random.Random(3)
    ends = []
    for _ in range(2000):
        dr = DeadReckoning(_model(heading_noise_rad_per_sqrt_m=0.01), TRACK_M, rng)
        for _ in range(40):
            dr.step(0.025, 0.025, 0.0, 0.0)  # 1 m in 40 steps
        ends.append(dr.pose[2])
    assert statistics.pstdev(ends) == pytest.approx(0.01, rel=0.1)


def test_encoder_quantisation_counts_whole_ticks() -> None:
    dr = DeadReckoning(_model(ticks_per_mm=2.0), TRACK_M, random.Random(0))
    for _ in range(10):
        dr.step(0.00033, 0.00033, 0.0, 0.0)  # 0.33 mm = 0.66 tick per step
    assert dr.ticks() == (6, 6)  # floor(3.3 mm x 2)
    assert dr.pose[0] == pytest.approx(0.003)  # integrated from the 6 whole ticks
    d = Drive(odometry=_model(ticks_per_mm=128.0), dynamics="ideal")
    d.drive(300, 10, 10)
    d.em.feed(cmd(Command.ENCODER, 1))
    d.em.advance(d.em.cycle_s)
    enc = [decode_encoder(p) for p in Deframer().feed(d.em.tick()) if p[3] == 0x90]
    left, right = d.em.model.encoder_travel_m()
    assert (enc[0].left_ticks, enc[0].right_ticks) == (
        round(left * 128_000),
        round(right * 128_000),
    )


# ---------------------------------------------------------------------- servo and SETO
def test_move_goes_by_the_encoders_and_seto_resets_the_reported_pose() -> None:
    d = Drive(odometry=_model(wheel_scale=(0.02, 0.02)), dynamics="ideal")
    d.step(cmd(Command.MOVE, 1000))
    d.until_done()
    assert d.em.odometry_pose[0] == pytest.approx(1.0, abs=0.001)
    assert d.em.true_pose[0] == pytest.approx(1.0 / 1.02, abs=0.001)  # it truly went short
    d.step(cmd(Command.SETO))
    assert d.em.odometry_pose == (0.0, 0.0, 0.0) == pytest.approx(d.em.true_odometry)
    assert d.em.true_pose[0] == pytest.approx(1.0 / 1.02, abs=0.001)


# ---------------------------------------------------------------------- loader
def test_load_odometry_names_files_and_errors(tmp_path: Path) -> None:
    assert load_odometry(None) is None and load_odometry("none") is None
    assert load_odometry("off") is None
    assert load_odometry("realistic") is ODOMETRY_PRESETS["realistic"]
    model = _model(track_scale=1.01)
    assert load_odometry(model) is model
    path = tmp_path / "mine.toml"
    path.write_text("[odometry]\nwheel_scale = [0.001, -0.001]\ntrack_scale = 1.002\n"
                    "slip_m = 1e-7\nticks_per_mm = 128\n")  # fmt: skip
    got = load_odometry(path)
    assert got is not None and got.name == "mine" and got.wheel_scale == (0.001, -0.001)
    assert Emulator(odometry=str(path)).model.odometry_errors == got
    bad = {
        "[odometry]\ntrack_scale = 3\n": "track_scale",
        "[odometry]\nslip = 1\n": "unknown key 'slip'",
        "[odometry]\nwheel_scale = 0.1\n": "wheel_scale must be 2 numbers",
        "[odometry]\nslip_m = -1\n": ">= 0",
        "[odometry]\nslip_m = 'x'\n": "slip_m must be a number",
        "[other]\n": "no [odometry] table",
        "odometry = [": "not valid TOML",
    }
    for text, match in bad.items():
        path.write_text(text)
        with pytest.raises(ConfigError, match=match.replace("[", r"\[")):
            load_odometry(path)
    with pytest.raises(ConfigError, match="unknown odometry 'bogus'"):
        load_odometry("bogus")
    with pytest.raises(ConfigError, match="cannot read odometry file"):
        load_odometry(tmp_path / "missing.toml")
    with pytest.raises(ConfigError):
        Emulator(odometry="bogus")


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("[odometry]\n\nslip = 1\n", ":3: unknown key 'slip' (did you mean slip_m?)"),
        ("[odometry]\nwheel_scale = [0, 0]\ntrack_scale = 3\n", ":3: track_scale must be > 0.5"),
        ("[odometry]\nslip_m = 1e-7\nticks_per_mm = -1\n", ":3: ticks_per_mm must be >= 0"),
        ("[odometry]\nheading_noise_rad_per_sqrt_m = inf\n", ":2: heading_noise_rad_per_sqrt"),
        ("[odometry]\nwheel_scale = [0.6, 0]\n", ":2: wheel_scale must be > -0.5 and < 0.5"),
        ("# mine\n[odometry]\nslip_m = 'x'\n", ":3: slip_m must be a number"),
        ("[odometry\nslip_m = 0\n", ":1: not valid TOML: expected ']'"),
    ],
)
def test_a_bad_odometry_file_names_its_line(tmp_path: Path, text: str, says: str) -> None:
    """``FILE:LINE: reason``: the line of the TOML syntax error or of the key that is wrong."""
    path = tmp_path / "odo.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_odometry(path)
    message = str(info.value)
    assert message.startswith(f"{path}{says}"), message
    assert "\n" not in message
