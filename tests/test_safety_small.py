"""The small ones of issue 15 point 9, each over a real ``p3dx`` process: wire strings are
sanitized before printing, physically meaningless values are refused, over-long path names
and a UTF-8 BOM are handled, and a Ctrl-C while starting is one line, exit 130."""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from testkit import one_line as _one_line
from testkit import p3dx_argv as _p3dx
from testkit import run_p3dx as _run

from p3dx.emulator import Emulator, EmulatorHandle, serve_pty
from p3dx.protocol import Command, Deframer, decode_command

pytestmark = pytest.mark.e2e

HOSTILE = "\x1b]2;pwned\x07\x1b[2J\x9b31m\x1b[?1049h"


@pytest.fixture
def hostile_robot() -> Iterator[EmulatorHandle]:
    with serve_pty(Emulator(name=HOSTILE), clock="real") as emu:
        yield emu


def test_info_never_writes_the_robots_escape_sequences(hostile_robot: EmulatorHandle) -> None:
    proc = subprocess.run([*_p3dx(), "info", "--port", hostile_robot.url, "--sips", "1"],
                          capture_output=True, timeout=60)  # fmt: skip
    assert proc.returncode == 0, proc
    for raw in (b"\x1b", b"\x07", b"\xc2\x9b", b"\x9b"):
        assert raw not in proc.stdout and raw not in proc.stderr, (raw, proc.stdout)
    robot_line = next(ln for ln in proc.stdout.decode().splitlines() if ln.startswith("robot"))
    assert "\\x1b]2;pwned\\x07\\x1b[2J\\x9b31m" in robot_line, robot_line


@pytest.mark.parametrize(
    ("args", "flag"),
    [
        (["track", "--tanh-l", "1e-308"], "--tanh-l"),
        (["track", "--speed", "1e-308"], "--speed"),
        (["track", "--tv-max", "1e-308"], "--tv-max"),
        (["track", "--a", "1e-308"], "--a"),
        (["track", "--tanh-k", "1e-308"], "--tanh-k"),
        (["track", "--eta", "1e-308,0.3,20"], "--eta"),
        (["track", "--duration", "1e-308"], "--duration"),
        (["excite", "--v-max", "1e-308"], "--v-max"),
        (["excite", "--w-max", "1e-308"], "--w-max"),
    ],
)
def test_physically_meaningless_values_are_refused_up_front(args: list[str], flag: str) -> None:
    proc = _run(*args, "--lockstep" if "--speed" not in args else "--no-record")
    assert proc.returncode == 2, proc
    line = _one_line(proc)
    assert flag in line and "must be >=" in line, line


def test_tiny_values_from_a_config_file_are_refused_too(tmp_path: Path) -> None:
    cfg = tmp_path / "tiny.toml"
    cfg.write_text("tanh_l = 1e-308\n")
    proc = _run("track", "--lockstep", "--controller", "tanh", "--config", str(cfg))
    assert proc.returncode == 2, proc
    assert "tanh_l" in _one_line(proc)


def test_a_path_component_over_255_characters_is_one_line_exit_2(tmp_path: Path) -> None:
    long = tmp_path / ("x" * 300)
    for args in (
        ["track", "--lockstep", "--out", str(long / "run")],
        ["track", "--lockstep", "--out", str(long)],
        ["track", "--lockstep", "--trajectory", str(long) + ".csv"],
        ["track", "--lockstep", "--config", str(long) + ".toml"],
        ["excite", "--lockstep", "--out", str(long)],
        ["replay", str(long), "--against-emulator"],
        ["replay", str(long) + ".jsonl", "--controller"],
        ["identify", str(long)],
    ):
        proc = _run(*args)
        assert proc.returncode == 2, (args, proc)
        line = _one_line(proc)
        assert "File name too long" in line and "internal error" not in line, (args, line)


def test_a_toml_file_with_a_utf8_bom_is_read(tmp_path: Path) -> None:
    cfg = tmp_path / "windows.toml"
    cfg.write_bytes(b'\xef\xbb\xbf# saved by Notepad\ntrajectory = "line"\nduration = 1\n')
    out = tmp_path / "run"
    proc = _run("track", "--lockstep", "--config", str(cfg), "--out", str(out))
    assert proc.returncode == 0, proc
    assert (out / "summary.json").exists()
    assert "line/fuzzy: completed 1 s" in proc.stdout


def test_ctrl_c_while_starting_is_one_line_exit_130(tmp_path: Path) -> None:
    """SIGINT from the first moment on, every 10 ms until the process ends: whichever
    phase it lands in (interpreter start, imports, the parser, the run), the outcome is one
    line and exit 130 (or, before Python itself handles SIGINT, the plain signal death),
    never a KeyboardInterrupt traceback."""
    for attempt in range(3):
        args = [*_p3dx(), "track", "--lockstep", "--out", str(tmp_path / f"r{attempt}")]
        proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        while proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            time.sleep(0.01)
        _out, err = proc.communicate(timeout=30)
        assert proc.returncode in (130, -signal.SIGINT), (proc.returncode, err)
        assert "Traceback" not in err and len(err.strip().splitlines()) <= 1, err
        if proc.returncode == 130:
            assert "interrupted (Ctrl-C)" in err, err


def test_a_keyboard_interrupt_in_the_imports_is_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """The same, at a moment chosen exactly: the parser's imports raise KeyboardInterrupt."""
    import tools.cli as cli

    def interrupted(*_only: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "build_parser", interrupted)
    assert cli.main(["track", "--lockstep"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["p3dx: interrupted (Ctrl-C)"]


def test_ctrl_c_during_the_connect_stops_the_robot_it_reached(tmp_path: Path) -> None:
    """SIGINT as soon as the robot hears the first byte, repeated until the process ends:
    exit 130, one line, and if the session got as far as a motion command the robot's
    last commands are VEL 0, RVEL 0, CLOSE."""
    got: list[bytes] = []
    with serve_pty(Emulator(), clock="real") as emu:
        emu.add_tap(lambda d, t, data: got.append(data) if d == "rx" else None)
        proc = subprocess.Popen([*_p3dx(), "track", "--port", emu.url, "--out",
                                 str(tmp_path / "r")], stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)  # fmt: skip
        end = time.monotonic() + 60
        while not got and proc.poll() is None and time.monotonic() < end:
            time.sleep(0.005)
        while proc.poll() is None:  # a user pressing Ctrl-C until the program ends
            proc.send_signal(signal.SIGINT)
            time.sleep(0.05)
        _out, err = proc.communicate(timeout=30)
        # 130; or, for a Ctrl-C that lands after Python restored the default handlers as
        # the process ends (all handled and said by then), the plain signal death
        assert proc.returncode in (130, -signal.SIGINT), (proc.returncode, err)
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        assert "interrupted (Ctrl-C)" in err, err
        end = time.monotonic() + 10
        while emu.emulator.state != "waiting" and time.monotonic() < end:
            time.sleep(0.02)
        cmds = [(int(c.command), c.value)
                for c in map(decode_command, Deframer().feed(b"".join(got)))]  # fmt: skip
        moved = any(c in (Command.ENABLE, Command.VEL, Command.RVEL) for c, _ in cmds)
        if moved:
            assert cmds[-3:] == [(Command.VEL, 0), (Command.RVEL, 0), (Command.CLOSE, 1)], cmds
        assert os.path.isdir(tmp_path / "r")
