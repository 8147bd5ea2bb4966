"""ControlLoop against an in-test RobotPort with ideal kinematics: every way out stops the
robot first, reference time follows the SIP clock across lost SIPs, and the counts."""

from __future__ import annotations

import logging
import math
import os
import signal
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import pytest

from controller.fuzzy import FuzzyGains
from controller.geometry import point_of_interest
from controller.laws import FuzzyTracker, TanhTracker, Tracker
from controller.loop import (
    ControlLoop,
    CycleRow,
    ExitReason,
    RefSource,
    RobotPort,
    Terminated,
    sigterm_raises,
)
from controller.trajectories import FigureEight, Line, Positioning, Ref, Trajectory

Event = tuple[object, ...]


@dataclass(frozen=True)
class State:
    t_s: float
    x_m: float
    y_m: float
    theta_rad: float
    v_m_s: float
    omega_rad_s: float
    battery_v: float
    motors_enabled: bool
    estop: bool


class LinkLostError(TimeoutError):
    """Like p3dx.errors.LinkLostError: a TimeoutError."""


class EStopError(Exception):
    """Named like p3dx.errors.EStopError."""


class FakeWall:
    """An injected wall clock that only moves when told to."""

    def __init__(self) -> None:
        self.now = 50.0

    def __call__(self) -> float:
        return self.now


class FakeRobot:
    """Ideal unicycle integrated exactly under a zero-order hold, one SIP per period.

    ``faults`` maps a SIP number (0 = first) to what happens when that SIP is due: an
    exception to raise, ``"drop"`` (it is lost: time moves on), ``"late"`` (stamped 60 ms
    late, 0.6 of a cycle), ``"estop"``, ``"motors off"``, or a callable run first. Every
    call and fault is appended to ``events``.
    """

    def __init__(
        self,
        *,
        faults: dict[object, object] | None = None,
        events: list[Event] | None = None,
        wall: FakeWall | None = None,
        command_s: float = 0.002,
        v_max: float = 1.5,
        w_max: float = math.radians(300),
        quantise: bool = False,
        t_start: float = 1000.0,
    ) -> None:
        self.faults: dict[object, object] = dict(faults or {})
        self.events: list[Event] = [] if events is None else events
        self.wall = wall or FakeWall()
        self.command_s = command_s
        self.v_max, self.w_max, self.quantise = v_max, w_max, quantise
        self.t = t_start
        self.pose = (0.0, 0.0, 0.0)
        self.cmd = (0.0, 0.0)
        self.sip = 0
        self.stop_raises: BaseException | None = None

    def _advance(self) -> None:
        x, y, psi = self.pose
        u, w = self.cmd
        dt = 0.1
        if abs(w) < 1e-12:
            self.pose = (x + u * math.cos(psi) * dt, y + u * math.sin(psi) * dt, psi)
        else:
            p2 = psi + w * dt
            self.pose = (
                x + u / w * (math.sin(p2) - math.sin(psi)),
                y - u / w * (math.cos(p2) - math.cos(psi)),
                p2,
            )
        self.t += dt

    def wait_sip(self, timeout_s: float, /) -> State:
        self.events.append(("wait_sip", timeout_s))
        while True:
            if self.sip > 0:
                self._advance()
            n = self.sip
            self.sip += 1
            fault = self.faults.get(n)
            if fault == "drop":
                self.events.append(("fault", n, "drop"))
                continue
            break
        self.wall.now += 0.1
        estop = fault == "estop"
        motors = fault not in ("estop", "motors off")
        if callable(fault):
            self.events.append(("fault", n, "callable"))
            fault()
        elif isinstance(fault, BaseException):
            self.events.append(("fault", n, type(fault).__name__))
            raise fault
        elif fault is not None:
            self.events.append(("fault", n, fault))
        x, y, psi = self.pose
        t = self.t + 0.06 if fault == "late" else self.t
        return State(t, x, y, psi, self.cmd[0], self.cmd[1], 12.5, motors, estop)

    def set_velocity(self, v_m_s: float, omega_rad_s: float, /) -> tuple[float, float]:
        v = max(-self.v_max, min(self.v_max, v_m_s))
        w = max(-self.w_max, min(self.w_max, omega_rad_s))
        if self.quantise:  # VEL in mm/s, RVEL in deg/s, as the wire carries them
            v = round(v * 1000) / 1000
            w = math.radians(round(math.degrees(w)))
        self.wall.now += self.command_s
        self.events.append(("set_velocity", v, w))
        fault = self.faults.get(("set_velocity", self.sip - 1))
        if isinstance(fault, BaseException):
            raise fault
        self.cmd = (v, w)
        return v, w

    def stop(self) -> None:
        self.events.append(("stop",))
        self.cmd = (0.0, 0.0)
        if self.stop_raises is not None:
            raise self.stop_raises


def make_loop(
    robot: FakeRobot,
    *,
    duration: float = 2.0,
    traj: RefSource | None = None,
    on_cycle: Callable[[CycleRow], object] | None = None,
    tracker: Tracker | None = None,
) -> ControlLoop:
    port: RobotPort = robot  # the fake satisfies the protocol (mypy checks this line)
    return ControlLoop(
        port,
        tracker or FuzzyTracker(),
        traj or Line(),
        duration_s=duration,
        wall_clock=robot.wall,
        on_cycle=on_cycle,
    )


def after_fault(events: list[Event]) -> list[Event]:
    i = max(i for i, e in enumerate(events) if e[0] == "fault")
    return events[i + 1 :]


# --- normal completion -----------------------------------------------------------------------
def test_completes_and_stops() -> None:
    rows: list[CycleRow] = []
    robot = FakeRobot()
    result = make_loop(robot, duration=2.0, on_cycle=rows.append).run()
    assert result.exit is ExitReason.COMPLETED and result.reason == "completed"
    assert result.exit_code == 0
    assert result.cycles == 20 and len(rows) == 20
    assert [r.t_s for r in rows] == pytest.approx([0.1 * i for i in range(20)])
    assert robot.events[-1] == ("stop",) and robot.events[-2][0] == "wait_sip"
    assert sum(e == ("stop",) for e in robot.events) == 1
    calls = [e[0] for e in robot.events]
    # wakes on each SIP and commands at once: wait, set, wait, set, ...
    assert calls[:4] == ["wait_sip", "set_velocity", "wait_sip", "set_velocity"]
    assert robot.events[0] == ("wait_sip", 0.5)
    assert result.faults_seen == () and result.stop_error is None
    assert (result.lost_sips, result.saturations, result.overruns) == (0, 0, 0)


def test_rows_carry_what_the_law_computed() -> None:
    rows: list[CycleRow] = []
    robot = FakeRobot()
    law = FuzzyTracker()
    make_loop(robot, duration=1.0, on_cycle=rows.append, tracker=law).run()
    r = rows[3]
    out = law.evaluate((r.x_m, r.y_m, r.psi_rad), Line().at(r.t_s))
    assert (r.u_ref_m_s, r.w_ref_rad_s) == (out.u_ref, out.omega_ref)
    assert (r.kx_1_s, r.ky_1_s, r.nux_m_s, r.nuy_m_s) == (out.kx, out.ky, out.nu_x, out.nu_y)
    assert (r.xp_m, r.yp_m) == point_of_interest((r.x_m, r.y_m, r.psi_rad), 0.15)
    assert r.e_m == pytest.approx(math.hypot(r.ex_m, r.ey_m))
    assert (r.xd_m, r.yd_m, r.xdot_d_m_s, r.ydot_d_m_s) == tuple(Line().at(r.t_s))
    assert r.battery_v == 12.5
    assert r.latency_ms == pytest.approx(2.0)  # the fake takes 2 ms to write a command
    # measured velocity = what was commanded the cycle before (ideal robot)
    assert (r.u_meas_m_s, r.w_meas_rad_s) == (rows[2].u_cmd_m_s, rows[2].w_cmd_rad_s)


@pytest.mark.parametrize("traj", [Positioning(), Line(), FigureEight()], ids=lambda t: t.name)
@pytest.mark.parametrize("law", [FuzzyTracker(), TanhTracker()], ids=lambda x: type(x).__name__)
def test_ideal_robot_tracks_each_paper_trajectory(traj: Trajectory, law: Tracker) -> None:
    rows: list[CycleRow] = []
    robot = FakeRobot(quantise=True)
    result = make_loop(
        robot,
        duration=traj.default_duration,
        traj=traj,
        on_cycle=rows.append,
        tracker=law,
    ).run()
    assert result.exit is ExitReason.COMPLETED
    assert result.saturations == 0  # wire rounding is not saturation
    assert rows[-1].e_m < 0.025


def test_saturations_counted() -> None:
    robot = FakeRobot(v_max=0.05)
    result = make_loop(robot, duration=1.0, traj=Positioning()).run()
    assert result.saturations == result.cycles > 0


# --- time -----------------------------------------------------------------------------------
def test_reference_time_skips_lost_sips() -> None:
    seen: list[float] = []

    class Recording:
        def at(self, t: float) -> Ref:
            seen.append(t)
            return Line().at(t)

    robot = FakeRobot(faults={5: "drop", 6: "drop", 12: "drop"}, t_start=123.4)
    rows: list[CycleRow] = []
    result = make_loop(robot, duration=2.0, traj=Recording(), on_cycle=rows.append).run()
    want = [round(0.1 * i, 9) for i in range(20) if i not in (5, 6, 12)]
    assert [round(t, 9) for t in seen] == want
    assert [round(r.t_s, 9) for r in rows] == want
    assert result.lost_sips == 3 and result.sip_gaps == 2
    assert "3 SIPs lost in 2 gaps" in result.faults_seen
    assert result.exit is ExitReason.COMPLETED


@pytest.mark.parametrize(
    ("faults", "lost", "gaps"),
    [
        ({7: "late"}, 0, 0),  # late, then its successor on time: no loss (the old rule: 1)
        ({7: "late", 8: "late", 14: "late"}, 0, 0),
        ({7: "late", 8: "drop"}, 1, 1),  # a late SIP and then a real drop
        ({19: "drop"}, 1, 1),  # the run's last slot: no later SIP confirms it, still lost
        ({18: "drop", 19: "drop"}, 2, 1),
        ({20: "drop"}, 0, 0),  # the slot at 2.0 s is after the run (the SIP ending it)
        ({19: "drop", 20: "drop"}, 1, 1),
    ],
)
def test_lost_sips_are_elapsed_slots_without_a_sip(
    faults: dict[object, object], lost: int, gaps: int
) -> None:
    """As the client counts them (``p3dx.client.LostSips``), and each slot of the run is a
    cycle or a lost SIP, including the unconfirmed ones at its end."""
    result = make_loop(FakeRobot(faults=faults), duration=2.0).run()
    assert result.exit is ExitReason.COMPLETED
    assert (result.lost_sips, result.sip_gaps) == (lost, gaps)
    assert result.cycles + result.lost_sips == 20


def test_overruns_and_latency_by_the_injected_wall_clock() -> None:
    robot = FakeRobot()

    def slow_log(row: CycleRow) -> None:
        if 0.45 < row.t_s < 0.55:
            robot.wall.now += 0.25  # this cycle's work takes longer than a period

    result = make_loop(robot, duration=1.0, on_cycle=slow_log).run()
    assert result.overruns == 1
    assert result.latency_max_s == pytest.approx(0.002)
    assert result.latency_p50_s == pytest.approx(0.002)


# --- every way out stops first ---------------------------------------------------------------
class Collect(logging.Handler):
    def __init__(self, events: list[Event]) -> None:
        super().__init__()
        self.events = events

    def emit(self, record: logging.LogRecord) -> None:
        self.events.append(("log", record.getMessage()))


@pytest.fixture
def events() -> Iterator[list[Event]]:
    out: list[Event] = []
    handler = Collect(out)
    logger = logging.getLogger("controller.loop")
    old = logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.DEBUG)
    yield out
    logger.removeHandler(handler)
    logger.setLevel(old)


@pytest.mark.parametrize(
    ("fault", "exit", "reason"),
    [
        (LinkLostError("no SIP for 0.5 s"), ExitReason.LINK_LOST, "link lost"),
        (TimeoutError("stale"), ExitReason.LINK_LOST, "link lost"),
        (OSError(5, "Input/output error"), ExitReason.LINK_LOST, "link lost"),
        ("estop", ExitReason.ESTOP, "e-stop pressed"),
        ("motors off", ExitReason.MOTORS_DISABLED, "motors disabled"),
        (KeyboardInterrupt(), ExitReason.INTERRUPTED, "interrupted"),
        (Terminated("signal SIGTERM"), ExitReason.TERMINATED, "terminated"),
        (RuntimeError("boom"), ExitReason.ERROR, "error: RuntimeError: boom"),
    ],
    ids=lambda v: v if isinstance(v, str) else type(v).__name__,
)
def test_each_exit_path_stops_before_anything_else(
    events: list[Event], fault: object, exit: ExitReason, reason: str
) -> None:
    rows: list[CycleRow] = []
    robot = FakeRobot(faults={7: fault}, events=events)

    def on_cycle(row: CycleRow) -> None:
        events.append(("row",))
        rows.append(row)

    loop = make_loop(robot, duration=5.0, on_cycle=on_cycle)
    result = loop.run()
    assert result.exit is exit and result.reason == reason
    assert after_fault(events)[0] == ("stop",)
    assert sum(e == ("stop",) for e in events) == 1
    assert not any(e[0] in ("set_velocity", "row") for e in after_fault(events))
    assert len(rows) == result.cycles == 7
    assert result.t_end_s == pytest.approx(0.7 if fault in ("estop", "motors off") else 0.6)
    assert result.exit_code == {ExitReason.INTERRUPTED: 130, ExitReason.TERMINATED: 143}.get(
        exit, 1
    )
    assert result.faults_seen and reason.split(":")[0] in result.faults_seen[0]
    if isinstance(fault, BaseException):
        assert result.exception is fault


def test_first_sip_never_arrives(events: list[Event]) -> None:
    robot = FakeRobot(faults={0: LinkLostError("no SIP")}, events=events)
    result = make_loop(robot).run()
    assert result.exit is ExitReason.LINK_LOST and result.cycles == 0
    assert after_fault(events)[0] == ("stop",)


def test_motors_disabled_at_the_start(events: list[Event]) -> None:
    robot = FakeRobot(faults={0: "motors off"}, events=events)
    result = make_loop(robot).run()
    assert result.exit is ExitReason.MOTORS_DISABLED and "enable them" in result.detail
    assert [e[0] for e in events][:3] == ["wait_sip", "fault", "stop"]


@pytest.mark.parametrize(
    ("fault", "exit"),
    [
        (OSError(32, "Broken pipe"), ExitReason.LINK_LOST),
        (EStopError("STOP button pressed"), ExitReason.ESTOP),
        (KeyboardInterrupt(), ExitReason.INTERRUPTED),
        (ValueError("bad value"), ExitReason.ERROR),
    ],
    ids=lambda v: type(v).__name__,
)
def test_failure_while_commanding_stops_first(
    events: list[Event], fault: BaseException, exit: ExitReason
) -> None:
    robot = FakeRobot(faults={("set_velocity", 4): fault}, events=events)
    result = make_loop(robot).run()
    assert result.exit is exit
    i = max(i for i, e in enumerate(events) if e[0] == "set_velocity")
    assert events[i + 1] == ("stop",)


def test_a_failing_log_is_an_error_not_a_lost_link(events: list[Event]) -> None:
    robot = FakeRobot(events=events)

    def full_disk(row: CycleRow) -> None:
        if row.t_s > 0.25:
            events.append(("fault", "disk"))
            raise OSError(28, "No space left on device")

    result = make_loop(robot, on_cycle=full_disk).run()
    assert result.exit is ExitReason.ERROR
    assert result.reason == "error: OSError: [Errno 28] No space left on device"
    assert "while logging" in result.detail
    assert after_fault(events)[0] == ("stop",)


def test_a_failing_trajectory_or_law_stops_first(events: list[Event]) -> None:
    class Broken:
        def at(self, t: float) -> Ref:
            if t > 0.35:
                events.append(("fault", "traj"))
                raise ZeroDivisionError("division by zero")
            return Line().at(t)

    result = make_loop(FakeRobot(events=events), traj=Broken()).run()
    assert result.exit is ExitReason.ERROR and "ZeroDivisionError" in result.reason
    assert after_fault(events)[0] == ("stop",)

    class NanRef:
        def at(self, t: float) -> Ref:
            return Ref(math.nan, 0.0, 0.0, 0.0)

    events.clear()
    robot = FakeRobot(events=events)
    result = make_loop(robot, traj=NanRef()).run()
    assert result.exit is ExitReason.ERROR and "non-finite command" in result.reason
    assert not any(e[0] == "set_velocity" for e in events)
    assert [e[0] for e in events][:2] == ["wait_sip", "stop"]


def test_stop_failure_is_reported_and_the_reason_kept() -> None:
    robot = FakeRobot(faults={3: LinkLostError("port gone")})
    robot.stop_raises = OSError(19, "No such device")
    result = make_loop(robot).run()
    assert result.exit is ExitReason.LINK_LOST
    assert result.stop_error == "OSError: [Errno 19] No such device"
    assert any("stop failed" in f for f in result.faults_seen)


def test_a_second_ctrl_c_during_the_stop_retries_it() -> None:
    robot = FakeRobot(faults={3: KeyboardInterrupt()})
    calls = []
    real_stop = robot.stop

    def flaky_stop() -> None:
        calls.append(1)
        if len(calls) == 1:
            raise KeyboardInterrupt
        real_stop()

    robot.stop = flaky_stop  # type: ignore[method-assign]
    result = make_loop(robot).run()
    assert result.exit is ExitReason.INTERRUPTED and len(calls) == 2 and result.stop_error is None


def test_system_exit_stops_then_propagates() -> None:
    robot = FakeRobot(faults={2: SystemExit(3)})
    with pytest.raises(SystemExit):
        make_loop(robot).run()
    assert robot.events[-1] == ("stop",)


# --- SIGTERM --------------------------------------------------------------------------------
def test_sigterm_ends_the_run_and_the_handler_is_restored(events: list[Event]) -> None:
    before = signal.getsignal(signal.SIGTERM)
    robot = FakeRobot(faults={4: lambda: os.kill(os.getpid(), signal.SIGTERM)}, events=events)
    with sigterm_raises() as installed:
        assert installed
        result = make_loop(robot).run()
    assert signal.getsignal(signal.SIGTERM) == before
    assert result.exit is ExitReason.TERMINATED and result.exit_code == 143
    assert after_fault(events)[0] == ("stop",)


def test_sigterm_helper_outside_the_main_thread_does_nothing() -> None:
    seen: list[bool] = []

    def body() -> None:
        with sigterm_raises() as installed:
            seen.append(installed)

    th = threading.Thread(target=body, name="p3dx-test-sigterm")
    th.start()
    th.join()
    assert seen == [False]


# --- configuration ----------------------------------------------------------------------------
def test_bad_settings_rejected() -> None:
    robot = FakeRobot()
    for kwargs in ({"duration_s": 0.0}, {"period_s": -0.1}, {"stale_s": math.nan}):
        with pytest.raises(ValueError, match="control loop: need"):
            ControlLoop(robot, FuzzyTracker(), Line(), **kwargs)  # type: ignore[arg-type]


def test_default_duration_and_settings() -> None:
    loop = ControlLoop(FakeRobot(), TanhTracker(), FigureEight())
    assert loop.duration_s == 42.0
    s = loop.settings()
    assert s["controller"] == {"controller": "tanh", "a_m": 0.15, "k_1_s": 2.0, "l_m_s": 0.1}
    assert s["trajectory"]["kind"] == "eight"  # type: ignore[index]
    assert (s["period_s"], s["stale_s"]) == (0.1, 0.5)
    assert FuzzyTracker(FuzzyGains.paper()).describe()["gains_1_s"] == list(FuzzyGains.paper().a)


@dataclass(frozen=True)
class AgedState(State):
    rx_mono_s: float = 0.0


class AgedRobot:
    """SIPs 0.1 s apart by the robot's clock; SIP ``old`` was received ``age_s`` s before it
    was returned (a process paused between receiving and sending)."""

    def __init__(self, old: int, age_s: float) -> None:
        self.old, self.age_s = old, age_s
        self.n = -1
        self.sent: list[tuple[int, float, float]] = []
        self.stopped = 0

    def wait_sip(self, timeout_s: float, /) -> AgedState:
        import time

        self.n += 1
        rx = time.monotonic() - (self.age_s if self.n == self.old else 0.0)
        return AgedState(1.0 + 0.1 * self.n, 0.0, 0.0, 0.0, 0.0, 0.0, 12.5, True, False, rx)

    def set_velocity(self, v: float, w: float, /) -> tuple[float, float]:
        self.sent.append((self.n, v, w))
        return v, w

    def stop(self) -> None:
        self.stopped += 1


def test_a_command_from_an_old_sip_is_not_sent_and_the_next_sip_is_taken() -> None:
    robot = AgedRobot(old=3, age_s=2.0)
    result = ControlLoop(robot, FuzzyTracker(), Line(), duration_s=1.0).run()
    assert result.exit is ExitReason.COMPLETED
    assert [n for n, _, _ in robot.sent] == [0, 1, 2, 4, 5, 6, 7, 8, 9]
    assert result.cycles == 9 and robot.stopped == 1
    assert [f for f in result.faults_seen if f.startswith("command not sent")] == [
        "command not sent: its SIP was 2.00 s old (limit 0.15 s; the process was paused?) "
        "(t=0.30 s)"
    ]


def test_the_sip_age_check_can_be_turned_off_and_is_checked() -> None:
    robot = AgedRobot(old=3, age_s=2.0)
    result = ControlLoop(robot, FuzzyTracker(), Line(), duration_s=1.0, max_sip_age_s=None).run()
    assert len(robot.sent) == 10 and not any("not sent" in f for f in result.faults_seen)
    assert ControlLoop(AgedRobot(0, 0.0), FuzzyTracker(), Line()).max_sip_age_s == 0.15
    with pytest.raises(ValueError, match="max_sip_age_s"):
        ControlLoop(robot, FuzzyTracker(), Line(), max_sip_age_s=0.0)
