"""What a person sees at an 80-column terminal (issue 16): ``track``, ``excite``,
``experiments`` and ``info`` run under a real pty of 80 x 30 (TIOCSWINSZ), everything they
write is read back, ``\\r`` rewrites are applied as a terminal would, and no line may be
wider than the terminal; the final screen holds the summary, the live line's last state
is drawn before it, and a warning is a line of its own."""

from __future__ import annotations

import errno
import fcntl
import itertools
import os
import pty
import select
import struct
import subprocess
import sys
import termios
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


class Screen:
    """A minimal terminal: printable text, ``\\r`` (column 0) and ``\\n`` (next line).

    ``widest`` is the furthest column any write reached (a line longer than the terminal
    would wrap there); ``lines`` the text of every line as finally shown.
    """

    def __init__(self) -> None:
        self.lines: list[str] = [""]
        self.col = 0
        self.widest = 0

    def feed(self, text: str) -> None:
        for ch in text:
            if ch == "\r":
                self.col = 0
            elif ch == "\n":
                self.lines.append("")
                self.col = 0
            elif ch == "\b":
                self.col = max(self.col - 1, 0)
            elif ch >= " ":
                line = self.lines[-1].ljust(self.col)
                self.lines[-1] = line[: self.col] + ch + line[self.col + 1 :]
                self.col += 1
                self.widest = max(self.widest, self.col)

    def tail(self, rows: int) -> list[str]:
        """The bottom ``rows`` lines (the screen at the end), trailing blanks removed."""
        lines = [ln.rstrip() for ln in self.lines]
        while lines and not lines[-1]:
            lines.pop()
        return lines[-rows:]


def run_on_pty(
    argv: list[str], cwd: Path, *, cols: int = 80, rows: int = 30, timeout_s: float = 600
) -> tuple[int, Screen, str]:
    """``python -m p3dx ARGV`` with stdin, stdout and stderr on one pty of ``cols`` x
    ``rows``; returns the exit code, the screen and the raw text written."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", rows, cols, 0, 0))
    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}
    env.update(PYTHONPATH=str(ROOT), TERM="xterm")
    proc = subprocess.Popen(
        [sys.executable, "-m", "p3dx", *argv], cwd=cwd, env=env, stdin=slave, stdout=slave,
        stderr=slave, close_fds=True, start_new_session=True,
    )  # fmt: skip
    os.close(slave)
    chunks: list[bytes] = []
    try:
        while True:
            ready, _, _ = select.select([master], [], [], timeout_s)
            if not ready:
                proc.kill()
                pytest.fail(f"p3dx {' '.join(argv)}: no output for {timeout_s} s")
            try:
                data = os.read(master, 65536)
            except OSError as exc:  # EIO: every writer closed the pty
                if exc.errno != errno.EIO:
                    raise
                break
            if not data:
                break
            chunks.append(data)
        code = proc.wait(timeout=timeout_s)
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    raw = b"".join(chunks).decode("utf-8", "replace")
    screen = Screen()
    screen.feed(raw)
    return code, screen, raw


def _fits(screen: Screen, cols: int, raw: str) -> None:
    assert screen.widest <= cols, (
        f"a line reached column {screen.widest} of {cols}:\n"
        + "\n".join(ln for ln in screen.lines if len(ln.rstrip()) > cols - 1)
        + f"\n(raw: {raw[-2000:]!r})"
    )


@pytest.mark.e2e
@pytest.mark.parametrize("cols", [80, 60])
def test_track_fits_and_ends_with_its_last_state_and_summary(tmp_path: Path, cols: int) -> None:
    argv = ["track", "--lockstep", "--trajectory", "line", "--duration", "6",
            "--faults", "battery=10.5@2"]  # fmt: skip
    code, screen, raw = run_on_pty(argv, tmp_path, cols=cols)
    assert code == 0, raw
    _fits(screen, cols, raw)
    end = screen.tail(30)
    summary = next(i for i, ln in enumerate(end) if ln.startswith("line/fuzzy: completed 6 s"))
    assert any(ln.startswith("files: runs/") for ln in end[summary:]), end
    # the live line's last state, drawn in full before the summary: the run's end time
    status = end[summary - 1]
    assert status.startswith("t   6.0/6 s") or status.startswith("t   5.9/6 s"), end
    assert "|E|" in status and " V" in status and "LOW BATTERY" in status, status
    # the warning came live, on a line of its own (not glued onto the status line)
    warn = [ln for ln in screen.lines if "warning: battery" in ln]
    assert len(warn) == 1 and warn[0].startswith("p3dx track: warning: battery 10.5 V"), (
        screen.lines
    )


@pytest.mark.e2e
def test_excite_fits_and_ends_with_its_summary(tmp_path: Path) -> None:
    code, screen, raw = run_on_pty(["excite", "--lockstep", "--duration", "10"], tmp_path)
    assert code == 0, raw
    _fits(screen, 80, raw)
    end = screen.tail(30)
    done = next(i for i, ln in enumerate(end) if ln.startswith("excite: completed"))
    assert end[done - 1].startswith(("t  10.0/10 s", "t   9.9/10 s")), end
    assert any(ln.startswith("next: p3dx identify runs/") for ln in end[done:]), end


@pytest.mark.e2e
@pytest.mark.slow
def test_experiments_table_fits_80_columns(tmp_path: Path) -> None:
    code, screen, raw = run_on_pty(
        ["experiments", "--no-figures", "--no-record", "--out", "x"], tmp_path
    )
    assert code == 0, raw
    _fits(screen, 80, raw)
    end = screen.tail(30)
    assert any(ln.startswith("fuzzy below tanh in both IAE and ITAE on 3 of 3") for ln in end)
    assert any(ln.startswith("IAE, m·s") for ln in end), end
    # the progress line was cleared: nothing of it is left on the screen
    assert not any(ln.startswith("run ") or " |E| " in ln for ln in screen.lines), end
    # the full table is in table.md (one row per experiment, wider than a terminal)
    md = (tmp_path / "x" / "table.md").read_text(encoding="utf-8")
    assert max(len(ln) for ln in md.splitlines()) > 80


@pytest.mark.e2e
def test_info_fits_80_columns(tmp_path: Path) -> None:
    code, screen, raw = run_on_pty(["info", "--sips", "3"], tmp_path)
    assert code == 0, raw
    _fits(screen, 80, raw)
    end = screen.tail(30)
    assert any(ln.startswith("closed     VEL 0, RVEL 0, CLOSE sent") for ln in end), end
    assert end[-1] == "READY", end
    assert any(ln.startswith("port       built-in emulator") for ln in end), end


#: Bad command lines of each kind, and what their one error line must still say.
BAD_INPUTS: list[tuple[list[str], str]] = [
    (["track", "--trajectroy", "line"], "unknown option --trajectroy (did you mean --trajectory?)"),
    (["track", "--tv-max", "abc"], "--tv-max: expected a number, got 'abc'"),
    (["track", "--baud", "12345"], "got 12345"),
    (["track", "--faults", "explode=1"], "--faults: unknown fault 'explode' (known: drop,"),
    (["track", "--trajectory", "/tmp/" + "a" * 90 + "/missing.csv"], "No such file"),
    (["track", "-rp", "/dev/serial/by-id/usb-Prolific_Technology_Inc._USB-Serial_Controller_"
      "D-if00-port0"], "-rp is ARIA's name; here: --port /dev/ser"),
    (["track", "--tv-max"], "p3dx track: error: --tv-max needs a value"),
    (["info", "--timeout"], "p3dx info: error: --timeout needs a value"),
    (["trak", "--lockstep"], "p3dx: error: unknown command 'trak' (did you mean track?)"),
    (["experiments", "--duration", "foo=3"], "unknown experiment 'foo'"),
]  # fmt: skip


@pytest.mark.e2e
@pytest.mark.parametrize(("argv", "says"), BAD_INPUTS, ids=[" ".join(a)[:30] for a, _ in
                                                            BAD_INPUTS])  # fmt: skip
def test_a_usage_error_is_one_line_within_80_columns(
    tmp_path: Path, argv: list[str], says: str
) -> None:
    """A bad option, a bad value, a missing value, a mistyped subcommand: one line on the
    80-column pty (no wrap), exit 2, no usage dump, and the line still says what was wrong."""
    code, screen, raw = run_on_pty(argv, tmp_path, timeout_s=120)
    assert code == 2, raw
    _fits(screen, 80, raw)
    lines = screen.tail(30)
    assert len(lines) == 1 and lines[0].startswith("p3dx") and ": error: " in lines[0], lines
    assert says in lines[0], lines
    assert "usage:" not in raw and "Traceback" not in raw


#: Config files the post-parse cases read (written into the test's directory).
CONFIGS: dict[str, str] = {
    "a1.toml": "a1 = 99\n",
    "tv.toml": "seed = 1\ntv_max = 'fast'\n",
    "k.toml": "tv_max = 0.3\n[track]\nspeeed = 2\n",
    "unknown.toml": "[track]\nbogus_key_that_is_rather_long = 1\n",
    "broken.toml": "seed = 1\ntv_max = [\n",
    "vpos.toml": "[track]\nv_pos = 0.9\n",
    "fast_trajectory_with_a_long_name.csv": "t,x,y\n0,0,0\n1,5,5\n",
    "mybot.toml": "# fitted\n[dynamics]\nname = 'mybot'\ntheta = [0.2, 0.2, 0, -1, 0, 1]\n",
    "syntax.toml": "[dynamics]\ntheta = [1, 2, 3\nname = 'x'\n",
    "odo.toml": "[odometry]\nwheel_scale = [0, 0]\ntrack_scale = 3\n",
    "slip.toml": "[odometry]\n\nslip = 1\n",
    "uses_mybot.toml": "seed = 1\ndynamics = 'mybot.toml'\n",
    "fitted_models_from_the_lab_of_a_rather_long_name/fit.toml": "[dynamics]\ntheta = [1]\n",
}

#: Usage errors found after parsing (the settings together, a config file, the emulator's
#: fault plan), and the words their one line must still hold: the option or key, the reason.
POST_PARSE: list[tuple[list[str], tuple[str, ...]]] = [
    (["track", "--lockstep", "--a1", "99"], ("--a1:", "a1 <= Vpos/eta1 = 12", "got a1=99")),
    (["track", "--lockstep", "--config", "a1.toml"], ("--a1:", "a1 <= Vpos/eta1")),
    (["track", "--lockstep", "--v-pos", "0.9"], ("--v-pos 0.9 > --rv-max 0.4", "0.65 m/s")),
    (["experiments", "--v-pos", "0.9"], ("--v-pos 0.9 > --rv-max 0.4", "0.65 m/s")),
    (["track", "--lockstep", "--config", "vpos.toml"], ("--v-pos 0.9 > --rv-max 0.4",)),
    (["track", "--lockstep", "--eta", "0.3,0.2,0.1"], ("--eta:", "eta1 < eta2", "0.3,0.2,0.1")),
    (["track", "--lockstep", "--tv-max", "0.01"], ("--tv-max 0.01:", "eight needs 0.3 m/s")),
    (["track", "--lockstep", "--trajectory", "fast_trajectory_with_a_long_name.csv"],
     ("--tv-max 0.3:", "needs 5 m/s per axis")),
    (["track", "--lockstep", "--config", "tv.toml"], ("tv.toml:2:", "tv_max:", "expected a num")),
    (["track", "--lockstep", "--config", "k.toml"],
     ("k.toml:3:", "unknown key [track] 'speeed' (did you mean speed?)")),
    (["track", "--lockstep", "--config", "unknown.toml"], ("unknown.toml:2:", "unknown key")),
    (["track", "--lockstep", "--config", "broken.toml"], ("broken.toml:2:", "not valid TOML")),
    (["emulate", "--faults", "explode=1"], ("--faults:", "unknown fault 'explode'")),
    (["emulate", "--faults", "drop=2"], ("--faults:", "drop: a probability in [0, 1], got 2")),
    (["emulate", "--faults", "estop=8-5"], ("--faults:", "end must follow start")),
    (["emulate", "--dynamics", "rubber"], ("--dynamics:", "unknown dynamics 'rubber'")),
    (["emulate", "--dynamics", "broken.toml"], ("--dynamics:", "not valid TOML")),
    (["emulate", "--name", "x" * 90], ("--name:", "1-40 characters")),
    (["teleop", "--lockstep"], ("--lockstep does not apply", "real time")),
    (["replay", "nothing.jsonl"], ("give one of --against-emulator --against-law",)),
    (["track", "--port", "/dev/null", "--lockstep"],
     ("--lockstep needs the built-in emulator (--emulator)",)),
    (["teleop", "--port", "/dev/null", "--faults", "drop=0.1", "--room", "6x4"],
     ("--faults, --room need the built-in emulator (--emulator)",)),
    (["identify", "--fill", "ideal", "nothing"], ("--fill ideal:", "has no parameters")),
    (["track", "--lockstep", "--controller", "tanh", "--rv-max", "0.3"],
     ("l = RVmax - TVmax = 0 m/s is not > 0",)),
    # the TOML files behind --dynamics and --odometry: FILE:LINE and what is wrong
    (["track", "--lockstep", "--dynamics", "mybot.toml"],
     ("mybot.toml:4:", "theta4 must be > 0, got -1")),
    (["emulate", "--dynamics", "syntax.toml"], ("syntax.toml:3:", "not valid TOML: unclosed")),
    (["experiments", "--odometry", "odo.toml"],
     ("odo.toml:3:", "track_scale must be > 0.5 and < 2")),
    (["emulate", "--odometry", "slip.toml"],
     ("slip.toml:3:", "unknown key 'slip' (did you mean slip_m?)")),
    (["track", "--lockstep", "--config", "uses_mybot.toml"],
     ("mybot.toml:4:", "theta4 must be > 0, got -1")),
    (["excite", "--lockstep", "--dynamics",
      "fitted_models_from_the_lab_of_a_rather_long_name/fit.toml"],
     (".../fit.toml:2:", "theta must be a list of 6 numbers")),
    # advice that names an option stays, as that option: the reason and what to do
    (["experiments", "--tv-max", "0.1"], ("--tv-max 0.1:", "0.2 m/s per axis (--force)")),
    (["experiments", "--v-pos", "0.9"], ("--v-pos 0.9 > --rv-max 0.4: 0.65 m/s (--force)",)),
    (["track", "--port", "/dev/null", "--faults", "drop=0.1"],
     ("--faults needs the built-in emulator (--emulator)",)),
    (["info", "--port", "/dev/null", "--dynamics", "laut"],
     ("--dynamics needs the built-in emulator (--emulator)",)),
    (["teleop", "--lockstep"], ("--lockstep does not apply: a person drives in real time",)),
]  # fmt: skip


@pytest.mark.e2e
@pytest.mark.parametrize(("argv", "says"), POST_PARSE, ids=[" ".join(a)[:40] for a, _ in
                                                             POST_PARSE])  # fmt: skip
def test_a_usage_error_after_parsing_is_one_line_within_80_columns(
    tmp_path: Path, argv: list[str], says: tuple[str, ...]
) -> None:
    """Settings that parse but do not go together, a bad config file (its line number),
    a bad fault plan: one line on the 80-column pty, exit 2, the option or key and the
    reason kept (what is cut is the least important part: a list's tail, the advice)."""
    for name, text in CONFIGS.items():
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_text(text)
    code, screen, raw = run_on_pty(argv, tmp_path, timeout_s=120)
    assert code == 2, raw
    _fits(screen, 80, raw)
    lines = screen.tail(30)
    assert len(lines) == 1 and lines[0].startswith("p3dx") and ": error: " in lines[0], lines
    for words in says:
        assert words in lines[0], lines
    assert "Traceback" not in raw
    assert not (tmp_path / "runs").exists()  # refused before anything started


@pytest.mark.e2e
def test_a_runs_long_outcome_is_wrapped_whole_at_80_columns(tmp_path: Path) -> None:
    """A run's outcome is never cut (its tail says what to do): on the terminal it wraps at a
    space, the rest indented, and no line crosses the edge."""
    argv = ["track", "--lockstep", "--duration", "5", "--faults", "stall=both@1-4"]
    code, screen, raw = run_on_pty(argv, tmp_path, timeout_s=120)
    assert code == 1, raw
    _fits(screen, 80, raw)
    lines = screen.tail(30)
    start = next(i for i, ln in enumerate(lines) if ln.startswith("p3dx track: stalled: "))
    assert all(ln.startswith("  ") for ln in lines[start + 1 :]) and len(lines) > start + 1
    said = " ".join(ln.strip() for ln in lines[start:])
    assert said.endswith("the robot is pushing against something; clear it and check the wheels")


@pytest.mark.e2e
@pytest.mark.slow
def test_experiments_failed_runs_say_each_reason_once(tmp_path: Path) -> None:
    """Six runs that lose their link: one error line naming the reason once (no pty path
    of the built-in emulator), not six warnings and a line cut inside the first reason."""
    argv = ["experiments", "--duration", "line=3", "--faults", "disconnect=2", "--no-figures",
            "--no-record", "--out", "x"]  # fmt: skip
    code, screen, raw = run_on_pty(argv, tmp_path, timeout_s=300)
    assert code == 1, raw
    _fits(screen, 80, raw)
    assert "warning" not in raw and "/dev/pts/" not in raw, raw
    assert screen.tail(1)[0].startswith("p3dx experiments: error: 6 of 6 runs failed: "), raw
    assert "no SIP within 0.5 s" in screen.tail(1)[0], raw


def test_error_line_fits_a_terminal_and_writes_all_to_a_file(
    capsys: pytest.CaptureFixture[str],
) -> None:
    """To a pipe or a file the whole message is kept (a log is read later, not on an
    80-column screen); the pty cases above check the terminal side."""
    from tools.term import error_line

    known = ", ".join(f"fault{i}" for i in range(20))
    long = f"--faults: bad fault spec item 'x=1': unknown fault 'x' (known: {known})"
    assert error_line("emulate", long) == 2
    assert capsys.readouterr().err == f"p3dx emulate: error: {long}\n"


def test_usage_line_keeps_the_option_and_the_reason() -> None:
    from tools.term import usage_line

    line = usage_line("p3dx track: error: ", "argument --faults: bad fault spec item "
                      "'explode=1': unknown fault 'explode' (known: drop, corrupt, garbage, "
                      "delay, delay_ms, split, estop, battery, seed, stall)")  # fmt: skip
    assert line == ("p3dx track: error: --faults: unknown fault 'explode' (known: drop, "
                    "corrupt, ...)")  # fmt: skip
    line = usage_line("p3dx track: error: ", "argument --dynamics: unknown dynamics 'rubber': "
                      "use one of laser, no-laser, laut, ideal or a .toml file")  # fmt: skip
    assert line == "p3dx track: error: --dynamics: unknown dynamics 'rubber'"
    assert usage_line("p3dx: error: ", "unrecognized arguments: --x") == (
        "p3dx: error: unknown option --x"
    )
    short = "argument --tv-max: expected a number, got 'abc'"
    assert usage_line("p3dx track: error: ", short) == (
        "p3dx track: error: --tv-max: expected a number, got 'abc'"
    )
    # a long path: cut in the middle, its start and its end kept
    path = "/home/user/" + "x" * 100 + "/eight.csv"
    line = usage_line("p3dx track: error: ", f"argument --trajectory: {path}: cannot read "
                      "trajectory file: No such file or directory")  # fmt: skip
    assert len(line) <= 80 and line.endswith(".csv: No such file or directory"), line
    assert "/home/" in line and "..." in line
    # control characters from the command line are escaped, never sent to the terminal
    assert "\x1b" not in usage_line("p3dx: error: ", "unrecognized arguments: --\x1b]2;x\x07")


def test_usage_line_keeps_a_config_files_name_line_and_reason() -> None:
    """The directory goes first, then what named the file, then a closing remark: the file's
    name, its line and the reason stay whole (an editor jumps to ``FILE:LINE``)."""
    from tools.term import usage_line

    prefix = "p3dx experiments: error: "
    line = usage_line(prefix, "argument --odometry: /home/user/lab/robots/o.toml:3: "
                      "unknown key 'slip' (did you mean slip_m?)")  # fmt: skip
    assert line == prefix + ".../o.toml:3: unknown key 'slip' (did you mean slip_m?)"
    line = usage_line(prefix, "argument --dynamics: mybot.toml:4: theta4 must be > 0, got -1")
    assert line == prefix + "--dynamics: mybot.toml:4: theta4 must be > 0, got -1"  # it fits
    line = usage_line(prefix, "cfg.toml:2: dynamics: /srv/fits/mybot.toml:4: theta must be "
                      "a list of 6 numbers")  # fmt: skip
    assert line == prefix + ".../mybot.toml:4: theta must be a list of 6 numbers", line
    line = usage_line(prefix, "argument --port: socket://robot.lab.example.org:8101: Name or "
                      "service not known")  # fmt: skip
    assert line.startswith(prefix + "--port: socket:") and len(line) <= 80, line
    # a long hint shrinks to its answer rather than going
    track = "p3dx track: error: "
    line = usage_line(track, "argument --odometry: /home/user/lab/robots/odo-lab.toml:2: "
                      "unknown key 'wheel_scal' (did you mean wheel_scale?)")  # fmt: skip
    assert line == track + ".../odo-lab.toml:2: unknown key 'wheel_scal' (wheel_scale?)", line
    # a TOML file's error with no line keeps the file's name too
    line = usage_line(prefix, "argument --dynamics: /tmp/pytest-of-someone/pytest-12/x/"
                      "mybot.toml: no [dynamics] table (a dynamics file needs one)")  # fmt: skip
    assert line == prefix + ".../mybot.toml: no [dynamics] table"  # the remark went


def test_usage_line_keeps_advice_that_names_an_option() -> None:
    """The reason whole, and the option the advice names: ``(--force)``, ``(--emulator)``;
    without room for both, the reason wins (its words are never cut for the advice)."""
    from tools.term import usage_line

    prefix = "p3dx experiments: error: "
    line = usage_line(prefix, "--tv-max 0.1: line needs 0.2 m/s per axis (or pass --force)")
    assert line == prefix + "--tv-max 0.1: line needs 0.2 m/s per axis (--force)"
    line = usage_line(prefix, "--v-pos 0.9 > --rv-max 0.4: 0.65 m/s at |vD| = 0.15 (--force)")
    assert line == prefix + "--v-pos 0.9 > --rv-max 0.4: 0.65 m/s (--force)"
    line = usage_line("p3dx track: error: ", "--faults needs the built-in emulator "
                      "(add --emulator to rehearse; the robot is /dev/ttyUSB0, from --port, "
                      "P3DX_PORT or a config file)")  # fmt: skip
    assert line == "p3dx track: error: --faults needs the built-in emulator (--emulator)"
    both = "--faults, --room, --pose need the built-in emulator"
    line = usage_line("p3dx teleop: error: ", f"{both} (add --emulator to rehearse; the robot "
                      "is /dev/ttyUSB0)")  # fmt: skip
    assert line == f"p3dx teleop: error: {both}"
    # a remark that names no option is not advice: it goes as before
    line = usage_line(prefix, "config x.toml: a directory of settings files (give a .toml file)")
    assert line == prefix + "config x.toml: a directory of settings files"


def _refused_port() -> int:
    """A TCP port on 127.0.0.1 where nothing listens (bound, then closed): connect is refused."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


LONG_DEV = "/dev/serial/by-id/usb-Prolific_Technology_Inc._USB-Serial_Controller_D-if00-port0"


@pytest.mark.e2e
@pytest.mark.parametrize("command", ["track", "info"])
@pytest.mark.parametrize("kind", ["refused", "long-path", "missing"])
def test_a_failed_connect_keeps_its_reason_at_80_columns(
    tmp_path: Path, command: str, kind: str
) -> None:
    """What failed and why, on one line of the 80-column pty: the advice and the middle of a
    long path give way, the reason ("connection refused", "no such device") never; ``info``
    says it once, in its verdict."""
    port, why = {
        "refused": (f"127.0.0.1:{_refused_port()}", "connection refused"),
        "long-path": (LONG_DEV, "no such device"),
        "missing": ("/dev/ttyUSB-p3dx-none", "no such device"),
    }[kind]
    code, screen, raw = run_on_pty([command, "--port", port], tmp_path, timeout_s=120)
    assert code == 1, raw
    _fits(screen, 80, raw)
    lines = screen.tail(30)
    assert len(lines) == 1, lines
    line = lines[0]
    lead = "NOT READY: no link: cannot open " if command == "info" else "p3dx track: cannot open "
    assert line.startswith(lead) and f": {why}" in line, line
    if kind == "long-path":
        assert "/dev/serial/" in line and line.split(":")[-2].endswith("port0"), line
        assert "..." in line
    else:
        assert port.split(":")[-1] in line, line  # short enough: the URL is whole
    assert raw.count(why) == 1, raw  # info: the verdict only, not again on stderr


def test_cli_message_cuts_the_advice_then_the_url_never_the_reason() -> None:
    from tools.term import cli_message

    refused = ("cannot open socket://localhost:1: Connection refused (connection refused; is "
               "the emulator or robot server running?)")  # fmt: skip
    assert cli_message(refused, cut=True) == (
        "cannot open socket://localhost:1: connection refused (-v: more)"
    )
    assert cli_message(refused) == refused  # not cut: a run's outcome, or -v
    missing = (f"cannot open {LONG_DEV}: No such file or directory (no such device; check the "
               "cable and the port name (ls /dev/ttyUSB* /dev/ttyACM*))")  # fmt: skip
    line = cli_message(missing, cut=True)
    assert len(line) <= 79 - 14 and line.endswith("-if00-port0: no such device"), line
    assert line.startswith("cannot open /dev/serial/") and "..." in line, line
    short = ("cannot open /dev/ttyUSB0: No such file or directory (no such device; check the "
             "cable and the port name (ls /dev/ttyUSB* /dev/ttyACM*))")  # fmt: skip
    assert cli_message(short, cut=True) == "cannot open /dev/ttyUSB0: no such device (-v: more)"
    plain = "cannot open socket://robot.lab.example.org:8101: Name or service not known"
    assert cli_message(plain, cut=True, lead=0) == plain  # it fits: no cut, no -v note
    line = cli_message(plain, cut=True)  # it does not: the host's middle goes
    assert line.startswith("cannot open socket://") and "...", line
    assert line.endswith("org:8101: Name or service not known") and len(line) <= 65, line


@pytest.mark.parametrize("width", range(20, 81, 3))
def test_wrapped_lines_keep_each_number_with_its_unit(width: int) -> None:
    """A wrapped outcome never ends a line in a bare number whose unit starts the next
    ("0.50 / s ago"): the pair moves as one word; the text is otherwise unchanged."""
    from tools.term import wrap

    text = (
        "p3dx track: link lost: no SIP within 0.5 s (last one 0.50 s ago); VEL 0 sent at "
        "12.3 s, battery 13.0 V, peak 0.318 m/s, 12 % of cycles late, 38400 baud"
    )
    lines = wrap(text, width)
    assert all(len(line) <= width for line in lines if " " in line.strip())
    assert " ".join(line.strip() for line in lines) == text
    units = ("s", "V", "m/s", "%", "baud")
    for a, b in itertools.pairwise(lines):
        first = b.split()[0]
        assert not (a.split()[-1].replace(".", "").isdigit() and first.rstrip(",;)") in units)
