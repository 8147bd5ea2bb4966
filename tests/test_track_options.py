"""``p3dx track`` options: one-line usage errors (exit 2), TOML config, precedence
CLI > environment > TOML > defaults, and the shared helpers in tools/options.py,
tools/term.py and tools/jobs/session.py."""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import pytest

from tools import options, term, track
from tools.cli import main
from tools.jobs import session


def _one_line_error(capsys: pytest.CaptureFixture[str], *needles: str) -> str:
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in err, err
    return err


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--bogus"], "unknown option --bogus"),
        (["--tv-max", "abc"], "--tv-max"),
        (["--tv-max", "-1"], "--tv-max"),
        (["--eta", "0.1,0.2"], "--eta"),
        (["--controller", "pid"], "--controller"),
        (["--trajectory", "circle"], "unknown trajectory"),
        (["--trajectory", "missing.csv"], "missing.csv"),
        (["--baud", "12345"], "--baud"),
        (["--switch-baud", "fast"], "--switch-baud"),
        (["--faults", "explode=1"], "unknown fault"),
        (["--dynamics", "rubber"], "unknown dynamics"),
        (["--duration", "nan"], "--duration"),
        (["--speed", "0"], "--speed"),
        (["--eta", "0.3,0.2,20"], "eta1 < eta2 < eta3"),
        (["--a1", "50"], "a1 <= Vpos/eta1"),
        (["--rv-max", "0.2"], "RVmax > TVmax"),
        (["--port", "/dev/null", "--faults", "drop=0.1"], "needs the built-in emulator"),
        (["--port", "/dev/null", "--lockstep"], "needs the built-in emulator"),
        (["--lockstep", "--speed", "5"], "exclude each other"),
        (["--tv-max", "0.2"], "--force"),
        (["--config", "nope.toml"], "cannot read config"),
    ],
)
def test_bad_usage_is_one_line_exit_2(
    argv: list[str],
    needle: str,
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["track", *argv]) == 2
    _one_line_error(capsys, needle)
    assert not (tmp_path / "runs").exists()  # nothing started, nothing written


def test_too_fast_trajectory_runs_with_force(tmp_path: Path) -> None:
    d = tmp_path / "r"
    assert main(["track", "--lockstep", "--tv-max", "0.2", "--rv-max", "0.3", "--force",
                 "--duration", "1", "--out", str(d)]) == 0  # fmt: skip
    assert (d / "summary.json").exists()


# The limits: TVmax 0.5, RVmax 0.75, Vpos 1.0 allow 0.875 m/s at vD = 0.25.
VPOS_ABOVE_RVMAX = ["--tv-max", "0.5", "--rv-max", "0.75", "--v-pos", "1.0"]


@pytest.mark.parametrize("command", ["track", "experiments"])
def test_vpos_above_rvmax_is_refused_with_the_reason(
    command: str,
    capsys: pytest.CaptureFixture[str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    extra = ["--lockstep"] if command == "track" else []
    assert main([command, *extra, *VPOS_ABOVE_RVMAX]) == 2
    _one_line_error(capsys, "--v-pos 1 > --rv-max 0.75", "0.875 m/s at |vD| = 0.25", "--force")
    assert not (tmp_path / "runs").exists()


def test_vpos_above_rvmax_runs_with_force_and_tanh_ignores_vpos(tmp_path: Path) -> None:
    d = tmp_path / "r"
    assert main(["track", "--lockstep", *VPOS_ABOVE_RVMAX, "--force", "--duration", "1",
                 "--out", str(d)]) == 0  # fmt: skip
    assert (d / "summary.json").exists()
    t = tmp_path / "t"  # Vpos means nothing to the tanh law: no refusal
    assert main(["track", "--lockstep", *VPOS_ABOVE_RVMAX, "--controller", "tanh",
                 "--duration", "1", "--out", str(t)]) == 0  # fmt: skip


def test_existing_run_dir_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    d = tmp_path / "r"
    assert main(["track", "--lockstep", "--duration", "0.5", "--out", str(d)]) == 0
    before = (d / "log.csv").read_text()
    capsys.readouterr()
    assert main(["track", "--lockstep", "--duration", "0.5", "--out", str(d)]) == 2
    _one_line_error(capsys, "already exists")
    assert (d / "log.csv").read_text() == before


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    track.add_arguments(parser)
    return parser.parse_args(argv)


def test_precedence_cli_env_toml_default(tmp_path: Path) -> None:
    cfg = tmp_path / "p3dx.toml"
    cfg.write_text(
        'port = "/dev/ttyS9"\nbaud = 19200\ncontroller = "tanh"\neta = [0.02, 0.4, 10]\n'
        "[track]\ntv-max = 0.25\nrecord = false\n"
        '[experiments]\nwhatever = "not ours to check"\n'
    )
    env = {"P3DX_PORT": "socket://127.0.0.1:9", "P3DX_BAUD": "57600"}
    s = track.settings_from_args(_parse(["--config", str(cfg), "--baud", "115200"]),
                                 environ=env)  # fmt: skip
    assert s.link.port == "socket://127.0.0.1:9"  # env beats TOML
    assert s.link.baud == 115200  # CLI beats env
    assert s.controller == "tanh" and s.eta == (0.02, 0.4, 10.0)  # TOML beats defaults
    assert s.tv_max == 0.25 and s.record is False  # [track] table
    assert s.rv_max == 0.4 and s.trajectory == "eight"  # defaults
    s = track.settings_from_args(_parse(["--config", str(cfg)]), environ={})
    assert s.link.port == "/dev/ttyS9" and s.link.baud == 19200


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("colour = 'red'\n", "unknown key 'colour'"),
        ("[track]\nspeeed = 2\n", "unknown key [track] 'speeed'"),
        ("tv_max = 'fast'\n", "tv_max"),
        ("eta = [1, 2]\n", "eta"),
        ("baud = 1234\n", "baud"),
        ("config = 'other.toml'\n", "unknown key 'config'"),
        ("this is not toml\n", "not valid TOML"),
    ],
)
def test_bad_config_file(
    text: str, needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    assert main(["track", "--config", str(cfg)]) == 2
    _one_line_error(capsys, str(cfg), needle)


def test_bad_environment_value(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("P3DX_BAUD", "fast")
    assert main(["track", "--lockstep"]) == 2
    _one_line_error(capsys, "P3DX_BAUD")


def test_config_file_runs(tmp_path: Path) -> None:
    cfg = tmp_path / "run.toml"
    out = tmp_path / "r"
    cfg.write_text(f'lockstep = true\ntrajectory = "line"\nduration = 2\nout = "{out}"\n'
                   'controller = "tanh"\ntanh-k = 1.5\n')  # fmt: skip
    assert main(["track", "--config", str(cfg), "--tanh-k", "2.5"]) == 0
    import json

    s = json.loads((out / "summary.json").read_text())
    assert s["settings"]["controller"] == "tanh" and s["settings"]["tanh_k_1_s"] == 2.5
    assert s["settings"]["trajectory"] == "line" and s["cycles_logged"] == 20


def test_status_line_quiet_unless_tty() -> None:
    buf = io.StringIO()
    line = term.StatusLine(buf)
    line.update("hello")
    line.close()
    assert buf.getvalue() == ""
    now = [0.0]
    line = term.StatusLine(buf, enabled=True, min_interval_s=0.1, clock=lambda: now[0])
    line.update("first, a long line")
    line.update("too soon")  # rate-limited
    now[0] = 0.5
    line.update("second")
    line.close()
    assert buf.getvalue() == "\rfirst, a long line\rsecond" + " " * 12 + "\n"


def test_run_dir_names(tmp_path: Path) -> None:
    from datetime import datetime

    now = datetime(2026, 1, 2, 3, 4, 5)
    first = session.run_dir(tmp_path, "eight", "fuzzy", now=now)
    assert first.name == "20260102-030405-eight-fuzzy"
    first.mkdir()
    assert session.run_dir(tmp_path, "eight", "fuzzy", now=now).name.endswith("-fuzzy-2")
    assert session.run_dir(tmp_path, "my traj/x", now=now).name == "20260102-030405-my_traj_x"


def test_converters() -> None:
    assert options.to_switch_baud("off") is None and options.to_switch_baud(False) is None
    assert options.to_switch_baud("115200") == 115200
    assert options.to_floats(3)("1, 2,3") == (1.0, 2.0, 3.0)
    assert options.to_bool("yes") is True and options.to_bool(False) is False
    for bad in (True, "1e999", "x"):
        with pytest.raises(ValueError):
            options.to_float()(bad)
