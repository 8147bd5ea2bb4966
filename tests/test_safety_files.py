"""Run files are only ever created, never overwritten or followed (issue 15 point 3), and
hostile input files are refused at once (point 4), over real ``p3dx`` processes."""

from __future__ import annotations

import json
import os
import resource
import time
from pathlib import Path

import pytest
from testkit import one_line as _one_line
from testkit import run_p3dx as _run

from controller.runfolder import RunLog, load_capture, read_log
from controller.safeio import InputFileError

pytestmark = pytest.mark.e2e


# --- point 3: --out refuses a folder holding any run file --------------------------------------
@pytest.mark.parametrize("command", ["track", "excite"])
@pytest.mark.parametrize("name", ["log.csv", "capture.jsonl", "summary.json"])
def test_out_refuses_a_folder_holding_any_run_file(tmp_path: Path, command: str,
                                                   name: str) -> None:  # fmt: skip
    d = tmp_path / "old-run"
    d.mkdir()
    (d / name).write_text("a run of last week\n")
    proc = _run(command, "--lockstep", "--out", str(d))
    assert proc.returncode == 2, proc
    line = _one_line(proc)
    assert f"{d / name} already exists" in line and "choose another output directory" in line
    assert sorted(p.name for p in d.iterdir()) == [name]  # nothing added
    assert (d / name).read_text() == "a run of last week\n"  # nothing lost


@pytest.mark.parametrize("name", ["capture.jsonl", "summary.json", "log.csv"])
def test_a_planted_symlink_is_never_followed(tmp_path: Path, name: str) -> None:
    target = tmp_path / "bashrc"
    target.write_text("precious\n")
    d = tmp_path / "run"
    d.mkdir()
    (d / name).symlink_to(target)
    proc = _run("track", "--lockstep", "--trajectory", "line", "--duration", "1", "--out", str(d))
    assert proc.returncode == 2, proc
    assert "already exists" in _one_line(proc)
    assert target.read_text() == "precious\n"
    dangling = tmp_path / "run2"
    dangling.mkdir()
    (dangling / name).symlink_to(tmp_path / "nowhere")  # a dangling link counts too
    proc = _run("track", "--lockstep", "--trajectory", "line", "--duration", "1", "--out",
                str(dangling))  # fmt: skip
    assert proc.returncode == 2 and not (tmp_path / "nowhere").exists(), proc


def test_a_symlink_planted_after_the_check_is_not_followed(tmp_path: Path) -> None:
    """The folder check is not the protection, the exclusive create is: a capture.jsonl
    symlink that appears between the check and the create fails the create."""
    target = tmp_path / "target"
    target.write_text("precious\n")
    d = tmp_path / "run"
    runlog = RunLog(d)  # checked: no run file here yet
    (d / "capture.jsonl").symlink_to(target)  # planted now
    with pytest.raises(FileExistsError):
        runlog.open_capture()
    runlog.close()
    assert target.read_text() == "precious\n"
    assert (d / "capture.jsonl").is_symlink()


def test_the_summary_goes_through_a_temporary_never_a_planted_one(tmp_path: Path) -> None:
    """A summary.json.tmp symlink planted during a run is replaced, not written through."""
    target = tmp_path / "target"
    target.write_text("precious\n")
    d = tmp_path / "run"
    with RunLog(d) as runlog:
        (d / "summary.json.tmp").symlink_to(target)
        runlog.write_summary()
    assert target.read_text() == "precious\n"
    assert json.loads((d / "summary.json").read_text())["cycles_logged"] == 0
    assert not (d / "summary.json.tmp").exists()


def test_a_full_disk_leaves_no_summary_temporary(tmp_path: Path) -> None:
    """The kernel refuses the write (RLIMIT_FSIZE: EFBIG, as ENOSPC would): no 0-byte
    summary.json.tmp is left, the old state stays, the error is raised."""
    d = tmp_path / "run"
    with RunLog(d) as runlog:
        pass
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (64, hard))  # Python ignores SIGXFSZ
    try:
        with pytest.raises(OSError):
            runlog.write_summary()
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
    assert sorted(p.name for p in d.iterdir()) == ["log.csv"]


# --- point 4: unbounded reads ---------------------------------------------------------------------
@pytest.fixture
def fifo(tmp_path: Path) -> Path:
    p = tmp_path / "pipe.csv"
    os.mkfifo(p)
    return p


def test_a_fifo_or_device_as_trajectory_is_refused_at_once(tmp_path: Path, fifo: Path) -> None:
    for path in (str(fifo), "/dev/zero"):
        t0 = time.monotonic()
        proc = _run("track", "--lockstep", "--trajectory", path, timeout=60)
        assert proc.returncode == 2, proc
        assert "not a regular file" in _one_line(proc) or "unknown trajectory" in proc.stderr
        assert time.monotonic() - t0 < 30  # refused, not waited on


def test_replay_refuses_a_fifo_and_dev_zero(tmp_path: Path, fifo: Path) -> None:
    """``p3dx replay /dev/zero --against-emulator`` grew to 24 GB before; a FIFO hung."""
    for path in ("/dev/zero", str(fifo)):
        for mode in ("--against-emulator", "--controller"):
            proc = _run("replay", path, mode, timeout=60)
            assert proc.returncode == 2, proc
            assert "not a regular file" in _one_line(proc)


def test_a_capture_nested_deeply_or_without_newlines_is_a_damaged_capture(
    tmp_path: Path,
) -> None:
    head = json.dumps({"p3dx_capture": 1, "settings": {}}) + "\n"
    deep = tmp_path / "deep.jsonl"
    deep.write_text(head + "[" * 100_000 + "\n")
    proc = _run("replay", str(deep), "--against-emulator")
    assert proc.returncode == 1, proc
    assert "nested 100000 levels deep" in _one_line(proc)
    long = tmp_path / "long.jsonl"
    with open(long, "wb") as fh:
        fh.write(head.encode())
        fh.write(b"0" * (9 << 20))  # 9 MiB, no newline
    cap = load_capture(long)
    assert cap.problem is not None and "line longer than" in cap.problem


def test_a_deeply_nested_toml_config_is_one_line_exit_2(tmp_path: Path) -> None:
    cfg = tmp_path / "deep.toml"
    cfg.write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    proc = _run("track", "--lockstep", "--config", str(cfg))
    assert proc.returncode == 2, proc
    assert "nested" in _one_line(proc)


def test_a_log_csv_that_is_a_fifo_is_refused(tmp_path: Path) -> None:
    os.mkfifo(tmp_path / "log.csv")
    with pytest.raises(InputFileError, match="not a regular file"):
        read_log(tmp_path)


def test_capture_max_mb_bounds_the_capture_and_keeps_the_final_stop(tmp_path: Path) -> None:
    """``--capture-max-mb``: a 400 s lockstep run makes ~1.4 MB of capture; capped at 1 MB
    the file stays under it, and its last records are still the stop and the CLOSE."""
    from controller.runfolder import load_capture

    out = tmp_path / "run"
    proc = _run("track", "--lockstep", "--duration", "400", "--capture-max-mb", "1",
                "--out", str(out))  # fmt: skip
    assert proc.returncode == 0, proc
    assert "size limit" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert (out / "capture.jsonl").stat().st_size <= 1_000_000
    from p3dx.protocol import Command, decode_command

    tx = [(int(c.command), c.value) for c in (decode_command(r.raw) for r in
          load_capture(out).records if r.direction == "tx")]  # fmt: skip
    assert tx[-3:] == [(Command.VEL, 0), (Command.RVEL, 0), (Command.CLOSE, 1)], tx[-3:]
    assert json.loads((out / "summary.json").read_text())["settings"]["capture_max_mb"] == 1.0
