"""``p3dx track``: the 10 Hz tracking run on a robot or on the built-in emulator.

Layer: tools (the command line): parse, resolve the settings (command line > environment >
TOML > defaults), call the job :func:`tools.jobs.track.run_track`, print its one-line
summary. Without ``--port`` the built-in emulator is started on a pty in this process and
driven through the same serial code path as a robot.

Exit codes: 0 completed; 1 robot or link failure, or a log.csv / summary.json that cannot be
written (one line: "link lost ...", "e-stop pressed ...", "cannot write ..."); 2 bad usage;
130 Ctrl-C; 143 SIGTERM (also when the signal came while a completed run was stopping).
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Mapping

from controller.loop import CycleRow, Terminated, describe_signal, signal_exit_code
from tools.export import add_run_outputs, run_outputs
from tools.jobs.session import (
    EXIT_FAILURE,
    EXIT_OK,
    EXIT_SIGINT,
    EXIT_USAGE,
    run_values,
)
from tools.jobs.track import TrackResult, TrackSettings, prepare, run_track, status_fields
from tools.options import FAULTS_HELP, TRACK_ALL, UsageError, add_options, resolve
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

COMMAND = "track"
#: Seconds between two redraws of the live status line.
STATUS_INTERVAL_S = 0.25
#: Every option of ``p3dx track``: link, built-in emulator, the run's own.
ALL_OPTIONS = TRACK_ALL


EPILOG = f"""{FAULTS_HELP}

examples:
  p3dx track --lockstep                      the eight on the emulator, fast
  p3dx track --port /dev/ttyUSB0 --trajectory line --controller tanh
  p3dx track --lockstep --faults battery=10.5@6,drop=0.1 --trajectory line"""


def settings_from_args(
    args: argparse.Namespace, *, environ: Mapping[str, str] | None = None
) -> TrackSettings:
    """Resolve CLI > environment > TOML > defaults into :class:`TrackSettings`.

    Raises:
        UsageError: bad config file, environment value or option combination.
    """
    v = resolve(args, COMMAND, ALL_OPTIONS, environ=environ)
    return TrackSettings(
        **run_values(v),
        controller=v["controller"],
        trajectory=v["trajectory"],
        duration_s=v["duration"],
        a=v["a"],
        tv_max=v["tv_max"],
        rv_max=v["rv_max"],
        v_pos=v["v_pos"],
        eta=tuple(v["eta"]),
        a1=v["a1"],
        tanh_k=v["tanh_k"],
        tanh_l=v["tanh_l"],
        force=v["force"],
        reset_odometry=v["reset_odometry"],
    )


def _summary_lines(result: TrackResult, settings: TrackSettings, width: int = 79) -> list[str]:
    """The run's outcome in lines that fit ``width`` columns: what happened, the figures,
    the faults (one per line), where the files are."""
    s = result.summary or {}
    iae, itae = s.get("iae_m_s"), s.get("itae_m_s2")
    peaks = s.get("peak_speeds_m_s") or {}
    ok = result.exit_code == EXIT_OK
    # a failure's reason goes to stderr once (run() prints it); here only that it failed
    what = result.message if ok else f"stopped after {s.get('cycles_logged', 0)} cycles"
    lines = wrap(f"{settings.trajectory}/{settings.controller}: {what}", width)
    figures = []
    if iae is not None:
        figures.append(f"IAE {iae:.4g} m s")
        figures.append(f"ITAE {itae:.4g} m s^2")
    if s.get("cycles_logged") and isinstance(peaks, Mapping) and peaks.get("poi_measured"):
        figures.append(f"peak {peaks['poi_measured']:.3f} m/s")
    lost = s.get("sips_lost_in_loop")
    if lost:
        figures.append(f"{lost} SIPs lost")
    if figures:
        joined = ", ".join(figures)
        if len(lines) == 1 and len(lines[0]) + 2 + len(joined) <= width:
            lines[0] += "; " + joined
        else:
            lines.extend(wrap(joined, width))
    for fault in _faults_to_show(s.get("faults_seen"), result.message):
        lines.extend(wrap(f"fault: {fault}", width))
    if result.out_dir is not None:
        names = ", ".join(sorted(p.name for p in result.out_dir.iterdir() if p.is_file()))
        lines.extend(wrap(f"files: {result.out_dir}/ ({names})", width))
    return lines


def _faults_to_show(faults: object, message: str) -> list[str]:
    """The faults worth the summary line: not the exit reason again, not the lost SIPs."""
    if not isinstance(faults, list):
        return []
    out = []
    for f in faults:
        if not isinstance(f, str) or "SIPs lost" in f:
            continue
        base = f.rsplit(" (t=", 1)[0]
        if base and base in message:
            continue
        out.append(f)
    return out


# --- the CLI ---------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``p3dx track`` (all default to None: precedence is resolved later)."""
    add_options(parser, ALL_OPTIONS)
    add_run_outputs(parser)


def run(args: argparse.Namespace) -> int:
    """``p3dx track``: returns 0, 1 (robot/link failure), 2 (usage), 130 or 143."""
    try:
        settings = settings_from_args(args)
        plan = prepare(settings)
    except UsageError as exc:
        return error_line(COMMAND, str(exc), EXIT_USAGE)
    quiet = bool(getattr(args, "quiet", False))
    # 4 redraws a second: an 80-column line at 10 Hz is flicker and CPU, not information
    status = StatusLine(enabled=False if quiet else None, min_interval_s=STATUS_INTERVAL_S)
    watch = LiveWarnings()
    duration = plan.duration_s

    def show(row: CycleRow) -> None:
        flags = watch.flags(row.t_s, row.battery_v, status, COMMAND)
        if status.enabled:  # the fields are formatted only when the line is drawn
            status.update(lambda: status_fields(row, duration, flags))

    try:
        logs_quiet = loop_logs_quiet(getattr(args, "verbose", 0))
        with live(status), logs_quiet, run_outputs(args, COMMAND) as out:
            result = run_track(settings, on_cycle=out.chain(None if quiet else show))
            if result.exit_code == EXIT_SIGINT:
                status.cover_echo()  # the "^C" the terminal echoed after the live line
    except UsageError as exc:
        return error_line(COMMAND, str(exc), EXIT_USAGE)
    except KeyboardInterrupt:  # before the robot was reached: nothing to stop
        return error_line(COMMAND, "interrupted (Ctrl-C) before the run started", EXIT_SIGINT)
    except Terminated as exc:
        return error_line(COMMAND, f"{describe_signal(exc.signum)} before the run started",
                          signal_exit_code(exc.signum))  # fmt: skip
    except Exception as exc:  # a bug: still one line, the details in the debug log
        log.debug("p3dx track failed", exc_info=True)
        return error_line(COMMAND, f"internal error: {type(exc).__name__}: {exc}", EXIT_FAILURE)
    # a reader that went away (`p3dx track ... | head`) does not change the run's outcome
    connected = bool((result.summary or {}).get("connected", True))
    if result.exit_code == EXIT_OK or connected:
        emit(_summary_lines(result, settings, terminal_width() - 1))
    out.finish(result.out_dir)
    if result.exit_code != EXIT_OK:
        failed_run(COMMAND, result.message, args, cut=not connected,
                   builtin=settings.link.builtin)  # fmt: skip
    return result.exit_code


__all__ = ["ALL_OPTIONS", "add_arguments", "run", "settings_from_args"]
