"""``p3dx replay``: replay a capture against the emulator, or a run's law offline.

Layer: tools (the CLI; the work is in :mod:`tools._replay`).

- ``p3dx replay CAPTURE --against-emulator [--dynamics NAME]``: the client's recorded
  commands go, cycle by cycle, to a fresh in-process emulator (lockstep, deterministic);
  the emulator's odometry is compared with the recorded SIPs. Prints the RMS and maximum
  position (mm) and heading (deg) differences, writes them over time as
  ``replay-emulator-<dynamics>.csv`` (and a ``.png`` with the [plot] extra). ``CAPTURE``
  is a capture.jsonl or a run directory holding one. The dynamics default to the ones the
  capture's header names (a built-in emulator run), else ``laser``.
- ``p3dx replay RUN_DIR --controller``: the law in summary.json re-run offline on the
  recorded SIPs; prints the largest difference of its commands from the recorded ones
  (zero for an unchanged controller) and writes ``replay-controller.csv``.

A damaged capture (a truncated last line, bad hex, wrong fields) is replayed up to the bad
line, and the command then ends with one line on stderr naming it, and exit code 1.
Exit codes: 0 done; 1 bad or damaged input (one line); 2 bad usage.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from p3dx.errors import ConfigError
from tools._common import EXIT_FAILURE, EXIT_OK, EXIT_USAGE, error_line, to_dynamics

COMMAND = "replay"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``PATH (--against-emulator [--dynamics NAME] | --controller) [--out DIR]``."""
    parser.add_argument("path", metavar="CAPTURE|RUN_DIR",
                        help="a capture.jsonl, or a run directory (with capture.jsonl, "
                             "log.csv, summary.json)")
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--against-emulator", action="store_true",
                      help="re-send the recorded commands to a fresh emulator and compare "
                           "its odometry with the recorded SIPs")
    mode.add_argument("--controller", action="store_true",
                      help="re-run the run's control law offline on the recorded SIPs and "
                           "compare its commands with the recorded ones")
    parser.add_argument("--dynamics", metavar="NAME", default=None, type=_dynamics_arg,
                        help="the emulator's dynamics: a preset (laser, no-laser, laut, "
                             "ideal) or a .toml file (default: the capture's, else laser)")
    parser.add_argument("--out", metavar="DIR", default=None,
                        help="where to write the CSV (and plot) (default: next to the input)")


def _dynamics_arg(text: str) -> str:
    try:
        return to_dynamics(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _write_csv(path: Path, columns: Mapping[str, NDArray[np.float64]]) -> None:
    names = list(columns)
    n = len(next(iter(columns.values()))) if columns else 0
    with open(path, "w", encoding="utf-8", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(names)
        for i in range(n):
            w.writerow("" if math.isnan(v := float(columns[k][i])) else repr(v) for k in names)


def _stem(dynamics: str) -> str:
    name = Path(dynamics).stem if dynamics.lower().endswith(".toml") else dynamics
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in name)


def _run_emulator(args: argparse.Namespace) -> int:
    from tools._replay import (
        ReplayError,
        load_capture,
        recorded_dynamics,
        replay_against_emulator,
    )

    loaded = load_capture(args.path)
    recorded = recorded_dynamics(loaded.settings)
    dynamics = args.dynamics or recorded or "laser"
    where = "given" if args.dynamics else ("the capture's" if recorded else "default")
    try:
        result = replay_against_emulator(loaded.records, dynamics=dynamics)
    except ConfigError as exc:
        return error_line(COMMAND, str(exc), EXIT_USAGE)
    except ReplayError as exc:
        if loaded.problem is None:
            raise
        return error_line(COMMAND, f"{loaded.problem}; nothing before that line to replay "
                                   f"({exc})", EXIT_FAILURE)
    out = Path(args.out) if args.out else loaded.path.parent
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / f"replay-emulator-{_stem(dynamics)}.csv"
    _write_csv(csv_path, result.columns)
    rms_p, max_p, t_p = result.position
    rms_h, max_h, t_h = result.heading
    rms_v, rms_w = result.speed
    span = float(result.columns["t_s"][-1] - result.columns["t_s"][0]) if result.compared else 0.0
    print(f"replayed {loaded.path} against the emulator (dynamics {dynamics}, {where}): "
          f"{result.compared} SIPs compared over {span:.1f} s, {result.commands_sent} client "
          "packets re-sent")
    print(f"position difference: RMS {rms_p * 1e3:.3f} mm, max {max_p * 1e3:.3f} mm "
          f"(t = {t_p:.1f} s)")
    print(f"heading difference:  RMS {math.degrees(rms_h):.3f} deg, max "
          f"{math.degrees(max_h):.3f} deg (t = {t_h:.1f} s)")
    print(f"speed difference:    RMS {rms_v * 1e3:.1f} mm/s, turn rate RMS "
          f"{math.degrees(rms_w):.2f} deg/s")
    if result.sips_unreadable:
        print(f"{result.sips_unreadable} recorded SIPs were corrupted on the wire (skipped)")
    for note in result.notes:
        print(f"note: {note}")
    print(f"written: {csv_path}")
    from tools import plot

    if plot.have_matplotlib():
        png = plot.plot_replay(result.columns, csv_path.with_suffix(".png"),
                               title=f"{loaded.path.parent.name}/{loaded.path.name} against the "
                                     f"emulator (dynamics {dynamics})")
        print(f"written: {png}")
    else:
        print(f"no plot: matplotlib is not installed ({plot.INSTALL_HINT})")
    return _damage(loaded.problem, result.compared, "SIPs")


def _damage(problem: str | None, used: int, what: str) -> int:
    if problem is None:
        return EXIT_OK
    sys.stdout.flush()
    return error_line(COMMAND, f"{problem}; replayed the valid part before that line "
                               f"({used} {what})", EXIT_FAILURE)


def _run_controller(args: argparse.Namespace) -> int:
    from tools._replay import ReplayError, load_capture, replay_controller

    rd = Path(args.path)
    if rd.is_file():
        rd = rd.parent
    loaded = load_capture(rd / "capture.jsonl") if (rd / "capture.jsonl").exists() else None
    try:
        result = replay_controller(rd, capture=loaded)
    except ReplayError as exc:
        if loaded is None or loaded.problem is None:
            raise
        return error_line(COMMAND, f"{loaded.problem}; nothing before that line to replay "
                                   f"({exc})", EXIT_FAILURE)
    out = Path(args.out) if args.out else rd
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "replay-controller.csv"
    _write_csv(csv_path, result.columns)
    print(f"replayed the law of {rd} offline on the {result.source}: {result.cycles} cycles")
    if result.law_diff is not None:
        du, dw = result.law_diff
        print(f"law output vs log.csv:  max |du| {du:.3g} m/s, max |dw| {dw:.3g} rad/s")
    if result.wire_diff is not None:
        dv, dr = result.wire_diff
        print(f"commands on the wire:   max |dVEL| {dv} mm/s, max |dRVEL| {dr} deg/s "
              f"({result.wire_cycles_differing} of {result.cycles} cycles differ)")
    if result.row_diff:
        worst = max(result.row_diff, key=lambda k: result.row_diff[k])
        if result.row_diff[worst] == 0.0:
            print(f"log.csv rows:           all {len(result.row_diff)} columns equal (pose, "
                  "reference, errors, gains, commands)")
        else:
            print(f"log.csv rows:           largest difference {result.row_diff[worst]:.3g} "
                  f"({worst})")
    print("identical: the controller reproduces the recorded commands exactly"
          if result.identical else "DIFFERENT: the controller no longer gives the recorded "
          "commands")
    for note in result.notes:
        print(f"note: {note}")
    print(f"written: {csv_path}")
    return _damage(loaded.problem if loaded is not None else None, result.cycles, "cycles")


def run(args: argparse.Namespace) -> int:
    """``p3dx replay``: 0 done, 1 bad or damaged input (one line), 2 bad usage."""
    from tools._replay import ReplayError

    try:
        if args.against_emulator:
            return _run_emulator(args)
        if args.dynamics is not None:
            return error_line(COMMAND, "--dynamics applies only to --against-emulator")
        return _run_controller(args)
    except ReplayError as exc:
        return error_line(COMMAND, str(exc), EXIT_FAILURE)
    except OSError as exc:
        return error_line(COMMAND, f"{exc.filename or ''}: {exc.strerror or exc}".lstrip(": "),
                          EXIT_FAILURE)


__all__ = ["add_arguments", "run"]
