"""``p3dx experiments``: the paper's three experiments with both laws, and its Table 2.

Layer: tools (the command line around the job :func:`tools.jobs.experiments.run_experiments`).
Runs the paper's experiments (section 4) — positioning to (2, 3) m for 40 s, the line
``(0.2 t, 1)`` for 30 s, the figure eight ``(sin 0.3t, cos 0.15t - 1)`` for 42 s — each with
the tanh law (Martins et al. 2008) and the fuzzy-gain law, through the built-in emulator in
lockstep on a pty: every run is :func:`tools.jobs.track.run_track`, the code path of
``p3dx track --lockstep``. Then it prints Table 2 next to the paper's real-robot values
(IAE in m·s, ITAE in m·s², peak point-of-interest speed in m/s) and writes, under ``--out``:

- one run directory per run (log.csv, capture.jsonl, summary.json), ``<n>-<task>-<law>/``;
- ``table.csv`` (one row per run) and ``table.md`` (the printed table, in Markdown);
- ``figures/``: the paper's Figs. 6–13 with both laws overlaid (with the [plot] extra).

A progress line is shown on a terminal and nothing when stdout is piped. Exit codes: 0 all
runs completed; 1 a run failed (the table still lists the others); 2 bad usage; 130 Ctrl-C.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from tools.jobs.experiments import run_experiments
from tools.jobs.session import (
    EXIT_FAILURE,
    EXIT_OK,
    EXIT_SIGINT,
    EXIT_USAGE,
    run_dir,
)
from tools.options import UsageError, add_options, experiments_options, resolve
from tools.term import (
    StatusLine,
    cli_message,
    column_0,
    emit_folded,
    error_line,
    live,
    loop_logs_quiet,
)

COMMAND = "experiments"


EPILOG = """examples:
  p3dx experiments                           Table 2: both laws, three paths
  p3dx experiments --dynamics no-laser --no-figures --out runs/nolaser
  p3dx experiments --faults drop=0.05 --no-record"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``--dynamics``, ``--faults``, the law options of ``p3dx track``, ``--out``, ..."""
    add_options(parser, experiments_options())


def run(args: argparse.Namespace) -> int:
    """``p3dx experiments``: 0 all completed, 1 a run failed, 2 bad usage, 130 Ctrl-C."""
    try:
        values = resolve(args, COMMAND, experiments_options())
    except UsageError as exc:
        return error_line(COMMAND, str(exc), EXIT_USAGE)
    out = Path(values["out"]) if values.get("out") else run_dir("runs", "experiments")
    if (out / "table.csv").exists():
        return error_line(COMMAND, f"{out} already holds a table.csv: choose another --out")
    progress = StatusLine(enabled=False if getattr(args, "quiet", False) else None)
    try:
        # the progress line is cleared, not left behind; each failed run's reason is said
        # once, at the end, not also as the loop's warning (-v shows those)
        with live(progress, keep=False), loop_logs_quiet(getattr(args, "verbose", 0)):
            try:
                result = run_experiments(
                    values,
                    out,
                    figures=values["figures"],
                    progress=progress.update if progress.enabled else None,
                )
            except KeyboardInterrupt:
                progress.cover_echo()  # the "^C" the terminal echoed, then the line is cleared
                raise
    except UsageError as exc:
        return error_line(COMMAND, str(exc), EXIT_USAGE)
    except KeyboardInterrupt:
        column_0(sys.stderr)  # over a "^C" echoed with no progress line drawn
        print(
            f"p3dx {COMMAND}: interrupted (the robot was stopped); runs so far in {out}/",
            file=sys.stderr,
        )
        return EXIT_SIGINT
    except OSError as exc:
        return error_line(COMMAND, f"cannot write to {out}: {exc.strerror or exc}", EXIT_FAILURE)
    print(result.table_text)
    print(f"runs, table.csv, table.md: {result.out_dir}/")
    if result.figures:
        kind = result.figures[0].suffix.lstrip(".").upper()
        print(f"figures: {result.figures[0].parent}/ ({len(result.figures)} {kind})")
    if result.figures_note:
        emit_folded([result.figures_note])
    print(f"wall time {result.wall_time_s:.1f} s")
    sys.stdout.flush()
    code = result.exit_code
    if code not in (EXIT_OK, EXIT_SIGINT):
        error_line(COMMAND, _failures(result.rows, builtin=values.get("port") is None), code)
        return EXIT_FAILURE if code <= 128 else code  # a signal keeps its 128 + N
    return code


def _failures(rows: Sequence[Any], *, builtin: bool) -> str:
    """``N of M runs failed: REASON (run, run); ...``: each reason once (the built-in
    emulator's pty path left out), so an 80-column line keeps the first reason whole."""
    by_reason: dict[str, list[str]] = {}
    for r in rows:
        if not r.ok:
            why = cli_message(r.message, builtin=builtin)
            by_reason.setdefault(why, []).append(r.out_dir.name)
    parts = [f"{why} ({', '.join(names)})" for why, names in by_reason.items()]
    failed = sum(len(names) for names in by_reason.values())
    return f"{failed} of {len(rows)} runs failed: " + "; ".join(parts)


__all__ = ["add_arguments", "run"]
