"""The control loop counts lost SIPs as the client does (``p3dx.client.LostSips``): elapsed
time against SIPs received, so a late SIP followed by an on-time one is no loss, and the
slots still unconfirmed when the run ends are counted, so ``cycles + lost`` is the run's
slot count. Over real bytes: a lockstep emulator on a pty with drop and delay faults, the
client's clock stamping chosen SIPs late (a synthetic late-then-on-time arrival), and
``p3dx track --lockstep`` through ``main``.
"""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import p3dx
from controller.laws import FuzzyTracker
from controller.loop import ControlLoop, ExitReason, LostSlots, unconfirmed_in_run
from controller.runfolder import read_log
from controller.trajectories import FigureEight
from p3dx.client import LostSips
from p3dx.emulator.faults import FaultPlan
from p3dx.emulator.serve import EmulatorHandle, serve_pty
from p3dx.emulator.server import Emulator
from p3dx.protocol import PacketType
from tools.cli import main

CYCLE_S = 0.1
LATE_S = 0.06  # 0.6 of a cycle: the old rule (a gap over 1.5 cycles) counted it lost


# --- the two counters are one rule ------------------------------------------------------------
@st.composite
def _arrivals(draw: st.DrawFn) -> list[float]:
    """SIP times (s): a drifting schedule, late SIPs, drops, bursts and early ones."""
    drift = draw(st.floats(0.99, 1.01))
    out: list[float] = []
    for i in range(draw(st.integers(1, 120))):
        kind = draw(st.sampled_from(("on time", "on time", "late", "drop", "burst", "early")))
        t = i * CYCLE_S * drift
        if kind == "drop":
            continue
        if kind == "late":
            t += draw(st.floats(0.0, 1.7)) * CYCLE_S
        elif kind == "early":
            t -= draw(st.floats(0.0, 0.5)) * CYCLE_S
        elif kind == "burst" and out:
            t = out[-1] + draw(st.floats(0.0, 0.01))
        out.append(max(t, out[-1]) if out else t)
    return out


@settings(max_examples=300, deadline=None)
@given(_arrivals())
def test_the_loops_counter_is_the_clients(times: list[float]) -> None:
    """``LostSlots`` is a copy (controller may not import p3dx): the same counts after every
    SIP, confirmed and unconfirmed."""
    ours, theirs = LostSlots(), LostSips()
    for t in times:
        assert ours.update(t, CYCLE_S) == theirs.update(t, CYCLE_S)
        assert ours.unconfirmed == theirs.unconfirmed


@pytest.mark.parametrize(
    ("skipped", "last_t_s", "in_run"),
    [(0, 3.0, 0), (1, 3.0, 1), (2, 3.0, 2), (1, 3.1, 0), (2, 3.1, 1), (3, 2.0, 3), (1, 3.16, 0)],
)
def test_unconfirmed_slots_inside_a_3_s_run(skipped: int, last_t_s: float, in_run: int) -> None:
    assert unconfirmed_in_run(skipped, last_t_s, 3.0, CYCLE_S) == in_run


# --- over real bytes: a lockstep emulator, late stamps, drops ----------------------------------
class _LateClock:
    """The client's clock: the lockstep emulator's time, ``LATE_S`` later in chosen slots.

    A SIP of such a slot is stamped as if it came 60 ms late and its successor on time; all
    else (the bytes, the emulator's schedule) is untouched.
    """

    def __init__(self, handle: EmulatorHandle) -> None:
        self._sim = handle.sim_time
        self.late_slots: set[int] = set()

    def __call__(self) -> float:
        t = self._sim()
        return t + LATE_S if round(t / CYCLE_S) in self.late_slots else t


def _old_rule(times: list[float]) -> int:
    """What controller/loop.py counted before: ``round(gap / cycle) - 1`` per gap > 1.5 cycles."""
    return sum(max(1, round((b - a) / CYCLE_S) - 1) for a, b in itertools.pairwise(times)
               if b - a > 1.5 * CYCLE_S)  # fmt: skip


def _run(plan: FaultPlan, late: tuple[int, ...], duration_s: float) -> tuple[object, ...]:
    """One lockstep run of the loop; returns the result, the client's stats, the loop's SIP
    times (s, as stamped) and the emulated slots the run had a SIP in."""
    with serve_pty(Emulator(dynamics="ideal", faults=plan), clock="lockstep") as h:
        clock = _LateClock(h)
        stamps: list[float] = []
        with p3dx.connect(h.url, clock=clock, switch_baud=None) as robot:
            robot.client.add_listener(
                (PacketType.SIP_STOPPED, PacketType.SIP_MOVING),
                lambda t, raw, sip: stamps.append(t),
            )
            start = robot.enable_motors()
            k0 = round(start.t_s / CYCLE_S)
            clock.late_slots.update(k0 + k for k in late)
            loop = ControlLoop(robot, FuzzyTracker(), FigureEight(), duration_s=duration_s,
                               stale_s=5.0, max_sip_age_s=None)  # fmt: skip
            result = loop.run()
            stats = robot.stats
    run = [t for t in stamps if start.t_s - 1e-9 <= t <= start.t_s + result.t_end_s + 1e-6]
    # the slot of each SIP, late stamps (0.6 of a cycle) included
    slots = {math.floor((t - start.t_s) / CYCLE_S + 0.25) for t in stamps if t > start.t_s - 1e-9}
    return result, stats, run, {k for k in slots if k * CYCLE_S < duration_s - 0.05}


@pytest.mark.e2e
def test_late_then_on_time_sips_are_not_lost_by_the_loop_nor_the_client() -> None:
    result, stats, run, _ = _run(FaultPlan(), late=(7, 15, 16, 31), duration_s=4.0)
    assert result.exit is ExitReason.COMPLETED  # type: ignore[attr-defined]
    assert _old_rule(run) == 3  # the pattern is there: three gaps over 1.5 cycles
    assert result.lost_sips == 0 and result.cycles == 40  # type: ignore[attr-defined]
    assert stats.sips_lost == 0  # type: ignore[attr-defined]


@pytest.mark.e2e
def test_dropped_sips_are_lost_late_ones_not_and_every_slot_is_a_cycle_or_a_loss() -> None:
    """Lockstep with 15 % drops and 30 % delays (a delay is wall time: lockstep stamps do not
    show it) and late stamps: the loop counts exactly the run's slots without a SIP, the
    same as the client's counter over the run's SIPs plus the unconfirmed end."""
    plan = FaultPlan(drop=0.15, delay=0.3, delay_ms=30, seed=5)
    result, _, run, slots = _run(plan, late=(7, 15, 16, 31), duration_s=6.0)
    assert result.exit is ExitReason.COMPLETED  # type: ignore[attr-defined]
    missing = 60 - len(slots)
    assert missing >= 5  # the drops happened (seeded)
    assert result.lost_sips == missing  # type: ignore[attr-defined]
    assert result.cycles + result.lost_sips == 60  # type: ignore[attr-defined]
    client_rule = LostSips()
    for t in run:
        client_rule.update(t, CYCLE_S)
    tail = unconfirmed_in_run(client_rule.unconfirmed, run[-1] - run[0], 6.0, CYCLE_S)
    assert client_rule.lost + tail == missing
    assert _old_rule(run) > missing  # the late stamps would have counted too


@pytest.mark.e2e
def test_track_reports_the_run_slots_without_a_sip(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "r"
    assert main(["track", "--lockstep", "--faults", "drop=0.2,delay=0.2,seed=3",
                 "--trajectory", "line", "--duration", "8", "--out", str(d)]) == 0  # fmt: skip
    s = json.loads((d / "summary.json").read_text())
    rows = {round(t / CYCLE_S) for t in read_log(d)["t_s"]}
    lost = s["sips_lost_in_loop"]
    assert lost == 80 - len(rows) and lost >= 8
    assert s["cycles_logged"] + lost == 80
    assert f"{lost} SIPs lost" in capsys.readouterr().out
