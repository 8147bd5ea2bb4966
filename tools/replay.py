"""``p3dx replay``: replay a capture against the emulator, or a run's law offline.

Layer: tools (the CLI; the jobs are :func:`tools.jobs.replay.run_replay_emulator` and
:func:`tools.jobs.replay.run_replay_controller`).

- ``p3dx replay CAPTURE --against-emulator [--dynamics NAME]``: the client's recorded
  commands go, cycle by cycle, to a fresh in-process emulator (lockstep, deterministic);
  the emulator's odometry is compared with the recorded SIPs. Prints the RMS and maximum
  position (mm) and heading (deg) differences, writes them over time as
  ``replay-emulator-<dynamics>.csv`` (and a ``.png`` with the [plot] extra). ``CAPTURE``
  is a capture.jsonl or a run directory holding one. The dynamics default to the ones the
  capture's header names (a built-in emulator run), else ``laser``.
- ``p3dx replay RUN_DIR --against-law``: the law in summary.json re-run offline on the
  recorded SIPs; prints the largest difference of its commands from the recorded ones
  (zero for an unchanged controller) and writes ``replay-controller.csv``.

A damaged capture (a truncated last line, bad hex, wrong fields) is replayed up to the bad
line, and the command then ends with one line on stderr naming it, and exit code 1.
Exit codes: 0 done; 1 bad or damaged input (one line); 2 bad usage.
"""

from __future__ import annotations

import argparse
import math
import sys

from p3dx.errors import ConfigError
from tools.jobs.replay import (
    ControllerReplay,
    EmulatorReplay,
    ReplayError,
    run_replay_controller,
    run_replay_emulator,
)
from tools.jobs.session import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from tools.options import UsageError, check_input_path, to_dynamics
from tools.term import emit_folded, error_line, loop_logs_quiet

COMMAND = "replay"


EPILOG = """examples:
  p3dx replay runs/20250101-120000-eight-fuzzy --against-emulator
  p3dx replay runs/20250101-120000-eight-fuzzy --against-law
  p3dx replay capture.jsonl --against-emulator --dynamics ideal"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``PATH (--against-emulator [--dynamics NAME] | --against-law) [--out DIR]``."""
    parser.add_argument(
        "path",
        metavar="CAPTURE|RUN_DIR",
        help="a capture.jsonl, or a run directory (with capture.jsonl, log.csv, summary.json)",
    )
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument(
        "--against-emulator",
        action="store_true",
        help="re-send the recorded commands to a fresh emulator and compare "
        "its odometry with the recorded SIPs",
    )
    mode.add_argument(
        "--against-law",
        dest="controller",
        action="store_true",
        help="re-run the run's control law offline on the recorded SIPs and "
        "compare its commands with the recorded ones",
    )
    # the old name of --against-law (in track, --controller names the law: fuzzy|tanh)
    mode.add_argument("--controller", dest="controller", action="store_true",
                      help=argparse.SUPPRESS)  # fmt: skip
    parser.add_argument(
        "--dynamics",
        metavar="NAME|FILE.toml",
        default=None,
        type=_dynamics_arg,
        help="the emulator's dynamics: a preset (laser, no-laser, laut, "
        "ideal) or a .toml file (default: the capture's, else laser)",
    )
    parser.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help="where to write the CSV (and plot) (default: next to the input)",
    )


def _dynamics_arg(text: str) -> str:
    try:
        return to_dynamics(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _run_emulator(args: argparse.Namespace) -> int:
    try:
        done = run_replay_emulator(args.path, dynamics=args.dynamics, out=args.out)
    except ConfigError as exc:
        return error_line(COMMAND, str(exc), EXIT_USAGE)
    result = done.comparison
    assert isinstance(result, EmulatorReplay)
    rms_p, max_p, t_p = result.position
    rms_h, max_h, t_h = result.heading
    rms_v, rms_w = result.speed
    span = float(result.columns["t_s"][-1] - result.columns["t_s"][0]) if result.compared else 0.0
    _say(
        f"replayed {done.source} against the emulator (dynamics {done.dynamics}, "
        f"{done.dynamics_from}): {result.compared} SIPs compared over {span:.1f} s, "
        f"{result.commands_sent} client packets re-sent"
    )
    _say(
        f"position difference: RMS {rms_p * 1e3:.3f} mm, max {max_p * 1e3:.3f} mm (t = {t_p:.1f} s)"
    )
    _say(
        f"heading difference:  RMS {math.degrees(rms_h):.3f} deg, max "
        f"{math.degrees(max_h):.3f} deg (t = {t_h:.1f} s)"
    )
    _say(
        f"speed difference:    RMS {rms_v * 1e3:.1f} mm/s, turn rate RMS "
        f"{math.degrees(rms_w):.2f} deg/s"
    )
    if result.sips_unreadable:
        _say(f"{result.sips_unreadable} recorded SIPs were corrupted on the wire (skipped)")
    for note in result.notes:
        _say(f"note: {note}")
    _say(f"written: {done.csv_path}")
    if done.plot_path is not None:
        _say(f"written: {done.plot_path}")
    if done.plot_note is not None:
        _say(done.plot_note)
    return _damage(done.problem, result.compared, "SIPs")


def _say(line: str) -> None:
    """One line of the report, wrapped at spaces on a terminal (never cut mid-word)."""
    emit_folded([line])


def _damage(problem: str | None, used: int, what: str) -> int:
    if problem is None:
        return EXIT_OK
    sys.stdout.flush()
    return error_line(
        COMMAND,
        f"{problem}; replayed the valid part before that line ({used} {what})",
        EXIT_FAILURE,
    )


def _run_controller(args: argparse.Namespace) -> int:
    done = run_replay_controller(args.path, out=args.out)
    result = done.comparison
    assert isinstance(result, ControllerReplay)
    _say(
        f"replayed the law of {done.source} offline on the {result.source}: {result.cycles} cycles"
    )
    if result.law_diff is not None:
        du, dw = result.law_diff
        _say(f"law output vs log.csv:  max |du| {du:.3g} m/s, max |dw| {dw:.3g} rad/s")
    if result.wire_diff is not None:
        dv, dr = result.wire_diff
        _say(
            f"commands on the wire:   max |dVEL| {dv} mm/s, max |dRVEL| {dr} deg/s "
            f"({result.wire_cycles_differing} of {result.cycles} cycles differ)"
        )
    if result.row_diff:
        worst = max(result.row_diff, key=lambda k: result.row_diff[k])
        if result.row_diff[worst] == 0.0:
            _say(
                f"log.csv rows:           all {len(result.row_diff)} columns equal (pose, "
                "reference, errors, gains, commands)"
            )
        else:
            _say(
                f"log.csv rows:           largest difference {result.row_diff[worst]:.3g} ({worst})"
            )
    _say(
        "identical: the controller reproduces the recorded commands exactly"
        if result.identical
        else "DIFFERENT: the controller no longer gives the recorded commands"
    )
    for note in result.notes:
        _say(f"note: {note}")
    _say(f"written: {done.csv_path}")
    return _damage(done.problem, result.cycles, "cycles")


def run(args: argparse.Namespace) -> int:
    """``p3dx replay``: 0 done, 1 bad or damaged input (one line), 2 bad usage."""
    try:
        check_input_path(args.path, "replay input")
    except UsageError as exc:
        return error_line(COMMAND, str(exc), EXIT_USAGE)
    try:
        if args.against_emulator:
            return _run_emulator(args)
        if args.dynamics is not None:
            return error_line(COMMAND, "--dynamics applies only to --against-emulator")
        # the offline loop's own log of how it ended is the recording's end, not news
        with loop_logs_quiet(getattr(args, "verbose", 0)):
            return _run_controller(args)
    except ReplayError as exc:
        return error_line(COMMAND, str(exc), EXIT_FAILURE)
    except OSError as exc:
        return error_line(
            COMMAND, f"{exc.filename or ''}: {exc.strerror or exc}".lstrip(": "), EXIT_FAILURE
        )


__all__ = ["add_arguments", "run"]
