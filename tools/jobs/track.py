"""The tracking job: one 10 Hz run of a law along a trajectory, on a robot or on the
built-in emulator, leaving a run folder (``p3dx track`` is the command line around it).

Layer: tools.jobs (orchestration; prints nothing). :func:`prepare` checks the settings and
builds the law and the trajectory (``controller``); :func:`run_track` opens the robot
(:class:`~tools.jobs.session.RobotSession`), runs the :class:`controller.loop.ControlLoop`
and writes the run folder (:mod:`controller.runfolder`). ``p3dx experiments`` calls it for
its runs.

Every way out stops the robot first (VEL 0, RVEL 0; then CLOSE as the link closes), and
the run log is flushed every cycle. After the motors are enabled the odometry is reset
(SETO), so every run starts at (0, 0, 0) as in the paper. The first Ctrl-C / SIGTERM ends
the run; later ones are deferred until the robot is closed and summary.json is written.
Exit codes in :attr:`TrackResult.exit_code`: 0 completed; 1 robot or link failure, or a
log.csv / summary.json that cannot be written; 130 Ctrl-C; 143 SIGTERM (also when the
signal came while a completed run was stopping).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller import lazy
from controller.fuzzy import GainDesignError
from controller.loop import (
    DEFAULT_LOW_BATTERY_V,
    DEFAULT_MAX_SIP_AGE_S,
    DEFAULT_STALL_LIMIT_S,
    ControlLoop,
    CycleRow,
    ExitReason,
    RunResult,
    SignalGuard,
    Terminated,
    describe_signal,
    signal_of,
)
from controller.trajectories import Trajectory, TrajectoryFileError, by_name
from p3dx.errors import P3dxError
from tools.jobs.session import (
    EXIT_FAILURE,
    EXIT_OK,
    EXIT_SIGINT,
    LinkSettings,
    RobotSession,
    TruthErrors,
    discard_unconnected,
    end_reports,
    open_runlog,
    os_text,
    robot_identity,
    run_dir,
)
from tools.options import TRACK_OPTIONS, UsageError, check_ranges

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrackSettings:
    """Everything one tracking run needs (SI units; defaults are the paper's, section 4).

    Build it from the command line with :func:`settings_from_args`, or directly (as
    ``p3dx experiments`` does). ``duration_s=None`` takes the trajectory's default,
    ``tanh_l=None`` takes ``rv_max - tv_max``, ``out=None`` a fresh directory under
    ``runs_base``.
    """

    link: LinkSettings = field(default_factory=LinkSettings)
    controller: str = "fuzzy"
    trajectory: str = "eight"
    duration_s: float | None = None
    a: float = 0.15
    tv_max: float = 0.3
    rv_max: float = 0.4
    v_pos: float = 0.3
    eta: tuple[float, float, float] = (0.025, 0.3, 20.0)
    a1: float = 2.0
    tanh_k: float = 2.0
    tanh_l: float | None = None
    stale_s: float = 0.5
    stall_limit_s: float | None = DEFAULT_STALL_LIMIT_S
    out: Path | None = None
    runs_base: Path = Path("runs")
    record: bool = True
    capture_max_mb: float = 512.0
    force: bool = False
    overwrite: bool = False
    reset_odometry: bool = True

    def describe(self) -> dict[str, object]:
        """JSON-ready, for summary.json and the capture header."""
        return {
            "command": "p3dx track",
            "link": self.link.describe(),
            "controller": self.controller,
            "trajectory": self.trajectory,
            "duration_s": self.duration_s,
            "a_m": self.a,
            "tv_max_m_s": self.tv_max,
            "rv_max_m_s": self.rv_max,
            "v_pos_m_s": self.v_pos,
            "eta_m": list(self.eta),
            "a1_1_s": self.a1,
            "tanh_k_1_s": self.tanh_k,
            "tanh_l_m_s": self.tanh_l if self.tanh_l is not None else self.rv_max - self.tv_max,
            "stale_s": self.stale_s,
            "stall_limit_s": self.stall_limit_s,
            "record": self.record,
            "capture_max_mb": self.capture_max_mb,
            "force": self.force,
            "reset_odometry": self.reset_odometry,
        }


@dataclass(frozen=True)
class TrackResult:
    """How a run went: exit code, one-line message, where its files are, the summary.

    ``loop`` is the control loop's result (``None`` if the loop never started, e.g. the
    connect failed); ``summary`` is what summary.json holds (``None`` if not written).
    """

    exit_code: int
    message: str
    out_dir: Path | None
    summary: Mapping[str, Any] | None = None
    loop: RunResult | None = None


@dataclass(frozen=True)
class TrackPlan:
    """What :func:`prepare` checked and built: the trajectory, the law, the run length (s)."""

    trajectory: Trajectory
    tracker: Any
    duration_s: float

    def loop(self, port: Any, **options: Any) -> ControlLoop:
        """The :class:`controller.loop.ControlLoop` of this plan on ``port`` (a robot, or a
        recorded stand-in); ``options`` are the loop's (``stale_s``, ``on_cycle`` ...)."""
        return ControlLoop(port, self.tracker, self.trajectory, duration_s=self.duration_s,
                           **options)  # fmt: skip


def prepare(settings: TrackSettings) -> TrackPlan:
    """The trajectory, the law and the duration, checked.

    Raises:
        UsageError: a bad trajectory, law parameters (named), or without ``force`` a
            trajectory faster than TVmax per axis or fuzzy limits with Vpos > RVmax (which
            break the paper's "at most RVmax while tracking" bound).
    """
    from controller.fuzzy import FuzzyGains, tracking_bound_violation
    from controller.laws import FuzzyTracker, TanhTracker

    s = settings
    _check_ranges(s)
    try:
        trajectory = by_name(s.trajectory)
    except (TrajectoryFileError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    duration = s.duration_s if s.duration_s is not None else trajectory.default_duration
    if not duration > 0:
        raise UsageError(f"trajectory {s.trajectory}: give --duration (its length is 0 s)")
    peak = trajectory.peak_axis_speed(duration)
    if peak > s.tv_max + 1e-9 and not s.force:
        # the gains' speed bounds need |vD| <= TVmax on each axis
        raise UsageError(
            f"--tv-max {s.tv_max:g}: {trajectory.name} needs {peak:.3g} m/s per axis "
            "(or pass --force)"
        )
    try:
        if s.controller == "fuzzy":
            gains = FuzzyGains.from_limits(s.tv_max, s.rv_max, s.v_pos, s.eta, s.a1)
            # The library designs such gains for research; the CLI refuses them, as it
            # refuses a too-fast trajectory, unless --force.
            why = tracking_bound_violation(s.tv_max, s.rv_max, s.v_pos)
            if why is not None and not s.force:
                log.debug("fuzzy gains: %s", why)  # the whole argument, with -v
                raise UsageError(_vpos_above_rvmax(s))
            tracker: Any = FuzzyTracker(gains, a=s.a)
        elif s.controller == "tanh":
            l_sat = s.tanh_l if s.tanh_l is not None else s.rv_max - s.tv_max
            if not l_sat > 0:
                raise UsageError(
                    f"tanh law: l = RVmax - TVmax = {l_sat:g} m/s is not > 0; give --tanh-l"
                )
            tracker = TanhTracker(s.tanh_k, l_sat, a=s.a)
        else:
            raise UsageError(f"unknown controller {s.controller!r}: use fuzzy or tanh")
    except GainDesignError as exc:
        raise UsageError(_gain_usage(str(exc), s)) from None
    except ValueError as exc:
        if isinstance(exc, UsageError):
            raise
        raise UsageError(str(exc)) from None
    return TrackPlan(trajectory, tracker, float(duration))


def _vpos_above_rvmax(s: TrackSettings) -> str:
    """Vpos > RVmax, said in the options' names and short enough for one terminal line: the
    point of interest may move at up to Vpos + |vD| (RVmax - Vpos) / TVmax per axis while
    tracking, shown for |vD| = TVmax / 2."""
    v_d = s.tv_max / 2.0
    worst = s.v_pos + v_d * (s.rv_max - s.v_pos) / s.tv_max
    return (f"--v-pos {s.v_pos:g} > --rv-max {s.rv_max:g}: {worst:.3g} m/s at |vD| = "
            f"{v_d:.3g} (--force)")  # fmt: skip


#: The library's names of the fuzzy limits and the options that set them.
_GAIN_OPTIONS: tuple[tuple[str, str], ...] = (
    ("a1", "--a1"), ("eta", "--eta"), ("TVmax", "--tv-max"), ("RVmax", "--rv-max"),
    ("Vpos", "--v-pos"),
)  # fmt: skip


def _gain_usage(text: str, s: TrackSettings) -> str:
    """A :class:`~controller.fuzzy.GainDesignError` as a usage error: the option first, then
    the condition and the values given; the library's explanation after them is left out
    (``--a1: need a1 <= Vpos/eta1 = 12 1/s (got a1=99.0)``)."""
    import re

    condition = text.split("): ", 1)[0] + (")" if "): " in text else "")
    found = [(m.start(), opt) for name, opt in _GAIN_OPTIONS
             if (m := re.search(rf"\b{name}", condition))]  # fmt: skip
    option = min(found)[1] if found else "fuzzy gains"
    if option == "--eta":
        got = ",".join(f"{e:g}" for e in s.eta)
        condition = re.sub(r" \(got eta1=.*\)$", f", got {got}", condition)
    return f"{option}: {condition}"


def _check_ranges(s: TrackSettings) -> None:
    """Each number within its option's range (settings built in code skip argparse).

    Raises:
        UsageError: names the option and the range.
    """
    check_ranges(TRACK_OPTIONS, {
        "duration": s.duration_s, "a": s.a, "tv_max": s.tv_max, "rv_max": s.rv_max,
        "v_pos": s.v_pos, "eta": s.eta, "a1": s.a1, "tanh_k": s.tanh_k, "tanh_l": s.tanh_l,
        "stale": s.stale_s, "stall_limit": s.stall_limit_s})  # fmt: skip


def status_text(row: CycleRow) -> str:
    """One cycle as a status line: time, |E|, battery, pose, commands."""
    return "  ".join(status_fields(row))


def status_fields(
    row: CycleRow, duration_s: float | None = None, warnings: Sequence[str] = ()
) -> list[str]:
    """One cycle as status fields, most important first (a terminal shows what fits):
    time (of the duration), |E|, battery, live warnings, pose, heading, commands."""
    t = f"t {row.t_s:5.1f} s" if duration_s is None else f"t {row.t_s:5.1f}/{duration_s:.0f} s"
    return [
        t,
        f"|E| {row.e_m:5.3f} m",
        f"{row.battery_v:4.1f} V",
        *warnings,
        f"x {row.x_m:+6.3f} y {row.y_m:+6.3f} m",
        f"th {math.degrees(row.psi_rad):+6.1f} deg",
        f"u {row.u_cmd_m_s:+5.3f} m/s",
        f"w {row.w_cmd_rad_s:+5.3f} rad/s",
    ]


def _faults_from_stats(stats: Mapping[str, int]) -> list[str]:
    names = (
        ("bad_checksums", "bad checksums"),
        ("bad_lengths", "bad packet lengths"),
        ("bytes_skipped", "bytes skipped while resyncing"),
        ("decode_errors", "undecodable packets"),
        ("baud_reverts", "baud switches reverted"),
        ("motion_refused", "motion commands refused (motors off or e-stop)"),
    )
    return [f"{stats[k]} {label}" for k, label in names if stats.get(k)]


def run_track(
    settings: TrackSettings,
    *,
    on_cycle: Callable[[CycleRow], object] | None = None,
) -> TrackResult:
    """One tracking run: connect (or start the built-in emulator), drive, write the files.

    Writes ``log.csv`` (flushed every cycle), ``capture.jsonl`` (with ``record``) and
    ``summary.json`` into the run directory, also when the run fails. After the motors are
    enabled the odometry is reset (SETO), so the run starts at (0, 0, 0) as in the paper.

    Signals (main thread only): the first Ctrl-C or SIGTERM stops the robot and ends the
    run (exit 130 / 143); every later one is only recorded until the robot is closed
    (VEL 0, RVEL 0, CLOSE) and summary.json is written, so the shutdown always completes.
    A signal during the shutdown of a completed run still gives 130 / 143.

    Args:
        settings: what to run.
        on_cycle: called with each logged row (e.g. a live status line: ``p3dx track``
            shows :func:`status_text` of it).

    Returns:
        A :class:`TrackResult`; robot and link failures, a log.csv or summary.json that
        cannot be written (exit 1) are reported in it, not raised.

    Raises:
        UsageError: bad settings, or the run directory already holds a log.csv or cannot
            be made.
        KeyboardInterrupt, Terminated: a signal before the robot was connected to.
    """
    plan = prepare(settings)
    with SignalGuard() as guard:
        out = settings.out or run_dir(settings.runs_base, plan.trajectory.name,
                                      settings.controller)  # fmt: skip
        runlog = open_runlog(out, overwrite=settings.overwrite, record=settings.record,
                             truth=settings.link.builtin)  # fmt: skip
        result = _drive(settings, plan, out, runlog, guard, on_cycle)
    if settings.out is None and discard_unconnected(out, result.summary):
        return dataclasses.replace(result, out_dir=None)
    return result


def _drive(
    settings: TrackSettings,
    plan: TrackPlan,
    out: Path,
    runlog: Any,
    guard: SignalGuard,
    on_cycle: Callable[[CycleRow], object] | None,
) -> TrackResult:
    described = settings.describe()
    described["trajectory_params"] = plan.trajectory.describe()
    described["duration_s"] = plan.duration_s
    log_errors: list[BaseException] = []

    truth = TruthErrors() if runlog.extra_columns else None
    truth_of: list[Callable[[float, float, float], tuple[float, ...]]] = []

    def cycle(row: CycleRow) -> None:
        try:
            if truth is not None:
                true = truth_of[0](row.x_m, row.y_m, row.psi_rad)
                truth.add(row.x_m, row.y_m, row.psi_rad, true)
                runlog.stage_extra(true)
                runlog.write(row)
            else:
                runlog.write(row)
        except OSError as exc:  # disk full, file too large: the loop stops the robot
            log_errors.append(exc)
            raise
        if on_cycle is not None:
            on_cycle(row)

    def close_runlog() -> None:
        try:
            runlog.close()
        except OSError as exc:
            log_errors.append(exc)

    loop_result: RunResult | None = None
    early: RunResult | None = None
    message = ""
    code = EXIT_FAILURE
    files = {"log": "log.csv", "summary": "summary.json"}
    extra: dict[str, object] = {"files": files}
    faults: list[str] = []
    session = RobotSession(
        settings.link,
        # the client's own silence limit must not cut in before --stale does
        link_timeout_s=max(2.0, settings.stale_s + 0.5),
        capture=runlog.open_capture() if settings.record else None,
        capture_max_bytes=int(settings.capture_max_mb * 1e6),
        capture_settings={"p3dx_track": described},
    )
    robot: Any = None
    if settings.link.lockstep:
        # A wait for an import after the session opens would leave a SIP unanswered: the
        # client sends no keep-alive in lockstep, but past its lockstep timeout (1 s) the
        # emulator moves on alone, and the loop would start on a SIP that depends on the
        # machine's load.
        _warm_imports().join()
    t_wall = time.monotonic()
    try:
        with ExitStack() as stack:
            stack.callback(close_runlog)
            stack.callback(session.close_emulator)  # after the robot (below)
            try:
                robot = session.open()
                if truth is not None:
                    truth_of.append(session.truth_by_sip())
                if settings.record:
                    files["capture"] = runlog.capture_path.name
                extra["identity"] = robot_identity(robot)
                extra["baud_in_use"] = robot.baud
                # while the robot enables its motors; in lockstep before (below), as the
                # emulator's clock would run on the reader's keep-alives while we wait
                warm = _warm_imports()
                start = robot.enable_motors()
                extra["odometry_reset"] = None
                if settings.reset_odometry:
                    zero = robot.reset_odometry()
                    extra["odometry_reset"] = {
                        "command": "SETO",
                        "pose_before_m_rad": [start.x_m, start.y_m, start.theta_rad],
                        "pose_after_m_rad": [zero.x_m, zero.y_m, zero.theta_rad],
                    }
                warm.join()  # no cycle waits for an import
                loop = plan.loop(
                    robot,
                    stale_s=settings.stale_s,
                    on_cycle=cycle,
                    low_battery_v=_low_battery_v(robot),
                    signals=guard,
                    stall_limit_s=settings.stall_limit_s,
                    # lockstep: the emulator waits for each command; a SIP's real age is
                    # no sign of a pause there, and a skipped command would stall it
                    max_sip_age_s=None if settings.link.lockstep else DEFAULT_MAX_SIP_AGE_S,
                )
                described["loop"] = loop.settings()
                loop_result = loop.run()
                code = loop_result.exit_code
                message = loop_result.detail
                if settings.link.lockstep:
                    _settle(robot)
            except (KeyboardInterrupt, Terminated, Exception) as exc:
                guard.hold()  # from here on, the shutdown must run to its end
                if not isinstance(exc, P3dxError | OSError | KeyboardInterrupt | Terminated):
                    log.debug("unexpected error in p3dx track", exc_info=True)
                if loop_result is None:
                    early = _not_started(exc)
                    code, message = early.exit_code, early.detail
                else:  # after the loop (settling, closing): the run's own outcome stands
                    log.debug("after the run: %r", exc)
            finally:
                guard.hold()
                if robot is not None:
                    session.close_robot()
                    try:
                        stats = robot.stats.as_dict()
                        extra["robot_stats"] = stats
                        extra["baud_in_use"] = robot.baud
                        faults.extend(_faults_from_stats(stats))
                    except Exception as exc:  # the stats are a nicety; never mask the reason
                        log.debug("no robot stats: %s", exc)
    except Exception as exc:  # closing the emulator failed: the run's outcome stands
        log.debug("closing after the run: %r", exc)
    extra["connected"] = robot is not None
    extra.update(end_reports(session, truth))
    result = loop_result or early
    if log_errors:
        text = os_text(log_errors[0])
        code = EXIT_FAILURE
        message = (f"cannot write {out / 'log.csv'}: {text} (the robot was stopped; "
                   f"{runlog.count} cycles logged)")  # fmt: skip
        result = _with_detail(loop_result, message) if loop_result is not None else None
        if result is None or result.exception is not log_errors[0]:
            faults.append(f"log.csv write failed: {text}")
    summary: dict[str, Any] | None = None
    for _attempt in (1, 2):
        signalled = guard.first is not None
        code, message, result = _after_signals(guard, code, message, result, faults)
        extra["wall_time_s"] = round(time.monotonic() - t_wall, 3)
        extra["exit_code"] = code
        if guard.deferred:
            extra["signals_deferred"] = [_signal_name(n) for n in guard.deferred]
        try:
            runlog.write_summary(result, described, faults=faults, extra=extra)
            summary = json.loads(runlog.summary_path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            summary = None
            text = os_text(exc)
            if code == EXIT_OK:
                code, message = EXIT_FAILURE, f"{message}, but summary.json was not written: {text}"
            else:
                message = f"{message}; summary.json not written either: {text}"
            break
        if signalled or guard.first is None:
            break  # else a signal came while writing: it changes the outcome, write again
    return TrackResult(code, message, out, summary, loop_result)


def _after_signals(
    guard: SignalGuard,
    code: int,
    message: str,
    result: RunResult | None,
    faults: list[str],
) -> tuple[int, str, RunResult | None]:
    """A signal during the shutdown of a completed run makes it 130 / 143 (after close)."""
    import dataclasses

    what = guard.describe_first()
    if what is None or guard.exit_code is None:
        return code, message, result
    note = f"{what} while stopping"
    if code == EXIT_OK:
        code = guard.exit_code
        message = f"{message}, then {note}"
        if result is not None:
            kind = ExitReason.INTERRUPTED if code == EXIT_SIGINT else ExitReason.TERMINATED
            result = dataclasses.replace(
                result, exit=kind, reason=kind.value, detail=message,
                faults_seen=(*result.faults_seen, note),
            )  # fmt: skip
    elif guard.raised is None and note not in faults:
        faults.append(note)  # a failure stands: its exit code says more than the signal
    return code, message, result


def _with_detail(result: RunResult, detail: str) -> RunResult:
    """``result`` with a clearer exit detail (also in its faults_seen entry)."""
    import dataclasses

    old = result.detail
    faults = tuple(detail + f[len(old) :] if f.startswith(old) else f for f in result.faults_seen)
    return dataclasses.replace(result, detail=detail, faults_seen=faults)


def _signal_name(signum: int) -> str:
    import signal

    try:
        return signal.Signals(signum).name
    except ValueError:
        return str(signum)


def _low_battery_v(robot: Any) -> float:
    """The robot's LowBattery alarm (CONFIG, V), or 11 V without one."""
    cfg = robot.config
    low = getattr(cfg, "low_battery_decivolts", None) if cfg is not None else None
    if isinstance(low, int) and low > 0:
        return low / 10.0
    return DEFAULT_LOW_BATTERY_V


def _not_started(exc: BaseException) -> RunResult:
    """The outcome of a run that ended before its first cycle (connect, enable, Ctrl-C)."""
    from p3dx.errors import EStopError, LinkLostError, MotorsDisabledError

    text = " ".join(str(exc).split()) or type(exc).__name__
    kind, detail = ExitReason.ERROR, text
    if isinstance(exc, KeyboardInterrupt):
        kind, detail = ExitReason.INTERRUPTED, "interrupted (Ctrl-C) before the run started"
    elif isinstance(exc, Terminated):
        kind = ExitReason.TERMINATED
        detail = f"{describe_signal(exc.signum)} before the run started"
    elif isinstance(exc, EStopError):
        kind, detail = ExitReason.ESTOP, f"e-stop pressed: {text}"
    elif isinstance(exc, MotorsDisabledError):
        kind, detail = ExitReason.MOTORS_DISABLED, f"motors disabled: {text}"
    elif isinstance(exc, LinkLostError):
        kind, detail = ExitReason.LINK_LOST, f"link lost: {text}"
    elif not isinstance(exc, P3dxError | OSError):
        detail = f"internal error: {type(exc).__name__}: {text}"
    reason = kind.value if kind is not ExitReason.ERROR else f"error: {type(exc).__name__}: {text}"
    return RunResult(
        exit=kind, reason=reason, detail=detail, cycles=0, t_end_s=0.0, overruns=0,
        saturations=0, lost_sips=0, sip_gaps=0, latency_p50_s=None, latency_p99_s=None,
        latency_max_s=None, faults_seen=(detail,), stop_error=None, exception=exc,
        signum=signal_of(exc),
    )  # fmt: skip


def _warm_imports() -> threading.Thread:
    """Import numpy on a thread while the robot answers ENABLE and SETO (joined before the
    loop): the start-up reaches the robot without it (:mod:`controller.lazy`), and the
    run needs it only for the summary's figures, every 512 rows and at the end."""

    def load() -> None:
        try:
            lazy.load()
        except Exception as exc:  # the figures will raise it where they need numpy
            log.debug("numpy not loaded ahead: %s", exc)

    th = threading.Thread(target=load, name="p3dx-warm-imports", daemon=True)
    th.start()
    return th


def _settle(robot: Any) -> None:
    """Lockstep only: take the SIP that answers the final stop before closing.

    The emulator advances one cycle after the loop's VEL 0 / RVEL 0; closing only once that
    SIP is in makes the capture's tail (and its time stamps) the same on every run.
    """
    try:
        robot.wait_sip(0.5)
    except Exception as exc:  # the link may be gone: nothing to settle
        log.debug("no SIP after the final stop: %s", exc)


__all__ = [
    "TrackPlan",
    "TrackResult",
    "TrackSettings",
    "os_text",
    "prepare",
    "run_track",
    "status_fields",
    "status_text",
]
