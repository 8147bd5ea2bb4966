"""Bad input is one clear line and a non-zero exit, never a traceback or a hang (reviewer
defects 4, 12, 13, 14, 16)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
from testkit import p3dx_argv as _p3dx

import p3dx
from p3dx.errors import TransportError
from tools.cli import main, parse_args
from tools.jobs import TrackSettings, UsageError, prepare


def _one_error_line(err: str, *needles: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines
    assert "Traceback" not in err and "Warning" not in err, err
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


# --- defect 4: config files -------------------------------------------------------------------
def test_non_utf8_config_is_one_line_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "latin1.toml"
    cfg.write_bytes("tv_max = 0.3 # vitesse maximale \xe9\n".encode("latin-1"))
    assert main(["track", "--config", str(cfg)]) == 2
    _one_error_line(capsys.readouterr().err, "not UTF-8", "latin1.toml")


@pytest.mark.parametrize("kind", ["dev-zero", "fifo", "directory"])
def test_config_that_is_not_a_regular_file_is_refused_at_once(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    if kind == "dev-zero":
        path = "/dev/zero"
    elif kind == "fifo":
        path = str(tmp_path / "cfg.fifo")
        os.mkfifo(path)  # nobody writes to it: opening it for reading would block
    else:
        path = str(tmp_path)
    assert main(["track", "--config", path]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert ("not a regular file" in line) or ("a directory" in line), line


# --- defect 12: --out and parameter ranges ----------------------------------------------------
def test_out_naming_an_existing_file_is_one_clear_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    f = tmp_path / "afile"
    f.write_text("not a directory\n")
    assert main(["track", "--lockstep", "--out", str(f)]) == 2
    line = _one_error_line(capsys.readouterr().err, "exists and is not a directory")
    assert "Errno" not in line
    assert f.read_text() == "not a directory\n"


@pytest.mark.parametrize(
    "argv",
    [["--a", "1e308"], ["--a", "0"], ["--tv-max", "1e9"], ["--rv-max", "nan"],
     ["--duration", "inf"], ["--duration", "1e12"], ["--eta", "0.025,0.3,1e300"],
     ["--a1", "1e200"], ["--tanh-k", "1e300"], ["--stale", "0.01"], ["--stale", "1e9"]],
    ids=lambda a: " ".join(a),
)  # fmt: skip
def test_out_of_range_parameters_are_refused(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["track", "--lockstep", *argv]) == 2
    _one_error_line(capsys.readouterr().err, argv[0])


def test_settings_built_in_code_are_range_checked_too() -> None:
    with pytest.raises(UsageError, match="--a: must be <= 1"):
        prepare(TrackSettings(a=1e308))
    with pytest.raises(UsageError, match="--duration"):
        prepare(TrackSettings(duration_s=float("inf")))


# --- defect 16: TCP port URLs -----------------------------------------------------------------
@pytest.mark.parametrize(("url", "why"), [("socket://127.0.0.1:99999", "99999 is out of range"),
                                         ("socket://127.0.0.1:abc", "'abc' is not a TCP port"),
                                         ("socket://:8101", "no host"),
                                         ("socket://127.0.0.1", "no TCP port")])  # fmt: skip
def test_bad_tcp_url_is_one_clear_line(
    url: str, why: str, capsys: pytest.CaptureFixture[str]
) -> None:
    for cmd in ("track", "info"):
        assert main([cmd, "--port", url]) == 2
        line = _one_error_line(capsys.readouterr().err, "--port: ", why)
        assert len(line) <= 80, line  # one line on an 80-column terminal (the URL cut first)
        assert "debug|info" not in line  # not pyserial's message about its URL options


def test_bad_tcp_url_from_the_environment_and_the_library(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("P3DX_PORT", "socket://localhost:70000")
    assert main(["track"]) == 2
    _one_error_line(capsys.readouterr().err, "P3DX_PORT", "TCP port 70000 is out of range")
    with pytest.raises(TransportError, match="TCP port 70000 is out of range"):
        p3dx.connect("socket://localhost:70000")


# --- defect 14: -v after the subcommand -------------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "level"),
    [(["track"], 0), (["-v", "track"], 1), (["track", "-v"], 1), (["track", "-vv"], 2),
     (["-v", "track", "--verbose"], 2), (["info", "--port", "/dev/null", "-v"], 1)],
)  # fmt: skip
def test_verbose_counts_before_and_after_the_subcommand(argv: list[str], level: int) -> None:
    assert parse_args(argv).verbose == level


# --- defect 13: a closed stdout does not change the run's outcome ----------------------------
def test_broken_pipe_keeps_a_completed_runs_exit_code(tmp_path: Path) -> None:
    read_end, write_end = os.pipe()
    os.close(read_end)  # `p3dx track ... | true`: the reader is gone before we print
    try:
        proc = subprocess.run(
            [*_p3dx(), "track", "--lockstep", "--trajectory", "line", "--duration", "2",
             "--out", str(tmp_path / "r")],
            stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=60,
        )  # fmt: skip
    finally:
        os.close(write_end)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == "", proc.stderr
    assert (tmp_path / "r" / "summary.json").exists()
