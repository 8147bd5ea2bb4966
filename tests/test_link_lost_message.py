"""The emulator (the robot's end) goes away in the middle of ``p3dx track``: the reason is
one line that names the port once and says "link lost" once, and the summary's fault line
does not blame the stop, which the client tried as the link went."""

from __future__ import annotations

import json
import signal
import subprocess
from pathlib import Path

import pytest
from test_emulator_cli import _start
from testkit import p3dx_argv, wait_for

pytestmark = pytest.mark.e2e
ROOT = Path(__file__).resolve().parents[1]


def test_emulator_gone_mid_run_is_one_plain_line(tmp_path: Path) -> None:
    emu, path = _start("--pty")
    out = tmp_path / "r"
    track = emu
    try:
        track = subprocess.Popen(
            [*p3dx_argv(), "track", "--port", path, "--duration", "30", "--out", str(out)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        log = out / "log.csv"
        assert wait_for(lambda: log.is_file() and log.read_text().count("\n") > 3, 30)
        emu.send_signal(signal.SIGINT)  # the robot's end of the link closes
        stdout, stderr = track.communicate(timeout=60)
    finally:
        for proc in (emu, track):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert track.returncode == 1, stderr
    err = stderr.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in stderr, stderr
    line = err[0]
    assert line.startswith(f"p3dx track: link lost while waiting for SIP: {path}: "), line
    assert "link closed by the other end" in line, line
    assert line.count("link lost") == 1 and line.count(path) == 1, line
    assert "I/O error" not in line, line
    summary = json.loads((out / "summary.json").read_text())
    assert summary["exit"]["reason"] == "link lost"
    faults = " ".join(summary["faults_seen"])
    assert "LinkLostError" not in faults and "link already lost" in faults, faults
    assert "stop failed: LinkLostError" not in stdout, stdout
