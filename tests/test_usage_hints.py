"""A bad value's one error line still says what would be accepted, within 80 columns."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
from pathlib import Path

import pytest
from testkit import one_line, p3dx_argv, run_p3dx


@pytest.mark.parametrize("command", ["track", "info", "teleop", "excite"])
def test_a_bad_baud_lists_every_rate(command: str) -> None:
    done = run_p3dx(command, "--baud", "12345")
    assert done.returncode == 2
    line = one_line(done)
    assert (
        line == f"p3dx {command}: error: --baud: got 12345; use 9600, 19200, 38400, 57600 or 115200"
    )
    assert len(line) <= 80


def test_replaying_some_other_file_says_it_is_not_a_capture(tmp_path: Path) -> None:
    other = tmp_path / "log.csv"
    other.write_text("t_s,x_m\n0.0,0.0\n")
    done = run_p3dx("replay", str(other), "--against-emulator", "--out", str(tmp_path))
    assert done.returncode == 1
    line = one_line(done)
    assert (
        line
        == f"p3dx replay: error: {other}:1: not a p3dx capture.jsonl (its first line is not JSON)"
    )


@pytest.mark.e2e
def test_a_second_client_is_told_why_in_one_line(tmp_path: Path) -> None:
    """``p3dx track`` against a ``p3dx emulate --tcp`` that already serves a client: the
    emulator's own reason survives the 80-column cut, and no retry warning precedes it."""
    from test_emulator_cli import _start
    from test_emulator_tcp import _open_session

    emu, url = _start("--tcp", "127.0.0.1:0")
    try:
        port = int(url.rsplit(":", 1)[1])
        with socket.create_connection(("127.0.0.1", port), timeout=10) as first:
            _open_session(first)
            done = run_p3dx("track", "--port", f"127.0.0.1:{port}", "--out", str(tmp_path / "r"))
    finally:
        emu.kill()
        emu.wait()
    assert done.returncode == 1
    line = one_line(done)  # one line: no "closed the connection ...: retrying once" first
    assert line == f"p3dx track: {url}: refused: another client is connected", line
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())  # --out keeps it
    assert summary["connected"] is False and summary["exit_code"] == 1


def test_experiments_whose_runs_never_start_report_why(tmp_path: Path) -> None:
    """Every run refused at the start (the e-stop held down): no cycle, so no IAE window;
    one line says why (it was "internal error: TypeError: float() argument ...")."""
    done = run_p3dx("experiments", "--faults", "estop=0-100", "--no-figures", "--out",
                    str(tmp_path / "x"))  # fmt: skip
    assert done.returncode == 1, done.stderr
    line = one_line(done)
    assert line.startswith("p3dx experiments: error: 6 of 6 runs failed: e-stop pressed"), line
    assert (tmp_path / "x" / "table.csv").is_file()


@pytest.fixture(scope="module")
def line_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("hints") / "run"
    done = run_p3dx("track", "--lockstep", "--trajectory", "line", "--duration", "8",
                    "--out", str(d))  # fmt: skip
    assert done.returncode == 0, done.stderr
    return d


def test_a_damaged_log_is_named_once(line_run: Path, tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    run = tmp_path / "run"
    shutil.copytree(line_run, run)
    rows = (run / "log.csv").read_bytes().split(b"\n")
    rows[50] = b"1,2,abc,\xff"
    (run / "log.csv").write_bytes(b"\n".join(rows))
    line = one_line(run_p3dx("plot", str(run), "--out", str(tmp_path / "f")))
    log = run / "log.csv"
    assert line.startswith(f"p3dx plot: error: {log}:51: bad log line"), line
    assert line.count(str(log)) == 1, line


def test_a_damaged_summary_says_where_not_jsons_jargon(line_run: Path, tmp_path: Path) -> None:
    run = tmp_path / "run"
    shutil.copytree(line_run, run)
    (run / "summary.json").write_text('{"p3dx_summary": 1,\n  bad\n')
    done = run_p3dx("replay", str(run), "--against-law")
    assert done.returncode == 1
    line = one_line(done)
    summary = run / "summary.json"
    assert line == f"p3dx replay: error: {summary}: unreadable: not valid JSON at line 2, column 3"


@pytest.mark.parametrize(
    ("port", "says"),
    [
        ("8101", "--port: a TCP port? give HOST:PORT, e.g. localhost:8101"),
        (":8101", "--port: a TCP port? give HOST:PORT, e.g. localhost:8101"),
        ("localhost", "--port: a host? give HOST:PORT, e.g. localhost:8101"),
        ("192.168.1.10", "--port: a host? give HOST:PORT, e.g. 192.168.1.10:8101"),
        ("ttyUSB0", "--port: a device? give its path, /dev/ttyUSB0"),
    ],
)
def test_a_port_that_cannot_be_a_device_says_what_was_meant(port: str, says: str) -> None:
    """MobileSim's bare 8101, a bare host, a device name without /dev/: a usage error
    (exit 2) that says the form to give, at once (nothing is opened)."""
    done = run_p3dx("track", "--port", port)
    assert done.returncode == 2
    line = one_line(done)
    assert line == f"p3dx track: error: {says}" and len(line) <= 80, line


def test_a_port_name_that_is_a_file_here_is_still_opened(tmp_path: Path) -> None:
    (tmp_path / "ttyFAKE").write_text("")  # a relative path that exists: not guessed at
    done = subprocess.run([*p3dx_argv(), "track", "--port", "ttyFAKE"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 1 and "ttyFAKE" in one_line(done), done.stderr


@pytest.mark.e2e
def test_a_tcp_port_in_use_says_so_plainly() -> None:
    """Two ``p3dx emulate --tcp`` on one port: the second says the port is taken and what
    to do, without socket's "(while attempting to bind on address ...)"."""
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        done = run_p3dx("emulate", "--tcp", f"127.0.0.1:{port}", timeout=60)
    assert done.returncode == 1
    line = one_line(done)
    assert line == (f"p3dx emulate: error: cannot listen on 127.0.0.1:{port}: Address already "
                    "in use (another emulator or MobileSim?); try another port: "
                    f"127.0.0.1:{port + 1}"), line  # fmt: skip
