"""``p3dx info`` as a pre-flight check (issue 13 point 5): on the built-in emulator without a
port, the same link/config/environment handling as ``p3dx track``, and one verdict line,
``READY`` (exit 0) or ``NOT READY: <reasons>`` (exit 1). Lockstep emulator over a real pty."""

from __future__ import annotations

from pathlib import Path

import pytest

from p3dx.emulator import Emulator, serve_pty
from tools.cli import main
from tools.jobs.info import not_ready_reasons


def _info(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str], str]:
    code = main(["info", "--lockstep", "--sips", "2", *argv])
    cap = capsys.readouterr()
    return code, cap.out.strip().splitlines(), cap.err


def test_a_healthy_emulator_is_ready(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _info([], capsys)
    assert code == 0, (out, err)
    assert out[0].startswith("emulator   built-in (no --port)")  # issue 16: 80 columns
    assert out[-1] == "READY"
    assert err == ""


@pytest.mark.parametrize(
    ("faults", "reason"),
    [
        ("estop=0-100", "e-stop pressed"),
        ("battery=11.0@0", "battery 11.0 V at or below 11.0 V (CONFIG LowBattery)"),
        ("stall=both@0-100", "left and right wheels stalled"),
        ("stall=left@0-100", "left wheel stalled"),
    ],
)
def test_faults_give_not_ready_with_the_reason(
    faults: str, reason: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, _ = _info(["--faults", faults], capsys)
    assert code == 1
    assert out[-1].startswith("NOT READY: ") and reason in out[-1], out[-1]
    assert sum(line.startswith(("READY", "NOT READY")) for line in out) == 1


def test_enable_check(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, _ = _info(["--enable-check"], capsys)
    assert code == 0 and "motors     can be enabled (ENABLE 1, then ENABLE 0)" in out
    code, out, _ = _info(["--enable-check", "--faults", "estop=0-100"], capsys)
    assert code == 1 and out[-1] == "NOT READY: e-stop pressed (release the red STOP button)"


def test_port_from_the_environment_and_the_config_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    with serve_pty(Emulator(battery_v=12.6), clock="lockstep") as h:
        monkeypatch.setenv("P3DX_PORT", h.url)
        assert main(["info", "--sips", "1", "--switch-baud", "off"]) == 0
        out = capsys.readouterr().out
        assert f"port       {h.url} at 9600 baud" in out and "built-in" not in out
        assert out.strip().splitlines()[-1] == "READY"
        monkeypatch.delenv("P3DX_PORT")
        cfg = tmp_path / "p3dx.toml"
        cfg.write_text(f'port = "{h.url}"\nswitch_baud = "off"\n[info]\nsips = 1\n')
        assert main(["info", "--config", str(cfg)]) == 0
        assert f"port       {h.url} at 9600 baud" in capsys.readouterr().out
        # emulator options with a port: usage
        assert main(["info", "--config", str(cfg), "--faults", "estop=0-1"]) == 2
        assert "needs the built-in emulator" in capsys.readouterr().err


def test_a_link_failure_is_not_ready_exit_1(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", "--port", "/dev/no-such-robot"]) == 1
    cap = capsys.readouterr()
    verdict = cap.out.strip().splitlines()[-1]
    assert verdict.startswith("NOT READY: no link: cannot open /dev/no-such-robot: "), verdict
    assert "no such device" in verdict and len(verdict) <= 80, verdict
    assert cap.err == ""  # the reason once: the verdict says it, stderr does not repeat it


def test_reasons_without_config_and_with_a_zero_alarm() -> None:
    class St:
        battery_v, estop, stall_left, stall_right = 10.9, False, False, False

    class Cfg:
        low_battery_decivolts = 0

    # no CONFIG: the documented 11 V default, and the missing reply is a reason
    assert not_ready_reasons(None, (St(),)) == (
        "battery 10.9 V at or below 11.0 V (default)",
        "no CONFIG reply (the robot's limits are unknown)",
    )
    assert not_ready_reasons(Cfg(), (St(),)) == ("battery 10.9 V at or below 11.0 V (default)",)
    St.battery_v = 12.0
    assert not_ready_reasons(Cfg(), (St(),)) == ()
