"""A run's faults are caught, reported in one line and recorded (reviewer defects 5, 7, 8, 9,
10, 11, 15): a full disk, SIPs stale on the robot's clock, the start pose, the capture's tail
and labels, stalls and a low battery."""

from __future__ import annotations

import errno
import json
import math
import resource
import subprocess
import time
from pathlib import Path

import pytest
from testkit import p3dx_argv as _p3dx
from testkit import tx_commands as _tx

import p3dx
from controller.fuzzy import FuzzyGains
from controller.laws import FuzzyTracker
from controller.loop import ControlLoop, ExitReason
from controller.runfolder import RunLog, read_log
from controller.trajectories import Line
from p3dx.emulator import Emulator, serve_pty
from p3dx.protocol import Command
from tools.cli import main
from tools.jobs import LinkSettings, TrackSettings, run_track

pytestmark = pytest.mark.e2e

STOP_CLOSE = [(Command.VEL, 0), (Command.RVEL, 0), (Command.CLOSE, 1)]


def _summary(d: Path) -> dict[str, object]:
    return json.loads((d / "summary.json").read_text())  # type: ignore[no-any-return]


# --- defect 5: log.csv or summary.json cannot be written -------------------------------------
def test_file_size_limit_on_log_csv_stops_then_reports_one_line(tmp_path: Path) -> None:
    d = tmp_path / "fs1"

    def limit() -> None:  # `ulimit -f 30` in the child only (Python ignores SIGXFSZ)
        resource.setrlimit(resource.RLIMIT_FSIZE, (30 * 1024, 30 * 1024))

    proc = subprocess.run(
        [*_p3dx(), "track", "--lockstep", "--trajectory", "line", "--no-record", "--out", str(d)],
        capture_output=True, text=True, timeout=60, preexec_fn=limit,
    )  # fmt: skip
    assert proc.returncode == 1, proc
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in proc.stderr, err
    assert err[0].startswith(f"p3dx track: cannot write {d / 'log.csv'}: File too large"), err
    assert "the robot was stopped" in err[0] and "internal error" not in err[0]
    s = _summary(d)
    assert s["exit_code"] == 1 and s["exit"]["kind"] == "ERROR"  # type: ignore[index]
    assert s["cycles_logged"] == read_log(d).rows > 0


def test_disk_full_mid_run_stops_the_robot_before_reporting(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    real_write = RunLog.write

    def write_until_full(self: RunLog, row: object) -> None:
        if len(self.rows) >= 10:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_write(self, row)  # type: ignore[arg-type]

    monkeypatch.setattr(RunLog, "write", write_until_full)
    d = tmp_path / "r"
    assert main(["track", "--lockstep", "--trajectory", "line", "--out", str(d)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"p3dx track: cannot write {d / 'log.csv'}: No space left on device "
                   "(the robot was stopped; 10 cycles logged)"], err  # fmt: skip
    tx = _tx(d / "capture.jsonl")
    last_motion = max(k for k, (c, v) in enumerate(tx) if c == Command.VEL and v)
    assert tx[last_motion + 2 : last_motion + 4] == STOP_CLOSE[:2]  # stop right after it
    assert tx[-3:] == STOP_CLOSE
    assert _summary(d)["cycles_logged"] == read_log(d).rows == 10


def test_summary_that_cannot_be_written_is_exit_1_with_the_reason(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "r"
    (d / "summary.json.tmp").mkdir(parents=True)  # the atomic write's temporary file
    argv = ["track", "--lockstep", "--trajectory", "line", "--duration", "1", "--out", str(d)]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["p3dx track: completed 1 s, but summary.json was not written: "
                   "Is a directory"], err  # fmt: skip
    assert read_log(d).rows == 10 and not (d / "summary.json").exists()


# --- defect 7: stale SIPs by the robot's clock ------------------------------------------------
class _Clockwork:
    """SIPs at once in real time, but ``gap_s`` apart on the robot's clock after SIP 5."""

    def __init__(self, gap_s: float) -> None:
        self.t = 0.0
        self.n = 0
        self.gap_s = gap_s
        self.stops = 0

    def wait_sip(self, timeout_s: float, /) -> object:
        self.n += 1
        self.t += self.gap_s if self.n > 5 else 0.1
        return _State(self.t)

    def set_velocity(self, v: float, w: float, /) -> tuple[float, float]:
        return v, w

    def stop(self) -> None:
        self.stops += 1


class _State:
    def __init__(self, t: float) -> None:
        self.t_s = t
        self.x_m = self.y_m = self.theta_rad = self.v_m_s = self.omega_rad_s = 0.0
        self.battery_v = 12.5
        self.motors_enabled = True
        self.estop = False


@pytest.mark.parametrize(("gap", "stale"), [(0.8, True), (0.5, False)])
def test_sip_gap_on_the_robot_clock_is_stale(gap: float, stale: bool) -> None:
    robot = _Clockwork(gap)
    result = ControlLoop(robot, FuzzyTracker(FuzzyGains.paper()), Line(),  # type: ignore[arg-type]
                         duration_s=3.0).run()  # fmt: skip
    assert robot.stops == 1
    if stale:
        assert result.exit is ExitReason.LINK_LOST and result.cycles == 5
        assert "robot's clock" in result.detail
    else:
        assert result.exit is ExitReason.COMPLETED


def test_lockstep_run_with_90_percent_lost_sips_stops_link_lost(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "r"
    assert main(["track", "--lockstep", "--faults", "drop=0.9", "--out", str(d)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("p3dx track: link lost"), err
    assert "robot's clock" in err[0]
    s = _summary(d)
    assert s["exit"]["kind"] == "LINK_LOST"  # type: ignore[index]
    assert _tx(d / "capture.jsonl")[-3:] == STOP_CLOSE


# --- defect 8: the run starts at (0, 0, 0) ----------------------------------------------------
def test_a_second_run_on_the_same_robot_starts_at_the_origin(tmp_path: Path) -> None:
    with serve_pty(Emulator(), clock="lockstep") as emu:
        with p3dx.connect(emu.url, switch_baud=None, clock=emu.sim_time) as robot:
            robot.enable_motors()
            for _ in range(30):  # an earlier session drives off
                robot.wait_sip(1.0)
                robot.set_velocity(0.3, 0.2)
        d = tmp_path / "r"
        settings = TrackSettings(link=LinkSettings(port=emu.url, switch_baud=None),
                                 trajectory="line", duration_s=1.0, out=d)  # fmt: skip
        result = run_track(settings)
    assert result.exit_code == 0, result.message
    reset = _summary(d)["odometry_reset"]
    assert isinstance(reset, dict) and reset["command"] == "SETO"
    assert math.hypot(*reset["pose_before_m_rad"][:2]) > 0.5
    log = read_log(d)
    assert abs(log["x_m"][0]) < 0.01 and abs(log["y_m"][0]) < 0.01 and abs(log["psi_rad"][0]) < 0.02
    assert (Command.SETO, None) in _tx(d / "capture.jsonl")


def test_reset_odometry_restarts_the_unwrapping_at_zero() -> None:
    with (
        serve_pty(Emulator(), clock="lockstep") as emu,
        p3dx.connect(emu.url, switch_baud=None, clock=emu.sim_time) as robot,
    ):
        robot.enable_motors()
        for _ in range(20):
            robot.wait_sip(1.0)
            robot.set_velocity(0.4, 0.3)
        for _ in range(20):
            robot.wait_sip(1.0)
            robot.set_velocity(0.0, 0.0)
        moved = robot.wait_sip(1.0)
        assert math.hypot(moved.x_m, moved.y_m) > 0.3
        st = robot.reset_odometry()
        assert (st.x_m, st.y_m, st.theta_rad) == pytest.approx((0.0, 0.0, 0.0), abs=1e-3)
        assert robot.wait_sip(1.0) is st  # the next state returned is the reset one
        robot.client.send(Command.PULSE)
        after = robot.wait_sip(1.0)
        assert math.hypot(after.x_m, after.y_m) < 1e-3


# --- defect 9: the capture's tail, no keep-alive while closing ---------------------------------
def test_close_stops_first_and_ends_stop_close_without_keepalives(tmp_path: Path) -> None:
    cap = tmp_path / "c.jsonl"
    with serve_pty(Emulator(), clock="real") as emu:
        # keep-alive every 50 ms: one would surely slip into close()'s waits if allowed
        robot = p3dx.connect(emu.url, switch_baud=None, capture=cap, keepalive_s=0.05)
        robot.set_sonar(True)
        end = time.monotonic() + 1.0
        while not (robot.wait_sip(1.0).sonar_enabled) and time.monotonic() < end:
            pass
        robot.close()
    tx = _tx(cap)
    first = max(k for k, c in enumerate(tx) if c not in (*STOP_CLOSE, (Command.SONAR, 0)))
    assert tx[first + 1 :] == [*STOP_CLOSE[:2], (Command.SONAR, 0), *STOP_CLOSE]


# --- defect 10: one line on stderr -------------------------------------------------------------
def test_link_loss_is_one_line_on_a_real_stderr(tmp_path: Path) -> None:
    proc = subprocess.run(
        [*_p3dx(), "track", "--lockstep", "--faults", "disconnect=2", "--out",
         str(tmp_path / "r")], capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 1
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("p3dx track: link lost"), err


def test_baud_revert_is_one_warning_line_without_timestamps(tmp_path: Path) -> None:
    proc = subprocess.run(
        [*_p3dx(), "track", "--lockstep", "--trajectory", "line", "--duration", "1",
         "--faults", "ignore_hostbaud", "--out", str(tmp_path / "r")],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    err = proc.stderr.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("p3dx: warning: "), err
    assert "back at 9600 baud" in err[0]
    assert "1 baud switches reverted" in proc.stdout


# --- defect 11: stalls and a low battery are faults ---------------------------------------------
def test_stall_and_low_battery_are_recorded_and_shown(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "r"
    argv = ["track", "--lockstep", "--trajectory", "line", "--duration", "10",
            "--faults", "stall=left@3-3.8,battery=10.5@6", "--out", str(d)]  # fmt: skip
    assert main(argv) == 0  # a stall within --stall-limit (1 s) does not end the run
    out = capsys.readouterr().out
    faults = _summary(d)["faults_seen"]
    assert isinstance(faults, list)
    stalls = [f for f in faults if f.startswith("stall left (t=")]
    lows = [f for f in faults if f.startswith("battery low (10.5 V, below 11 V")]
    assert len(stalls) == 1 and len(lows) == 1, faults
    assert stalls[0] in out and lows[0] in out


# --- issue 13 point 6: a stall longer than --stall-limit ends the run -----------------------
def test_a_stalled_track_run_stops_and_exits_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "st"
    argv = ["track", "--lockstep", "--trajectory", "line", "--duration", "10",
            "--faults", "stall=left@2-9", "--out", str(d)]  # fmt: skip
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "stalled: left wheel for 1.10 s (stall limit 1 s)" in err, err
    summary = _summary(d)
    assert summary["exit"]["reason"] == "stalled", summary.get("exit")  # type: ignore[index]
    assert any(str(f).startswith("stalled: left wheel") for f in summary["faults_seen"])  # type: ignore[union-attr]
    assert _tx(d / "capture.jsonl")[-3:] == STOP_CLOSE  # stopped first, then closed
    t = read_log(d / "log.csv")["t_s"]
    assert 1.0 < t[-1] < 3.5  # ended ~1 s after the onset (emulator t=2 s), not at 10 s
    d2 = tmp_path / "off"
    argv = ["track", "--lockstep", "--trajectory", "line", "--duration", "4",
            "--faults", "stall=both@1-9", "--stall-limit", "off", "--out", str(d2)]  # fmt: skip
    assert main(argv) == 0  # --stall-limit off: recorded only


# --- defect 15: handshake labels in the capture ------------------------------------------------
def test_capture_labels_the_handshake_sync_packets(tmp_path: Path) -> None:
    cap = tmp_path / "c.jsonl"
    with (
        serve_pty(Emulator(), clock="lockstep") as emu,
        p3dx.connect(emu.url, switch_baud=None, capture=cap, clock=emu.sim_time),
    ):
        pass
    lines = [json.loads(x) for x in cap.read_text().splitlines()[1:]]
    tx = [r["what"] for r in lines if r["dir"] == "tx"]
    assert tx[:4] == ["SYNC0", "SYNC1", "SYNC2", "OPEN 1"], tx[:6]
    assert tx[-1] == "CLOSE 1" and "PULSE" not in tx[:3]
    rx = [r["what"] for r in lines if r["dir"] == "rx"]
    assert rx[:2] == ["SYNC0", "SYNC1"], rx[:3]
