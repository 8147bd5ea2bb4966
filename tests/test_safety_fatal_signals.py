"""Every fatal signal stops the robot first (issue 15 point 1), over real processes.

The signal matrix: for each subcommand that moves the robot (``p3dx track``, ``p3dx
excite``, and ``p3dx teleop`` once it exists) and each signal whose default action ends a
process, a real ``p3dx`` subprocess drives a real-time emulator on a pty; once the robot is
moving the signal is sent, and the bytes the emulator read from that moment on are decoded.
They must end VEL 0, RVEL 0, CLOSE with no motion command after the stop, the process must
exit 128 + N with one line on stderr and summary.json must say the same. SIGPIPE (Python
ignores it: a closed stdout is an EPIPE error) and a terminal hang-up (the pty closed under
a session leader: SIGHUP, then EIO on every write) are checked too, and so is the choice to
keep a signal the process inherited as ignored (``nohup``, background jobs).
"""

from __future__ import annotations

import json
import os
import pty
import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from testkit import p3dx_argv as _p3dx

from p3dx.emulator import Emulator, EmulatorHandle, serve_pty
from p3dx.protocol import Command, Deframer, decode_command

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

STOP_CLOSE = [(int(Command.VEL), 0), (int(Command.RVEL), 0), (int(Command.CLOSE), 1)]
MOTION = (int(Command.VEL), int(Command.RVEL), int(Command.VEL2))
#: (track, excite) pairs of the signal matrix that take their signals side by side
LANES = 3


def _commands(chunks: list[bytes]) -> list[tuple[int, int | None]]:
    out = []
    for p in Deframer().feed(b"".join(chunks)):
        c = decode_command(p)
        out.append((int(c.command), c.value))
    return out


class Robot:
    """A real-time emulator on a pty and every byte it read from the client."""

    def __init__(self) -> None:
        self.got: list[bytes] = []
        self.handle: EmulatorHandle = serve_pty(Emulator(), clock="real")
        self.handle.add_tap(lambda d, t, data: self.got.append(data) if d == "rx" else None)

    def mark(self) -> int:
        """How many bytes the emulator has read so far."""
        return sum(len(c) for c in list(self.got))

    def since(self, mark: int) -> list[tuple[int, int | None]]:
        """The commands read since ``mark`` (whole packets; a cut first one is skipped)."""
        data = b"".join(list(self.got))
        return _commands([data[mark:]])

    def moving_commands(self) -> int:
        """How many non-zero VEL / RVEL the robot read (it is being driven)."""
        return sum(1 for c, v in _commands(list(self.got)) if c in MOTION and v)

    def closed(self) -> bool:
        return self.handle.emulator.state == "waiting"


@pytest.fixture(scope="module")
def robots() -> Iterator[dict[str, Robot]]:
    made = {name: Robot() for name in ("track", "excite")}
    try:
        yield made
    finally:
        for r in made.values():
            r.handle.close()


def _wait(cond: Callable[[], bool], what: str, procs: list[subprocess.Popen[str]],
          timeout: float = 60.0) -> None:  # fmt: skip
    end = time.monotonic() + timeout
    while not cond():
        for p in procs:
            if p.poll() is not None:
                raise AssertionError(f"{what}: exited early: {p.communicate()}")
        if time.monotonic() > end:
            for p in procs:
                p.kill()
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


@dataclass
class Cell:
    """One cell of the matrix: what the robot read after the signal, and how it ended."""

    command: str
    signal: str
    code: int | None
    expected_code: int
    after: list[tuple[int, int | None]]
    stderr: str
    summary_code: object

    def problems(self) -> list[str]:
        out = []
        if self.code != self.expected_code:
            out.append(f"exit {self.code}, expected {self.expected_code}")
        if self.after[-3:] != STOP_CLOSE:
            out.append(f"robot's last commands {self.after[-3:]}")
        try:
            stop = self.after.index(STOP_CLOSE[0])
        except ValueError:
            stop = len(self.after)
        moving = [c for c in self.after[stop:] if c[0] in MOTION and c[1]]
        if moving:
            out.append(f"moved after the stop: {moving}")
        lines = self.stderr.strip().splitlines()
        if len(lines) != 1 or "Traceback" in self.stderr:
            out.append(f"stderr not one line: {self.stderr!r}")
        if self.summary_code != self.expected_code:
            out.append(f"summary.json exit_code {self.summary_code}")
        return out

    def row(self) -> str:
        names = {int(Command.VEL): "VEL", int(Command.RVEL): "RVEL", int(Command.CLOSE): "CLOSE",
                 int(Command.PULSE): "PULSE", int(Command.VEL2): "VEL2"}  # fmt: skip
        tail = " ".join(f"{names.get(c, c)} {v}" if v is not None else names.get(c, str(c))
                        for c, v in self.after[-3:])  # fmt: skip
        moving = sum(1 for c, v in self.after if c in MOTION and v)
        return (f"{self.signal:<10} {self.command:<7} exit {self.code!s:>4} "
                f"(summary {self.summary_code!s:>4})  robot after the signal: "
                f"{moving} motion commands, then {tail}")  # fmt: skip


def _start(command: str, robot: Robot, out: Path, prefix: tuple[str, ...] = ()
           ) -> subprocess.Popen[str]:  # fmt: skip
    args = [*prefix, *_p3dx(), command, "--port", robot.handle.url, "--stale", "2",
            "--out", str(out)]  # fmt: skip
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _rows(out: Path) -> int:
    log = out / "log.csv"
    try:
        return log.read_text().count("\n") - 1
    except OSError:
        return -1


def _summary_code(out: Path) -> object:
    try:
        return json.loads((out / "summary.json").read_text())["exit_code"]
    except (OSError, ValueError, KeyError) as exc:
        return f"no summary ({type(exc).__name__})"


def _signals() -> list[int]:
    names = ["SIGHUP", "SIGINT", "SIGQUIT", "SIGTERM", "SIGUSR1", "SIGUSR2", "SIGALRM",
             "SIGXCPU", "SIGVTALRM", "SIGPROF", "SIGPWR", "SIGIO"]  # fmt: skip
    out = [int(getattr(signal, n)) for n in names if hasattr(signal, n)]
    if hasattr(signal, "SIGRTMIN"):
        out += [int(signal.SIGRTMIN), int(signal.SIGRTMAX)]
    return out


def _name(sig: int) -> str:
    from controller.loop import signal_name

    return signal_name(sig)


def _run_signal(robots: dict[str, Robot], sig: int, tmp: Path,
                close_stdout: bool = False) -> list[Cell]:  # fmt: skip
    """Both commands at once, each on its own emulator; ``sig`` once both are driving."""
    label = _name(sig) + (" (stdout closed)" if close_stdout else "")
    procs: dict[str, subprocess.Popen[str]] = {}
    outs: dict[str, Path] = {}
    marks: dict[str, int] = {}
    for name, robot in robots.items():
        _wait(robot.closed, f"{name}'s emulator to be free", [])
        robot.got.clear()
        outs[name] = tmp / f"{name}-{sig}-{int(close_stdout)}"
        procs[name] = _start(name, robot, outs[name])
    for name, robot in robots.items():
        _wait(lambda r=robot, o=outs[name]: _rows(o) > 3 and r.moving_commands() > 2,
              f"{name} to drive the robot", list(procs.values()))  # fmt: skip
    for name, proc in procs.items():
        if close_stdout:  # the reader goes away: the last output lines meet EPIPE
            assert proc.stdout is not None
            proc.stdout.close()
        marks[name] = robots[name].mark()
        proc.send_signal(sig)
    cells = []
    for name, proc in procs.items():
        try:
            if close_stdout:
                assert proc.stderr is not None
                err = proc.stderr.read()
                proc.wait(timeout=30)
            else:
                _out, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            _out, err = proc.communicate()
        _wait(robots[name].closed, f"{name}'s emulator to read CLOSE", [], timeout=10)
        after = robots[name].since(marks[name])
        cells.append(Cell(name, label, proc.returncode, 128 + sig, after, err,
                          _summary_code(outs[name])))  # fmt: skip
    return cells


def test_signal_matrix(robots: dict[str, Robot], tmp_path: Path) -> None:
    """Three lanes of (track, excite) pairs, each pair on its own two emulators, take the
    signals in turn: every cell is still one process per emulator, a third of the wall
    time (six processes at once: the waits are on conditions, --stale 2 s the only limit)."""
    runs: list[tuple[int, bool]] = [(sig, False) for sig in _signals()]
    runs.append((int(signal.SIGTERM), True))
    lanes = [robots, *({name: Robot() for name in robots} for _ in range(LANES - 1))]
    results: dict[int, list[Cell]] = {}
    errors: list[BaseException] = []

    def lane(k: int) -> None:
        try:
            for i in range(k, len(runs), len(lanes)):
                sig, close_stdout = runs[i]
                results[i] = _run_signal(lanes[k], sig, tmp_path, close_stdout=close_stdout)
        except BaseException as exc:  # re-raised on the test's thread
            errors.append(exc)

    threads = [threading.Thread(target=lane, args=(k,)) for k in range(len(lanes))]
    try:
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    finally:
        for extra in lanes[1:]:
            for r in extra.values():
                r.handle.close()
    if errors:
        raise errors[0]
    cells = [cell for i in sorted(results) for cell in results[i]]
    print("\nsignal matrix (signal x subcommand -> what the robot read after it, exit code):")
    for cell in cells:
        print("  " + cell.row())
    bad = [f"{c.signal} {c.command}: {'; '.join(c.problems())}" for c in cells if c.problems()]
    assert not bad, "\n".join(bad)


def test_sigpipe_is_ignored_and_the_run_goes_on(robots: dict[str, Robot], tmp_path: Path) -> None:
    """Python ignores SIGPIPE (EPIPE is handled where output is written): ``kill -PIPE``
    neither ends the run nor skips the stop a later SIGTERM makes."""
    robot = robots["track"]
    _wait(robot.closed, "the emulator to be free", [])
    robot.got.clear()
    out = tmp_path / "pipe"
    proc = _start("track", robot, out)
    _wait(lambda: _rows(out) > 3, "rows", [proc])
    proc.send_signal(signal.SIGPIPE)
    rows = _rows(out)
    _wait(lambda: _rows(out) > rows + 3, "more rows after SIGPIPE", [proc])
    proc.send_signal(signal.SIGTERM)
    _out, err = proc.communicate(timeout=30)
    assert proc.returncode == 143, err
    _wait(robot.closed, "the emulator to read CLOSE", [])
    assert robot.since(0)[-3:] == STOP_CLOSE


def test_an_inherited_ignored_signal_stays_ignored(
    robots: dict[str, Robot], tmp_path: Path
) -> None:
    """Started with SIGHUP ignored (``nohup``), the run goes on through a hang-up, as the
    user asked; SIGTERM still stops it, robot first."""
    robot = robots["track"]
    _wait(robot.closed, "the emulator to be free", [])
    robot.got.clear()
    out = tmp_path / "nohup"
    proc = _start("track", robot, out, prefix=("nohup",))  # nohup: SIGHUP ignored, then exec
    _wait(lambda: _rows(out) > 3, "rows", [proc])
    proc.send_signal(signal.SIGHUP)
    rows = _rows(out)
    _wait(lambda: _rows(out) > rows + 5, "more rows after SIGHUP", [proc])
    proc.send_signal(signal.SIGTERM)
    _out, err = proc.communicate(timeout=30)
    assert proc.returncode == 143, err
    _wait(robot.closed, "the emulator to read CLOSE", [])
    assert robot.since(0)[-3:] == STOP_CLOSE


def test_closing_the_terminal_stops_the_robot(robots: dict[str, Robot], tmp_path: Path) -> None:
    """The laptop's terminal closes (or SSH drops): the kernel sends SIGHUP to the session
    and every later write to the terminal fails with EIO. The robot is stopped and closed,
    summary.json written, exit 129, and nothing raised on the way out."""
    robot = robots["track"]
    _wait(robot.closed, "the emulator to be free", [])
    robot.got.clear()
    out = tmp_path / "hangup"
    master, slave = pty.openpty()
    # setsid --ctty: a new session whose controlling terminal is this pty (no fork: the
    # child is not a group leader, so the pid stays the one waited on)
    args = ["setsid", "--ctty", *_p3dx(), "track", "--port", robot.handle.url, "--stale", "2",
            "--out", str(out)]  # fmt: skip
    proc = subprocess.Popen(args, stdin=slave, stdout=slave, stderr=slave)
    os.close(slave)
    seen = bytearray()
    os.set_blocking(master, False)

    def drain() -> None:
        try:
            while chunk := os.read(master, 65536):
                seen.extend(chunk)
        except OSError:
            pass

    def driving() -> bool:
        drain()  # keep the terminal's buffer from filling
        return _rows(out) > 3 and robot.moving_commands() > 2

    _wait(driving, "the robot to be driven", [proc])
    mark = robot.mark()
    os.close(master)  # hang up
    code = proc.wait(timeout=30)
    _wait(robot.closed, "the emulator to read CLOSE", [], timeout=10)
    after = robot.since(mark)
    assert code == 129, seen[-500:]
    assert after[-3:] == STOP_CLOSE
    stop = after.index(STOP_CLOSE[0])
    assert not [c for c in after[stop:] if c[0] in MOTION and c[1]]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["exit_code"] == 129 and "SIGHUP" in summary["exit"]["detail"]
    assert b"Traceback" not in seen


def test_a_job_using_the_robot_session_gets_the_stop_on_every_signal() -> None:
    """The shared piece: any job that opens its robot with ``with RobotSession(...)`` (as
    ``p3dx teleop`` does) has a fatal signal raised inside the block, the robot stopped and
    closed on the way out, and ``signal_outcome`` gives it 128 + N and the one line."""
    from controller.loop import Terminated
    from tools.jobs.session import LinkSettings, RobotSession, signal_outcome

    got: list[bytes] = []
    with serve_pty(Emulator(), clock="real") as emu:
        emu.add_tap(lambda d, t, data: got.append(data) if d == "rx" else None)
        for sig in (signal.SIGHUP, signal.SIGUSR1, signal.SIGQUIT):
            got.clear()
            link = LinkSettings(port=emu.url, switch_baud=None)
            with pytest.raises(Terminated) as caught, RobotSession(link) as session:
                assert session.robot is not None and session.guard is not None
                session.robot.enable_motors()
                session.robot.set_velocity(0.2, 0.1)
                os.kill(os.getpid(), sig)
                time.sleep(30)  # the signal ends this at once
            assert caught.value.signum == sig
            assert signal_outcome(caught.value) == (128 + sig, f"terminated (signal {_name(sig)})")
            _wait(lambda: emu.emulator.state == "waiting", "the CLOSE", [], timeout=10)
            cmds = _commands(got)
            assert cmds[-3:] == STOP_CLOSE, cmds
            assert signal.getsignal(sig) is signal.SIG_DFL  # the guard is gone again
