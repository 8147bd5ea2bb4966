"""The SIP-clocked 10 Hz control loop over a ``RobotPort``.

Layer: controller. It talks to a robot only through the :class:`RobotPort` protocol
(``p3dx.Robot`` fits it) and imports nothing from ``p3dx``. Each SIP wakes the loop, which
reads the state, evaluates the law and commands the robot at once; there is no sleep, so
the robot's SIP stream is the clock. Reference time is ``state.t_s`` minus the first SIP's
``t_s``: real time on a robot, emulated time in lockstep, and lost SIPs are skipped over in
time, not in count.

Safety: on every way out (duration reached, stale SIPs or lost link, e-stop, motors off,
any exception, Ctrl-C, SIGTERM, SIGHUP or any other fatal signal via :class:`SignalGuard`)
the first thing done is ``robot.stop()`` (VEL 0 / RVEL 0); from then on further signals
are deferred, so a second Ctrl-C cannot cut the shutdown short. Closing the link (CLOSE)
is the caller's job, through the robot's context manager::

    with SignalGuard(), p3dx.connect(url) as robot, RunLog(out) as runlog:
        robot.enable_motors()
        result = ControlLoop(robot, tracker, trajectory, on_cycle=runlog.write).run()
    runlog.write_summary(result, settings)
"""

from __future__ import annotations

import enum
import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from types import FrameType
from typing import NamedTuple, Protocol

from controller.geometry import poi_velocity
from controller.laws import RefLike, Tracker
from controller.metrics import QuantileSketch

log = logging.getLogger(__name__)

DEFAULT_PERIOD_S = 0.1
DEFAULT_STALE_S = 0.5
#: A difference between requested and sent command larger than this counts as a saturation:
#: above half the wire quantum (VEL: 1 mm/s, RVEL: 1 deg/s), so rounding alone never counts.
DEFAULT_SATURATION_TOL = (1e-3, math.radians(1.0))
#: Below this battery voltage (V) a run reports "battery low" (the firmware cuts out near it).
DEFAULT_LOW_BATTERY_V = 11.0
#: A SIP older than this (s by ``time.monotonic``, receive to send; 1.5 cycles at 10 Hz)
#: commands nothing: the process was paused between taking it and sending (SIGSTOP, a
#: suspended laptop), and a command from it would go out after the client's own stop.
DEFAULT_MAX_SIP_AGE_S = 0.15
_MAX_SKIP_REPORTS = 10
#: A wheel stalled for longer than this (s, robot clock) ends a run (issue 13 point 6):
#: pushing against an obstacle heats the motors and the odometry no longer means anything.
DEFAULT_STALL_LIMIT_S = 1.0
_MAX_STALL_REPORTS = 10


# --- what the loop needs from a robot ------------------------------------------------
class StateLike(Protocol):
    """The parts of ``p3dx.RobotState`` the loop reads (SI units, axle centre, odometry frame)."""

    @property
    def t_s(self) -> float:
        """Receive time (s) by the robot's injected clock."""
        ...

    @property
    def x_m(self) -> float:
        """Axle-centre x (m)."""
        ...

    @property
    def y_m(self) -> float:
        """Axle-centre y (m)."""
        ...

    @property
    def theta_rad(self) -> float:
        """Heading (rad)."""
        ...

    @property
    def v_m_s(self) -> float:
        """Measured linear velocity (m/s)."""
        ...

    @property
    def omega_rad_s(self) -> float:
        """Measured angular velocity (rad/s)."""
        ...

    @property
    def battery_v(self) -> float:
        """Battery (V)."""
        ...

    @property
    def motors_enabled(self) -> bool:
        """FLAGS bit 0."""
        ...

    @property
    def estop(self) -> bool:
        """The red STOP button is pressed."""
        ...

    # Optional (read with getattr): ``rx_mono_s``, the receive time by ``time.monotonic``
    # (0.0 or absent: unknown, e.g. a recorded stand-in), for the SIP-age check.


class RobotPort(Protocol):
    """The robot as the loop sees it; ``p3dx.Robot`` satisfies it."""

    def wait_sip(self, timeout_s: float, /) -> StateLike:
        """The next SIP not yet returned; raises ``TimeoutError`` after ``timeout_s`` s."""
        ...

    def set_velocity(self, v_m_s: float, omega_rad_s: float, /) -> tuple[float, float]:
        """Command ``(v m/s, omega rad/s)``; returns what was sent after clamping."""
        ...

    def stop(self) -> None:
        """VEL 0 / RVEL 0."""
        ...


class RefSource(Protocol):
    """A trajectory: the reference at run time ``t`` (s) (``controller.trajectories``)."""

    def at(self, t: float) -> RefLike:
        """``(x_d m, y_d m, xdot_d m/s, ydot_d m/s)`` at ``t`` s."""
        ...


# --- outcome ------------------------------------------------------------------------
class ExitReason(enum.Enum):
    """Why a run ended; ``value`` is the short text used in reports and summary.json."""

    COMPLETED = "completed"
    LINK_LOST = "link lost"
    ESTOP = "e-stop pressed"
    MOTORS_DISABLED = "motors disabled"
    IMPLAUSIBLE = "implausible robot data"
    STALLED = "stalled"
    INTERRUPTED = "interrupted"
    TERMINATED = "terminated"
    ERROR = "error"

    @property
    def exit_code(self) -> int:
        """Process exit code: 0 completed, 130 Ctrl-C, 143 SIGTERM, 1 otherwise.

        (:attr:`RunResult.exit_code` gives 128 + N for the actual signal N.)
        """
        return {"completed": 0, "interrupted": 130, "terminated": 143}.get(self.value, 1)


class Terminated(BaseException):
    """A fatal signal other than SIGINT arrived (raised by :class:`SignalGuard`).

    A BaseException like Ctrl-C's :class:`KeyboardInterrupt`, so ``except Exception`` does
    not swallow it. ``signum`` is the signal (SIGTERM when not given).
    """

    def __init__(self, message: str = "", signum: int = int(signal.SIGTERM)) -> None:
        super().__init__(message or f"signal {signal_name(signum)}")
        self.signum = int(signum)


def signal_name(signum: int) -> str:
    """``SIGHUP`` for 1; ``SIGRTMIN+3`` for a real-time signal; the number if unknown."""
    try:
        return signal.Signals(signum).name
    except ValueError:
        lo, hi = _rt_range()
        if lo <= signum <= hi:
            return f"SIGRTMIN+{signum - lo}"
        return str(signum)


def _rt_range() -> tuple[int, int]:
    lo = getattr(signal, "SIGRTMIN", None)
    hi = getattr(signal, "SIGRTMAX", None)
    return (int(lo), int(hi)) if lo is not None and hi is not None else (1, 0)


def signal_exit_code(signum: int) -> int:
    """128 + the signal number, as a shell reports a process the signal ended."""
    return 128 + int(signum)


def _fatal_signals() -> tuple[int, ...]:
    """Every signal whose default action ends the process and that can be caught.

    Left out: SIGKILL and SIGSTOP (cannot be caught), the stop signals (SIGTSTP, SIGTTIN,
    SIGTTOU: they pause, the process lives on), those ignored by default (SIGCHLD, SIGURG,
    SIGWINCH, SIGCONT), and the synchronous fault signals (SIGSEGV, SIGBUS, SIGILL, SIGFPE,
    SIGTRAP, SIGSYS, SIGABRT): they mean this process is broken; Python could not run a
    handler for a real one, and the robot's own watchdog is the last line for that case.
    """
    names = ("SIGHUP", "SIGINT", "SIGQUIT", "SIGTERM", "SIGUSR1", "SIGUSR2", "SIGALRM",
             "SIGPIPE", "SIGXCPU", "SIGXFSZ", "SIGVTALRM", "SIGPROF", "SIGIO", "SIGPOLL",
             "SIGPWR", "SIGSTKFLT", "SIGEMT", "SIGLOST", "SIGINFO")  # fmt: skip
    out = {int(getattr(signal, n)) for n in names if hasattr(signal, n)}
    lo, hi = _rt_range()
    out.update(range(lo, hi + 1))
    return tuple(sorted(out))


#: The signals :class:`SignalGuard` turns into a stop-first shutdown by default.
FATAL_SIGNALS: tuple[int, ...] = _fatal_signals()

#: Exit code per signal: 128 + the signal number, as a shell reports it.
SIGNAL_EXIT_CODES: dict[int, int] = {s: signal_exit_code(s) for s in FATAL_SIGNALS}


class SignalGuard:
    """Fatal signals as exceptions, but only the first one: later ones wait for shutdown.

    Inside ``with SignalGuard() as guard:`` (main thread only; elsewhere nothing changes)
    the first SIGINT raises :class:`KeyboardInterrupt`, the first of any other fatal signal
    (:data:`FATAL_SIGNALS`: SIGTERM, SIGHUP from a closed terminal or a dropped SSH
    session, SIGQUIT from Ctrl-\\, SIGUSR1 ...) :class:`Terminated`, so every ``with``
    block unwinds and the robot is stopped and closed (VEL 0, RVEL 0, CLOSE) instead of
    the process dying with the robot driving. From then on, and from :meth:`hold` (the
    control loop calls it as it starts stopping the robot), every further signal is only
    recorded: a second Ctrl-C must not cut short the stop, CLOSE and summary that make a
    safe shutdown, which is bounded in time (about a second) anyway. Afterwards
    :attr:`exit_code` gives 128 + N for the first signal N received (130 Ctrl-C, 143
    SIGTERM, 129 SIGHUP).

    Which dispositions are taken over: SIGINT and SIGTERM unless ignored (as before);
    every other signal only while it has its default action (it would end the process) or
    another guard's handler. A signal the process ignores stays ignored: ``nohup`` (SIGHUP)
    and a shell's background job (SIGINT, SIGQUIT) ask for exactly that, and Python itself
    ignores SIGPIPE (a closed stdout is an EPIPE error, handled where the output is
    written, never a reason to skip the stop) and SIGXFSZ. A handler someone else installed
    (pytest-timeout's SIGALRM, an application's SIGUSR1) is left alone too. The old
    handlers are restored on exit.

    Args:
        signals: the signal numbers to handle (default :data:`FATAL_SIGNALS`).
    """

    def __init__(self, signals: tuple[int, ...] | None = None) -> None:
        self._signums = tuple(int(s) for s in (FATAL_SIGNALS if signals is None else signals))
        self._old: dict[int, object] = {}
        self.installed = False
        self.holding = False
        self.received: list[int] = []
        self.raised: int | None = None

    @staticmethod
    def current() -> SignalGuard | None:
        """The guard whose handler is installed now (SIGTERM, else SIGINT), if any."""
        if threading.current_thread() is not threading.main_thread():
            return None
        for signum in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            owner = getattr(signal.getsignal(signum), "__self__", None)
            if isinstance(owner, SignalGuard):
                return owner
        return None

    @staticmethod
    def _takes_over(signum: int, old: object) -> bool:
        if old is signal.SIG_IGN:
            return False
        if signum in (signal.SIGINT, signal.SIGTERM):
            return True
        return old in (signal.SIG_DFL, None) or isinstance(
            getattr(old, "__self__", None), SignalGuard
        )

    def __enter__(self) -> SignalGuard:
        if threading.current_thread() is not threading.main_thread():
            return self
        for signum in self._signums:
            try:
                old = signal.getsignal(signum)
                if not self._takes_over(signum, old):
                    continue
                self._old[signum] = signal.signal(signum, self._handle)
            except (OSError, ValueError):  # not catchable on this system
                continue
        self.installed = bool(self._old)
        return self

    def __exit__(self, *exc: object) -> None:
        outer = {
            id(g): g
            for old in self._old.values()
            if isinstance(g := getattr(old, "__self__", None), SignalGuard) and g is not self
        }
        for signum, old in self._old.items():
            signal.signal(signum, old if old is not None else signal.SIG_DFL)  # type: ignore[arg-type]
        self._old.clear()
        self.installed = False
        for g in outer.values():  # an enclosing guard learns of them (exit code, deferral)
            g.received.extend(self.received)
            if self.received:  # a signal's shutdown is under way: later ones wait there too
                g.holding = True

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        self.received.append(int(signum))
        if self.holding:
            log.info("%s while stopping: deferred until the robot is closed", signal_name(signum))
            return
        self.holding = True  # from the first one on, the shutdown must run to its end
        self.raised = int(signum)
        if signum == signal.SIGINT:
            raise KeyboardInterrupt
        raise Terminated(signum=signum)

    def hold(self) -> None:
        """Defer every later signal (record it, do not raise): the shutdown has begun."""
        self.holding = True

    @property
    def first(self) -> int | None:
        """The first signal received (raised or deferred), or None."""
        return self.received[0] if self.received else None

    @property
    def deferred(self) -> tuple[int, ...]:
        """The signals recorded but not raised (all of them after the first raise)."""
        out = list(self.received)
        if self.raised is not None and self.raised in out:
            out.remove(self.raised)
        return tuple(out)

    @property
    def exit_code(self) -> int | None:
        """128 + N for the first signal N received (130 SIGINT, 143 SIGTERM), None if none."""
        first = self.first
        return None if first is None else signal_exit_code(first)

    def describe_first(self) -> str | None:
        """``"interrupted (Ctrl-C)"`` / ``"terminated (signal SIGHUP)"`` for the first one."""
        first = self.first
        return None if first is None else describe_signal(first)


def describe_signal(signum: int) -> str:
    """``"interrupted (Ctrl-C)"`` for SIGINT, ``"terminated (signal SIGHUP)"`` for others."""
    if signum == signal.SIGINT:
        return "interrupted (Ctrl-C)"
    return f"terminated (signal {signal_name(signum)})"


def signal_of(exc: BaseException) -> int | None:
    """The signal an exception stands for: SIGINT for Ctrl-C, ``exc.signum`` for
    :class:`Terminated`; None for anything else."""
    if isinstance(exc, KeyboardInterrupt):
        return int(signal.SIGINT)
    if isinstance(exc, Terminated):
        return exc.signum
    return None


@contextmanager
def sigterm_raises() -> Iterator[bool]:
    """Turn SIGTERM into :class:`Terminated` inside the block; restore the old handler after.

    A :class:`SignalGuard` for SIGTERM alone (later SIGTERMs are deferred). Yields ``True``
    if the handler was installed, ``False`` when not in the main thread (Python lets only
    the main thread set signal handlers; nothing changes then).
    """
    with SignalGuard((signal.SIGTERM,)) as guard:
        yield guard.installed


class CycleRow(NamedTuple):
    """One control cycle, as log.csv records it; units in the names."""

    t_s: float  # reference time from the first SIP
    x_m: float  # axle-centre pose from the SIP
    y_m: float
    psi_rad: float
    xp_m: float  # point of interest
    yp_m: float
    xd_m: float  # reference and its velocity
    yd_m: float
    xdot_d_m_s: float
    ydot_d_m_s: float
    ex_m: float  # errors
    ey_m: float
    e_m: float
    kx_1_s: float  # gains
    ky_1_s: float
    nux_m_s: float  # compensations k e
    nuy_m_s: float
    u_ref_m_s: float  # law output
    w_ref_rad_s: float
    u_cmd_m_s: float  # sent, after the robot's clamping
    w_cmd_rad_s: float
    u_meas_m_s: float  # measured, from the SIP
    w_meas_rad_s: float
    vpx_m_s: float  # measured point-of-interest velocity C(psi) [u, w]
    vpy_m_s: float
    battery_v: float
    latency_ms: float  # SIP returned -> command written, by the injected wall clock


@dataclass(frozen=True)
class RunResult:
    """What a run did and why it ended.

    ``reason`` is ``exit.value``, with the exception for errors (``"error: ValueError: ..."``);
    ``detail`` is a one-line sentence for people. Times in s. The latency percentiles come
    from a bounded sketch (:class:`controller.metrics.QuantileSketch`: within 1 %, exact
    when the latencies repeat); the maximum is exact.
    """

    exit: ExitReason
    reason: str
    detail: str
    cycles: int
    t_end_s: float
    overruns: int
    saturations: int
    lost_sips: int
    sip_gaps: int
    latency_p50_s: float | None
    latency_p99_s: float | None
    latency_max_s: float | None
    faults_seen: tuple[str, ...]
    stop_error: str | None
    exception: BaseException | None = field(default=None, compare=False, repr=False)
    #: the signal that ended the run (INTERRUPTED / TERMINATED), if known
    signum: int | None = None

    @property
    def exit_code(self) -> int:
        """0 completed, 128 + N for signal N (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP ...), 1 for
        every robot/link/data failure."""
        if self.signum is not None and self.exit in (ExitReason.INTERRUPTED,
                                                     ExitReason.TERMINATED):  # fmt: skip
            return signal_exit_code(self.signum)
        return self.exit.exit_code


class LostSlots:
    """Lost SIPs from elapsed time against SIPs received (one SIP per ``cycle_s`` slot).

    The rule of ``p3dx.client.LostSips`` (the client's ``stats.sips_lost``), so the loop's
    "SIPs lost" agrees with the client's: a late SIP followed by an on-time one is no loss,
    a dropped SIP is one, and clock drift is none. The layering keeps controller from
    importing p3dx, so this is a copy; tests/test_controller_lost_sips.py pins the two to
    the same counts. Slots skipped before the last SIP wait in :attr:`unconfirmed` for a
    later SIP to confirm them (a late SIP's on-time successor fills one instead).
    """

    __slots__ = ("_pending", "_prev_t", "_slot", "lost")

    def __init__(self) -> None:
        self._slot: float | None = None  # the schedule time of the last SIP's slot (s)
        self._prev_t = 0.0  # when the last SIP came (s)
        self._pending = 0  # slots skipped before the last SIP, not yet confirmed
        self.lost = 0
        """Confirmed lost SIPs."""

    def update(self, t_s: float, cycle_s: float) -> int:
        """Account for one SIP received at ``t_s`` (s); returns :attr:`lost`."""
        slot = self._slot
        prev = self._prev_t
        self._prev_t = t_s
        if slot is None:
            self._slot = t_s
            return self.lost
        if not self._pending and 0.8 * cycle_s < t_s - slot < 1.2 * cycle_s:
            # The usual SIP, one cycle after the last slot: below, k == 1 and the SIP is
            # within a quarter cycle of the next slot, so nothing is lost and the SIP is
            # the slot (the margins of 0.05 cycle are far above float rounding)
            self._slot = t_s
            return self.lost
        quarter = 0.25 * cycle_s
        k = math.floor((t_s - slot) / cycle_s + 0.25)
        if k >= 1:
            self.lost += self._pending
            self._pending = k - 1
            slot += k * cycle_s
        elif self._pending:
            self._pending -= 1  # fills a slot its predecessor skipped: not lost after all
        else:
            slot = t_s  # early for the next slot: the schedule is earlier than thought
        if abs(t_s - slot) < quarter or (k == 1 and abs(t_s - prev - cycle_s) < quarter):
            slot = t_s
        self._slot = slot
        return self.lost

    @property
    def unconfirmed(self) -> int:
        """Slots skipped before the last SIP, not (yet) confirmed lost by a later one."""
        return self._pending


def unconfirmed_in_run(skipped: int, last_t_s: float, duration_s: float, period_s: float) -> int:
    """How many of the ``skipped`` slots just before the SIP at run time ``last_t_s`` (s)
    fall inside the run, ``[0, duration_s)``: those a run's end must count as lost.

    No later SIP confirms them, but the run is over: each slot of the run is either a
    cycle or a lost SIP, so ``cycles + lost`` is the run's slot count (lockstep: exactly).
    Slot ``j`` (1 = the one just before) is at about ``last_t_s - j * period_s``; half a
    period of slack keeps a slot at ``duration_s`` (the SIP that ends the run) outside.
    """
    if skipped <= 0:
        return 0
    first_in = max(1, math.floor((last_t_s - duration_s + 0.5 * period_s) / period_s) + 1)
    return max(0, skipped - first_in + 1)


@dataclass
class _Stats:
    cycles: int = 0
    t_end: float = 0.0
    overruns: int = 0
    saturations: int = 0
    lost: int = 0
    gaps: int = 0
    slots: LostSlots = field(default_factory=LostSlots)  # lost SIPs, as the client counts
    last_t: float = 0.0  # run time of the last SIP counted (s)
    phase: str = "first SIP"
    #: SIP -> command latencies (s), in bounded memory (p50/p99 within 1 %, max exact)
    latencies: QuantileSketch = field(default_factory=QuantileSketch)
    faults: list[str] = field(default_factory=list)
    stalls: int = 0
    stall_since: list[float | None] = field(default_factory=lambda: [None, None])
    battery_low_t: float | None = None
    battery_min_v: float = math.inf
    bad_battery: int = 0  # SIPs with an implausible battery reading
    bad_battery_first: str = ""
    stale_skips: int = 0  # commands not sent: their SIP was too old (a pause)


def _named_like(exc: BaseException, name: str) -> bool:
    # p3dx.errors.EStopError / MotorsDisabledError, recognised without importing p3dx.
    return any(cls.__name__ == name for cls in type(exc).__mro__)


def stall_too_long(
    since: list[float | None], stalled: tuple[bool, bool], t: float, limit_s: float
) -> str | None:
    """Track each wheel's stall onset in ``since`` (updated in place, times in s) and say
    when one has been stalled for more than ``limit_s``: ``"stalled: left wheel for 1.10 s
    ..."``, else ``None``. Shared by the control loop and ``p3dx teleop``."""
    over = []
    for i, (wheel, on) in enumerate(zip(("left", "right"), stalled, strict=True)):
        if not on:
            since[i] = None
            continue
        if since[i] is None:
            since[i] = t
        held = t - since[i]  # type: ignore[operator]
        if held > limit_s + 1e-6:  # float noise in n * 0.1 s time stamps
            over.append((wheel, held))
    if not over:
        return None
    wheels = " and ".join(w for w, _ in over)
    noun = "wheels" if len(over) > 1 else "wheel"
    held = max(h for _, h in over)
    return (
        f"stalled: {wheels} {noun} for {held:.2f} s (stall limit {limit_s:g} s): the robot "
        "is pushing against something; clear it and check the wheels"
    )


class ControlLoop:
    """Run a law on a robot, one cycle per SIP, until the duration or a reason to stop.

    Args:
        robot: the robot (its motors enabled by the caller).
        tracker: the law (:class:`controller.laws.FuzzyTracker` or ``TanhTracker``).
        trajectory: the reference; ``.at(t)`` with ``t`` s from the first SIP.
        duration_s: run length (s); default ``trajectory.default_duration``.
        period_s: the SIP period (s), for lost-SIP and overrun counts.
        stale_s: the longest wait for a SIP (s) before stopping with "link lost".
        wall_clock: monotonic seconds for latency and overruns (inject a fake in tests).
        on_cycle: called with each :class:`CycleRow` (e.g. ``RunLog.write``); an exception
            from it ends the run like any other.
        saturation_tol: ``(m/s, rad/s)`` differences that count as the robot clamping.
        low_battery_v: a battery below this (V) is reported in ``faults_seen`` (the run
            goes on; ``None``: not checked). ARCOS's LowBattery alarm, or 11 V.
        signals: the :class:`SignalGuard` to hold as the run ends (default: the one
            installed, if any), so a second Ctrl-C cannot cut the stop short.
        stall_limit_s: a wheel stalled for longer than this (s, by the robot's clock) ends
            the run with :attr:`ExitReason.STALLED` (``None``: stalls are only recorded).
        max_sip_age_s: just before sending, a SIP received (``state.rx_mono_s``, by
            ``time.monotonic``) longer ago than this (s) commands nothing: the loop takes
            the next SIP instead (default 0.15 s, 1.5 cycles at 10 Hz; ``None``: no check,
            for lockstep, whose emulator waits for each command: no real-time meaning).

    A paused process (SIGSTOP, then SIGCONT) may have taken its SIP before the pause and
    computed a command from it; that command must not go out after the client's reader
    has stopped the robot (it sends VEL 0 / RVEL 0 first thing after a pause), so the age
    check sits between the law and ``set_velocity``. Each skip is listed in
    ``faults_seen``.

    Stale SIPs are timed twice: by the wall clock (``wait_sip(stale_s)``) and by the
    robot's clock (``state.t_s``), so a lockstep or N x emulator whose SIPs come quickly
    in real time but far apart in its own time stops the run too.

    Raises:
        ValueError: a period, stale limit or duration that is not a finite positive number.
    """

    def __init__(
        self,
        robot: RobotPort,
        tracker: Tracker,
        trajectory: RefSource,
        *,
        duration_s: float | None = None,
        period_s: float = DEFAULT_PERIOD_S,
        stale_s: float = DEFAULT_STALE_S,
        wall_clock: Callable[[], float] = time.monotonic,
        on_cycle: Callable[[CycleRow], object] | None = None,
        saturation_tol: tuple[float, float] = DEFAULT_SATURATION_TOL,
        low_battery_v: float | None = DEFAULT_LOW_BATTERY_V,
        signals: SignalGuard | None = None,
        stall_limit_s: float | None = DEFAULT_STALL_LIMIT_S,
        max_sip_age_s: float | None = DEFAULT_MAX_SIP_AGE_S,
    ) -> None:
        if duration_s is None:
            duration_s = float(getattr(trajectory, "default_duration", math.nan))
        for name, value in (("duration_s", duration_s), ("period_s", period_s),
                            ("stale_s", stale_s)):  # fmt: skip
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"control loop: need {name} finite and > 0 (got {value!r})")
        if stall_limit_s is not None and not (math.isfinite(stall_limit_s) and stall_limit_s > 0):
            raise ValueError(
                f"control loop: need stall_limit_s > 0 or None (got {stall_limit_s!r})"
            )
        self.robot = robot
        self.tracker = tracker
        self.trajectory = trajectory
        self.duration_s = float(duration_s)
        self.period_s = float(period_s)
        self.stale_s = float(stale_s)
        self.wall_clock = wall_clock
        self.on_cycle = on_cycle
        self.saturation_tol = saturation_tol
        self.low_battery_v = low_battery_v
        self.signals = signals
        self.stall_limit_s = stall_limit_s
        if max_sip_age_s is not None and not (math.isfinite(max_sip_age_s)
                                              and max_sip_age_s > 0):  # fmt: skip
            raise ValueError(
                f"control loop: need max_sip_age_s > 0 or None (got {max_sip_age_s!r})"
            )
        self.max_sip_age_s = max_sip_age_s

    def settings(self) -> dict[str, object]:
        """JSON-ready loop, law and trajectory settings, for summary.json."""
        out: dict[str, object] = {
            "duration_s": self.duration_s,
            "period_s": self.period_s,
            "stale_s": self.stale_s,
            "low_battery_v": self.low_battery_v,
            "stall_limit_s": self.stall_limit_s,
            "max_sip_age_s": self.max_sip_age_s,
        }
        describe = getattr(self.tracker, "describe", None)
        if callable(describe):
            out["controller"] = describe()
        describe = getattr(self.trajectory, "describe", None)
        if callable(describe):
            out["trajectory"] = describe()
        return out

    # -- the run --
    def run(self) -> RunResult:
        """Drive until done; always ``robot.stop()`` first on the way out.

        Returns the :class:`RunResult`; failures, Ctrl-C and SIGTERM are reported in it, not
        raised. ``SystemExit`` and other non-``Exception`` BaseExceptions are re-raised
        after the stop.
        """
        st = _Stats()
        exc_seen: BaseException | None = None
        guard = self.signals if self.signals is not None else SignalGuard.current()
        try:
            kind, detail = self._cycles(st)
            if guard is not None:  # a signal from here on must not cut the stop short
                guard.hold()
        except BaseException as exc:
            if guard is not None:
                guard.hold()
            stop_error = self._stop()  # FIRST, before anything else
            exc_seen = exc
            classified, detail = self._classify(exc, st)
            if classified is None:
                raise
            kind = classified
        else:
            stop_error = self._stop()  # FIRST, before anything else
        tail = unconfirmed_in_run(st.slots.unconfirmed, st.last_t, self.duration_s,
                                  self.period_s)  # fmt: skip
        if tail:  # no later SIP confirms them, but they are the run's slots without a cycle
            st.lost += tail
            st.gaps += 1
        if kind is not ExitReason.COMPLETED:
            st.faults.append(f"{detail} (t={st.t_end:.2f} s)")
        if st.battery_low_t is not None:
            st.faults.append(
                f"battery low ({st.battery_min_v:.1f} V, below {self.low_battery_v:g} V, "
                f"from t={st.battery_low_t:.2f} s)"
            )
        if st.bad_battery:
            st.faults.append(f"{st.bad_battery} SIPs with an implausible {st.bad_battery_first}")
        if st.lost:
            st.faults.append(f"{st.lost} SIPs lost in {st.gaps} gaps")
        if stop_error is not None:
            st.faults.append(f"stop failed: {stop_error}")
        reason = kind.value
        if kind is ExitReason.ERROR and exc_seen is not None:
            reason = f"error: {type(exc_seen).__name__}: {exc_seen}"
        lat = st.latencies
        result = RunResult(
            exit=kind,
            reason=reason,
            detail=detail,
            cycles=st.cycles,
            t_end_s=st.t_end,
            overruns=st.overruns,
            saturations=st.saturations,
            lost_sips=st.lost,
            sip_gaps=st.gaps,
            latency_p50_s=lat.percentile(50),
            latency_p99_s=lat.percentile(99),
            latency_max_s=lat.max if lat.count else None,
            faults_seen=tuple(st.faults),
            stop_error=stop_error,
            exception=exc_seen,
            signum=signal_of(exc_seen) if exc_seen is not None else None,
        )
        if kind is ExitReason.ERROR:
            log.error("control run ended: %s", reason, exc_info=exc_seen)
        elif kind is ExitReason.COMPLETED:
            log.info("control run completed: %d cycles, %.2f s", st.cycles, st.t_end)
        else:
            log.warning("control run ended: %s", detail)
        return result

    @staticmethod
    def _watch(
        state: StateLike, t: float, st: _Stats, stalled: tuple[bool, bool], low_v: float | None
    ) -> tuple[bool, bool]:
        """Note stalls (each onset) and a low battery in ``st``; they do not end the run."""
        now = (bool(getattr(state, "stall_left", False)),
               bool(getattr(state, "stall_right", False)))  # fmt: skip
        new = [w for w, was, on in zip(("left", "right"), stalled, now, strict=True)
               if on and not was]  # fmt: skip
        if new:
            st.stalls += 1
            if st.stalls <= _MAX_STALL_REPORTS:
                st.faults.append(f"stall {' and '.join(new)} (t={t:.2f} s)")
            elif st.stalls == _MAX_STALL_REPORTS + 1:
                st.faults.append("more stalls (not listed)")
        v = state.battery_v
        if low_v is not None and 0.0 < v < low_v:
            if st.battery_low_t is None:
                st.battery_low_t = t
            st.battery_min_v = min(st.battery_min_v, v)
        return now

    def _skipped(self, st: _Stats, age_s: float, t: float) -> None:
        """Note a command not sent because its SIP was ``age_s`` s old when it was due."""
        st.stale_skips += 1
        if st.stale_skips <= _MAX_SKIP_REPORTS:
            st.faults.append(
                f"command not sent: its SIP was {age_s:.2f} s old (limit "
                f"{self.max_sip_age_s:g} s; the process was paused?) (t={t:.2f} s)"
            )
        elif st.stale_skips == _MAX_SKIP_REPORTS + 1:
            st.faults.append("more commands not sent from old SIPs (not listed)")
        log.info("SIP %.2f s old when its command was due: not sent, taking the next", age_s)

    def _stop(self) -> str | None:
        """``robot.stop()``, retried once if a second Ctrl-C/SIGTERM interrupts it."""
        for attempt in (1, 2):
            try:
                self.robot.stop()
                return None
            except (KeyboardInterrupt, Terminated):
                if attempt == 2:
                    return "interrupted twice while stopping"
            except Exception as exc:  # the link may be gone; report, do not mask the reason
                if _named_like(exc, "LinkLostError"):  # the reason is the run's own already
                    return (
                        "link already lost (the client tried VEL 0 / RVEL 0 as it went; the "
                        "robot's own watchdog stops it after 2 s without packets)"
                    )
                return f"{type(exc).__name__}: {exc}"
        return None  # pragma: no cover

    def _classify(self, exc: BaseException, st: _Stats) -> tuple[ExitReason | None, str]:
        phase = st.phase
        if isinstance(exc, KeyboardInterrupt):
            return ExitReason.INTERRUPTED, "interrupted (Ctrl-C)"
        if isinstance(exc, Terminated):
            return ExitReason.TERMINATED, f"terminated ({exc})"
        if not isinstance(exc, Exception):
            return None, f"{type(exc).__name__}"
        if _named_like(exc, "EStopError"):
            return ExitReason.ESTOP, f"e-stop pressed: {exc}"
        if _named_like(exc, "MotorsDisabledError"):
            return ExitReason.MOTORS_DISABLED, f"motors disabled: {exc}"
        if phase in ("first SIP", "waiting for SIP", "commanding") and isinstance(
            exc, (TimeoutError, OSError)
        ):
            return ExitReason.LINK_LOST, f"link lost while {phase}: {exc}"
        return ExitReason.ERROR, f"error while {phase}: {type(exc).__name__}: {exc}"

    def _cycles(self, st: _Stats) -> tuple[ExitReason, str]:
        robot = self.robot
        tracker = self.tracker
        ref_at = self.trajectory.at
        wall = self.wall_clock
        on_cycle = self.on_cycle
        period = self.period_s
        stale = self.stale_s
        tol_v, tol_w = self.saturation_tol
        a = tracker.a
        stale_gap = stale + 1e-6  # float noise in an emulator's n * 0.1 s time stamps
        end = self.duration_s - 1e-9
        low_v = self.low_battery_v
        stalled = (False, False)
        stall_limit = self.stall_limit_s
        max_age = self.max_sip_age_s
        mono = time.monotonic  # the clock of ``rx_mono_s`` (not the injected wall clock)

        slots = st.slots
        count = slots.update

        st.phase = "first SIP"
        state = robot.wait_sip(stale)
        t0 = state.t_s
        prev_t = t0
        while True:
            woke = wall()
            st.phase = "reading the state"
            t_s = state.t_s
            gap = t_s - prev_t
            if count(t_s, period) != st.lost:  # a gap confirmed (by this SIP)
                st.lost = slots.lost
                st.gaps += 1
            prev_t = t_s
            t = t_s - t0
            st.t_end = st.last_t = t
            if gap > stale_gap:
                return ExitReason.LINK_LOST, (
                    f"link lost while waiting for SIP: no SIP for {gap:.2f} s by the robot's "
                    f"clock (stale limit {stale:g} s)"
                )
            if (stalled[0] or stalled[1] or getattr(state, "stall_left", False)
                    or getattr(state, "stall_right", False)):  # fmt: skip
                stalled = self._watch(state, t, st, stalled, low_v)
                if stall_limit is not None:
                    too_long = stall_too_long(st.stall_since, stalled, t, stall_limit)
                    if too_long:
                        return ExitReason.STALLED, too_long
            elif low_v is not None and 0.0 < state.battery_v < low_v:
                self._watch(state, t, st, stalled, low_v)  # no stall then or now: the battery
            # p3dx.RobotState.implausible: values outside what the robot can physically do
            bad = getattr(state, "implausible", ())
            if bad:
                motion = [b for b in bad if not b.startswith("battery")]
                if motion:
                    return ExitReason.IMPLAUSIBLE, (
                        f"implausible robot data: {'; '.join(motion)} (odometry or speeds the "
                        "robot cannot do: check the cable, the port and the robot's firmware)"
                    )
                st.bad_battery += 1
                st.bad_battery_first = st.bad_battery_first or f"{bad[0]} (from t={t:.2f} s)"
            if state.estop:
                return ExitReason.ESTOP, "e-stop pressed: release it and re-enable the motors"
            if not state.motors_enabled:
                return ExitReason.MOTORS_DISABLED, (
                    "motors disabled: enable them (MOTORS button or ENABLE) and check "
                    "the e-stop, stalls and battery"
                )
            if t >= end:
                return ExitReason.COMPLETED, f"completed {self.duration_s:g} s"
            st.phase = "computing the law"
            pose = (state.x_m, state.y_m, state.theta_rad)
            ref = ref_at(t)
            out = tracker.evaluate(pose, ref)
            u_ref, w_ref = out[0], out[1]
            if not (math.isfinite(u_ref) and math.isfinite(w_ref)):
                raise ValueError(f"the law gave a non-finite command ({u_ref!r}, {w_ref!r})")
            st.phase = "commanding"
            if max_age is not None:
                rx = getattr(state, "rx_mono_s", 0.0)
                if rx and mono() - rx > max_age:  # paused since the SIP came: not from it
                    self._skipped(st, mono() - rx, t)
                    st.phase = "waiting for SIP"
                    state = robot.wait_sip(stale)
                    continue
            u_cmd, w_cmd = robot.set_velocity(u_ref, w_ref)
            latency = wall() - woke
            st.phase = "logging"
            st.cycles += 1
            st.latencies.add(latency)
            if abs(u_cmd - u_ref) > tol_v or abs(w_cmd - w_ref) > tol_w:
                st.saturations += 1
            if on_cycle is not None:
                u_m, w_m = state.v_m_s, state.omega_rad_s
                vpx, vpy = poi_velocity(state.theta_rad, a, u_m, w_m)
                on_cycle(CycleRow(
                    t, state.x_m, state.y_m, state.theta_rad, out.x_poi, out.y_poi,
                    ref[0], ref[1], ref[2], ref[3], out.ex, out.ey, math.hypot(out.ex, out.ey),
                    out.kx, out.ky, out.nu_x, out.nu_y, u_ref, w_ref, u_cmd, w_cmd,
                    u_m, w_m, vpx, vpy, state.battery_v, latency * 1e3,
                ))  # fmt: skip
            if wall() - woke > period:
                st.overruns += 1
            st.phase = "waiting for SIP"
            state = robot.wait_sip(stale)


__all__ = [
    "DEFAULT_LOW_BATTERY_V",
    "DEFAULT_MAX_SIP_AGE_S",
    "DEFAULT_PERIOD_S",
    "DEFAULT_SATURATION_TOL",
    "DEFAULT_STALE_S",
    "DEFAULT_STALL_LIMIT_S",
    "FATAL_SIGNALS",
    "SIGNAL_EXIT_CODES",
    "ControlLoop",
    "CycleRow",
    "ExitReason",
    "LostSlots",
    "RefSource",
    "RobotPort",
    "RunResult",
    "SignalGuard",
    "StateLike",
    "Terminated",
    "describe_signal",
    "signal_exit_code",
    "signal_name",
    "signal_of",
    "sigterm_raises",
    "stall_too_long",
    "unconfirmed_in_run",
]
