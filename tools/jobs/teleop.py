"""The teleop job: drive the robot by keys, on the SIP clock, leaving a run folder
(``p3dx teleop`` is its command line; the terminal is the CLI half's business).

Layer: tools.jobs (orchestration; prints nothing, reads no terminal). The keys come in as
bytes from a callable (:func:`run_teleop`'s ``read_keys``), decoded by :class:`KeyDecoder`
and applied by :class:`Teleop`, a plain state machine: arrows / WASD step the commanded
speeds, space stops, ``q`` / Esc quit, the Ctrl-C byte quits as an interrupt. A terminal
sends no key-up, so the speeds drop to zero when no key came for ``deadman_s`` (0.5 s,
by the key clock): holding a key (auto-repeat) keeps the robot going, letting go stops it.

Each SIP is answered with the commanded speeds (so the robot's 2 s watchdog and the
client's 0.6 s command deadman never cut in while a person drives) and logged as a
:class:`controller.loop.CycleRow` (no trajectory: the reference is the point of interest
itself, the commands are the operator's), with capture.jsonl and summary.json as for
``p3dx track``, so a session can be replayed or fed to ``p3dx identify``.

A run ends, robot stopped first (VEL 0, RVEL 0, then CLOSE): on ``q`` / Esc (exit 0), the
Ctrl-C byte or SIGINT (130), another fatal signal (128 + N), the e-stop, motors off, SIPs
stale for ``stale_s``, or a wheel stalled longer than ``stall_limit_s`` (exit 1).
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from controller import lazy
from controller.loop import (
    DEFAULT_STALL_LIMIT_S,
    CycleRow,
    ExitReason,
    RunResult,
    SignalGuard,
    stall_too_long,
)
from p3dx.errors import P3dxError
from tools.jobs.session import (
    EXIT_FAILURE,
    EXIT_OK,
    LinkSettings,
    RobotSession,
    TruthErrors,
    end_reports,
    open_runlog,
    os_text,
    robot_identity,
    run_dir,
    signal_outcome,
)
from tools.options import TELEOP_OPTIONS, UsageError, check_ranges

log = logging.getLogger(__name__)

#: The point of interest's distance ahead of the axle logged in log.csv (m), as track's.
POI_A_M = 0.15

#: Key names :class:`KeyDecoder` gives.
UP, DOWN, LEFT, RIGHT, STOP, QUIT, INTERRUPT = "up", "down", "left", "right", "stop", "quit", "^C"
_ARROWS = {b"A": UP, b"B": DOWN, b"C": RIGHT, b"D": LEFT}
_LETTERS = {b"w": UP, b"s": DOWN, b"a": LEFT, b"d": RIGHT, b" ": STOP, b"q": QUIT}


class KeyDecoder:
    """Terminal bytes -> key names: arrows (``ESC [ A`` / ``ESC O A`` ...), WASD (either
    case), space, ``q``, Esc, the Ctrl-C byte; anything else is ``"other"``.

    A lone ESC at the end of a read is the Esc key (a terminal sends an arrow's bytes in one
    write); an unfinished ``ESC [`` waits for the next read.
    """

    def __init__(self) -> None:
        self._pending = b""

    def feed(self, data: bytes) -> list[str]:
        """The keys in ``data`` (and in what the last call left unfinished)."""
        buf = self._pending + data
        self._pending = b""
        keys: list[str] = []
        i = 0
        while i < len(buf):
            b = buf[i : i + 1]
            if b == b"\x1b":
                nxt = buf[i + 1 : i + 2]
                if nxt == b"":
                    keys.append(QUIT)  # Esc
                    i += 1
                elif nxt in (b"[", b"O"):
                    j = i + 2
                    while j < len(buf) and not (0x40 <= buf[j] <= 0x7E):
                        j += 1  # parameters of a CSI sequence (ESC [ 1 ; 5 A ...)
                    if j >= len(buf):
                        self._pending = buf[i:]
                        break
                    keys.append(_ARROWS.get(buf[j : j + 1], "other"))
                    i = j + 1
                else:
                    keys.append(QUIT)  # Esc, then another key
                    i += 1
                continue
            if b == b"\x03":
                keys.append(INTERRUPT)
            else:
                keys.append(_LETTERS.get(b.lower(), "other"))
            i += 1
        return keys


@dataclass
class Teleop:
    """The operator's commanded speeds (m/s, rad/s), stepped by keys, zeroed by the deadman.

    ``key(name, now)`` applies one key at key-clock time ``now`` (s) and returns ``QUIT`` or
    ``INTERRUPT`` when the session should end; ``tick(now)`` zeroes the speeds once no key
    came for ``deadman_s`` and returns True when that just happened.
    """

    v_step: float = 0.05
    w_step: float = math.radians(5.0)
    v_max: float = 0.5
    w_max: float = math.radians(45.0)
    deadman_s: float = 0.5
    v: float = 0.0
    w: float = 0.0
    last_key_t: float = -math.inf
    keys: int = 0
    deadman_stops: int = 0

    def key(self, name: str, now: float) -> str | None:
        self.keys += 1
        self.last_key_t = now
        if name in (QUIT, INTERRUPT):
            self.v = self.w = 0.0
            return name
        if name == STOP:
            self.v = self.w = 0.0
        elif name in (UP, DOWN):
            step = self.v_step if name == UP else -self.v_step
            self.v = _clamp(round(self.v + step, 6), self.v_max)
        elif name in (LEFT, RIGHT):
            step = self.w_step if name == LEFT else -self.w_step
            self.w = _clamp(round(self.w + step, 9), self.w_max)
        return None

    def tick(self, now: float) -> bool:
        if (self.v or self.w) and now - self.last_key_t > self.deadman_s:
            self.v = self.w = 0.0
            self.deadman_stops += 1
            return True
        return False


def _clamp(x: float, limit: float) -> float:
    return max(-limit, min(limit, x))


@dataclass(frozen=True)
class TeleopSettings:
    """One teleop session (SI units). ``out=None``: a fresh ``runs/<time>-teleop/``."""

    link: LinkSettings = field(default_factory=LinkSettings)
    v_step: float = 0.05
    w_step: float = math.radians(5.0)
    v_max: float = 0.5
    w_max: float = math.radians(45.0)
    deadman_s: float = 0.5
    stale_s: float = 0.5
    stall_limit_s: float | None = DEFAULT_STALL_LIMIT_S
    out: Path | None = None
    runs_base: Path = Path("runs")
    record: bool = True
    capture_max_mb: float = 512.0
    overwrite: bool = False

    def __post_init__(self) -> None:
        if self.link.lockstep:
            raise UsageError("--lockstep does not apply: a person drives in real time")
        # settings built in code skip argparse: the same ranges as the flags (deg/s there)
        check_ranges(TELEOP_OPTIONS, {
            "v_step": self.v_step, "w_step": math.degrees(self.w_step), "v_max": self.v_max,
            "w_max": math.degrees(self.w_max), "deadman": self.deadman_s, "stale": self.stale_s,
            "stall_limit": self.stall_limit_s, "capture_max_mb": self.capture_max_mb})  # fmt: skip

    def describe(self) -> dict[str, object]:
        """JSON-ready, for summary.json and the capture header."""
        return {
            "command": "p3dx teleop",
            "link": self.link.describe(),
            "v_step_m_s": self.v_step,
            "w_step_rad_s": self.w_step,
            "v_max_m_s": self.v_max,
            "w_max_rad_s": self.w_max,
            "deadman_s": self.deadman_s,
            "stale_s": self.stale_s,
            "stall_limit_s": self.stall_limit_s,
            "record": self.record,
            "capture_max_mb": self.capture_max_mb,
        }

    def teleop(self) -> Teleop:
        """A fresh key state machine with these steps and limits."""
        return Teleop(self.v_step, self.w_step, self.v_max, self.w_max, self.deadman_s)


@dataclass(frozen=True)
class TeleopStatus:
    """One cycle for the live line: commanded and measured speeds, battery, flags, sonar."""

    t_s: float
    v_cmd_m_s: float
    w_cmd_rad_s: float
    v_m_s: float
    w_rad_s: float
    battery_v: float
    estop: bool
    stall_left: bool
    stall_right: bool
    sonar_min_m: float | None
    deadman: bool


def status_text(s: TeleopStatus) -> str:
    """The live line (at most 79 characters): ``v`` commanded/measured m/s, ``w``
    commanded/measured deg/s, battery, nearest sonar range, e-stop/stall/deadman."""
    flags = []
    if s.estop:
        flags.append("ESTOP")
    if s.stall_left or s.stall_right:
        flags.append("STALL " + "L" * s.stall_left + "R" * s.stall_right)
    if s.deadman:
        flags.append("DEADMAN")
    sonar = "  -   " if s.sonar_min_m is None else f"{s.sonar_min_m:4.2f} m"
    return (
        f"v {s.v_cmd_m_s:+.2f}/{s.v_m_s:+.2f} w {math.degrees(s.w_cmd_rad_s):+3.0f}/"
        f"{math.degrees(s.w_rad_s):+3.0f} | {s.battery_v:4.1f} V | sonar {sonar} | "
        f"{','.join(flags) or 'ok'}"
    )[:79]


def keys_help(s: TeleopSettings) -> list[str]:
    """The keys, their steps and the live line's legend: lines of at most 79 characters."""
    return [
        f"keys: Up/W Down/S +-{s.v_step:.2f} m/s, Left/A Right/D +-{math.degrees(s.w_step):g} "
        "deg/s, space stop, q/Esc quit",
        f"Ctrl-C quits too; no key for {s.deadman_s:g} s stops the robot: hold a key to keep "
        "moving",
        "live: v cmd/measured m/s, w cmd/measured deg/s, battery, nearest sonar, state",
    ]


@dataclass(frozen=True)
class TeleopResult:
    """How the session went: exit code, one-line message, run folder, summary."""

    exit_code: int
    message: str
    out_dir: Path | None
    summary: Mapping[str, Any] | None = None


def _result(kind: ExitReason, detail: str, cycles: int, t_end: float,
            faults: list[str], stop_error: str | None) -> RunResult:  # fmt: skip
    return RunResult(
        exit=kind, reason=kind.value, detail=detail, cycles=cycles, t_end_s=t_end,
        overruns=0, saturations=0, lost_sips=0, sip_gaps=0, latency_p50_s=None,
        latency_p99_s=None, latency_max_s=None, faults_seen=tuple(faults),
        stop_error=stop_error,
    )  # fmt: skip


def _row(t: float, st: Any, u: float, w: float, uc: float, wc: float, lat_ms: float) -> CycleRow:
    """The SIP as a log.csv row: the reference is the point of interest (no trajectory)."""
    c, s = math.cos(st.theta_rad), math.sin(st.theta_rad)
    xp, yp = st.x_m + POI_A_M * c, st.y_m + POI_A_M * s
    vpx = st.v_m_s * c - POI_A_M * s * st.omega_rad_s
    vpy = st.v_m_s * s + POI_A_M * c * st.omega_rad_s
    return CycleRow(
        t, st.x_m, st.y_m, st.theta_rad, xp, yp, xp, yp, 0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.0, 0.0, 0.0, u, w, uc, wc, st.v_m_s, st.omega_rad_s, vpx, vpy,
        st.battery_v, lat_ms,
    )  # fmt: skip


def _sonar_min(st: Any) -> float | None:
    ranges = [r for r in getattr(st, "sonar_m", ()) if r is not None]
    return min(ranges) if ranges else None


def run_teleop(
    settings: TeleopSettings,
    read_keys: Callable[[], bytes],
    *,
    on_cycle: Callable[[TeleopStatus], object] | None = None,
    key_clock: Callable[[], float] = time.monotonic,
) -> TeleopResult:
    """Drive by keys until quit or a fault; write the run folder; never raises for robot,
    link or signal problems (they are in the result).

    Args:
        settings: the session.
        read_keys: the bytes typed since the last call (``b""``: none); called once a SIP.
        on_cycle: called with each cycle's :class:`TeleopStatus` (the live line).
        key_clock: the deadman's clock (s), the one keys arrive by.

    Raises:
        UsageError: the run folder cannot be made, or bad settings.
    """
    with SignalGuard() as guard:
        # numpy before the robot: the run log folds its rows with it every 512 cycles, and
        # a first import there would stall one cycle of driving (controller.lazy)
        lazy.load()
        out = settings.out or run_dir(settings.runs_base, "teleop")
        runlog = open_runlog(out, overwrite=settings.overwrite, record=settings.record,
                             truth=settings.link.builtin)  # fmt: skip
        return _drive(settings, read_keys, on_cycle, key_clock, out, runlog, guard)


def _drive(
    s: TeleopSettings,
    read_keys: Callable[[], bytes],
    on_cycle: Callable[[TeleopStatus], object] | None,
    key_clock: Callable[[], float],
    out: Path,
    runlog: Any,
    guard: SignalGuard,
) -> TeleopResult:
    described = s.describe()
    files = {"log": "log.csv", "summary": "summary.json"}
    if s.record:
        files["capture"] = runlog.capture_path.name
    extra: dict[str, object] = {"files": files}
    faults: list[str] = []
    tele = s.teleop()
    decoder = KeyDecoder()
    truth = TruthErrors() if runlog.extra_columns else None
    session = RobotSession(
        s.link,
        link_timeout_s=max(2.0, s.stale_s + 0.5),
        capture=runlog.open_capture() if s.record else None,
        capture_max_bytes=int(s.capture_max_mb * 1e6),
        capture_settings={"p3dx_teleop": described},
    )
    robot: Any = None
    kind, detail = ExitReason.ERROR, "error"
    code: int | None = None
    cycles, t_end = 0, 0.0
    stop_error: str | None = None
    phase = "connecting"
    try:
        try:
            robot = session.open()
            if truth is not None:
                truth_of = session.truth_by_sip()
            extra["identity"] = robot_identity(robot)
            phase = "enabling the motors"
            robot.enable_motors()
            phase = "first SIP"
            state = robot.wait_sip(s.stale_s)
            t0 = prev = state.t_s
            since: list[float | None] = [None, None]
            tele.last_key_t = key_clock()
            while True:
                woke = time.monotonic()
                t = state.t_s - t0
                t_end = t
                if state.t_s - prev > s.stale_s + 1e-6:
                    kind, detail = (
                        ExitReason.LINK_LOST,
                        (
                            f"link lost: no SIP for {state.t_s - prev:.2f} s by the robot's clock "
                            f"(stale limit {s.stale_s:g} s)"
                        ),
                    )
                    break
                prev = state.t_s
                quit_key = None
                for name in decoder.feed(read_keys()):
                    quit_key = tele.key(name, key_clock()) or quit_key
                    if quit_key:
                        break
                if quit_key == QUIT:
                    kind, detail = ExitReason.COMPLETED, "quit (q/Esc)"
                    break
                if quit_key == INTERRUPT:
                    kind, detail, code = ExitReason.INTERRUPTED, "interrupted (Ctrl-C)", 130
                    break
                tripped = tele.tick(key_clock())
                if tripped:
                    log.info("teleop deadman: no key for %.2f s, speeds zeroed", s.deadman_s)
                if state.estop:
                    kind, detail = ExitReason.ESTOP, "e-stop pressed: release it and start again"
                    break
                if not state.motors_enabled:
                    kind, detail = (
                        ExitReason.MOTORS_DISABLED,
                        (
                            "motors disabled: enable them (MOTORS button) and check the e-stop, "
                            "stalls and battery"
                        ),
                    )
                    break
                stalled = (bool(state.stall_left), bool(state.stall_right))
                if s.stall_limit_s is not None:
                    too_long = stall_too_long(since, stalled, t, s.stall_limit_s)
                    if too_long:
                        kind, detail = ExitReason.STALLED, too_long
                        break
                phase = "commanding"
                uc, wc = robot.set_velocity(tele.v, tele.w)
                lat_ms = (time.monotonic() - woke) * 1e3
                phase = "logging"
                row = _row(t, state, tele.v, tele.w, uc, wc, lat_ms)
                if truth is not None:
                    true = truth_of(state.x_m, state.y_m, state.theta_rad)
                    truth.add(state.x_m, state.y_m, state.theta_rad, true)
                    runlog.stage_extra(true)
                    runlog.write(row)
                else:
                    runlog.write(row)
                cycles += 1
                if on_cycle is not None:
                    on_cycle(TeleopStatus(
                        t, uc, wc, state.v_m_s, state.omega_rad_s, state.battery_v,
                        state.estop, stalled[0], stalled[1], _sonar_min(state),
                        tele.deadman_stops > 0 and tele.v == tele.w == 0.0,
                    ))  # fmt: skip
                phase = "waiting for SIP"
                state = robot.wait_sip(s.stale_s)
        except BaseException as exc:
            guard.hold()
            outcome = signal_outcome(exc)
            if outcome is not None:
                code, detail = outcome
                kind = (ExitReason.INTERRUPTED if isinstance(exc, KeyboardInterrupt)
                        else ExitReason.TERMINATED)  # fmt: skip
            elif isinstance(exc, UsageError):
                raise
            elif isinstance(exc, P3dxError | OSError | TimeoutError):
                text = os_text(exc) if isinstance(exc, OSError) else " ".join(str(exc).split())
                kind = _kind_of(exc)
                detail = f"{kind.value}: {text}" if kind is not ExitReason.ERROR else text
                if phase == "logging":
                    detail = f"cannot write {out / 'log.csv'}: {text} (the robot was stopped)"
            elif isinstance(exc, Exception):
                log.debug("teleop failed", exc_info=True)
                detail = f"internal error while {phase}: {type(exc).__name__}: {exc}"
            else:
                raise
        finally:
            guard.hold()  # from here on the shutdown runs to its end
            if robot is not None:
                stop_error = _stop(robot)  # FIRST: VEL 0, RVEL 0
                session.close_robot()
                try:
                    extra["robot_stats"] = robot.stats.as_dict()
                    extra["baud_in_use"] = robot.baud
                except Exception as exc:  # a nicety; never mask the reason
                    log.debug("no robot stats: %s", exc)
            session.close_emulator()
    finally:
        try:
            runlog.close()
        except OSError as exc:
            faults.append(f"log.csv write failed: {os_text(exc)}")
    if code is None:
        code = EXIT_OK if kind is ExitReason.COMPLETED else EXIT_FAILURE
    if kind is not ExitReason.COMPLETED:
        faults.insert(0, f"{detail} (t={t_end:.2f} s)")
    if stop_error:
        faults.append(f"stop failed: {stop_error}")
    extra.update(keys=tele.keys, deadman_stops=tele.deadman_stops, exit_code=code)
    extra.update(end_reports(session, truth))
    result = _result(kind, detail, cycles, t_end, faults, stop_error)
    summary: Mapping[str, Any] | None = None
    try:
        path = runlog.write_summary(result, described, extra=extra)
        summary = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        detail = f"{detail}; summary.json not written: {os_text(exc)}"
        code = code or EXIT_FAILURE
    return TeleopResult(code, detail, out, summary)


def _kind_of(exc: BaseException) -> ExitReason:
    names = {c.__name__ for c in type(exc).__mro__}
    if "EStopError" in names:
        return ExitReason.ESTOP
    if "MotorsDisabledError" in names:
        return ExitReason.MOTORS_DISABLED
    if "LinkLostError" in names or isinstance(exc, TimeoutError | OSError):
        return ExitReason.LINK_LOST
    return ExitReason.ERROR


def _stop(robot: Any) -> str | None:
    for _ in (1, 2):
        try:
            robot.stop()
            return None
        except (KeyboardInterrupt, SystemExit):
            continue
        except Exception as exc:  # the link may be gone
            return f"{type(exc).__name__}: {exc}"
    return "interrupted twice while stopping"


__all__ = [
    "KeyDecoder",
    "Teleop",
    "TeleopResult",
    "TeleopSettings",
    "TeleopStatus",
    "keys_help",
    "run_teleop",
    "status_text",
]
