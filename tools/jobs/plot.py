"""The plot job: the paper's figure kinds from run folders (needs the [plot] extra);
``p3dx plot`` is its CLI, ``p3dx experiments`` and ``p3dx replay`` draw with it too.

Layer: tools.jobs (prints nothing). Reads each run's log.csv and summary.json through
:mod:`controller.runfolder`, and draws, overlaying every run given on one figure per kind:

- ``path``  — the point of interest's path with the reference and the robot's start pose
  (paper Figs. 6, 10, 12); overlaid, or with ``panels=True`` one panel per run, (a), (b),
  as the paper prints them;
- ``speed`` — the point-of-interest speed magnitude ``|C(psi) [u, w]|`` over time, with
  the fuzzy law's Vpos marked (Fig. 7);
- ``error`` — the tracking-error magnitude ``|E|`` over time (Figs. 8, 11, 13);
- ``vx_ex`` — the point of interest's x velocity against the x error, with ±Vpos and ±η2
  marked (Fig. 9).

Two styles (:data:`STYLES`): ``screen`` (7 x 5 in, PNG, a title naming the figure) and
``paper`` (print-ready: one journal column, 3.5 in wide, every font 8 pt or more at that
size, mathtext labels such as $x_D - x$, vector PDF by default, no baked-in title unless
``titles`` asks for one). Path figures take limits that fit the data (a 4 % margin) with
equal axes; a paper path figure takes its height from the data's aspect.

matplotlib is imported lazily (so ``p3dx --help`` and the other commands never need it)
and drawn through its object API on the Agg canvas: no pyplot state, no display needed.
Without matplotlib :class:`PlotUnavailable` names ``pip install "p3dx[plot]"``.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from p3dx.errors import P3dxError

INSTALL_HINT = 'pip install "p3dx[plot]"'
FORMATS = ("png", "svg", "pdf")
KINDS = ("path", "speed", "error", "vx_ex")
#: Fixed colours per controller, so fuzzy and tanh look the same on every figure.
_COLOURS = {"fuzzy": "tab:blue", "tanh": "tab:orange"}
_CYCLE = ("tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:gray")
STYLES = ("screen", "paper")
#: One journal column (in) and the smallest font (pt) a printed figure may use.
PAPER_WIDTH_IN = 3.5
PAPER_MIN_FONT_PT = 8.0


@dataclass(frozen=True)
class FigureStyle:
    """How a figure looks: size (in), fonts (rcParams), label wording, titles, format."""

    name: str
    size_in: tuple[float, float]
    rc: Mapping[str, Any]
    math: bool
    titles: bool
    default_format: str
    line_width: float

    def label(self, key: str) -> str:
        """The axis label ``key`` in this style's wording (mathtext for paper)."""
        return _LABELS[key][1 if self.math else 0]


_LABELS: dict[str, tuple[str, str]] = {
    "x": ("x (m)", r"$x$ (m)"),
    "y": ("y (m)", r"$y$ (m)"),
    "t": ("t (s)", r"$t$ (s)"),
    "speed": ("point-of-interest speed |v| (m/s)", r"$\|\mathbf{v}\|$ (m/s)"),
    "error": ("tracking error |E| (m)", r"$\|\mathbf{E}\|$ (m)"),
    "ex": ("x error  x_D - x (m)", r"$x_D - x$ (m)"),
    "vx": ("point-of-interest x velocity (m/s)", r"$\dot{x}$ (m/s)"),
    "dpos": ("position difference (mm)", r"$\Delta p$ (mm)"),
    "dtheta": ("heading difference (deg)", r"$\Delta\theta$ (deg)"),
}
_PAPER_RC: dict[str, Any] = {
    "font.size": 8.0,
    "axes.labelsize": 8.0,
    "axes.titlesize": 8.0,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "legend.fontsize": 8.0,
    "figure.titlesize": 8.0,
    "font.family": "serif",
    "mathtext.fontset": "dejavuserif",
    "axes.linewidth": 0.6,
    "grid.linewidth": 0.4,
    "xtick.major.width": 0.6,
    "ytick.major.width": 0.6,
    "legend.frameon": False,
    "legend.handlelength": 1.6,
    "savefig.bbox": "tight",
    "savefig.pad_inches": 0.02,
    "pdf.fonttype": 42,
    "svg.fonttype": "none",
}


def figure_style(name: str = "screen", *, titles: bool | None = None) -> FigureStyle:
    """The :class:`FigureStyle` called ``name``; ``titles`` overrides its default.

    Raises:
        ValueError: an unknown style.
    """
    if name == "screen":
        return FigureStyle("screen", (7.0, 5.0), {}, False,
                           True if titles is None else titles, "png", 1.4)  # fmt: skip
    if name == "paper":
        return FigureStyle("paper", (PAPER_WIDTH_IN, 2.6), _PAPER_RC, True, bool(titles),
                           "pdf", 1.0)  # fmt: skip
    raise ValueError(f"unknown figure style {name!r}: use one of {', '.join(STYLES)}")


class PlotUnavailable(P3dxError):
    """matplotlib (the ``[plot]`` extra) is not installed."""


class RunDataError(P3dxError, ValueError):
    """A run directory without a readable log.csv (names the file and why)."""


@dataclass(frozen=True)
class RunData:
    """One run's logged columns (SI units, names as in log.csv) and what labels it."""

    path: Path
    label: str
    controller: str
    trajectory: str
    columns: dict[str, NDArray[np.float64]]
    summary: dict[str, Any]

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        return self.columns[name]

    @property
    def rows(self) -> int:
        """Number of logged cycles."""
        return int(self.columns["t_s"].size)


def load_run(run_dir: str | Path) -> RunData:
    """Read ``run_dir/log.csv`` (and summary.json if present) for plotting.

    Raises:
        RunDataError: no log.csv, an unreadable one, or one with no rows.
    """
    from controller import runfolder

    path = Path(run_dir)
    if path.is_file():  # a log.csv given directly: its directory is the run
        log_path, path = path, path.parent
    else:
        log_path = path / runfolder.LOG_NAME
    try:
        data = runfolder.read_log(log_path)
    except FileNotFoundError:
        raise RunDataError(f"{log_path}: no such run log (give a run directory)") from None
    except (OSError, ValueError) as exc:
        text = str(exc)  # the reader's messages mostly name the file (and line) already
        raise RunDataError(
            text if text.startswith(str(log_path)) else f"{log_path}: {text}"
        ) from None
    missing = [c for c in ("t_s", "xp_m", "yp_m", "xd_m", "yd_m", "ex_m", "e_m",
                           "vpx_m_s", "vpy_m_s") if c not in data.columns]  # fmt: skip
    if missing and "e_m" not in data.columns and "u_cmd_m_s" in data.columns:
        raise RunDataError(f"{log_path}: a run without a reference (p3dx excite): no "
                           "tracking to plot")  # fmt: skip
    if missing:
        raise RunDataError(f"{log_path}: not a run log (missing {', '.join(missing)})")
    if data.rows == 0:
        raise RunDataError(f"{log_path}: no cycles logged")
    try:
        summary = runfolder.read_summary(path) or {}
    except runfolder.RunFolderError:
        summary = {}  # the figures need only the log; labels fall back to the folder name
    run = runfolder.Run(path, data, summary)
    return RunData(
        path=path,
        label=run.controller or path.name,
        controller=run.controller,
        trajectory=run.trajectory,
        columns=dict(data.columns),
        summary=summary,
    )


#: The true path is drawn only where it departs from the reported one by more than this (m):
#: with the emulator's perfect odometry the two differ by the SIPs' millimetre rounding, and
#: a dotted copy under the path would only add legend entries that cover the data.
TRUE_PATH_MIN_M = 0.005


def _true_poi(run: RunData) -> tuple[NDArray[np.float64], NDArray[np.float64]] | None:
    """The point of interest's true path (log.csv's truth columns of a run on the built-in
    emulator, odometry frame), or None for a robot's run, or one whose true path stays
    within :data:`TRUE_PATH_MIN_M` of the reported one."""
    cols = run.columns
    if not all(k in cols for k in ("x_true_m", "y_true_m", "psi_true_rad")):
        return None
    settings = run.summary.get("settings") if isinstance(run.summary, Mapping) else None
    a = settings.get("a_m") if isinstance(settings, Mapping) else None
    a = float(a) if isinstance(a, int | float) else 0.15
    psi = cols["psi_true_rad"]
    x, y = cols["x_true_m"] + a * np.cos(psi), cols["y_true_m"] + a * np.sin(psi)
    apart = np.hypot(x - cols["xp_m"], y - cols["yp_m"])
    if apart.size == 0 or not float(np.nanmax(apart)) > TRUE_PATH_MIN_M:
        return None
    return x, y


class _Overlay(NamedTuple):
    """What every figure kind draws: the runs, their labels and colours, a title prefix."""

    runs: Sequence[RunData]
    labels: Sequence[str]
    colours: Sequence[str]
    title: str | None
    style: FigureStyle
    panels: bool = False


def _fuzzy_limits(runs: Sequence[RunData]) -> tuple[float | None, float | None]:
    """(Vpos m/s, η2 m) from the runs' settings, the fuzzy run's first; None if unknown."""
    for run in sorted(runs, key=lambda r: r.controller != "fuzzy"):
        settings = run.summary.get("settings") if isinstance(run.summary, dict) else None
        if not isinstance(settings, dict):
            continue
        v_pos = settings.get("v_pos_m_s")
        eta = settings.get("eta_m")
        eta2 = eta[1] if isinstance(eta, list) and len(eta) == 3 else None
        if isinstance(v_pos, int | float):
            return float(v_pos), float(eta2) if isinstance(eta2, int | float) else None
    return None, None


def _labels(runs: Sequence[RunData]) -> list[str]:
    """The controller name when it tells the runs apart, else the directory name too."""
    base = [r.label for r in runs]
    if len(set(base)) == len(base):
        return base
    return [f"{r.label} ({r.path.name})" if r.label != r.path.name else r.label for r in runs]


def _colours(runs: Sequence[RunData]) -> list[str]:
    used: set[str] = set()
    out: list[str] = []
    spare = iter(_CYCLE * (1 + len(runs)))
    for r in runs:
        c = _COLOURS.get(r.controller)
        if c is None or c in used:
            c = next(spare)
        used.add(c)
        out.append(c)
    return out


def _matplotlib() -> Any:
    """``matplotlib.figure.Figure``, with the Agg backend; raises :class:`PlotUnavailable`."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        from matplotlib.figure import Figure
    except ImportError:
        raise PlotUnavailable(f"matplotlib is not installed: {INSTALL_HINT}") from None
    return Figure


def require() -> None:
    """Raise :class:`PlotUnavailable` (naming the extra) unless matplotlib can draw."""
    _matplotlib()


def have_matplotlib() -> bool:
    """True if the figures can be drawn."""
    try:
        _matplotlib()
    except PlotUnavailable:
        return False
    return True


def _small(style: FigureStyle) -> Any:
    return PAPER_MIN_FONT_PT if style.name == "paper" else "small"


def _medium(style: FigureStyle) -> Any:
    return PAPER_MIN_FONT_PT if style.name == "paper" else "medium"


def _set_title(target: Any, style: FigureStyle, text: str, *, sup: bool = False) -> None:
    """The figure's title, unless the style bakes none in (paper, without ``titles``)."""
    if not style.titles:
        return
    if sup:
        target.suptitle(text, fontsize=_medium(style))
    else:
        target.set_title(text, fontsize=_medium(style))


def fit_limits(
    xs: Sequence[NDArray[np.float64]], ys: Sequence[NDArray[np.float64]], margin: float = 0.04
) -> tuple[tuple[float, float], tuple[float, float]]:
    """x and y limits that hold every point with ``margin`` of the larger span on each side
    (a target alone gets a 0.5 m box)."""
    x = np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in xs])
    y = np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in ys])
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    x0, x1, y0, y1 = float(x.min()), float(x.max()), float(y.min()), float(y.max())
    span = max(x1 - x0, y1 - y0, 0.5)
    pad = margin * span
    return (x0 - pad, x1 + pad), (y0 - pad, y1 + pad)


def _title(runs: Sequence[RunData], what: str, title: str | None) -> str:
    if title:
        return f"{title}\n{what}"
    kinds = sorted({r.trajectory for r in runs if r.trajectory})
    return f"{what} ({', '.join(kinds)})" if kinds else what


def _reference_moves(run: RunData) -> bool:
    return bool(np.ptp(run["xd_m"]) > 1e-9 or np.ptp(run["yd_m"]) > 1e-9)


def path_limits(runs: Sequence[RunData]) -> tuple[tuple[float, float], tuple[float, float]]:
    """Limits of a path figure: every run's point of interest, every reference and the
    robot's start pose (axle centre: a = 0.15 m behind the point of interest, outside a
    positioning run's other data, where its marker and arrow would be cut off)."""
    xs = [r[k] for r in runs for k in ("xp_m", "xd_m")]
    ys = [r[k] for r in runs for k in ("yp_m", "yd_m")]
    for r in runs:
        if "x_m" in r.columns and "y_m" in r.columns:
            xs.append(r["x_m"][:1])
            ys.append(r["y_m"][:1])
    return fit_limits(xs, ys)


def equal_aspect(xlim: tuple[float, float], ylim: tuple[float, float]) -> bool:
    """Equal axes unless the data is more than 3 times wider than tall (or taller than
    wide), where an equal-axes figure would be a thin strip (the line, Fig. 10)."""
    ratio = (ylim[1] - ylim[0]) / max(xlim[1] - xlim[0], 1e-9)
    return 1 / 3 <= ratio <= 3


def _draw_reference(ax: Any, runs: Sequence[RunData]) -> None:
    drawn: list[tuple[NDArray[np.float64], NDArray[np.float64]]] = []
    for run in runs:  # each distinct reference once
        xd, yd = run["xd_m"], run["yd_m"]
        if any(r[0].shape == xd.shape and np.allclose(r[0], xd) and np.allclose(r[1], yd)
               for r in drawn):  # fmt: skip
            continue
        drawn.append((xd, yd))
        first = len(drawn) == 1
        if _reference_moves(run):
            ax.plot(xd, yd, "k--", lw=1.0, zorder=5, label="reference" if first else None)
        else:
            ax.plot(
                xd[-1:], yd[-1:], "kx", ms=10, mew=2, zorder=5, label="target" if first else None
            )


def _draw_start_poses(ax: Any, runs: Sequence[RunData], style: FigureStyle) -> None:
    """The robot's start pose (axle centre, heading arrow), once per distinct pose."""
    seen: list[tuple[float, float, float]] = []
    (x0_, x1_), (y0_, y1_) = path_limits(runs)
    length = 0.06 * max(x1_ - x0_, y1_ - y0_)
    for run in runs:
        if "x_m" not in run.columns or "psi_rad" not in run.columns:
            continue
        x0, y0, psi0 = float(run["x_m"][0]), float(run["y_m"][0]), float(run["psi_rad"][0])
        if any(abs(x0 - a) < 1e-6 and abs(y0 - b) < 1e-6 and abs(psi0 - c) < 1e-6
               for a, b, c in seen):  # fmt: skip
            continue
        seen.append((x0, y0, psi0))
        ax.annotate(
            "",
            xy=(x0 + length * np.cos(psi0), y0 + length * np.sin(psi0)),
            xytext=(x0, y0),
            zorder=7,
            arrowprops={"arrowstyle": "-|>", "color": "black", "lw": 1.2},
        )
        text = "robot start" if style.name == "paper" else "robot start (axle centre, heading)"
        ax.plot(
            [x0],
            [y0],
            "s",
            color="black",
            ms=4 if style.name == "paper" else 6,
            zorder=7,
            label=text if len(seen) == 1 else None,
        )


def _poi_start(style: FigureStyle) -> str:
    return (
        "point of interest, start" if style.name == "paper" else ("point of interest at the start")
    )


def _path_axes(
    ax: Any, runs: Sequence[RunData], style: FigureStyle, legend: bool = True, beside: bool = False
) -> None:
    ax.set_xlabel(style.label("x"))
    ax.set_ylabel(style.label("y"))
    xlim, ylim = path_limits(runs)
    ax.set_xlim(*xlim)
    ax.set_ylim(*ylim)
    if equal_aspect(xlim, ylim):
        ax.set_aspect("equal", adjustable="box")
        ax.locator_params(axis="x", nbins=6)  # a narrow axis: "-1.00-0.75-0.50" ran together
    ax.grid(True, alpha=0.3)
    if legend and beside and equal_aspect(xlim, ylim):
        # outside the axes: inside, "best" still covers part of a figure eight (and its
        # markers read as data), or the positioning run's target. Beside them on a screen
        # figure, whose sides an equal-axes path leaves empty; below them in a journal
        # column, which has no width to spare. The saved figure is fitted to what is drawn.
        if style.name == "paper":
            ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.14), ncols=2,
                      borderaxespad=0.0, fontsize=_small(style))  # fmt: skip
        else:
            ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0,
                      fontsize=_small(style))  # fmt: skip
    elif legend:
        ax.legend(loc="best", fontsize=_small(style))


def _stacked(runs: Sequence[RunData]) -> bool:
    """Panels one above the other when the paths are much wider than tall (the line)."""
    (x0, x1), (y0, y1) = path_limits(runs)
    return (x1 - x0) > 1.5 * max(y1 - y0, 1e-9)


def _fig_path(fig: Any, overlay: _Overlay) -> None:
    runs, labels, colours, title, style, panels = overlay
    what = "path of the point of interest"
    ms = 3 if style.name == "paper" else 5
    if panels and len(runs) > 1:
        shape = (len(runs), 1) if _stacked(runs) else (1, len(runs))
        axes = fig.subplots(*shape, sharex=True, sharey=True).ravel()
        for i, (ax, run, label, colour) in enumerate(zip(axes, runs, labels, colours, strict=True)):
            _draw_reference(ax, [run])
            ax.plot(run["xp_m"], run["yp_m"], color=colour, lw=style.line_width, label=label)
            ax.plot(
                run["xp_m"][:1], run["yp_m"][:1], "o", color=colour, ms=ms, label=_poi_start(style)
            )
            true_path = _true_poi(run)
            if true_path is not None:  # on the built-in emulator: the truth beside odometry
                ax.plot(*true_path, ":", color=colour, lw=1.2, label=f"{label}, true")
            _draw_start_poses(ax, runs, style)
            _path_axes(ax, runs, style, legend=False)
            ax.set_title(f"({chr(ord('a') + i)}) {label}", fontsize=_medium(style))
        # One legend (the law is in each panel's title), below the panels: inside one it
        # covers that panel's path (the eight's crossing)
        handles, names = [], []
        for ax in axes:  # each law's line once, and the markers the panels share
            for handle, name in zip(*ax.get_legend_handles_labels(), strict=True):
                if name not in names:
                    handles.append(handle)
                    names.append(name)
        first = [names.index(n) for n in labels if n in names]  # the laws, then the rest
        order = first + [k for k in range(len(names)) if k not in first]
        handles, names = [handles[k] for k in order], [names[k] for k in order]
        fig.legend(handles, names, loc="outside lower center", ncols=min(len(names), 3),
                   fontsize=_small(style))  # fmt: skip
        _set_title(fig, style, _title(runs, what, title), sup=True)
        return
    ax = fig.add_subplot()
    _draw_reference(ax, runs)
    # Wider lines underneath, so paths that nearly coincide stay visible.
    widths = np.linspace(3.0, 1.2, len(runs)) if len(runs) > 1 else [1.6]
    if style.name == "paper":
        widths = np.linspace(1.8, 0.8, len(runs)) if len(runs) > 1 else [1.0]
    for i, (run, label, colour, lw) in enumerate(zip(runs, labels, colours, widths, strict=True)):
        ax.plot(run["xp_m"], run["yp_m"], color=colour, lw=float(lw), alpha=0.9, label=label)
        ax.plot(
            run["xp_m"][:1],
            run["yp_m"][:1],
            "o",
            color=colour,
            ms=ms,
            label=_poi_start(style) if i == 0 else None,
        )
        true_path = _true_poi(run)
        if true_path is not None:  # on the built-in emulator: the truth beside odometry
            ax.plot(*true_path, ":", color=colour, lw=1.2, label=f"{label}, true")
    _draw_start_poses(ax, runs, style)
    _path_axes(ax, runs, style, beside=True)
    _set_title(ax, style, _title(runs, what, title))


def _covers_data(ax: Any, legend: Any) -> bool:
    """Whether ``legend`` (drawn) lies over any of ``ax``'s lines (their vertices, and
    points along each segment, in display coordinates)."""
    box = legend.get_window_extent()
    for line in ax.get_lines():
        xy = np.asarray(line.get_transform().transform(line.get_xydata()), dtype=np.float64)
        if len(xy) < 2:
            continue
        if len(xy) < 64:  # a reference line (axhline: two points): along its length too
            k = np.linspace(0.0, 1.0, 64)[:, None]
            xy = np.concatenate([a + k * (b - a) for a, b in itertools.pairwise(xy)])
        inside = (
            (xy[:, 0] > box.x0) & (xy[:, 0] < box.x1) & (xy[:, 1] > box.y0) & (xy[:, 1] < box.y1)
        )
        if bool(np.any(inside)):
            return True
    return False


def _legend_off_data(fig: Any, ax: Any, style: FigureStyle) -> None:
    """Move ``ax``'s "best" legend below the axes, as a figure legend, when even the best
    place inside covers a line (the speed of a figure eight dips under every corner)."""
    legend = ax.get_legend()
    if legend is None:
        return
    fig.canvas.draw()  # where "best" put it, with the layout done
    if not _covers_data(ax, legend):
        return
    handles, names = ax.get_legend_handles_labels()
    legend.remove()
    ncols = 1 if style.name == "paper" else 2  # a journal column has no width to spare
    fig.legend(handles, names, loc="outside lower center", ncols=ncols, fontsize=_small(style))


def _fig_speed(fig: Any, overlay: _Overlay) -> None:
    runs, labels, colours, title, style, _ = overlay
    ax = fig.add_subplot()
    v_pos, _eta2 = _fuzzy_limits(runs)
    if v_pos is not None:
        # Vpos bounds each axis; with both axes at Vpos the speed is √2·Vpos.
        ax.axhline(
            v_pos,
            color="tab:gray",
            ls="--",
            lw=1.0,
            label=f"Vpos = {v_pos:g} m/s (per-axis bound of the fuzzy law)",
        )
        ax.axhline(
            v_pos * np.sqrt(2.0),
            color="tab:gray",
            ls=":",
            lw=1.0,
            label=f"√2·Vpos = {v_pos * np.sqrt(2.0):.3g} m/s (both axes at Vpos)",
        )
    for run, label, colour in zip(runs, labels, colours, strict=True):
        speed = np.hypot(run["vpx_m_s"], run["vpy_m_s"])
        ax.plot(
            run["t_s"],
            speed,
            color=colour,
            lw=style.line_width,
            label=f"{label} (peak {float(np.max(speed)):.3f} m/s)",
        )
    ax.set_xlabel(style.label("t"))
    ax.set_ylabel(style.label("speed"))
    ax.set_ylim(0.0, ax.get_ylim()[1] * 1.12)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=_small(style))
    _set_title(ax, style, _title(runs, "speed of the point of interest", title))
    _legend_off_data(fig, ax, style)


def _detail_limit(runs: Sequence[RunData]) -> float | None:
    """A y limit for a detail panel of a tracking run's error (paper Fig. 13b), or None.

    Only when the reference moves and the error after the first quarter of the run is
    under a fifth of its peak: otherwise one panel shows everything.
    """
    if not all(_reference_moves(r) for r in runs):
        return None
    peak = max(float(np.max(r["e_m"])) for r in runs)
    late = 0.0
    for r in runs:
        t = r["t_s"]
        tail = r["e_m"][t >= t[0] + (t[-1] - t[0]) / 4]
        if tail.size:
            late = max(late, float(np.max(tail)))
    if late <= 0.0 or late * 5 > peak:
        return None
    return 1.15 * late


def _fig_error(fig: Any, overlay: _Overlay) -> None:
    runs, labels, colours, title, style, _ = overlay
    detail = _detail_limit(runs)
    axes = fig.subplots(2, 1, sharex=True) if detail is not None else [fig.add_subplot()]
    for i, ax in enumerate(axes):
        for run, label, colour in zip(runs, labels, colours, strict=True):
            iae = run.summary.get("iae_m_s")
            extra = f" (IAE {iae:.2f} m·s)" if isinstance(iae, int | float) else ""
            ax.plot(
                run["t_s"],
                run["e_m"],
                color=colour,
                lw=style.line_width,
                label=f"{label}{extra}" if i == 0 else None,
            )
        ax.set_ylabel(style.label("error"))
        ax.set_ylim(bottom=0.0)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel(style.label("t"))
    if detail is not None:
        axes[0].set_title("(a)", loc="left", fontsize=_small(style))
        axes[1].set_title("(b) detail", loc="left", fontsize=_small(style))
        axes[1].set_ylim(0.0, detail)
    axes[0].legend(loc="best", fontsize=_small(style))
    _set_title(fig, style, _title(runs, "magnitude of the tracking error", title), sup=True)
    _legend_off_data(fig, axes[0], style)


def _fig_vx_ex(fig: Any, overlay: _Overlay) -> None:
    runs, labels, colours, title, style, _ = overlay
    ax = fig.add_subplot()
    v_pos, eta2 = _fuzzy_limits(runs)
    if v_pos is not None:
        for sign in (1.0, -1.0):
            ax.axhline(
                sign * v_pos,
                color="tab:gray",
                ls="--",
                lw=1.0,
                label=f"±Vpos = {v_pos:g} m/s" if sign > 0 else None,
            )
    if eta2 is not None:
        for sign in (1.0, -1.0):
            ax.axvline(
                sign * eta2,
                color="tab:gray",
                ls=":",
                lw=1.0,
                label=f"±η2 = {eta2:g} m (fuzzy |k e| reaches Vpos)" if sign > 0 else None,
            )
    for run, label, colour in zip(runs, labels, colours, strict=True):
        ax.plot(run["ex_m"], run["vpx_m_s"], color=colour, lw=style.line_width, label=label)
    ax.set_xlabel(style.label("ex"))
    ax.set_ylabel(style.label("vx"))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=_small(style))
    _set_title(ax, style, _title(runs, "x velocity versus x error", title))
    _legend_off_data(fig, ax, style)


_DRAW: dict[str, Callable[[Any, _Overlay], None]] = {
    "path": _fig_path,
    "speed": _fig_speed,
    "error": _fig_error,
    "vx_ex": _fig_vx_ex,
}


def plot_runs(
    runs: Sequence[RunData | str | Path],
    out_dir: str | Path,
    *,
    fmt: str = "png",
    kinds: Sequence[str] = KINDS,
    prefix: str = "",
    names: Mapping[str, str] | None = None,
    title: str | None = None,
    dpi: int = 120,
    style: str | FigureStyle = "screen",
    panels: bool = False,
) -> list[Path]:
    """Draw ``kinds`` for ``runs`` overlaid, into ``out_dir/<prefix><kind>.<fmt>``.

    ``panels`` draws the path one panel per run, (a), (b), ..., instead of overlaid (side
    by side, or one above the other for a path much wider than tall).

    ``names`` maps a kind to another file stem (e.g. ``{"path": "fig06-exp1-path"}``).
    ``style`` is ``"screen"``, ``"paper"`` or a :class:`FigureStyle` (:func:`figure_style`,
    e.g. ``figure_style("paper", titles=True)``); a paper figure carries ``title`` only when
    its style has titles.

    Returns the files written, in ``kinds`` order.

    Raises:
        PlotUnavailable: matplotlib is missing.
        RunDataError: a run without a usable log.csv.
        ValueError: an unknown format or kind, or no runs.
        OSError: ``out_dir`` cannot be written.
    """
    st = style if isinstance(style, FigureStyle) else figure_style(style)
    if fmt not in FORMATS:
        raise ValueError(f"unknown figure format {fmt!r}: use one of {', '.join(FORMATS)}")
    bad = [k for k in kinds if k not in _DRAW]
    if bad:
        raise ValueError(f"unknown figure kind {bad[0]!r}: use some of {', '.join(KINDS)}")
    if not runs:
        raise ValueError("no runs to plot")
    figure = _matplotlib()
    data = [r if isinstance(r, RunData) else load_run(r) for r in runs]
    labels = _labels(data)
    colours = _colours(data)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    from matplotlib import rc_context

    for kind in kinds:
        rc: Any = dict(st.rc)  # matplotlib types rcParams keys as literals
        with rc_context(rc):
            size = _size(st, kind, data)
            if panels and kind == "path" and len(data) > 1:
                w, h = size
                size = (w, h * len(data) * 0.75) if _stacked(data) else (w * len(data) * 0.75, h)
            fig = figure(figsize=size, dpi=dpi, layout="constrained")
            _DRAW[kind](fig, _Overlay(data, labels, colours, title, st, panels))
            stem = (names or {}).get(kind, kind)
            path = out / f"{prefix}{stem}.{fmt}"
            # a path figure is fitted to what is drawn, so the legend beside an equal-axes
            # path is never cut off at the figure's edge (the others keep their size)
            fig.savefig(path, format=fmt, bbox_inches="tight" if kind == "path" else None)
        written.append(path)
    return written


def _size(style: FigureStyle, kind: str, runs: Sequence[RunData]) -> tuple[float, float]:
    """The figure size (in): the style's, but a paper path figure as tall as its data."""
    w, h = style.size_in
    if style.name == "paper" and kind == "path":
        (x0, x1), (y0, y1) = xlim, ylim = path_limits(runs)
        if equal_aspect(xlim, ylim):
            h = min(4.5, max(2.0, w * (y1 - y0) / max(x1 - x0, 1e-9) + 0.35))
        else:
            h = 2.0
    elif style.name == "paper" and kind == "error" and _detail_limit(runs) is not None:
        h = 3.6
    return (w, h)


def plot_replay(
    columns: Mapping[str, NDArray[np.float64]],
    path: str | Path,
    *,
    title: str | None = None,
    dpi: int = 120,
) -> Path:
    """Draw a ``p3dx replay --against-emulator`` comparison into ``path`` (format by suffix).

    ``columns`` are :data:`tools.jobs.replay.EMULATOR_COLUMNS`: both paths (first-SIP frame),
    then the position difference (mm) and the heading difference (deg) over time.

    Raises:
        PlotUnavailable: matplotlib is missing. OSError: the file cannot be written.
    """
    figure = _matplotlib()
    fig = figure(figsize=(7.0, 8.0), dpi=dpi, layout="constrained")
    ax_path, ax_pos, ax_head = fig.subplots(3, 1, height_ratios=(2.2, 1, 1))
    ax_path.plot(
        columns["rec_x_m"],
        columns["rec_y_m"],
        color="black",
        lw=2.4,
        alpha=0.6,
        label="recorded SIPs",
    )
    ax_path.plot(columns["emu_x_m"], columns["emu_y_m"], color="tab:red", lw=1.2, label="emulator")
    ax_path.set_xlabel("x (m)")
    ax_path.set_ylabel("y (m)")
    ax_path.set_aspect("equal", adjustable="datalim")
    ax_path.legend(loc="best", fontsize="small")
    ax_path.grid(True, alpha=0.3)
    t = columns["t_s"]
    ax_pos.plot(t, columns["dpos_m"] * 1e3, color="tab:blue", lw=1.2)
    ax_pos.set_ylabel("position difference (mm)")
    ax_head.plot(t, np.degrees(columns["dtheta_rad"]), color="tab:green", lw=1.2)
    ax_head.set_ylabel("heading difference (deg)")
    ax_head.set_xlabel("t (s)")
    for ax in (ax_pos, ax_head):
        ax.grid(True, alpha=0.3)
    fig.suptitle(title or "replay against the emulator", fontsize="medium")
    out = Path(path)
    fig.savefig(out, format=out.suffix.lstrip(".") or "png")
    return out


__all__ = [
    "FORMATS",
    "INSTALL_HINT",
    "KINDS",
    "PAPER_MIN_FONT_PT",
    "PAPER_WIDTH_IN",
    "STYLES",
    "FigureStyle",
    "PlotUnavailable",
    "RunData",
    "RunDataError",
    "figure_style",
    "fit_limits",
    "have_matplotlib",
    "load_run",
    "path_limits",
    "plot_replay",
    "plot_runs",
    "require",
]
