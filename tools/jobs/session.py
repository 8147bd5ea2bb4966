"""The robot session every job that drives a robot shares: link settings, the built-in
emulator, connect, and stop-and-close on every way out; plus the run directory's name and
the exit codes a job's result carries.

Layer: tools.jobs (orchestration; prints nothing). ``p3dx track``, ``excite`` and ``info``
(and the commands to come) open their robot through :class:`RobotSession`:

    with RobotSession(LinkSettings(lockstep=True)) as session:
        robot = session.robot          # a connected p3dx.Robot (motors not enabled)
        ...
    # here the robot got VEL 0 / RVEL 0 and CLOSE, then the emulator stopped

A job that must order its shutdown itself (stop the robot under a
:class:`controller.loop.SignalGuard`, read its counters, then stop the emulator) calls
:meth:`RobotSession.open`, :meth:`~RobotSession.close_robot` and
:meth:`~RobotSession.close_emulator` in turn.

Signals (issue 15 point 1): the ``with RobotSession(...)`` block runs under a
:class:`~controller.loop.SignalGuard`, so every fatal signal (SIGINT, SIGTERM, SIGHUP from a
closed terminal or a dropped SSH session, SIGQUIT, SIGUSR1 ...) raises inside the block,
the way out stops and closes the robot (VEL 0, RVEL 0, CLOSE) with every later signal
deferred, and the exception reaches the job: :func:`signal_outcome` turns it into the exit
code 128 + N and a one-line reason. A job that moves the robot needs nothing more than the
``with`` block (``p3dx teleop`` and any later one); ``track`` and ``excite`` hold their own
guard around the run folder as well, for the summary.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from controller.loop import (
    SignalGuard,
    Terminated,
    describe_signal,
    signal_exit_code,
    signal_of,
)
from tools.options import UsageError

if TYPE_CHECKING:
    from p3dx.emulator.faults import FaultPlan
    from p3dx.robot import Robot

log = logging.getLogger(__name__)

#: Exit codes a job's result carries; ``p3dx`` exits with them (tools/cli.py).
EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_SIGINT = 130
EXIT_SIGTERM = 143


@dataclass(frozen=True)
class LinkSettings:
    """Where the robot is: a port URL, or the built-in emulator and its settings.

    Attributes:
        port: the robot's URL; ``None`` starts the built-in emulator on a pty.
        baud: the start rate (bit/s).
        switch_baud: HOSTBAUD target (bit/s) or ``None`` to stay at ``baud``.
        lockstep: built-in emulator in lockstep (emulated time is the client's clock).
        speed: built-in emulator at this many times real time (``None``: real time).
        dynamics: the built-in emulator's dynamics preset or file.
        faults: the built-in emulator's fault spec (``""``: none).
        seed: the built-in emulator's random seed.
        pace: the built-in emulator paces its output at the line rate (``None``: on in real
            time, off in lockstep and at N x, as :func:`~p3dx.emulator.serve_pty` does).
        room: the built-in emulator's room for the sonar, (width m, height m).
        map: the built-in emulator's map file for the sonar (not with ``room``).
        pose: the built-in emulator's start pose in its world (m, m, rad).
        odometry: the built-in emulator's odometry error model (``None``: perfect).
    """

    port: str | None = None
    baud: int = 9600
    switch_baud: int | None = 38400
    lockstep: bool = False
    speed: float | None = None
    dynamics: str = "laser"
    faults: str = ""
    seed: int = 0
    pace: bool | None = None
    room: tuple[float, float] | None = None
    map: str | None = None
    pose: tuple[float, float, float] | None = None
    odometry: str | None = None

    def __post_init__(self) -> None:
        if self.port is not None:
            given = [
                name
                for name, on in (
                    ("--lockstep", self.lockstep),
                    ("--speed", self.speed is not None),
                    ("--faults", bool(self.faults)),
                    ("--dynamics", self.dynamics != "laser"),
                    ("--pace/--no-pace", self.pace is not None),
                    ("--room", self.room is not None),
                    ("--map", self.map is not None),
                    ("--pose", self.pose is not None),
                    ("--odometry", self.odometry is not None),
                )
                if on
            ]
            if given:
                verb = "needs" if len(given) == 1 else "need"  # (short: the advice fits 80)
                raise UsageError(  # the reason first: a terminal line may lose the bracket
                    f"{', '.join(given)} {verb} the built-in emulator (add --emulator "
                    f"to rehearse; the robot is {self.port}, from --port, P3DX_PORT or a "
                    "config file)"
                )
        if self.lockstep and self.speed is not None:
            raise UsageError("--lockstep and --speed exclude each other")
        if self.room is not None and self.map is not None:
            raise UsageError("--room and --map exclude each other (a map file can hold a room)")

    @property
    def builtin(self) -> bool:
        """True when the built-in emulator is used."""
        return self.port is None

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> LinkSettings:
        """From :func:`resolve`'s output (missing keys take the defaults).

        Raises:
            UsageError: emulator options together with a port, or lockstep with speed.
        """
        kw = {k: values[k] for k in ("port", "baud", "switch_baud", "lockstep", "speed",
                                     "dynamics", "faults", "pace", "room", "map", "pose",
                                     "odometry", "seed") if k in values}  # fmt: skip
        return cls(**kw)

    def describe(self) -> dict[str, object]:
        """JSON-ready, for summary.json and capture headers."""
        out: dict[str, object] = {
            "port": self.port or "built-in emulator (pty)",
            "baud": self.baud,
            "switch_baud": self.switch_baud,
        }
        if self.builtin:
            out["emulator"] = {
                "clock": self.clock_name,
                "dynamics": self.dynamics,
                "faults": self.faults,
                "seed": self.seed,
                "pace": self.paced,
                **self.world(),
            }
        return out

    def world(self) -> dict[str, object]:
        """The emulator's world and odometry settings that were given (JSON-ready)."""
        out: dict[str, object] = {}
        if self.room is not None:
            out["room_m"] = list(self.room)
        if self.map is not None:
            out["map"] = self.map
        if self.pose is not None:
            out["pose_m_rad"] = list(self.pose)
        if self.odometry is not None:
            out["odometry"] = self.odometry
        return out

    @property
    def paced(self) -> bool:
        """Whether the built-in emulator paces its bytes (``pace``, else on in real time)."""
        if self.pace is not None:
            return self.pace
        return not self.lockstep and self.speed in (None, 1.0)

    @property
    def clock_name(self) -> str:
        """``lockstep``, ``real`` or ``Nx``."""
        if self.lockstep:
            return "lockstep"
        return "real" if self.speed is None else f"{self.speed:g}x"


def run_values(values: Mapping[str, Any]) -> dict[str, Any]:
    """The settings every run command (track, excite, teleop) takes alike, from
    :func:`~tools.options.resolve`'s output, as keyword arguments of its settings class:
    the link, the stale-SIP and stall limits, the run folder and its capture.

    Raises:
        UsageError: as :meth:`LinkSettings.from_values`.
    """
    return {
        "link": LinkSettings.from_values(values),
        "stale_s": values["stale"],
        "stall_limit_s": values["stall_limit"],
        "out": Path(values["out"]) if values["out"] else None,
        "record": values["record"],
        "capture_max_mb": values["capture_max_mb"],
    }


def fault_plan(spec: str) -> FaultPlan | None:
    """The parsed fault plan, ``None`` for an empty spec.

    Raises:
        ConfigError: a bad spec.
    """
    from p3dx.emulator.faults import FaultPlan

    return FaultPlan.parse(spec) if spec else None


def start_emulator(link: LinkSettings, *, pose: tuple[float, float, float] | None = None) -> Any:
    """Start the built-in emulator on a pty with ``link``'s clock, dynamics, faults, pacing,
    world (room or map), start pose (``pose`` wins over ``link.pose``) and odometry model.

    Returns the emulator handle (a context manager; ``.url``, ``.sim_time()``, ``.emulator``).

    Raises:
        ConfigError: bad dynamics or faults; TransportError: no pty could be opened.
    """
    from p3dx.emulator import Emulator, serve_pty

    start = pose if pose is not None else (link.pose or (0.0, 0.0, 0.0))
    emulator = Emulator(
        dynamics=link.dynamics, faults=fault_plan(link.faults), seed=link.seed, pose=start,
        room=link.room, world=link.map, odometry=link.odometry,
    )  # fmt: skip
    clock: str | float = "lockstep" if link.lockstep else (link.speed or "real")
    if clock == 1.0:
        clock = "real"
    return serve_pty(emulator, clock=clock, pace=link.pace)


def client_clock(link: LinkSettings, handle: Any) -> Callable[[], float]:
    """The clock the client stamps SIPs with: emulated time unless real time is real.

    In lockstep or at N x, the emulator's ``sim_time`` (so the reference time is emulated
    time); on a robot or a real-time emulator, :func:`time.monotonic`.
    """
    if handle is not None and (link.lockstep or link.speed is not None):
        return handle.sim_time  # type: ignore[no-any-return]
    return time.monotonic


def signal_outcome(exc: BaseException) -> tuple[int, str] | None:
    """``(exit code, one-line reason)`` for a signal's exception, ``None`` for others.

    ``KeyboardInterrupt`` is ``(130, "interrupted (Ctrl-C)")``; a :class:`Terminated` for
    signal N is ``(128 + N, "terminated (signal SIGHUP)")``.
    """
    signum = signal_of(exc)
    if signum is None:
        return None
    return signal_exit_code(signum), describe_signal(signum)


def os_text(exc: BaseException) -> str:
    """``No space left on device`` rather than ``[Errno 28] No space left on device: 'x'``."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    return " ".join(str(exc).split()) or type(exc).__name__


def open_runlog(
    out: Path,
    *,
    overwrite: bool = False,
    record: bool = False,
    columns: Sequence[str] | None = None,
    truth: bool = False,
) -> Any:
    """The run's :class:`controller.runfolder.RunLog` in ``out`` (and its capture.jsonl,
    with ``record``; with ``truth`` the :data:`~controller.runfolder.TRUTH_COLUMNS` after
    the usual ones, for a run on the built-in emulator), every failure a one-line
    :class:`UsageError`.

    The folder must hold no run file yet (log.csv, capture.jsonl, summary.json); the files
    are created exclusively, never through a symlink. ``columns``: the log's columns
    (default all; :data:`controller.runfolder.EXCITE_COLUMNS` for a run without reference).
    """
    from controller.runfolder import COLUMNS, TRUTH_COLUMNS, RunLog

    try:
        if out.exists() and not out.is_dir():
            raise UsageError(f"--out {out}: exists and is not a directory")
        runlog = RunLog(
            out,
            overwrite=overwrite,
            columns=columns or COLUMNS,
            extra_columns=TRUTH_COLUMNS if truth else (),
        )
    except UsageError:
        raise
    except FileExistsError as exc:
        if out.is_dir():
            raise UsageError(" ".join(str(exc).split())) from None
        raise UsageError(f"cannot create run folder {out}: a parent is a file") from None
    except OSError as exc:
        raise UsageError(f"cannot create run folder {out}: {os_text(exc)}") from None
    if record:
        try:
            runlog.open_capture()
        except OSError as exc:
            runlog.close()
            what = "already exists" if isinstance(exc, FileExistsError) else os_text(exc)
            raise UsageError(f"cannot create {runlog.capture_path}: {what}") from None
    return runlog


class TruthErrors:
    """Odometry against the emulator's truth over a run (for summary.json's ``truth``):
    the reported pose's distance from the true one in the odometry frame (m) and the
    heading difference (rad), at the end and at worst."""

    def __init__(self) -> None:
        self.n = 0
        self.final_m = self.max_m = 0.0
        self.final_heading_rad = self.max_heading_rad = 0.0

    def add(self, x_m: float, y_m: float, theta_rad: float, true: Sequence[float]) -> None:
        """One cycle: the reported pose and :meth:`RobotSession.truth`'s values."""
        import math

        d = math.hypot(x_m - true[0], y_m - true[1])
        h = abs(math.remainder(theta_rad - true[2], math.tau))
        self.n += 1
        self.final_m, self.final_heading_rad = d, h
        self.max_m, self.max_heading_rad = max(self.max_m, d), max(self.max_heading_rad, h)

    def report(self) -> dict[str, object]:
        """JSON-ready (m and degrees), with the log columns that hold the truth."""
        import math

        from controller.runfolder import TRUTH_COLUMNS

        return {
            "columns": list(TRUTH_COLUMNS),
            "odometry_error_final_m": round(self.final_m, 6),
            "odometry_error_max_m": round(self.max_m, 6),
            "heading_error_final_deg": round(math.degrees(self.final_heading_rad), 4),
            "heading_error_max_deg": round(math.degrees(self.max_heading_rad), 4),
        }


def robot_identity(robot: Any) -> dict[str, object] | None:
    """The robot's SYNC2 identity for summary.json (``None`` before the handshake)."""
    ident = robot.identity
    if ident is None:
        return None
    return {"name": ident.name, "robot_class": ident.robot_class, "subclass": ident.subclass}


def end_reports(session: RobotSession, truth: TruthErrors | None) -> dict[str, Any]:
    """The end-of-run entries of summary.json every job that drives a robot adds: the
    built-in emulator's report (settings, world, counters, emulated time) and the
    odometry's error against the true pose (when the emulator knew it)."""
    out: dict[str, Any] = {}
    report = session.emulator_report()
    if report is not None:
        out["emulator"] = report
    if truth is not None and truth.n:
        out["truth"] = truth.report()
    return out


def close_quietly(robot: Any) -> None:
    """Close ``robot`` (VEL 0, RVEL 0, CLOSE), never raising.

    Under a :class:`controller.loop.SignalGuard` no signal breaks in; an interrupt that does
    anyway (a handler of the caller's) is retried.
    """
    for _ in range(3):
        try:
            robot.close()
            return
        except (KeyboardInterrupt, Terminated) as exc:
            log.debug("close interrupted (%r): closing again", exc)
        except Exception as exc:
            log.debug("close: %s", exc)
            return


#: Called with every robot a :class:`RobotSession` connects to (see :func:`on_robot_open`).
_OPEN_HOOKS: list[Callable[[Robot], object]] = []


@contextmanager
def on_robot_open(hook: Callable[[Robot], object]) -> Iterator[None]:
    """Call ``hook(robot)`` for every robot a session opens inside the block.

    How a command adds an observer to whatever job it runs without the job knowing (the
    live view registers its SIP callback: ``with on_robot_open(view.attach_robot): ...``).
    A hook that raises is logged and skipped: an observer never stops a run.
    """
    _OPEN_HOOKS.append(hook)
    try:
        yield
    finally:
        _OPEN_HOOKS.remove(hook)


class RobotSession:
    """A robot reached through :class:`LinkSettings`: the port, or the built-in emulator.

    :meth:`open` starts the built-in emulator when the link has no port, connects (handshake,
    CONFIG, HOSTBAUD) and returns the :class:`p3dx.Robot`; the motors are left as they are.
    :meth:`close` stops and closes the robot (VEL 0, RVEL 0, CLOSE), then the emulator; it
    never raises and is idempotent. As a context manager, every way out of the block closes.

    Args:
        link: where the robot is.
        pose: the built-in emulator's start pose (m, m, rad; default: the link's).
        connect: more :func:`p3dx.connect` arguments (``capture``, ``capture_settings``,
            ``link_timeout_s``, ``timeout``, ``max_v_m_s`` ...). The clock is the link's
            (:func:`client_clock`) unless given.
    """

    def __init__(
        self,
        link: LinkSettings,
        *,
        pose: tuple[float, float, float] | None = None,
        **connect: Any,
    ) -> None:
        self.link = link
        self.pose = pose
        self._connect = connect
        #: the built-in emulator's handle (``.url``, ``.sim_time()``, ``.emulator``), or None
        self.handle: Any = None
        #: the connected robot, once :meth:`open` returned
        self.robot: Robot | None = None
        self._guard: SignalGuard | None = None

    @property
    def url(self) -> str | None:
        """The port URL (the emulator's pty once started)."""
        if self.handle is not None:
            return str(self.handle.url)
        return self.link.port

    def open(self) -> Robot:
        """Start the emulator (built-in link) and connect; returns the robot.

        Raises:
            ConfigError: bad dynamics or faults. P3dxError, OSError: the connect failed
                (the emulator, if started, is left for :meth:`close`).
        """
        import p3dx

        if self.link.builtin and self.handle is None:
            self.handle = start_emulator(self.link, pose=self.pose)
        url = self.url
        if url is None:
            raise UsageError("no port to connect to")
        kw = dict(self._connect)
        kw.setdefault("clock", client_clock(self.link, self.handle))
        # lockstep: no wall-timed keep-alive may end one of the emulator's cycles
        kw.setdefault("lockstep", self.link.lockstep and self.handle is not None)
        self.robot = p3dx.connect(url, baud=self.link.baud, switch_baud=self.link.switch_baud, **kw)
        for hook in list(_OPEN_HOOKS):
            try:
                hook(self.robot)
            except Exception as exc:  # an observer must not stop the run
                log.warning("robot observer %r failed: %s", hook, exc)
        return self.robot

    def close_robot(self) -> None:
        """VEL 0, RVEL 0, CLOSE (if connected); never raises; idempotent.

        Holds the signal guard first: a signal from here on waits until the robot is
        closed instead of cutting the stop short.
        """
        guard = self._guard or SignalGuard.current()
        if guard is not None:
            guard.hold()
        if self.robot is not None:
            close_quietly(self.robot)

    def close_emulator(self) -> None:
        """Stop the built-in emulator (if started); never raises; idempotent."""
        if self.handle is not None:
            try:
                self.handle.close()
            except Exception as exc:  # the run's outcome stands
                log.debug("closing the emulator: %r", exc)

    def close(self) -> None:
        """:meth:`close_robot`, then :meth:`close_emulator`."""
        self.close_robot()
        self.close_emulator()

    def emulator_report(self) -> dict[str, object] | None:
        """The built-in emulator's settings, counters and emulated time (summary.json)."""
        if self.handle is None:
            return None
        link = self.link
        out: dict[str, object] = {"clock": link.clock_name, "dynamics": link.dynamics,
                                  "faults": link.faults, "seed": link.seed,
                                  **link.world()}  # fmt: skip
        emu = getattr(self.handle, "emulator", None)
        counters = getattr(emu, "counters", None)
        if counters is not None:
            out["counters"] = _plain(counters)
        try:
            out["sim_time_s"] = float(self.handle.sim_time())
        except Exception as exc:  # a closed handle may refuse; the report is optional
            log.debug("no sim time: %s", exc)
        return out

    def truth(self) -> tuple[float, ...]:
        """The built-in emulator's true pose now: in the odometry frame (x m, y m, theta rad;
        what perfect odometry would report), then in its world frame: the values of
        :data:`controller.runfolder.TRUTH_COLUMNS`.

        Raises:
            RuntimeError: no built-in emulator runs.
        """
        emu = getattr(self.handle, "emulator", None)
        if emu is None:
            raise RuntimeError("no built-in emulator: no true pose")
        return (*emu.true_odometry, *emu.true_pose)

    def truth_by_sip(self) -> Callable[[float, float, float], tuple[float, ...]]:
        """Take :meth:`truth` as each SIP arrives (a :meth:`p3dx.Robot.on_state` callback on
        the reader thread, while a lockstep emulator waits for the answer) and return a
        lookup by that SIP's reported pose (x m, y m, theta rad). A loop that logs after it
        commanded (the emulator has moved on by then) still pairs each row with the truth
        of its own SIP; an unknown pose gives the truth now.
        """
        from collections import OrderedDict

        robot = self.robot
        if robot is None:
            raise RuntimeError("not connected")
        recent: OrderedDict[tuple[float, float, float], tuple[float, ...]] = OrderedDict()

        def on_sip(st: Any) -> None:
            recent[(st.x_m, st.y_m, st.theta_rad)] = self.truth()
            while len(recent) > 16:
                recent.popitem(last=False)

        robot.on_state(on_sip)

        def lookup(x_m: float, y_m: float, theta_rad: float) -> tuple[float, ...]:
            found = recent.get((x_m, y_m, theta_rad))
            return found if found is not None else self.truth()

        return lookup

    def __enter__(self) -> RobotSession:
        self._guard = SignalGuard().__enter__()
        try:
            self.open()
        except BaseException:
            self.__exit__()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        try:
            self.close()
        finally:
            if self._guard is not None:
                self._guard.__exit__()
                self._guard = None

    @property
    def guard(self) -> SignalGuard | None:
        """The signal guard of the ``with`` block (None outside one)."""
        return self._guard


def _plain(obj: object) -> object:
    import dataclasses

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return dataclasses.asdict(obj)
    if isinstance(obj, Mapping):
        return dict(obj)
    return str(obj)


def run_dir(base: str | Path, *parts: str, now: datetime | None = None) -> Path:
    """A fresh ``base/<YYYYmmdd-HHMMSS>-<parts...>`` (``-2``, ``-3`` ... if taken); not created."""
    stamp = (now or datetime.now()).strftime("%Y%m%d-%H%M%S")
    name = "-".join([stamp, *(_slug(p) for p in parts if p)])
    path = Path(base) / name
    n = 2
    while path.exists():
        path = Path(base) / f"{name}-{n}"
        n += 1
    return path


def discard_unconnected(out: Path, summary: Mapping[str, Any] | None) -> bool:
    """Remove a default run directory whose run never reached the robot; True if removed.

    A failed connect leaves nothing behind (ten failed tries are not ten empty folders);
    the one-line error says why. The caller passes only a directory it named itself (an
    ``--out`` the user gave keeps its summary.json). A summary that says nothing (not
    written) keeps the directory too: its log may still hold rows.
    """
    import shutil

    if summary is None or summary.get("connected", True):
        return False
    try:
        shutil.rmtree(out)
    except OSError as exc:
        log.debug("could not remove %s: %s", out, exc)
        return False
    with contextlib.suppress(OSError):
        out.parent.rmdir()  # runs/ itself, if this run made it and it is empty now
    return True


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in text) or "run"


__all__ = [
    "EXIT_FAILURE",
    "EXIT_OK",
    "EXIT_SIGINT",
    "EXIT_SIGTERM",
    "EXIT_USAGE",
    "LinkSettings",
    "RobotSession",
    "TruthErrors",
    "client_clock",
    "close_quietly",
    "discard_unconnected",
    "end_reports",
    "fault_plan",
    "on_robot_open",
    "open_runlog",
    "os_text",
    "robot_identity",
    "run_dir",
    "run_values",
    "signal_outcome",
    "start_emulator",
]
