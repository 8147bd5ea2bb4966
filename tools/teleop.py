"""``p3dx teleop``: drive the robot by keyboard in a terminal, as ARIA's ``demo`` does.

Layer: tools (the command line): the terminal (:class:`tools.term.RawKeys`), the live line
and the one-line outcome around the job :func:`tools.jobs.teleop.run_teleop`.

Keys: Up/W and Down/S step the speed by ``--v-step`` (0.05 m/s), Left/A and Right/D the
turn rate by ``--w-step`` (5 deg/s); space stops; q or Esc stop and quit; Ctrl-C stops
and quits too (exit 130). A terminal sends no key-up, so with no key for ``--deadman``
(0.5 s) the robot stops: hold a key (auto-repeat) to keep going. Like ``p3dx track``: the
built-in emulator without ``--port``, the same link and emulator options, ``--out DIR``
and a run folder (log.csv, capture.jsonl, summary.json) for ``p3dx replay`` / ``identify``.

Exit codes: 0 quit with q/Esc; 1 robot or link failure (e-stop, motors off, stalled, link
lost: one line); 2 bad usage, or stdin is not a terminal; 130 Ctrl-C; 128 + N signal N.
The terminal's settings are restored on every way out.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
from collections.abc import Mapping
from typing import TYPE_CHECKING

from tools.jobs.session import EXIT_FAILURE, EXIT_OK, EXIT_USAGE, run_values
from tools.options import TELEOP_ALL, UsageError, add_options, resolve
from tools.term import RawKeys, StatusLine, emit, error_line, failed_run

if TYPE_CHECKING:
    from tools.jobs.teleop import TeleopSettings

log = logging.getLogger(__name__)

COMMAND = "teleop"


def settings_from_args(
    args: argparse.Namespace, *, environ: Mapping[str, str] | None = None
) -> TeleopSettings:
    """Resolve CLI > environment > TOML > defaults into :class:`TeleopSettings`.

    Raises:
        UsageError: bad config file, environment value or option combination.
    """
    from tools.jobs.teleop import TeleopSettings

    v = resolve(args, COMMAND, TELEOP_ALL, environ=environ)
    return TeleopSettings(
        **run_values(v),
        v_step=v["v_step"],
        w_step=math.radians(v["w_step"]),
        v_max=v["v_max"],
        w_max=math.radians(v["w_max"]),
        deadman_s=v["deadman"],
    )


EPILOG = """Keys: Up/W faster, Down/S slower (by --v-step m/s), Left/A Right/D turn
(by --w-step deg/s), space stop, q/Esc quit, Ctrl-C quit (exit 130). No key for
--deadman s stops the robot (hold a key to keep moving). Needs a terminal.

examples:
  p3dx teleop                                drive the built-in emulator
  p3dx teleop --port /dev/ttyUSB0            drive the robot (hand on STOP)
  p3dx teleop --lockstep --room 6x4          rehearse in a room"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``p3dx teleop``."""
    add_options(parser, TELEOP_ALL)


def run(args: argparse.Namespace) -> int:
    """``p3dx teleop``: 0 quit, 1 robot/link failure, 2 usage or no terminal, 130, 128+N."""
    from tools.jobs.teleop import TeleopStatus, keys_help, run_teleop, status_text

    try:
        settings = settings_from_args(args)
    except UsageError as exc:
        return error_line(COMMAND, str(exc), EXIT_USAGE)
    try:
        fd = sys.stdin.fileno()
        tty = os.isatty(fd)
    except (AttributeError, OSError, ValueError):
        tty = False
    if not tty:
        return error_line(
            COMMAND, "stdin is not a terminal: teleop reads keys from a keyboard", EXIT_USAGE
        )
    status = StatusLine(min_interval_s=0.1)

    def show(s: TeleopStatus) -> None:
        status.update(status_text(s))

    try:
        with RawKeys(fd) as keys, status:
            emit(keys_help(settings))
            result = run_teleop(settings, keys.read, on_cycle=show if status.enabled else None)
    except UsageError as exc:
        return error_line(COMMAND, str(exc), EXIT_USAGE)
    except Exception as exc:  # a bug: still one line, the details in the debug log
        log.debug("p3dx teleop failed", exc_info=True)
        return error_line(COMMAND, f"internal error: {type(exc).__name__}: {exc}", EXIT_FAILURE)
    ok = result.exit_code == EXIT_OK
    lines = [f"teleop: {result.message if ok else 'stopped'}"]  # why: once, on stderr
    if result.out_dir is not None and result.out_dir.is_dir():
        names = ", ".join(sorted(p.name for p in result.out_dir.iterdir() if p.is_file()))
        lines.append(f"files: {result.out_dir}/ ({names})")
    emit(lines)
    if not ok:
        failed_run(COMMAND, result.message, args, builtin=settings.link.builtin)
    return result.exit_code


__all__ = ["add_arguments", "run", "settings_from_args"]
