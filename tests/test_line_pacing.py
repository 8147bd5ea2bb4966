"""Pacing changes time, not results (issue 8): the paper's three experiments, both laws,
in lockstep through :func:`tools.jobs.run_track`, with the emulator's byte pacing off and
on, give exactly the same VEL/RVEL arguments on the wire and the same commanded columns in
log.csv.

Both sides switch to 115200 so a paced cycle costs 7.7 ms of wire time (at 9600 it would be
93 ms, 40 s per run); the six paced runs go three at a time, since they mostly wait on the
line, each in its own process: sharing one GIL, a run's client could be starved for longer
than the lockstep emulator waits for a cycle's end (1 s), and the emulator would move on
without its command. A paced run cannot be quicker than its SIPs' wire time, which shows
pacing was on.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest

from controller.runfolder import read_log
from p3dx.protocol import Command, PacketType, decode_command
from p3dx.recording import read_capture
from tools.jobs import LinkSettings, TrackResult, TrackSettings, run_track

pytestmark = pytest.mark.e2e

EXPERIMENTS = ("positioning", "line", "eight")
CONTROLLERS = ("fuzzy", "tanh")
RATE = 115200
COMMANDED = ("u_ref_m_s", "w_ref_rad_s", "u_cmd_m_s", "w_cmd_rad_s")


def _run(base: Path, traj: str, ctrl: str, pace: bool) -> TrackResult:
    link = LinkSettings(lockstep=True, pace=pace, switch_baud=RATE)
    out = base / f"{traj}-{ctrl}-{'paced' if pace else 'unpaced'}"
    # A generous wall-clock stale limit keeps a scheduling hiccup on a busy machine from
    # ending a run; lockstep results do not depend on it.
    settings = TrackSettings(link=link, trajectory=traj, controller=ctrl, out=out, stale_s=5.0)
    return run_track(settings)


def _motion(capture: Path) -> list[tuple[int, int | None]]:
    out = []
    for r in read_capture(capture).records:
        if r.direction == "tx":
            c = decode_command(r.raw)
            if c.command in (Command.VEL, Command.RVEL):
                out.append((int(c.command), c.value))
    return out


def _sip_bytes(capture: Path) -> int:
    # (a SIP cut off by the close is recorded as a few unframed bytes: not a SIP)
    return sum(len(r.raw) for r in read_capture(capture).records
               if r.direction == "rx" and len(r.raw) > 3
               and r.raw[3] in (PacketType.SIP_STOPPED, PacketType.SIP_MOVING))  # fmt: skip


def test_paced_and_unpaced_lockstep_runs_command_the_same(tmp_path: Path) -> None:
    jobs = [(t, c) for t in EXPERIMENTS for c in CONTROLLERS]
    unpaced = {job: _run(tmp_path, *job, pace=False) for job in jobs}
    spawn = multiprocessing.get_context("spawn")  # (no fork of a threaded pytest process)
    with ProcessPoolExecutor(max_workers=3, mp_context=spawn) as pool:
        futures = {job: pool.submit(_run, tmp_path, *job, True) for job in jobs}
        paced = {job: f.result() for job, f in futures.items()}
    for job in jobs:
        a, b = unpaced[job], paced[job]
        assert (a.exit_code, b.exit_code) == (0, 0), (job, a.message, b.message)
        assert a.out_dir is not None and b.out_dir is not None
        assert a.summary is not None and b.summary is not None
        for s, pace in ((a.summary, False), (b.summary, True)):
            assert s["baud_in_use"] == RATE, job
            assert s["settings"]["link"]["emulator"]["pace"] is pace
        # pacing really was on: the paced run took at least its SIPs' time on the wire
        wire_s = _sip_bytes(b.out_dir / "capture.jsonl") * 10 / RATE
        assert b.summary["wall_time_s"] >= wire_s > 1.0, job
        # ... and changed nothing the robot was told
        motion = _motion(a.out_dir / "capture.jsonl")
        assert len(motion) > 100
        assert _motion(b.out_dir / "capture.jsonl") == motion, job
        log_a, log_b = read_log(a.out_dir / "log.csv"), read_log(b.out_dir / "log.csv")
        assert log_a.rows == log_b.rows > 0
        for col in ("t_s", "x_m", "y_m", *COMMANDED):
            assert log_a[col].tolist() == log_b[col].tolist(), (job, col)
        assert a.summary["iae_m_s"] == b.summary["iae_m_s"], job
