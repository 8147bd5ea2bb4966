"""The reports of ``identify``, ``replay`` and ``export`` at an 80-column terminal: a long
line wraps at a space (the rest indented), never mid-word at the terminal's edge
("autocorrelati" / "on"); piped, each line is written whole, as before."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from test_terminal_width import Screen, _fits, run_on_pty
from testkit import run_p3dx


def _words_whole(screen: Screen, piped: str) -> None:
    """Every line of the piped report is on the screen, its words unbroken."""
    shown = " ".join(" ".join(ln.split()) for ln in screen.lines if ln.strip())
    for line in piped.splitlines():
        assert " ".join(line.split()) in shown, (line, screen.lines)


@pytest.fixture(scope="module")
def excite_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("wrap") / "excite"
    done = run_p3dx("excite", "--lockstep", "--duration", "30", "--out", str(d))
    assert done.returncode == 0, done.stderr
    return d


@pytest.mark.e2e
@pytest.mark.parametrize(
    "argv",
    [
        ["identify", "{run}"],
        ["replay", "{run}/capture.jsonl", "--against-emulator", "--out", "{tmp}"],
    ],
    ids=["identify", "replay-emulator"],
)
def test_long_report_lines_wrap_at_spaces(
    excite_run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, argv: list[str]
) -> None:
    monkeypatch.chdir(tmp_path)  # paths as a user gives them: relative, shorter than a line
    run = os.path.relpath(excite_run, tmp_path)
    args = [a.format(run=run, tmp=".") for a in argv]
    piped = run_p3dx(*args)
    assert piped.returncode == 0, piped.stderr
    assert max(len(ln) for ln in piped.stdout.splitlines()) > 80  # there is something to wrap
    code, screen, raw = run_on_pty(args, tmp_path)
    assert code == 0, raw
    _fits(screen, 80, raw)
    _words_whole(screen, piped.stdout)
    # a continued line is indented two spaces: it reads as the same line, not a new one
    assert any(ln.startswith("  ") and ln.strip() for ln in screen.lines), screen.lines


@pytest.mark.e2e
def test_law_replay_report_wraps_at_spaces(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    run = "runs/a-run-folder-with-a-long-descriptive-name"
    done = run_p3dx("track", "--lockstep", "--trajectory", "line", "--duration", "2",
                    "--out", run)  # fmt: skip
    assert done.returncode == 0, done.stderr
    args = ["replay", run, "--against-law"]
    piped = run_p3dx(*args)
    assert piped.returncode == 0 and "identical" in piped.stdout, piped.stderr
    code, screen, raw = run_on_pty(args, tmp_path)
    assert code == 0, raw
    _fits(screen, 80, raw)
    _words_whole(screen, piped.stdout)


def test_piped_report_lines_stay_whole(excite_run: Path) -> None:
    done = run_p3dx("identify", str(excite_run))
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert any(ln.startswith("u equation:") and len(ln) > 100 for ln in lines), lines
    assert not any(ln.startswith("  ") and "autocorrelation" in ln for ln in lines), lines


@pytest.mark.e2e
def test_emulate_event_lines_wrap_at_spaces(tmp_path: Path) -> None:
    """``p3dx emulate --tcp`` on an 80-column terminal refusing a second client: its event
    line (88 columns) wraps at a space, "(one client at a time)" whole."""
    import errno
    import fcntl
    import pty
    import select
    import signal
    import socket
    import struct
    import subprocess
    import sys
    import termios

    from test_emulator_tcp import _open_session
    from test_terminal_width import ROOT

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    env = {k: v for k, v in os.environ.items() if k not in ("COLUMNS", "LINES")}
    env.update(PYTHONPATH=str(ROOT), TERM="xterm")
    proc = subprocess.Popen(
        [sys.executable, "-m", "p3dx", "emulate", "--tcp", "127.0.0.1:0"], cwd=tmp_path,
        env=env, stdin=slave, stdout=slave, stderr=slave, close_fds=True,
    )  # fmt: skip
    os.close(slave)
    raw = b""

    def read_until(needle: bytes) -> None:
        nonlocal raw
        while needle not in raw:
            assert select.select([master], [], [], 30)[0], raw
            try:
                data = os.read(master, 65536)
            except OSError as exc:
                if exc.errno != errno.EIO:
                    raise
                return
            if not data:
                return
            raw += data

    try:
        read_until(b"Ctrl-C to stop")
        port = int(raw.split(b"socket://127.0.0.1:", 1)[1].split(b"\r", 1)[0])
        with socket.create_connection(("127.0.0.1", port), timeout=10) as first:
            _open_session(first)
            with socket.create_connection(("127.0.0.1", port), timeout=10) as second:
                second.recv(256)
            read_until(b"client at a time)")
        proc.send_signal(signal.SIGINT)
        read_until(b"\x00never")  # to the end
        assert proc.wait(timeout=30) == 0
    finally:
        os.close(master)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    screen = Screen()
    screen.feed(raw.decode("utf-8", "replace"))
    text = raw.decode("utf-8", "replace")
    _fits(screen, 80, text)
    lines = [ln.rstrip() for ln in screen.lines]
    at = next(i for i, ln in enumerate(lines) if "refused a second client" in ln)
    assert lines[at + 1].startswith("  ") and "(one client at a time)" in lines[at + 1], lines


@pytest.mark.e2e
@pytest.mark.parametrize(
    "argv",
    [
        ["track", "--trajectroy", "line"],
        ["track", "--baud", "12345"],
        ["track", "--lockstep", "--a1", "99"],
    ],
    ids=["unknown-option", "bad-value", "after-parsing"],
)
def test_a_usage_error_wraps_at_spaces_on_a_narrow_terminal(
    tmp_path: Path, argv: list[str]
) -> None:
    """At 40 columns the (80-column) usage error is wrapped at spaces, words whole; at 80
    it stays one line (test_terminal_width)."""
    piped = run_p3dx(*argv)
    assert piped.returncode == 2
    code, screen, raw = run_on_pty(argv, tmp_path, cols=40)
    assert code == 2, raw
    _fits(screen, 40, raw)
    wrapped = " ".join(ln.strip() for ln in screen.lines if ln.strip())
    line = usage_line_at_80(piped.stderr.strip())
    assert wrapped == line, (wrapped, line)


def usage_line_at_80(text: str) -> str:
    """The one line an 80-column terminal shows for ``text``."""
    from tools.term import usage_line

    prefix, _, message = text.partition(": error: ")
    return usage_line(prefix + ": error: ", message)
