"""The emulator's world and odometry options (issue 14, wired by issue 13's helper): one
definition each in tools.options (WORLD_OPTIONS), accepted wherever the built-in emulator
runs (track, excite, info, teleop) and by ``p3dx emulate``; refused with a robot port."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from tools.cli import main, parse_args
from tools.jobs.session import LinkSettings
from tools.options import UsageError

WORLD = ["--room", "6x4", "--pose", "1,0.5,90", "--odometry", "realistic"]


@pytest.mark.parametrize("command", ["track", "excite", "info", "teleop", "emulate", "experiments"])
def test_every_emulator_command_takes_the_world_options(command: str, tmp_path: Path) -> None:
    lab = tmp_path / "lab.map"
    lab.write_text("room 5 5\nbox 1 -0.5 1.5 0.5\n")
    args = parse_args([command, *WORLD])
    assert args.room == (6.0, 4.0) and args.odometry == "realistic"
    assert args.pose == pytest.approx((1.0, 0.5, 1.5707963))
    assert parse_args([command, "--map", str(lab)]).map == str(lab)


def test_track_on_the_emulator_records_the_world(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    d = tmp_path / "r"
    argv = ["track", "--lockstep", "--trajectory", "line", "--duration", "3", *WORLD,
            "--out", str(d)]  # fmt: skip
    assert main(argv) == 0, capsys.readouterr().err
    s = json.loads((d / "summary.json").read_text())
    emu = s["emulator"]
    assert emu["room_m"] == [6.0, 4.0] and emu["odometry"] == "realistic"
    assert emu["pose_m_rad"] == pytest.approx([1.0, 0.5, 1.5707963])


def test_info_runs_with_a_map_and_refuses_world_options_with_a_port(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    lab = tmp_path / "lab.map"
    lab.write_text("room 5 5\n")
    assert main(["info", "--lockstep", "--sips", "1", "--map", str(lab)]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1] == "READY"
    assert main(["info", "--port", "/dev/null", "--odometry", "realistic"]) == 2
    assert "--odometry needs the built-in emulator" in capsys.readouterr().err
    assert main(["info", "--room", "3x3", "--map", str(lab)]) == 2
    assert "--room and --map exclude each other" in capsys.readouterr().err


def test_toml_arrays_and_bad_values(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text('room = [6, 4]\npose = [1, 2, 180]\nodometry = "none"\n[info]\nsips = 1\n')
    assert main(["info", "--lockstep", "--config", str(cfg)]) == 0
    capsys.readouterr()
    cases = [(["--room", "6"], "room must be"), (["--pose", "1,2"], "X,Y,DEG"),
             (["--odometry", "bogus"], "unknown odometry"),
             (["--map", str(tmp_path / "none.map")], "none.map: No such file")]  # fmt: skip
    for bad, match in cases:
        assert main(["track", *bad]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and match in err, err
    with pytest.raises(UsageError, match="exclude each other"):
        LinkSettings(room=(3.0, 3.0), map="x.map")


def test_truth_columns_on_the_emulator_only(tmp_path: Path) -> None:
    from controller.runfolder import COLUMNS, TRUTH_COLUMNS, iter_log, read_log
    from p3dx.emulator import Emulator, serve_pty
    from tools.jobs import TrackSettings, run_track

    worst = {}
    for odo in ("none", "realistic"):
        d = tmp_path / odo
        link = LinkSettings(lockstep=True, odometry=odo)
        r = run_track(TrackSettings(link=link, trajectory="eight", duration_s=15.0, out=d))
        assert r.exit_code == 0, r.message
        log = read_log(d / "log.csv")
        assert log.header == (*COLUMNS, *TRUTH_COLUMNS)
        assert len(list(iter_log(d / "log.csv"))) == log.rows  # replay's reader takes it
        truth = json.loads((d / "summary.json").read_text())["truth"]
        assert truth["columns"] == list(TRUTH_COLUMNS)
        worst[odo] = truth["odometry_error_max_m"]
    assert worst["realistic"] > 0.01 > worst["none"], worst  # the error model shows
    with serve_pty(Emulator(), clock="lockstep") as h:  # a robot port: no truth to record
        link = LinkSettings(port=h.url, switch_baud=None)
        d = tmp_path / "port"
        r = run_track(TrackSettings(link=link, trajectory="line", duration_s=1.0, out=d))
    assert r.exit_code == 0, r.message
    assert read_log(d / "log.csv").header == COLUMNS
    assert "truth" not in json.loads((d / "summary.json").read_text())


def test_load_run_keeps_the_truth_apart(tmp_path: Path) -> None:
    from controller.runfolder import COLUMNS, TRUTH_COLUMNS, load_run
    from tools.jobs import TrackSettings, run_track

    link = LinkSettings(lockstep=True)
    r = run_track(TrackSettings(link=link, trajectory="line", duration_s=2.0, out=tmp_path / "r"))
    assert r.exit_code == 0, r.message
    run = load_run(tmp_path / "r")
    assert tuple(run.cycles) == COLUMNS and tuple(run.truth) == TRUTH_COLUMNS


def test_excite_records_the_truth_of_each_rows_own_sip(tmp_path: Path) -> None:
    """``p3dx excite`` on the built-in emulator adds the true pose as ``track`` does, each
    row paired with its own SIP's truth (perfect odometry: within the SIP's rounding, not a
    cycle's travel off); a robot port records none."""
    import numpy as np

    from controller.runfolder import EXCITE_COLUMNS, TRUTH_COLUMNS, load_run, read_log
    from p3dx.emulator import Emulator, serve_pty
    from tools.jobs import ExciteSettings, run_excite

    worst = {}
    for odo in ("none", "realistic"):
        d = tmp_path / odo
        link = LinkSettings(lockstep=True, odometry=odo)
        r = run_excite(ExciteSettings(link=link, duration_s=15.0, out=d))
        assert r.exit_code == 0, r.message
        log = read_log(d / "log.csv")
        assert log.header == (*EXCITE_COLUMNS, *TRUTH_COLUMNS)
        c = log.columns
        assert np.max(np.abs(c["u_meas_m_s"])) > 0.1  # it moved: a wrong pairing would show
        if odo == "none":  # SIP positions are whole mm, headings 1/4096 turn
            assert np.max(np.abs(c["x_true_m"] - c["x_m"])) <= 0.0006
            assert np.max(np.abs(c["y_true_m"] - c["y_m"])) <= 0.0006
            dpsi = np.remainder(c["psi_true_rad"] - c["psi_rad"] + np.pi, 2 * np.pi) - np.pi
            assert np.max(np.abs(dpsi)) <= math.pi / 4096 + 1e-9
        s = json.loads((d / "summary.json").read_text())
        assert s["truth"]["columns"] == list(TRUTH_COLUMNS)
        assert s["emulator"]["odometry"] == odo and s["emulator"]["sim_time_s"] > 15
        worst[odo] = s["truth"]["odometry_error_max_m"]
        assert tuple(load_run(d).truth) == TRUTH_COLUMNS
    assert worst["realistic"] > worst["none"], worst
    with serve_pty(Emulator(), clock="lockstep") as h:  # a robot port: no truth to record
        link = LinkSettings(port=h.url, switch_baud=None)
        d = tmp_path / "port"
        r = run_excite(ExciteSettings(link=link, duration_s=2.0, out=d))
    assert r.exit_code == 0, r.message
    assert read_log(d / "log.csv").header == EXCITE_COLUMNS
    assert "truth" not in json.loads((d / "summary.json").read_text())
