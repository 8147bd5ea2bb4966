"""``p3dx excite``: a safe identification run (steps, ramps and chirps in u and w).

Layer: tools (the command line): parse, resolve the settings, call the job
:func:`tools.jobs.excite.run_excite`, print where the run folder is. The law, its schedule
and its box guard are :mod:`controller.excite`. Exit codes: 0, 1 (robot/link failure), 2
(usage), 130, 143.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Mapping, Sequence

from controller.excite import ExciteLaw
from controller.loop import CycleRow
from tools.export import add_run_outputs, run_outputs
from tools.jobs.excite import ExciteSettings, run_excite
from tools.jobs.session import EXIT_FAILURE, EXIT_OK, EXIT_SIGINT, EXIT_USAGE, run_values
from tools.options import EXCITE_ALL, FAULTS_HELP, UsageError, add_options, resolve
from tools.term import (
    LiveWarnings,
    StatusLine,
    emit,
    error_line,
    failed_run,
    live,
    loop_logs_quiet,
    terminal_width,
    wrap,
)

log = logging.getLogger(__name__)

COMMAND = "excite"
#: Every option of ``p3dx excite``: link, built-in emulator, the run's own.
ALL_OPTIONS = EXCITE_ALL


EPILOG = f"""{FAULTS_HELP}

examples:
  p3dx excite --lockstep --duration 60       rehearse on the emulator
  p3dx excite --port /dev/ttyUSB0 --box 1.5 --v-max 0.25
  p3dx identify runs/*-excite                then fit the dynamics to the run"""


def status_text(row: CycleRow, law: ExciteLaw) -> str:
    """One cycle as a status line: time, battery, guard mode, pose, commands."""
    return "  ".join(status_fields(row, law))


def status_fields(
    row: CycleRow, law: ExciteLaw, duration_s: float | None = None, warnings: Sequence[str] = ()
) -> list[str]:
    """One cycle as status fields, most important first: time (of the duration), battery,
    live warnings, the guard's mode, pose, commands."""
    t = f"t {row.t_s:5.1f} s" if duration_s is None else f"t {row.t_s:5.1f}/{duration_s:.0f} s"
    return [
        t,
        f"{row.battery_v:4.1f} V",
        *warnings,
        law.guard.mode,
        f"x {row.x_m:+6.3f} y {row.y_m:+6.3f} m",
        f"u {row.u_cmd_m_s:+5.3f} m/s",
        f"w {row.w_cmd_rad_s:+5.3f} rad/s",
    ]


def settings_from_args(
    args: argparse.Namespace, *, environ: Mapping[str, str] | None = None
) -> ExciteSettings:
    """CLI > environment > TOML > defaults. Raises UsageError for bad values."""
    v = resolve(args, COMMAND, ALL_OPTIONS, environ=environ)
    return ExciteSettings(
        **run_values(v),
        v_max=v["v_max"],
        w_max=v["w_max"],
        box_m=v["box"],
        duration_s=v["duration"],
        seed=v["seed"],
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``p3dx excite``."""
    add_options(parser, ALL_OPTIONS)
    add_run_outputs(parser)


def run(args: argparse.Namespace) -> int:
    """``p3dx excite``: returns 0, 1 (robot/link failure), 2 (usage), 130 or 143."""
    try:
        settings = settings_from_args(args)
    except UsageError as exc:
        return error_line(COMMAND, str(exc), EXIT_USAGE)
    quiet = bool(getattr(args, "quiet", False))
    status = StatusLine(enabled=False if quiet else None)
    watch = LiveWarnings()

    def show(row: CycleRow, law: ExciteLaw) -> None:
        flags = watch.flags(row.t_s, row.battery_v, status, COMMAND)
        status.update(status_fields(row, law, settings.duration_s, flags))

    try:
        logs_quiet = loop_logs_quiet(getattr(args, "verbose", 0))
        with live(status), logs_quiet, run_outputs(args, COMMAND) as out:
            result = run_excite(settings, on_cycle=out.chain(None if quiet else show))
            if result.exit_code == EXIT_SIGINT:
                status.cover_echo()  # the "^C" the terminal echoed after the live line
    except UsageError as exc:
        return error_line(COMMAND, str(exc), EXIT_USAGE)
    except Exception as exc:  # a bug: still one line, the details in the debug log
        log.debug("p3dx excite failed", exc_info=True)
        return error_line(COMMAND, f"internal error: {type(exc).__name__}: {exc}", EXIT_FAILURE)
    summary = result.summary or {}
    connected = bool(summary.get("connected", True))
    width = terminal_width() - 1
    box = summary.get("excite") or {}
    ok = result.exit_code == EXIT_OK
    lines = wrap(f"excite: {result.message if ok else 'stopped'}", width)
    if box:
        lines += wrap(
            f"stayed within ±{max(box['max_abs_local_x_m'], box['max_abs_local_y_m']):.2f}"
            f" m of the start (box ±{settings.box_m / 2:g} m), "
            f"{box['returns_to_centre']} returns to the centre",
            width,
        )
    if result.out_dir is not None:
        lines += wrap(f"files: {result.out_dir}/", width)
        lines += wrap(f"next: p3dx identify {result.out_dir}", width)
    if ok or connected:
        emit(lines)  # a reader that went away does not change the run's outcome
    out.finish(result.out_dir)
    if not ok:
        failed_run(COMMAND, result.message, args, cut=not connected,
                   builtin=settings.link.builtin)  # fmt: skip
    return result.exit_code


__all__ = [
    "ALL_OPTIONS",
    "add_arguments",
    "run",
    "settings_from_args",
    "status_fields",
    "status_text",
]
