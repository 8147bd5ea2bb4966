"""Ctrl-C typed at a real terminal during ``p3dx track`` / ``p3dx excite``: the terminal
echoes ``^C`` after the live line; the line left on screen is the run's last state, with
no ``^C`` glued to its end, and the summary follows on lines of their own (exit 130)."""

from __future__ import annotations

import errno
import fcntl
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

#: ``python -m p3dx ARGV`` with the pty as its controlling terminal, so that a typed
#: Ctrl-C is the line discipline's: the echo of "^C", then SIGINT to the process.
_AS_TTY = (
    "import fcntl, runpy, sys, termios; fcntl.ioctl(0, termios.TIOCSCTTY, 0); "
    "sys.argv = ['p3dx', *sys.argv[1:]]; runpy.run_module('p3dx', run_name='__main__')"
)


class Terminal:
    """A small VT100: printable text that wraps at the last column (the wrap is pending
    until the next character, as in xterm), ``\r``, ``\n``, ``\b``, ESC [ K (erase to the
    end of the line) and ESC [ A (cursor up); the rows as finally shown."""

    def __init__(self, cols: int) -> None:
        self.cols = cols
        self.rows: list[list[str]] = [[" "] * cols]
        self.row = self.col = 0
        self.wrap_pending = False

    def feed(self, text: str) -> None:
        i = 0
        while i < len(text):
            ch = text[i]
            if text.startswith("\x1b[K", i):
                self.rows[self.row][self.col :] = [" "] * (self.cols - self.col)
                i += 3
                continue
            if text.startswith("\x1b[A", i):
                self.row = max(self.row - 1, 0)
                self.wrap_pending = False
                i += 3
                continue
            if ch == "\r":
                self.col, self.wrap_pending = 0, False
            elif ch == "\n":
                self._down()
                self.col, self.wrap_pending = 0, False  # the pty's ONLCR: \n is \r\n
            elif ch == "\b":
                self.col, self.wrap_pending = max(self.col - 1, 0), False
            elif ch >= " ":
                if self.wrap_pending:
                    self._down()
                    self.col, self.wrap_pending = 0, False
                self.rows[self.row][self.col] = ch
                if self.col == self.cols - 1:
                    self.wrap_pending = True
                else:
                    self.col += 1
            i += 1

    def _down(self) -> None:
        self.row += 1
        if self.row == len(self.rows):
            self.rows.append([" "] * self.cols)

    @property
    def lines(self) -> list[str]:
        return ["".join(r).rstrip() for r in self.rows]


def _ctrl_c_on_pty(
    argv: list[str], cwd: Path, after: str, robot: int | None = None
) -> tuple[int, Terminal, str]:
    """Run, type Ctrl-C once ``after`` was written (or, with ``robot``, the master of the
    pty the command connects to, once the command wrote its first byte there), read to
    the end."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    mode = termios.tcgetattr(slave)
    mode[3] |= termios.ECHO | termios.ECHOCTL | termios.ISIG  # a terminal's defaults
    termios.tcsetattr(slave, termios.TCSANOW, mode)
    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}
    env.update(PYTHONPATH=str(ROOT), TERM="xterm")
    proc = subprocess.Popen(
        [sys.executable, "-c", _AS_TTY, *argv], cwd=cwd, env=env, stdin=slave, stdout=slave,
        stderr=slave, close_fds=True, start_new_session=True,
    )  # fmt: skip
    os.close(slave)
    chunks: list[bytes] = []
    typed = False
    try:
        while True:
            watch = [master] if typed or robot is None else [master, robot]
            ready, _, _ = select.select(watch, [], [], 120)
            if not ready:
                pytest.fail(f"p3dx {' '.join(argv)}: no output for 120 s")
            if robot is not None and robot in ready and not typed:
                os.read(robot, 4096)  # the client's SYNC0: it is connecting now
                os.write(master, b"\x03")
                typed = True
                continue
            try:
                data = os.read(master, 65536)
            except OSError as exc:  # EIO: every writer closed the pty
                if exc.errno != errno.EIO:
                    raise
                break
            if not data:
                break
            chunks.append(data)
            if robot is None and not typed and after in b"".join(chunks).decode("utf-8", "replace"):
                os.write(master, b"\x03")
                typed = True
        code = proc.wait(timeout=60)
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    raw = b"".join(chunks).decode("utf-8", "replace")
    screen = Terminal(80)
    screen.feed(raw)
    return code, screen, raw


@pytest.mark.e2e
@pytest.mark.parametrize(
    ("argv", "ended"),
    [
        (["track", "--speed", "4", "--out", "r"], "eight/fuzzy: stopped"),
        (["excite", "--speed", "4", "--duration", "60", "--out", "r"], "excite: stopped"),
    ],
    ids=["track", "excite"],
)
def test_ctrl_c_leaves_the_last_state_clean(tmp_path: Path, argv: list[str], ended: str) -> None:
    code, screen, raw = _ctrl_c_on_pty(argv, tmp_path, after=" 13.0 V")  # the live line
    assert code == 130, raw
    assert "^C" in raw, raw  # the terminal did echo it
    lines = screen.lines
    at = next(i for i, ln in enumerate(lines) if ln.startswith(ended))
    assert lines[at - 1].startswith("t ") and " 13.0 V" in lines[at - 1], lines
    assert not any("^C" in ln for ln in lines), lines
    assert any(ln == "p3dx track: interrupted (Ctrl-C)" or ln.endswith("interrupted (Ctrl-C)")
               for ln in lines[at:]), lines  # fmt: skip
    assert all(len(ln) <= 79 for ln in lines), lines
    # the run folder is complete: the stop is in it
    assert (tmp_path / "r" / "summary.json").is_file()


@pytest.mark.e2e
def test_ctrl_c_in_experiments_is_exit_130_and_leaves_no_echo(tmp_path: Path) -> None:
    """Typed as the first run starts (before its first cycle, often): exit 130 with the
    interrupted line, no internal error, the progress line and its "^C" both gone."""
    code, screen, raw = _ctrl_c_on_pty(
        ["experiments", "--no-figures", "--out", "x"], tmp_path, after="[1/6]"
    )
    assert code == 130, raw
    lines = screen.lines
    assert "internal error" not in raw and "Traceback" not in raw, raw
    assert any(ln.startswith("p3dx experiments: interrupted (the robot was stopped)")
               for ln in lines), lines  # fmt: skip
    assert not any("^C" in ln or ln.startswith("[1/6]") for ln in lines), lines


@pytest.mark.e2e
@pytest.mark.parametrize(
    ("command", "says"),
    [("track", "p3dx track: interrupted (Ctrl-C) before the run started"),
     ("info", "p3dx info: interrupted (Ctrl-C)")],
)  # fmt: skip
def test_ctrl_c_while_connecting_says_so_from_column_0(
    tmp_path: Path, command: str, says: str
) -> None:
    """A robot that does not answer (the pty's other end stays silent): Ctrl-C during the
    handshake is one line at column 0, not glued to the echoed "^C"."""
    robot, far = pty.openpty()
    try:
        code, screen, raw = _ctrl_c_on_pty(
            [command, "--port", os.ttyname(far)], tmp_path, after="", robot=robot
        )
    finally:
        os.close(robot)
        os.close(far)
    assert code == 130, raw
    assert "^C" in raw, raw
    lines = [ln for ln in screen.lines if ln]
    assert says in lines, lines
    assert not any("^C" in ln for ln in lines), lines


@pytest.mark.parametrize("presses", [1, 3])
@pytest.mark.parametrize("length", [40, 77, 78, 79])
def test_cover_echo_on_an_80_column_terminal(presses: int, length: int) -> None:
    """What the terminal shows after a live line of ``length`` columns, the echo of
    ``presses`` Ctrl-C ("^C" each, wrapping at the last column), then cover_echo and the
    newline of close(): the line alone, nothing of the echo, on its own row."""
    import io

    from tools.term import StatusLine

    out = io.StringIO()
    line = StatusLine(out, enabled=True, width=79, min_interval_s=0.0)
    text = "t " + "x" * (length - 2)
    line.update(text)
    screen = Terminal(80)
    screen.feed(out.getvalue())
    screen.feed("^C" * presses)  # the terminal's echo, at the cursor
    out.seek(0)
    out.truncate()
    line.cover_echo()
    line.close()
    screen.feed(out.getvalue())
    shown = [ln for ln in screen.lines if ln]
    if presses == 1 or length + 2 * presses <= 80:
        assert shown == [text], shown
    else:  # echoes that wrapped more than once are beyond reach: the line is still whole
        assert text in shown, shown


@pytest.mark.parametrize("presses", [0, 1])
@pytest.mark.parametrize("length", [77, 78, 79])
def test_cover_echo_keeps_the_line_above(presses: int, length: int) -> None:
    """A SIGINT with no echo (``kill -INT``, ``stty -echoctl``) or one echo, after a live
    line out to the last column but one: the line above stays, the live line stays whole
    on its row (cover_echo must not guess that the echo wrapped, and move up over the line
    above when none came)."""
    import io

    from tools.term import StatusLine

    out = io.StringIO()
    line = StatusLine(out, enabled=True, width=79, min_interval_s=0.0)
    text = "t " + "x" * (length - 2)
    screen = Terminal(80)
    screen.feed("$ p3dx track\n")
    line.update(text)
    screen.feed(out.getvalue() + "^C" * presses)
    out.seek(0)
    out.truncate()
    line.cover_echo()
    line.close()
    screen.feed(out.getvalue() + "eight/fuzzy: stopped\n")
    assert [ln for ln in screen.lines if ln] == ["$ p3dx track", text, "eight/fuzzy: stopped"]


def test_cover_echo_writes_no_escape_to_a_dumb_terminal(monkeypatch: pytest.MonkeyPatch) -> None:
    import io

    from tools.term import StatusLine

    monkeypatch.setenv("TERM", "dumb")
    out = io.StringIO()
    line = StatusLine(out, enabled=True, width=79, min_interval_s=0.0)
    line.update("t " + "x" * 77)
    line.cover_echo()
    line.close()
    assert "\x1b" not in out.getvalue()
