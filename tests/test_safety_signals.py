"""Signals never cut a shutdown short (reviewer defects 1, 2, 3, 6).

The first Ctrl-C / SIGTERM stops the robot; every later one is recorded but deferred until
VEL 0, RVEL 0, CLOSE reached the robot and summary.json is written; the exit code is then
130 / 143 for the first signal. Real signals, real handlers: in-process (pytest runs in the
main thread) where the moment must be exact, subprocesses where the process must survive.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from testkit import p3dx_argv as _p3dx
from testkit import tx_commands as _tx

import p3dx
from controller.loop import SignalGuard, Terminated
from controller.runfolder import read_log
from p3dx.emulator import Emulator, EmulatorHandle, serve_pty
from p3dx.protocol import Command, Deframer, decode_command
from p3dx.robot import Robot
from tools.cli import main
from tools.jobs import LinkSettings, TrackSettings, run_track

pytestmark = pytest.mark.e2e

STOP_CLOSE = [(Command.VEL, 0), (Command.RVEL, 0), (Command.CLOSE, 1)]


def _received(chunks: list[bytes]) -> list[tuple[int, int | None]]:
    """The commands the emulator read off the link, in order."""
    d = Deframer()
    out = []
    for p in d.feed(b"".join(chunks)):
        c = decode_command(p)
        out.append((int(c.command), c.value))
    return out


@pytest.fixture
def real_emu() -> Iterator[tuple[EmulatorHandle, list[bytes]]]:
    """A real-time emulator on a pty, with the bytes it reads from the client."""
    got: list[bytes] = []
    with serve_pty(Emulator(), clock="real") as emu:
        emu.add_tap(lambda d, t, data: got.append(data) if d == "rx" else None)
        yield emu, got


def _wait_until(cond: Any, what: str, proc: subprocess.Popen[str] | None = None,
                timeout: float = 20.0) -> None:  # fmt: skip
    end = time.monotonic() + timeout
    while not cond():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"exited early: {proc.communicate()}")
        if time.monotonic() > end:
            if proc is not None:
                proc.kill()
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


# --- the guard itself -------------------------------------------------------------------
def test_signal_guard_raises_the_first_signal_and_defers_the_rest() -> None:
    before = (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM))
    with SignalGuard() as guard:
        assert guard.installed and SignalGuard.current() is guard
        with pytest.raises(Terminated):
            os.kill(os.getpid(), signal.SIGTERM)
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGINT):
            os.kill(os.getpid(), sig)  # recorded, not raised
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    assert guard.received == [signal.SIGTERM, signal.SIGINT, signal.SIGTERM, signal.SIGINT]
    assert guard.deferred == (signal.SIGINT, signal.SIGTERM, signal.SIGINT)
    assert guard.exit_code == 143 and guard.describe_first() == "terminated (signal SIGTERM)"


def test_signal_guard_hold_defers_even_the_first_signal() -> None:
    with SignalGuard() as guard:
        guard.hold()
        os.kill(os.getpid(), signal.SIGINT)
    assert guard.raised is None and guard.deferred == (signal.SIGINT,)
    assert guard.exit_code == 130


def test_signal_guard_leaves_an_ignored_signal_ignored() -> None:
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with SignalGuard() as guard:
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGINT)
        assert guard.received == []
    finally:
        signal.signal(signal.SIGINT, old)


# --- defect 1: six SIGTERMs 50 ms apart mid-run, robot on --port ------------------------------
def test_repeated_sigterm_mid_run_still_closes_and_writes_the_summary(
    tmp_path: Path, real_emu: tuple[EmulatorHandle, list[bytes]]
) -> None:
    emu, got = real_emu
    d = tmp_path / "r"
    # (--stale 2: a loaded test machine must not turn this into a link loss)
    proc = subprocess.Popen([*_p3dx(), "track", "--port", emu.url, "--stale", "2", "--out", str(d)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    log_csv = d / "log.csv"
    _wait_until(lambda: log_csv.exists() and log_csv.read_text().count("\n") > 12, "rows", proc)
    for _ in range(6):
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        time.sleep(0.05)
    out, err = proc.communicate(timeout=15)
    assert proc.returncode == 143, (out, err)
    assert "Traceback" not in err and err.strip().splitlines() == [
        "p3dx track: terminated (signal SIGTERM)"
    ], err
    s = json.loads((d / "summary.json").read_text())
    assert s["exit_code"] == 143 and s["exit"]["kind"] == "TERMINATED"
    assert s["cycles_logged"] == read_log(d).rows
    assert _tx(d / "capture.jsonl")[-3:] == STOP_CLOSE
    # the robot itself got the stop and the CLOSE
    _wait_until(lambda: emu.emulator.state == "waiting", "the emulator to see CLOSE")
    assert _received(got)[-3:] == STOP_CLOSE


# --- defect 2: Ctrl-C during close ------------------------------------------------------------
def test_ctrl_c_during_close_of_a_completed_run_is_reported_after_close(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    real_close = Robot.close

    def close_with_ctrl_c(self: Robot) -> None:
        os.kill(os.getpid(), signal.SIGINT)  # the user presses Ctrl-C as the run ends
        real_close(self)

    monkeypatch.setattr(Robot, "close", close_with_ctrl_c)
    d = tmp_path / "r"
    argv = ["track", "--lockstep", "--trajectory", "line", "--duration", "2", "--out", str(d)]
    assert main(argv) == 130
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["p3dx track: completed 2 s, then interrupted (Ctrl-C) while stopping"], err
    s = json.loads((d / "summary.json").read_text())
    assert s["exit_code"] == 130 and s["exit"]["kind"] == "INTERRUPTED"
    assert s["exit"]["code"] == 130 and s["cycles_logged"] == 20
    assert _tx(d / "capture.jsonl")[-3:] == STOP_CLOSE


def test_interrupted_client_close_is_resent_and_recorded(tmp_path: Path) -> None:
    cap = tmp_path / "c.jsonl"
    with serve_pty(Emulator(), clock="lockstep") as emu:
        robot = p3dx.connect(emu.url, capture=cap, switch_baud=None, clock=emu.sim_time)
        fired: list[bool] = []

        def ctrl_c_at_first_stop(direction: str, t: float, raw: bytes, pkt: object) -> None:
            if direction == "tx" and robot.client.closed and not fired:
                fired.append(True)
                raise KeyboardInterrupt  # a Ctrl-C inside close(), before the write

        robot.add_tap(ctrl_c_at_first_stop)
        with pytest.raises(KeyboardInterrupt):
            robot.close()
        assert not robot.client.close_done
        robot.close()  # the retry: still recorded, the capture was left open for it
        assert robot.client.close_done
        _wait_until(lambda: emu.emulator.state == "waiting", "the emulator to see CLOSE")
    tx = _tx(cap)
    assert tx[-3:] == STOP_CLOSE
    assert tx[-6:-3] == [(Command.VEL, 0), (Command.RVEL, 0), (Command.SONAR, 0)]


# --- defect 3: two Ctrl-C a few ms apart ------------------------------------------------------
def test_second_ctrl_c_during_the_loops_stop_keeps_the_run_summary(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real_stop = Robot.stop

    def stop_with_ctrl_c(self: Robot) -> None:
        os.kill(os.getpid(), signal.SIGINT)  # the second Ctrl-C, while the loop stops
        real_stop(self)

    monkeypatch.setattr(Robot, "stop", stop_with_ctrl_c)
    d = tmp_path / "r"

    rows: list[object] = []

    def first_ctrl_c(row: object) -> None:
        rows.append(row)
        if len(rows) == 10:
            os.kill(os.getpid(), signal.SIGINT)

    settings = TrackSettings(link=LinkSettings(lockstep=True), trajectory="line",
                             duration_s=5.0, out=d)  # fmt: skip
    result = run_track(settings, on_cycle=first_ctrl_c)
    assert result.exit_code == 130
    s = result.summary
    assert s is not None and s["exit"]["kind"] == "INTERRUPTED"
    assert "before the run started" not in s["exit"]["detail"]
    assert s["cycles"] == s["cycles_logged"] == read_log(d).rows == 10
    assert s["signals_deferred"] == ["SIGINT"]
    assert _tx(d / "capture.jsonl")[-3:] == STOP_CLOSE


def test_two_quick_ctrl_c_to_a_subprocess_leave_consistent_files(tmp_path: Path) -> None:
    d = tmp_path / "r"
    # --stale 10 (and with it a 10.5 s link timeout, which the motor-enable wait follows):
    # at load 6 this process (its real-time emulator and its client) was once starved 4 s,
    # and the link was declared lost; the signals are what this test is about.
    proc = subprocess.Popen([*_p3dx(), "track", "--stale", "10", "--out", str(d)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    log_csv = d / "log.csv"
    _wait_until(lambda: log_csv.exists() and log_csv.read_text().count("\n") > 8, "rows", proc)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.003)
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=15)
    assert proc.returncode == 130, (out, err)
    assert "Traceback" not in err
    s = json.loads((d / "summary.json").read_text())
    assert s["exit"]["kind"] == "INTERRUPTED" and s["cycles_logged"] == read_log(d).rows > 0
    assert s["cycles"] == s["cycles_logged"]
    assert _tx(d / "capture.jsonl")[-3:] == STOP_CLOSE


# --- defect 6: p3dx info on SIGTERM -----------------------------------------------------------
def test_info_on_sigterm_stops_and_closes_the_robot(
    real_emu: tuple[EmulatorHandle, list[bytes]],
) -> None:
    emu, got = real_emu
    proc = subprocess.Popen([*_p3dx(), "info", "--port", emu.url, "--sips", "1000"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    # info answers each SIP it prints with a PULSE: wait for a few of them
    _wait_until(lambda: _received(got).count((Command.PULSE, None)) > 5, "SIPs printed", proc)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=15)
    assert proc.returncode == 143, (out, err)
    assert err.strip().splitlines() == ["p3dx info: terminated (SIGTERM)"], err
    _wait_until(lambda: emu.emulator.state == "waiting", "the emulator to see CLOSE")
    cmds = _received(got)
    assert cmds[-3:] == STOP_CLOSE
    first_stop = cmds.index((Command.VEL, 0), len(cmds) - 6)
    assert cmds[first_stop + 1] == (Command.RVEL, 0)  # the stop came first
