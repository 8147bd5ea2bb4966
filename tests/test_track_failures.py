"""Every way out of ``p3dx track`` stops the robot and keeps the log: emulator faults (link
cut, e-stop, lost SIPs) in lockstep through ``main``, and SIGINT / SIGTERM / SIGKILL sent to a
real-time ``p3dx track`` subprocess.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from testkit import tx_commands as _tx_commands

from controller.runfolder import read_log
from p3dx.protocol import Command
from tools.cli import main

pytestmark = pytest.mark.e2e


def _assert_stops_then_closes(capture: Path) -> None:
    """The last motion commands are VEL 0, RVEL 0; nothing moves after; CLOSE is last.

    The client also switches the sonar off (SONAR 0) between RVEL 0 and CLOSE when the
    robot reports it on, as p2os2 does, so the next client finds a quiet robot.
    """
    tx = _tx_commands(capture)
    assert tx[-1][0] == Command.CLOSE
    tail = [(c, v) for c, v in tx if c in (Command.VEL, Command.RVEL)][-2:]
    assert tail == [(Command.VEL, 0), (Command.RVEL, 0)]
    last_vel = max(k for k, (c, _) in enumerate(tx) if c == Command.VEL)
    assert tx[last_vel:] in (
        [(Command.VEL, 0), (Command.RVEL, 0), (Command.CLOSE, 1)],
        [(Command.VEL, 0), (Command.RVEL, 0), (Command.SONAR, 0), (Command.CLOSE, 1)],
    ), tx[last_vel:]


def _summary(d: Path) -> dict[str, object]:
    return json.loads((d / "summary.json").read_text())


# --- emulator faults, lockstep --------------------------------------------------------------
def test_link_cut_exits_1_link_lost_after_stopping(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "r"
    code = main(["track", "--lockstep", "--faults", "disconnect=3", "--out", str(d)])
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("p3dx track: link lost"), err
    _assert_stops_then_closes(d / "capture.jsonl")
    s = _summary(d)
    assert s["exit"]["reason"] == "link lost" and s["exit_code"] == 1  # type: ignore[index]
    log = read_log(d)
    assert 2.0 < log["t_s"][-1] < 3.0 and s["cycles_logged"] == log.rows


def test_estop_mid_run_exits_1_naming_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "r"
    assert main(["track", "--lockstep", "--faults", "estop=2", "--out", str(d)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("p3dx track: e-stop pressed"), err
    _assert_stops_then_closes(d / "capture.jsonl")
    s = _summary(d)
    assert s["exit"]["kind"] == "ESTOP"  # type: ignore[index]
    assert any("e-stop" in f for f in s["faults_seen"])  # type: ignore[union-attr]


def test_ten_percent_sip_drops_complete_and_are_counted(tmp_path: Path) -> None:
    d = tmp_path / "r"
    assert main(["track", "--lockstep", "--faults", "drop=0.1", "--trajectory", "line",
                 "--out", str(d)]) == 0  # fmt: skip
    s = _summary(d)
    lost = s["sips_lost_in_loop"]
    assert isinstance(lost, int) and 15 <= lost <= 50  # about 10 % of 300 cycles
    assert s["cycles_logged"] + lost == 300  # type: ignore[operator]
    assert any("SIPs lost" in f for f in s["faults_seen"])  # type: ignore[union-attr]
    assert s["emulator"]["counters"]["sips_dropped"] >= lost  # type: ignore[index]
    assert s["settings"]["link"]["emulator"]["faults"] == "drop=0.1"  # type: ignore[index]


def test_robot_left_in_estop_refuses_to_start(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "r"
    assert main(["track", "--lockstep", "--faults", "estop=0", "--out", str(d)]) == 1
    assert "e-stop" in capsys.readouterr().err.strip().splitlines()[-1]
    s = _summary(d)
    assert s["cycles_logged"] == 0 and s["exit_code"] == 1
    assert _tx_commands(d / "capture.jsonl")[-1][0] == Command.CLOSE


def test_missing_port_is_one_line_exit_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "r"
    assert main(["track", "--port", str(tmp_path / "ttyUSB9"), "--out", str(d)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot open" in err and "Traceback" not in err
    s = _summary(d)
    assert s["exit"]["kind"] == "ERROR" and s["cycles_logged"] == 0  # type: ignore[index]


# --- signals to a real-time subprocess ----------------------------------------------------
def _p3dx() -> list[str]:
    script = Path(sys.executable).with_name("p3dx")
    return [str(script)] if script.exists() else [sys.executable, "-m", "tools"]


def _wait_rows(log: Path, rows: int, proc: subprocess.Popen[str], timeout: float = 20.0) -> int:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert proc.poll() is None, proc.communicate()
        if log.exists():
            n = log.read_text().count("\n") - 1
            if n >= rows:
                return n
        time.sleep(0.05)
    proc.kill()
    raise AssertionError(f"no {rows} log rows in {timeout} s")


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_stops_robot_then_closes(tmp_path: Path, sig: int, code: int) -> None:
    d = tmp_path / "r"
    proc = subprocess.Popen([*_p3dx(), "track", "--out", str(d)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    seen = _wait_rows(d / "log.csv", 12, proc)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=15)
    assert proc.returncode == code, (out, err)
    assert "Traceback" not in err
    _assert_stops_then_closes(d / "capture.jsonl")
    log = read_log(d / "log.csv")
    assert not log.truncated
    # the log ends at the interruption: a cycle or two after the signal, far from 42 s
    assert seen <= log.rows <= seen + 10 and log["t_s"][-1] < 5.0
    s = _summary(d)
    assert s["exit_code"] == code and s["cycles_logged"] == log.rows
    assert s["exit"]["kind"] == ("INTERRUPTED" if code == 130 else "TERMINATED")  # type: ignore[index]


def test_sigkill_leaves_a_readable_log_and_the_watchdog_stops_the_robot(tmp_path: Path) -> None:
    from p3dx.emulator import Emulator, serve_pty

    d = tmp_path / "r"
    with serve_pty(Emulator(), clock="real") as emu:
        argv = [*_p3dx(), "track", "--port", emu.url, "--out", str(d)]
        proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        _wait_rows(d / "log.csv", 15, proc)
        assert not emu.emulator.model.stopped  # driving when killed
        os.kill(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=10)
        assert proc.returncode == -signal.SIGKILL
        killed = time.monotonic()
        # ARCOS watchdog: no packet for 2 s -> the robot ramps to a stop by itself
        while not (emu.emulator.watchdog_tripped and emu.emulator.model.stopped):
            assert time.monotonic() - killed < 6.0, "the robot kept moving"
            time.sleep(0.05)
        assert emu.emulator.counters.watchdog_trips >= 1
    # the stop came from the robot's watchdog: the killed client never sent one
    motion = [(c, v) for c, v in _tx_commands(d / "capture.jsonl") if c == Command.VEL]
    assert motion[-1][1] != 0
    log = read_log(d / "log.csv")
    assert log.rows >= 15 and log["t_s"][-1] < 10.0
    assert not (d / "summary.json").exists()  # killed before the end: no summary, log intact
