"""``p3dx identify RUN_DIR...``: fit the velocity dynamics θ1..θ6 to recorded runs.

Layer: tools (the command line around the job :func:`tools.jobs.identify.run_identify`; the
method is in :mod:`tools.jobs.identify` and :mod:`controller.identify`).

It prints θ with 95 % confidence intervals, R², residual RMS, the rows excluded and why,
then the held-out validation: the simulated-versus-measured velocity error of the fit and
of each built-in preset on data the fit did not see. It writes the TOML that
``--dynamics FILE.toml`` reads (``[dynamics] name, theta``; the fit report goes in an
``[identify]`` table that the loader ignores) only when every parameter was determined,
unless ``--fill PRESET`` supplies the missing ones (held at the preset's values in the fit).
Exit codes: 0 written (or printed), 1 unreadable data or unidentifiable parameters, 2 usage.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from controller import identify as ident
from p3dx.errors import ConfigError
from tools.jobs.identify import IdentifyError, IdentifyReport, run_identify, toml_text
from tools.jobs.session import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from tools.options import UsageError, argtype, check_input_path, to_auto, to_float, to_int
from tools.term import emit_folded, error_line

COMMAND = "identify"


def _fmt(x: float | None, spec: str = ".4g") -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, spec)


def report_lines(report: IdentifyReport) -> list[str]:
    """The human report, one string per line."""
    res = report.result
    out = []
    n_sips = sum(r.sips for r in report.runs)
    out.append(
        f"identify: {len(report.runs)} run(s), {n_sips} SIPs, {report.rows} intervals "
        f"({report.held_out_rows} held out for validation)"
    )
    for r in report.runs:
        for note in r.notes:
            out.append(f"  {r.path}: {note}")
    noise = (
        ""
        if math.isnan(res.noise_m_s)
        else (f", chosen for a velocity noise of {res.noise_m_s * 1000:.2g} mm/s")
    )
    est = (
        "least squares, refined by instrumental variables (simulated regressors)"
        if res.estimator == "iv"
        else "least squares"
    )
    out.append(f"method: inverse form averaged over {res.window} SIP interval(s){noise}; {est}")
    out.append("parameter   value        95 % confidence interval      std error")
    for n in ident.THETA_NAMES:
        e = res.estimate(n)
        unit = ident.THETA_UNITS[n]
        if e.value is not None and e.stderr is not None:
            ci = e.ci95
            assert ci is not None
            out.append(
                f"{n:<10}  {e.value:+.5f}    [{ci[0]:+.5f}, {ci[1]:+.5f}] {unit:<9}  {e.stderr:.2g}"
            )
        else:
            filled = (
                f" (filled from the preset: {report.filled[n]:g})" if n in report.filled else ""
            )
            out.append(f"{n:<10}  unidentifiable: {e.reason}{filled}")
    for fit in (res.u, res.w):
        excl = ", ".join(f"{v} {k}" for k, v in fit.excluded.items() if v)
        rounding = ", widened for the SIP rounding" if any(
            p.rounding_se > 0 for p in fit.parameters) else ""  # fmt: skip
        out.append(
            f"{fit.equation} equation: {fit.n_rows} rows, R² {_fmt(fit.r2, '.5f')}, "
            f"residual RMS {_fmt(fit.rms)} {'m/s' if fit.equation == 'u' else 'rad/s'}, "
            f"lag-1 autocorrelation {_fmt(fit.rho1, '+.2f')} (Newey–West standard "
            f"errors, {fit.hac_lag} lags{rounding}); excluded: {excl or 'none'}"
        )
    if report.validation:
        out.append(
            "validation on held-out data (simulated from the measured start of each "
            "held-out stretch, along the recorded commands):"
        )
        out.append("  model       u RMS m/s   w RMS rad/s   u NRMSE   w NRMSE")
        for v in report.validation:
            out.append(
                f"  {v.model:<10}  {_fmt(v.rms_u_m_s, '.4f'):>9}   "
                f"{_fmt(v.rms_w_rad_s, '.4f'):>11}   {_fmt(v.nrmse_u, '.3f'):>7}   "
                f"{_fmt(v.nrmse_w, '.3f'):>7}"
            )
    return out


EPILOG = """examples:
  p3dx identify runs/20250101-120000-excite
  p3dx identify runs/*-excite --out mybot.toml --name mybot
  p3dx identify runs/a-excite runs/b-excite --holdout 0.25"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``p3dx identify``."""
    parser.add_argument(
        "runs",
        nargs="+",
        metavar="RUN_DIR",
        help="run directories (or capture.jsonl files) recorded by p3dx excite or track",
    )
    parser.add_argument(
        "--out",
        metavar="FILE.toml",
        default=None,
        help="write the fitted dynamics here (for --dynamics FILE.toml)",
    )
    parser.add_argument(
        "--name", default=None, help="the dynamics' name in the file (default: the file's stem)"
    )
    parser.add_argument(
        "--holdout",
        type=argtype(to_float(lo=0.0, hi=0.5)),
        default=1 / 3,
        metavar="FRACTION",
        help="share of the data held out for validation, in interleaved "
        "blocks (default 0.33; 0 = none)",
    )
    parser.add_argument(
        "--block",
        type=argtype(to_float(lo=0.1, hi=3600.0)),
        default=6.0,
        metavar="S",
        help="length of the hold-out blocks, s (default 6)",
    )
    parser.add_argument(
        "--window",
        type=argtype(to_auto(to_int(lo=1, hi=50))),
        default=None,
        metavar="auto|N",
        help="smoothing differentiator length in SIP intervals (default auto: "
        "1 on clean data, 3-5 on noisy wheel speeds)",
    )
    parser.add_argument(
        "--estimator",
        choices=("iv", "ls"),
        default="iv",
        help="iv (default): least squares refined by instrumental variables; "
        "ls: plain least squares",
    )
    parser.add_argument(
        "--fill",
        metavar="PRESET",
        default=None,
        help="take parameters the data cannot determine from this preset "
        "(laser, no-laser, laut or a .toml file)",
    )
    parser.add_argument(
        "--command-delay",
        type=argtype(to_auto(to_float(lo=-0.1, hi=0.1))),
        default=None,
        metavar="auto|S",
        help="extra delay before a command acts on the robot, s, on top of "
        "the line's transmission time (default auto: estimated from the "
        "data, 0 for lockstep captures)",
    )
    parser.add_argument(
        "--json", metavar="FILE", default=None, help="also write the full report as JSON"
    )


def run(args: argparse.Namespace) -> int:
    """``p3dx identify``: 0 done, 1 unusable data or unidentifiable parameters, 2 usage."""
    if args.out is not None and not str(args.out).lower().endswith(".toml"):
        return error_line(COMMAND, f"--out {args.out}: the file must end in .toml", EXIT_USAGE)
    try:
        for p in args.runs:
            check_input_path(p, "run")
    except UsageError as exc:
        return error_line(COMMAND, str(exc), EXIT_USAGE)
    try:
        report = run_identify(
            args.runs,
            holdout=args.holdout,
            block_s=args.block,
            window=args.window,
            estimator=args.estimator,
            fill=args.fill,
            command_delay_s=args.command_delay,
        )
    except ConfigError as exc:
        return error_line(COMMAND, str(exc), EXIT_USAGE)
    except (IdentifyError, ValueError) as exc:
        return error_line(COMMAND, str(exc), EXIT_FAILURE)
    emit_folded(report_lines(report))  # on a terminal, long lines wrap at spaces
    if args.json:
        try:
            Path(args.json).write_text(
                json.dumps(report.as_dict(), indent=2) + "\n", encoding="utf-8"
            )
        except OSError as exc:
            return error_line(
                COMMAND, f"cannot write {args.json}: {exc.strerror or exc}", EXIT_FAILURE
            )
    missing = [n for n in report.result.unidentifiable if n not in report.filled]
    if missing:
        return error_line(
            COMMAND,
            f"{', '.join(missing)} cannot be determined from these runs (see above): "
            "record a run with more excitation (p3dx excite) or pass --fill PRESET; "
            + ("no file written" if args.out else "nothing to write"),
            EXIT_FAILURE,
        )
    if args.out is not None:
        out = Path(args.out)
        name = args.name or out.stem
        try:
            out.write_text(toml_text(report, name), encoding="utf-8")
        except OSError as exc:
            return error_line(COMMAND, f"cannot write {out}: {exc.strerror or exc}", EXIT_FAILURE)
        emit_folded([f"wrote {out} (use: --dynamics {out})"])
    sys.stdout.flush()
    return EXIT_OK


__all__ = ["add_arguments", "report_lines", "run"]
