"""The experiments job: the paper's three experiments with both laws, and its Table 2
(``p3dx experiments`` is its CLI).

Layer: tools.jobs (orchestration; prints nothing). Runs the paper's experiments (section 4) —
positioning to (2, 3) m for 40 s, the line ``(0.2 t, 1)`` for 30 s, the figure eight
``(sin 0.3t, cos 0.15t - 1)`` for 42 s — each with the tanh law (Martins et al. 2008) and
the fuzzy-gain law, through the built-in emulator in lockstep on a pty: every run is
:func:`tools.jobs.track.run_track`, the code path of ``p3dx track --lockstep``. Then it
formats Table 2 next to the paper's real-robot values (IAE in m·s, ITAE in m·s², peak
point-of-interest speed in m/s) and writes, under the output directory:

- one run directory per run (log.csv, capture.jsonl, summary.json), ``<n>-<task>-<law>/``;
- ``table.csv`` (one row per run) and ``table.md`` (the table, in Markdown);
- ``figures/``: the paper's Figs. 6–13 with both laws overlaid (with the [plot] extra).
"""

from __future__ import annotations

import csv
import io
import logging
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controller.loop import Terminated
from tools.jobs.session import EXIT_OK, EXIT_SIGINT, LinkSettings
from tools.options import UsageError

log = logging.getLogger(__name__)

#: The laws in the order the paper's Table 2 lists them: fixed saturation, then fuzzy gains.
CONTROLLERS = ("tanh", "fuzzy")


@dataclass(frozen=True)
class Experiment:
    """One of the paper's experiments (section 4) and its Table 2 / Fig. 7 values.

    ``paper_iae``/``paper_itae``/``paper_peak`` map a law to the real-robot value (m·s,
    m·s², m/s); a missing key means the paper gives none.
    """

    number: int
    trajectory: str
    task: str
    figures: Mapping[str, int]
    paper_iae: Mapping[str, float]
    paper_itae: Mapping[str, float]
    paper_peak: Mapping[str, float]


EXPERIMENTS: tuple[Experiment, ...] = (
    Experiment(1, "positioning", "positioning to (2, 3) m",
               {"path": 6, "speed": 7, "error": 8, "vx_ex": 9},
               {"tanh": 51.4, "fuzzy": 19.0}, {"tanh": 499.9, "fuzzy": 64.6},
               {"tanh": 0.142, "fuzzy": 0.426}),
    Experiment(2, "line", "line xD = 0.2 t, yD = 1",
               {"path": 10, "error": 11},
               {"tanh": 5.3, "fuzzy": 2.4}, {"tanh": 18.5, "fuzzy": 3.5}, {}),
    Experiment(3, "eight", "eight xD = sin 0.3t, yD = cos 0.15t - 1",
               {"path": 12, "error": 13},
               {"tanh": 1.07, "fuzzy": 1.01}, {"tanh": 28.83, "fuzzy": 24.79}, {}),
)  # fmt: skip


@dataclass(frozen=True)
class RunRow:
    """One run's line of the table: what ran, where its files are, and its figures."""

    experiment: Experiment
    controller: str
    out_dir: Path
    exit_code: int
    message: str
    iae: float | None
    itae: float | None
    peak_speed: float | None
    final_error: float | None
    duration_s: float | None = None
    window_s: tuple[float, float] | None = None
    #: IAE (m·s) and ITAE (m·s²) of the point of interest's true path (the emulator's true
    #: pose, log.csv's truth columns) over the same window; None without truth columns
    iae_true: float | None = None
    itae_true: float | None = None

    @property
    def ok(self) -> bool:
        """The run completed."""
        return self.exit_code == EXIT_OK


@dataclass(frozen=True)
class ExperimentsResult:
    """Everything ``p3dx experiments`` produced."""

    out_dir: Path
    rows: tuple[RunRow, ...]
    table_text: str
    files: tuple[Path, ...]
    figures: tuple[Path, ...]
    figures_note: str | None
    wall_time_s: float

    @property
    def exit_code(self) -> int:
        """0 if every run completed, else the first failure's code."""
        for r in self.rows:
            if not r.ok:
                return r.exit_code
        return EXIT_OK

    def row(self, number: int, controller: str) -> RunRow:
        """The row of experiment ``number`` and ``controller``. Raises KeyError."""
        for r in self.rows:
            if r.experiment.number == number and r.controller == controller:
                return r
        raise KeyError((number, controller))


def _num(summary: Mapping[str, Any] | None, *keys: str) -> float | None:
    node: Any = summary
    for k in keys:
        if not isinstance(node, Mapping):
            return None
        node = node.get(k)
    return float(node) if isinstance(node, int | float) and math.isfinite(node) else None


def track_settings(
    values: Mapping[str, Any], exp: Experiment, controller: str, out_dir: Path
) -> Any:
    """The :class:`tools.jobs.track.TrackSettings` of one run: lockstep on the built-in
    emulator."""
    from tools.jobs.track import TrackSettings

    world = {k: values[k] for k in ("room", "map", "pose", "odometry")
             if values.get(k) is not None}  # fmt: skip
    link = LinkSettings(lockstep=True, dynamics=values.get("dynamics") or "laser",
                        faults=values.get("faults") or "", seed=int(values.get("seed") or 0),
                        **world)  # fmt: skip
    law = {k: values[k] for k in ("a", "tv_max", "rv_max", "v_pos", "a1", "tanh_k", "tanh_l")
           if values.get(k) is not None}  # fmt: skip
    if values.get("eta") is not None:
        law["eta"] = tuple(values["eta"])
    if values.get("stale") is not None:
        law["stale_s"] = values["stale"]
    if values.get("force"):
        law["force"] = True
    duration = (values.get("durations") or {}).get(exp.trajectory)
    if duration is not None:
        law["duration_s"] = float(duration)
    return TrackSettings(
        link=link,
        controller=controller,
        trajectory=exp.trajectory,
        out=out_dir,
        record=bool(values.get("record", True)),
        **law,
    )


def run_experiments(
    values: Mapping[str, Any],
    out_dir: Path,
    *,
    progress: Callable[..., object] | None = None,
    figures: bool = True,
    experiments: Sequence[Experiment] = EXPERIMENTS,
    controllers: Sequence[str] = CONTROLLERS,
) -> ExperimentsResult:
    """Run every experiment with every law and write the table and the figures.

    ``values`` holds the settings by option key (all optional: ``dynamics``, ``faults``,
    the law options of ``p3dx track`` — ``a``, ``tv_max``, ``rv_max``, ``v_pos``, ``eta``,
    ``a1``, ``tanh_k``, ``tanh_l``, ``stale``, ``force`` — ``record``, ``durations`` (run
    length in s by experiment name, :data:`tools.options.EXPERIMENT_NAMES`), ``windows``
    (IAE/ITAE window ``(t1, t2)`` in s from the start by name, either end None) and
    ``path_panels`` (Figs. 6, 10, 12 also one panel per law)). Robot/link failures of a
    run are reported in its row. ``progress`` is called like
    :meth:`tools.term.StatusLine.update`: ``progress(text, force=True)`` when a run starts,
    ``progress(text)`` every cycle.

    Raises:
        UsageError: bad law settings, or a run directory that already holds a log.csv.
        KeyboardInterrupt: Ctrl-C (the run in progress has stopped its robot first).
    """
    from tools.jobs.track import prepare, run_track

    t_wall = time.monotonic()
    plan = [(exp, ctrl) for exp in experiments for ctrl in controllers]
    windows: Mapping[str, tuple[float | None, float | None]] = values.get("windows") or {}
    for exp, ctrl in plan:  # refuse bad settings before anything runs
        checked = prepare(track_settings(values, exp, ctrl, out_dir / "check"))
        t1, t2 = windows.get(exp.trajectory, (None, None))
        end = checked.duration_s
        if (t2 is not None and t2 > end + 1e-9) or (t1 is not None and t1 >= end):
            raise UsageError(
                f"--window {exp.trajectory}={_span(t1, t2)}: the run is {end:g} s long; give "
                f"--duration {exp.trajectory}=S to run longer"
            )
    out_dir.mkdir(parents=True, exist_ok=True)
    rows: list[RunRow] = []
    for k, (exp, ctrl) in enumerate(plan, start=1):
        name = f"{exp.number}-{exp.trajectory}-{ctrl}"
        settings = track_settings(values, exp, ctrl, out_dir / name)
        duration = prepare(settings).duration_s
        head = f"[{k}/{len(plan)}] experiment {exp.number} {exp.trajectory:<11} {ctrl:<5}"
        on_cycle = None
        if progress is not None:
            on_cycle = _Progress(progress, head, duration)
            progress(head, force=True)
        result = run_track(settings, on_cycle=on_cycle)
        s = result.summary
        iae, itae = _num(s, "iae_m_s"), _num(s, "itae_m_s2")
        t1, t2 = windows.get(exp.trajectory, (None, None))
        run_out = result.out_dir or settings.out
        window: tuple[float, float] | None = None
        if s is not None:
            span = s.get("metric_window_s") or [None, None]
            lo, hi = (span[0] if t1 is None else t1), (span[1] if t2 is None else t2)
            # a run stopped before its first cycle (Ctrl-C at once) has no window
            window = (float(lo), float(hi)) if lo is not None and hi is not None else None
        if (t1 is not None or t2 is not None) and s is not None and run_out is not None:
            from controller import runfolder

            try:
                w = runfolder.summary_from_log(run_out / runfolder.LOG_NAME, t1=t1, t2=t2)
                iae, itae = _num(w, "iae_m_s"), _num(w, "itae_m_s2")
                span = w.get("metric_window_s")
                if isinstance(span, list) and None not in span:
                    window = (float(span[0]), float(span[1]))
            except (OSError, ValueError, KeyError):
                iae = itae = None
        iae_true = itae_true = None
        if s is not None and run_out is not None and result.exit_code == EXIT_OK:
            iae_true, itae_true = true_figures(run_out, a=_num(s, "settings", "a_m"),
                                               t1=t1, t2=t2)  # fmt: skip
        rows.append(RunRow(
            experiment=exp, controller=ctrl, out_dir=run_out,
            exit_code=result.exit_code, message=result.message,
            iae=iae, itae=itae,
            peak_speed=_num(s, "peak_speeds_m_s", "poi_measured"),
            final_error=_num(s, "final_error_m"), duration_s=duration, window_s=window,
            iae_true=iae_true, itae_true=itae_true,
        ))  # fmt: skip
        if result.exit_code == EXIT_SIGINT:
            raise KeyboardInterrupt
        if result.exit_code > 128:  # another signal: the robot is stopped; no further experiment
            raise Terminated(signum=result.exit_code - 128)
    if progress is not None:
        progress("drawing figures..." if figures else "", force=True)
    dynamics = str(values.get("dynamics") or "laser")
    # the true-pose figures only when the odometry errs (perfect: they repeat the SIPs')
    truth = _odometry_errs(values.get("odometry"))
    text = format_table(rows, dynamics=dynamics, truth=truth)
    files = write_tables(rows, out_dir, dynamics=dynamics, truth=truth)
    figs: tuple[Path, ...] = ()
    note: str | None = None
    if figures:
        figs, note = draw_figures(rows, out_dir / "figures",
                                  style=str(values.get("style") or "screen"),
                                  titles=values.get("titles"),
                                  panels=bool(values.get("path_panels")))  # fmt: skip
    return ExperimentsResult(
        out_dir, tuple(rows), text, files, figs, note, time.monotonic() - t_wall
    )


def true_figures(
    run_dir: Path, *, a: float | None, t1: float | None = None, t2: float | None = None
) -> tuple[float | None, float | None]:
    """IAE (m·s) and ITAE (m·s²) of a run's point of interest against the emulator's true
    pose (log.csv's ``x_true_m, y_true_m, psi_true_rad``, each row its own SIP's truth),
    over ``[t1, t2]`` as the reported ones: what the robot really tracked, where the
    reported IAE sees only what its odometry believes. ``(None, None)`` for a log without
    truth columns (a robot's) or without ``a``.
    """
    import numpy as np

    from controller import metrics, runfolder

    if a is None:
        return None, None
    try:
        cols = runfolder.read_log(run_dir / runfolder.LOG_NAME).columns
    except (OSError, ValueError):
        return None, None
    need = ("t_s", "xd_m", "yd_m", "x_true_m", "y_true_m", "psi_true_rad")
    if not all(k in cols for k in need) or cols["t_s"].size == 0:
        return None, None
    psi = cols["psi_true_rad"]
    e = np.hypot(cols["x_true_m"] + a * np.cos(psi) - cols["xd_m"],
                 cols["y_true_m"] + a * np.sin(psi) - cols["yd_m"])  # fmt: skip
    t = cols["t_s"]
    return metrics.iae(t, e, t1, t2), metrics.itae(t, e, t1, t2)


def _odometry_errs(spec: object) -> bool:
    """Whether the emulator's odometry has an error model (not none, off or perfect)."""
    from p3dx.emulator import load_odometry
    from p3dx.errors import ConfigError

    try:
        return spec is not None and load_odometry(str(spec)) is not None
    except ConfigError:
        return True  # the runs would have refused it; say so in the table, not here


class _Progress:
    """``on_cycle`` for one run: the run's place in the plan, its time and |E|."""

    def __init__(self, status: Callable[..., object], head: str, duration_s: float) -> None:
        self.status = status
        self.head = head
        self.duration_s = duration_s

    def __call__(self, row: Any) -> None:
        self.status(f"{self.head}  t {row.t_s:5.1f}/{self.duration_s:g} s  |E| {row.e_m:6.3f} m")


# --- the table -------------------------------------------------------------------------------
def _fmt(value: float | None, digits: int) -> str:
    return "failed" if value is None else f"{value:.{digits}f}"


def _cell(ours: float | None, paper: float | None, digits: int) -> str:
    text = _fmt(ours, digits)
    return f"{text} ({paper!r})" if paper is not None else text


#: The metric blocks of Table 2: (header prefix, RunRow attribute, digits, true-pose attribute).
_METRICS = (("IAE", "iae", 2, "iae_true"), ("ITAE", "itae", 2, "itae_true"),
            ("peak speed", "peak_speed", 3, None))  # fmt: skip
_PAPER = {"iae": "paper_iae", "itae": "paper_itae", "peak_speed": "paper_peak"}


def _table_cells(rows: Sequence[RunRow], truth: bool = False) -> tuple[list[str], list[list[str]]]:
    """Header and one line per experiment: name, run / window, then per metric each law's
    value with the paper's in brackets (and with ``truth`` the value against the true pose
    after it, ``IAE tanh true``)."""
    header = ["experiment", "run / window s"]
    for metric, _, _, true_attr in _METRICS:
        for ctrl in CONTROLLERS:
            header.append(f"{metric} {ctrl}")
            if truth and true_attr is not None:
                header.append(f"{metric} {ctrl} true")
    by_exp: dict[int, dict[str, RunRow]] = {}
    exps: dict[int, Experiment] = {}
    for r in rows:
        by_exp.setdefault(r.experiment.number, {})[r.controller] = r
        exps[r.experiment.number] = r.experiment
    body: list[list[str]] = []
    for n in sorted(by_exp):
        exp, got = exps[n], by_exp[n]
        line = [f"{n} {exp.trajectory}", _run_window(list(got.values()))]
        for _, what, digits, true_attr in _METRICS:
            paper: Mapping[str, float] = getattr(exp, _PAPER[what])
            for ctrl in CONTROLLERS:
                run = got.get(ctrl)
                ours = None if run is None else getattr(run, what)
                line.append(_cell(ours, paper.get(ctrl), digits))
                if truth and true_attr is not None:
                    line.append(_fmt(None if run is None else getattr(run, true_attr), digits))
        body.append(line)
    return header, body


def _span(t1: float | None, t2: float | None) -> str:
    return f"{'' if t1 is None else f'{t1:g}'}:{'' if t2 is None else f'{t2:g}'}"


def _run_window(runs: Sequence[RunRow]) -> str:
    """``42 / 0–41.9``: the run length and the IAE/ITAE window of an experiment's runs."""
    durations = {round(r.duration_s, 6) for r in runs if r.duration_s is not None}
    windows = {(round(r.window_s[0], 1), round(r.window_s[1], 1)) for r in runs
               if r.window_s is not None}  # fmt: skip
    run = "/".join(f"{d:g}" for d in sorted(durations)) or "?"
    win = "/".join(f"{a:g}–{b:g}" for a, b in sorted(windows)) or "?"
    return f"{run} / {win}"


def _verdict(rows: Sequence[RunRow], true: bool = False) -> str:
    """How many experiments the fuzzy law wins in both IAE and ITAE (``true``: the figures
    against the true pose)."""
    iae, itae = ("iae_true", "itae_true") if true else ("iae", "itae")
    wins = 0
    total = 0
    for exp in {r.experiment.number: r.experiment for r in rows}.values():
        got = {r.controller: r for r in rows if r.experiment.number == exp.number}
        t, f = got.get("tanh"), got.get("fuzzy")
        if t is None or f is None:
            continue
        total += 1
        got_t, got_f = (getattr(t, iae), getattr(t, itae)), (getattr(f, iae), getattr(f, itae))
        if None not in (*got_t, *got_f) and got_f[0] < got_t[0] and got_f[1] < got_t[1]:
            wins += 1
    text = f"fuzzy below tanh in both IAE and ITAE on {wins} of {total} experiments"
    return f"true pose: {text}" if true else text


def _caption(dynamics: str, sep: str = "\n", truth: bool = False) -> str:
    true = (" \"true\": against the emulator's true pose, not the odometry's (the same "
            "window)." if truth else "")  # fmt: skip
    return (
        f"Table 2 on the emulator (dynamics {dynamics}, lockstep); in brackets the "
        f"paper's real-robot values.{sep}IAE in m·s, ITAE in m·s², peak "
        f"point-of-interest speed in m/s; run length and IAE/ITAE window in s (the paper "
        f"states neither).{true}"
    )


def format_table(
    rows: Sequence[RunRow], *, dynamics: str = "laser", width: int = 79, truth: bool = False
) -> str:
    """Table 2 for a terminal: one block per metric (IAE, ITAE, peak speed), a row per
    experiment, ours with the paper's value in brackets (with ``truth``, the IAE and ITAE
    against the emulator's true pose next to each), plus a verdict; every line fits
    ``width`` columns (the full one-row-per-experiment table is table.md / table.csv)."""
    import textwrap

    header, body = _table_cells(rows, truth)
    out = textwrap.wrap(_caption(dynamics, " ", truth), width)
    prefixes = tuple(f"{m} " for m, *_ in _METRICS)
    # the row's name, with the run / window column when there is one (a window of a run)
    extra = [i for i, h in enumerate(header) if i and not h.startswith(prefixes)]
    names = [" ".join([b[0], *(b[i] for i in extra if b[i])]) for b in body]
    name_w = max(len(n) for n in [*names, "experiment"])
    units = {"IAE": "IAE, m·s", "ITAE": "ITAE, m·s²", "peak speed": "peak speed, m/s"}
    for metric, *_ in _METRICS:
        title = units[metric]
        idx = [i for i, h in enumerate(header) if h.startswith(f"{metric} ")]
        heads = [header[i][len(metric) + 1 :] for i in idx]
        cols = [[b[i] for b in body] for i in idx]
        col_w = [max(len(h), *(len(c) for c in col)) for h, col in zip(heads, cols, strict=True)]
        out.append("")
        titles = [h.rjust(w) for h, w in zip(heads, col_w, strict=True)]
        out.append("  ".join([title.ljust(name_w), *titles]))
        for i, name in enumerate(names):
            cells = [cols[k][i].rjust(col_w[k]) for k in range(len(idx))]
            out.append("  ".join([name.ljust(name_w), *cells]).rstrip())
    out.append("")
    out.append(_verdict(rows))
    if truth:
        out.append(_verdict(rows, true=True))
    return "\n".join(out)


def format_markdown(rows: Sequence[RunRow], *, dynamics: str = "laser", truth: bool = False) -> str:
    """Table 2 as a Markdown table (what table.md holds); ``truth`` as :func:`format_table`."""
    header, body = _table_cells(rows, truth)
    out = [
        "# Table 2 of the paper, reproduced by p3dx experiments",
        "",
        _caption(dynamics, " ", truth),
        "",
        "| " + " | ".join(header) + " |",
        "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|",
    ]
    out += ["| " + " | ".join(b) + " |" for b in body]
    out += ["", _verdict(rows) + ".", ""]
    if truth:
        out[-1:] = [_verdict(rows, true=True) + ".", ""]
    out += ["Runs: " + ", ".join(f"`{r.out_dir.name}/`" for r in rows), ""]
    return "\n".join(out)


CSV_COLUMNS = ("experiment", "trajectory", "controller", "iae_m_s", "itae_m_s2",
               "peak_poi_speed_m_s", "final_error_m", "paper_iae_m_s", "paper_itae_m_s2",
               "paper_peak_poi_speed_m_s", "exit_code", "run_dir", "duration_s",
               "window_t1_s", "window_t2_s", "true_iae_m_s", "true_itae_m_s2")  # fmt: skip


def format_csv(rows: Sequence[RunRow]) -> str:
    """One line per run (CSV_COLUMNS); empty cells where there is no value (``true_*``: the
    IAE and ITAE against the emulator's true pose, whenever the log has its columns)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)

    def cell(v: float | None) -> str:
        return "" if v is None else repr(float(v))

    for r in rows:
        e = r.experiment
        w.writerow([e.number, e.trajectory, r.controller, cell(r.iae), cell(r.itae),
                    cell(r.peak_speed), cell(r.final_error), cell(e.paper_iae.get(r.controller)),
                    cell(e.paper_itae.get(r.controller)), cell(e.paper_peak.get(r.controller)),
                    r.exit_code, r.out_dir.name, cell(r.duration_s),
                    cell(None if r.window_s is None else r.window_s[0]),
                    cell(None if r.window_s is None else r.window_s[1]),
                    cell(r.iae_true), cell(r.itae_true)])  # fmt: skip
    return buf.getvalue()


def write_tables(
    rows: Sequence[RunRow], out_dir: Path, *, dynamics: str = "laser", truth: bool = False
) -> tuple[Path, ...]:
    """Write ``table.csv`` and ``table.md`` into ``out_dir``; returns their paths (``truth``:
    table.md shows the true-pose IAE and ITAE, as :func:`format_table`).

    Raises:
        OSError: the files cannot be written.
    """
    csv_path = out_dir / "table.csv"
    md_path = out_dir / "table.md"
    csv_path.write_text(format_csv(rows), encoding="utf-8")
    md_path.write_text(format_markdown(rows, dynamics=dynamics, truth=truth), encoding="utf-8")
    return csv_path, md_path


def draw_figures(
    rows: Sequence[RunRow],
    fig_dir: Path,
    *,
    style: str = "screen",
    titles: bool | None = None,
    panels: bool = False,
) -> tuple[tuple[Path, ...], str | None]:
    """The paper's Figs. 6–13 (both laws overlaid per experiment) in ``fig_dir``: PNGs in
    the screen style, PDFs in the paper style (no titles there unless ``titles``).

    With ``panels`` the path figures (6, 10, 12) are also drawn as the paper prints them,
    one panel per law, as ``figNN-expN-path-panels.<format>``.
    Returns the files and, when none could be drawn, a one-line note saying why.
    """
    from tools.jobs import plot

    st = plot.figure_style(style, titles=titles)

    if not plot.have_matplotlib():
        return (), f"figures skipped: matplotlib is not installed ({plot.INSTALL_HINT})"
    written: list[Path] = []
    for exp in {r.experiment.number: r.experiment for r in rows}.values():
        runs = [r.out_dir for r in rows if r.experiment.number == exp.number and r.ok]
        if not runs:
            continue
        try:
            data = [plot.load_run(d) for d in runs]
            for kind, fig_no in exp.figures.items():
                written += plot.plot_runs(
                    data,
                    fig_dir,
                    kinds=(kind,),
                    names={kind: f"fig{fig_no:02d}-exp{exp.number}-{kind}"},
                    title=f"Experiment {exp.number}, {exp.task} (paper Fig. {fig_no})",
                    style=st,
                    fmt=st.default_format,
                )
                if kind == "path" and panels:
                    order = {c: i for i, c in enumerate(CONTROLLERS)}
                    ordered = sorted(data, key=lambda d: order.get(d.controller, len(order)))
                    written += plot.plot_runs(
                        ordered,
                        fig_dir,
                        kinds=("path",),
                        names={"path": f"fig{fig_no:02d}-exp{exp.number}-path-panels"},
                        title=f"Experiment {exp.number}, {exp.task} (paper Fig. {fig_no})",
                        style=st,
                        fmt=st.default_format,
                        panels=True,
                    )
        except (plot.RunDataError, OSError) as exc:
            return tuple(written), f"figures incomplete: {exc}"
    return tuple(written), None


__all__ = [
    "CONTROLLERS",
    "CSV_COLUMNS",
    "EXPERIMENTS",
    "Experiment",
    "ExperimentsResult",
    "RunRow",
    "draw_figures",
    "format_csv",
    "format_markdown",
    "format_table",
    "run_experiments",
    "track_settings",
    "true_figures",
    "write_tables",
]
