"""The conventions a CLI user brings (issue 16): port forms, typos and ARIA habits,
``python -m p3dx``, ``--version``/``-q``/``-v`` everywhere, env variables and the config
file search order, ``--emulator`` over a config that names a port."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tools import options
from tools.cli import SUBCOMMANDS, main

ROOT = Path(__file__).resolve().parents[1]


def _one_error(capsys: pytest.CaptureFixture[str], prefix: str) -> str:
    captured = capsys.readouterr()
    assert captured.out == ""
    err = captured.err
    assert err.count("\n") == 1 and err.startswith(prefix), err
    assert "Traceback" not in err
    return err


# --- port forms ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("typed", "url"),
    [
        ("localhost:8101", "socket://localhost:8101"),
        ("127.0.0.1:8101", "socket://127.0.0.1:8101"),
        ("[::1]:8101", "socket://[::1]:8101"),
        ("tcp://10.0.0.5:8101", "socket://10.0.0.5:8101"),
        ("TCP://robot.local:8101", "socket://robot.local:8101"),
        ("socket://h:1", "socket://h:1"),
        ("rfc2217://h:2217", "rfc2217://h:2217"),
        ("/dev/ttyUSB0", "/dev/ttyUSB0"),
        ("COM3", "COM3"),
    ],
)
def test_port_forms(typed: str, url: str) -> None:
    assert options.to_port(typed) == url


def test_port_emulator_means_builtin() -> None:
    assert options.to_port("emulator") is None


def test_bad_host_port_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["track", "--port", "localhost:70000"]) == 2
    err = _one_error(capsys, "p3dx track: error: ")
    assert "70000 is out of range" in err


def test_help_says_host_port_is_socket(capsys: pytest.CaptureFixture[str]) -> None:
    from tools.cli import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args(["track", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "HOST:PORT or tcp://HOST:PORT (both mean socket://HOST:PORT)" in out


def test_host_port_connects_over_tcp(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--port 127.0.0.1:N`` reaches the emulator's TCP server."""
    from p3dx.emulator import Emulator, serve_tcp

    with serve_tcp("127.0.0.1", 0, emulator=Emulator(), clock="real") as srv:
        port = srv.url.rsplit(":", 1)[1]
        code = main(["info", "--port", f"127.0.0.1:{port}", "--sips", "1"])
    out = capsys.readouterr().out
    assert code == 0, out
    assert f"socket://127.0.0.1:{port}" in out


# --- typos and ARIA habits ------------------------------------------------------------------
@pytest.mark.parametrize(
    ("argv", "prefix", "hint"),
    [
        (["track", "--trajectroy", "eight"], "p3dx track:", "did you mean --trajectory?"),
        (["excite", "--durtion", "20"], "p3dx excite:", "did you mean --duration?"),
        (["info", "--sisp", "3"], "p3dx info:", "did you mean --sips?"),
        (["emulate", "--lockstpe"], "p3dx emulate:", "did you mean --lockstep?"),
        (["track", "-trajectory", "eight"], "p3dx track:", "did you mean --trajectory?"),
        (["track", "-rp", "/dev/ttyUSB0"], "p3dx track:", "here: --port /dev/ttyUSB0"),
        (["track", "-robotPort", "/dev/ttyS0"], "p3dx track:", "here: --port /dev/ttyS0"),
        (["info", "-rb", "115200"], "p3dx info:", "here: --baud 115200"),
        (["track", "-rh", "10.0.0.5", "-rrtp", "8101"], "p3dx track:",
         "here: --port 10.0.0.5:8101"),
        (["track", "-remoteHost", "h"], "p3dx track:", "here: --port h:8101"),
        (["trak"], "p3dx:", "did you mean track?"),
    ],
)  # fmt: skip
def test_did_you_mean(
    argv: list[str], prefix: str, hint: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = _one_error(capsys, prefix + " error: ")
    assert hint in err, err


# --- python -m p3dx, --version, -q, -v ------------------------------------------------------
def test_python_m_p3dx_version() -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for argv in (["--version"], ["track", "--version"]):
        proc = subprocess.run(
            [sys.executable, "-m", "p3dx", *argv], cwd=ROOT, env=env, capture_output=True,
            text=True, timeout=60, check=False,
        )  # fmt: skip
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.strip().startswith("p3dx "), proc.stdout


@pytest.mark.parametrize("name", [n for n, _, _ in SUBCOMMANDS])
def test_every_subcommand_has_version_quiet_verbose(
    name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    import p3dx
    from tools.cli import build_parser

    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args([name, "--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"p3dx {p3dx.__version__}"
    with pytest.raises(SystemExit):
        build_parser().parse_args([name, "--help"])
    text = capsys.readouterr().out
    assert "-q, --quiet" in text and "-v, --verbose" in text and "--version" in text
    assert "examples:" in text, f"p3dx {name} --help has no examples"
    tail = text.rstrip("\n").split("examples:")[-1].strip().splitlines()
    assert 2 <= len(tail) <= 3 and all(ln.lstrip().startswith("p3dx ") for ln in tail), tail


# --- config file search ---------------------------------------------------------------------
def _ns(**kw: object) -> argparse.Namespace:
    return argparse.Namespace(**kw)


def test_config_search_order(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    xdg = tmp_path / "xdg"
    (xdg / "p3dx").mkdir(parents=True)
    (xdg / "p3dx" / "config.toml").write_text("baud = 19200\n")
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    env = {"XDG_CONFIG_HOME": str(xdg)}
    assert options.find_config(None, env) == (str(xdg / "p3dx" / "config.toml"),
                                               "default location")  # fmt: skip
    assert options.resolve(_ns(), "track", options.LINK_OPTIONS, environ=env)["baud"] == 19200
    (work / "p3dx.toml").write_text("baud = 38400\n")
    assert options.find_config(None, env) == ("p3dx.toml", "default location")
    assert options.resolve(_ns(), "track", options.LINK_OPTIONS, environ=env)["baud"] == 38400
    named = tmp_path / "named.toml"
    named.write_text("baud = 57600\n")
    env["P3DX_CONFIG"] = str(named)
    assert options.resolve(_ns(), "track", options.LINK_OPTIONS, environ=env)["baud"] == 57600
    given = tmp_path / "given.toml"
    given.write_text("baud = 115200\n")
    values = options.resolve(_ns(config=str(given)), "track", options.LINK_OPTIONS, environ=env)
    assert values["baud"] == 115200
    env["P3DX_BAUD"] = "9600"  # the environment beats every file
    values = options.resolve(_ns(config=str(given)), "track", options.LINK_OPTIONS, environ=env)
    assert values["baud"] == 9600


def test_home_config_fallback(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HOME", str(tmp_path))
    assert options.config_candidates({})[1] == tmp_path / ".config" / "p3dx" / "config.toml"
    assert options.config_candidates({"XDG_CONFIG_HOME": ""})[1].parent.parent == (
        tmp_path / ".config"
    )


def test_missing_p3dx_config_is_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("P3DX_CONFIG", str(tmp_path / "nope.toml"))
    assert main(["track", "--lockstep"]) == 2
    err = _one_error(capsys, "p3dx track: error: ")
    assert "nope.toml" in err


def test_verbose_says_which_config(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "p3dx.toml").write_text("[track]\nduration = 1\ntrajectory = 'line'\n")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", "p3dx", "track", "--lockstep", "-v", "--out", "r"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "config: p3dx.toml (from default location)" in proc.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["cycles_logged"] == 10


def test_shared_file_serves_several_commands(tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("baud = 19200\ntv_max = 0.25\nv_max = 0.2\nsips = 3\n")
    values = options.resolve(_ns(config=str(cfg)), "info", options.LINK_OPTIONS, environ={})
    assert values["baud"] == 19200
    cfg.write_text("colour = 'red'\n")
    with pytest.raises(options.UsageError, match="unknown key 'colour'"):
        options.resolve(_ns(config=str(cfg)), "info", options.LINK_OPTIONS, environ={})


# --- --emulator: rehearse whatever the config says ------------------------------------------
def test_emulator_flag_beats_config_port(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("port = '/dev/ttyUSB9'\n")
    out = tmp_path / "r"
    argv = ["track", "--config", str(cfg), "--lockstep", "--trajectory", "line",
            "--duration", "1", "--out", str(out)]  # fmt: skip
    assert main(argv) == 2  # --lockstep with a robot port
    err = _one_error(capsys, "p3dx track: error: ")
    assert "--lockstep needs the built-in emulator" in err and "--emulator" in err
    assert main([*argv, "--emulator"]) == 0
    assert main([*argv[:-2], "--port", "emulator", "--out", str(tmp_path / "r2")]) == 0
    capsys.readouterr()


@pytest.mark.parametrize("name", [n for n, _, _ in SUBCOMMANDS])
def test_help_examples_parse(name: str) -> None:
    """Every example a ``--help`` shows is a command line the parser accepts."""
    import importlib
    import shlex

    from tools.cli import build_parser

    module = importlib.import_module(dict((n, m) for n, m, _ in SUBCOMMANDS)[name])
    examples = [ln.strip() for ln in module.EPILOG.splitlines() if ln.startswith("  p3dx ")]
    assert 2 <= len(examples) <= 3, examples
    for line in examples:
        command = line.split("  ")[0]  # the text after two spaces explains it
        argv = shlex.split(command)[1:]
        build_parser().parse_args(argv)  # SystemExit (exit 2) on a bad example
    assert max(len(ln) for ln in module.EPILOG.splitlines()) <= 79


def test_replay_against_law_and_its_old_name(tmp_path: Path) -> None:
    from tools.cli import build_parser

    for flag in ("--against-law", "--controller"):
        args = build_parser().parse_args(["replay", str(tmp_path), flag])
        assert args.controller is True and args.against_emulator is False


def test_emulate_closing_counters_are_a_short_block() -> None:
    from tools.emulate import counter_lines

    lines = counter_lines({"sessions": 1, "sips": 423, "commands": 856, "bytes_in": 9000,
                           "packets_in": 860, "sips_dropped": 3, "garbage_bytes": 0,
                           "hostbaud_switches": 1, "watchdog_trips": 2})  # fmt: skip
    assert lines[0] == "p3dx emulate: stopped"
    assert all(len(ln) <= 79 for ln in lines) and 2 <= len(lines) <= 4
    text = "\n".join(lines)
    assert "SIPs sent 423" in text and "watchdog trips 2" in text and "garbage" not in text
    assert "{" not in text
    assert counter_lines({"sips": 0}) == ["p3dx emulate: stopped (no client came)"]


def test_failed_connect_leaves_no_run_folder_and_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    for command in ("track", "excite"):
        for _ in range(3):
            assert main([command, "--port", "/dev/ttyUSB9"]) == 1
            captured = capsys.readouterr()
            assert captured.out == "", captured.out
            assert captured.err.count("\n") == 1, captured.err
            assert captured.err.startswith(f"p3dx {command}: cannot open "), captured.err
            assert len(captured.err.rstrip("\n")) <= 79 and "Traceback" not in captured.err
    assert not (tmp_path / "runs").exists()


def test_estop_message_speaks_to_a_cli_user(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["track", "--lockstep", "--faults", "estop=0"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("p3dx track: e-stop pressed"), err
    assert "enable_motors" not in err and "/dev/pts" not in err, err


def test_one_option_vocabulary() -> None:
    """A flag that several subcommands take has the same metavar (name, units) in each."""
    from tools.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    shared = ("--port", "--baud", "--switch-baud", "--config", "--dynamics", "--faults",
              "--seed", "--pose", "--room", "--stale", "--timeout")  # fmt: skip
    seen: dict[str, dict[str, object]] = {}
    for name, sp in sub.choices.items():
        for action in sp._actions:
            for flag in action.option_strings:
                if flag in shared:
                    seen.setdefault(flag, {})[name] = action.metavar
    for flag, by_command in seen.items():
        assert len(set(by_command.values())) == 1, (flag, by_command)
    for command in ("track", "excite"):  # every command that drives a robot
        assert {"--port", "--baud", "--seed", "--pose", "--room", "--emulator"} <= {
            f for a in sub.choices[command]._actions for f in a.option_strings
        }, command
    rv = next(a for a in sub.choices["track"]._actions if "--rv-max" in a.option_strings)
    assert "not ARIA's RotVelMax" in " ".join(str(rv.help).split())


def _p3dx(argv: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "p3dx", *argv], cwd=cwd, env=env, capture_output=True,
        text=True, timeout=120, check=False,
    )  # fmt: skip


def test_replay_against_law_says_nothing_of_a_lost_link(tmp_path: Path) -> None:
    """The end of a recording is not a lost link; nor is an empty one ("first SIP")."""
    run = _p3dx(["track", "--lockstep", "--trajectory", "line", "--duration", "2", "--out",
                 "r"], tmp_path)  # fmt: skip
    assert run.returncode == 0, run.stderr
    done = _p3dx(["replay", "r", "--against-law"], tmp_path)
    assert done.returncode == 0 and done.stderr == "", done.stderr
    assert "identical" in done.stdout
    empty = _p3dx(["track", "--lockstep", "--faults", "estop=0", "--out", "e"], tmp_path)
    assert empty.returncode == 1
    done = _p3dx(["replay", "e", "--against-law"], tmp_path)
    assert done.returncode == 1 and done.stderr.count("\n") == 1, done.stderr
    assert "link lost" not in done.stderr and "first SIP" not in done.stderr
    assert done.stderr.startswith("p3dx replay: error: e: no control cycles to replay")
