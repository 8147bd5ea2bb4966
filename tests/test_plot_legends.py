"""What a reader sees in the path figures (the paper's Figs. 6, 10, 12): the legend never
sits on the data, the robot's start pose is inside the axes, a true path that only repeats
the reported one is not drawn (nor listed), and the saved file holds the whole legend."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("matplotlib", reason="the [plot] extra is not installed")

from tools.jobs import LinkSettings, TrackSettings, plot, run_track


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[Path]]:
    base = tmp_path_factory.mktemp("legends")
    out: dict[str, list[Path]] = {}
    for traj, extra in (
        ("positioning", {}),
        ("eight", {}),
        ("eight-odo", {"odometry": "realistic"}),
    ):
        for ctrl in ("tanh", "fuzzy"):
            d = base / f"{traj}-{ctrl}"
            link = LinkSettings(lockstep=True, **extra)  # type: ignore[arg-type]
            s = TrackSettings(link=link, trajectory=traj.split("-")[0], controller=ctrl, out=d)
            assert run_track(s).exit_code == 0
            out.setdefault(traj, []).append(d)
    return out


def _path_figure(dirs: list[Path], style: str = "screen", panels: bool = False) -> object:
    return _figure(dirs, "path", style, panels)


def _figure(dirs: list[Path], kind: str, style: str = "screen", panels: bool = False) -> object:
    from matplotlib.figure import Figure

    data = [plot.load_run(d) for d in dirs]
    st = plot.figure_style(style)
    from matplotlib import rc_context

    with rc_context(dict(st.rc)):
        fig = Figure(figsize=(7.0, 5.0), layout="constrained")
        overlay = plot._Overlay(data, plot._labels(data), plot._colours(data), "t", st, panels)
        plot._DRAW[kind](fig, overlay)
        fig.canvas.draw()  # type: ignore[no-untyped-call]
    return fig


def _legend_and_axes(fig: object) -> tuple[object, object]:
    ax = fig.axes[0]  # type: ignore[attr-defined]
    legend = ax.get_legend() or fig.legends[0]  # type: ignore[attr-defined]
    return legend, ax


@pytest.mark.parametrize("traj", ["positioning", "eight"])
@pytest.mark.parametrize("style", ["screen", "paper"])
def test_the_legend_is_outside_the_data(runs: dict[str, list[Path]], traj: str, style: str) -> None:
    fig = _path_figure(runs[traj], style)
    legend, ax = _legend_and_axes(fig)
    box = legend.get_window_extent()  # type: ignore[attr-defined]
    area = ax.get_window_extent()  # type: ignore[attr-defined]
    assert not box.overlaps(area), (box, area)


@pytest.mark.parametrize("traj", ["eight"])
def test_panels_share_one_legend_below_them(runs: dict[str, list[Path]], traj: str) -> None:
    fig = _path_figure(runs[traj], panels=True)
    assert all(ax.get_legend() is None for ax in fig.axes)  # type: ignore[attr-defined]
    (legend,) = fig.legends  # type: ignore[attr-defined]
    names = [t.get_text() for t in legend.get_texts()]
    assert names[:2] == ["tanh", "fuzzy"], names  # each law once, first
    box = legend.get_window_extent()
    for ax in fig.axes:  # type: ignore[attr-defined]
        assert not box.overlaps(ax.get_window_extent())


def test_the_start_pose_is_inside_the_axes(runs: dict[str, list[Path]]) -> None:
    data = [plot.load_run(d) for d in runs["positioning"]]
    (x0, x1), (y0, y1) = plot.path_limits(data)
    for d in data:  # the axle centre, a = 0.15 m behind the point of interest
        assert x0 < float(d["x_m"][0]) < x1 and y0 < float(d["y_m"][0]) < y1


def test_true_path_only_where_it_departs(runs: dict[str, list[Path]]) -> None:
    perfect = _legend_and_axes(_path_figure(runs["eight"]))[0]
    names = [t.get_text() for t in perfect.get_texts()]  # type: ignore[attr-defined]
    assert not any(n.endswith(", true") for n in names), names
    drifting = _legend_and_axes(_path_figure(runs["eight-odo"]))[0]
    names = [t.get_text() for t in drifting.get_texts()]  # type: ignore[attr-defined]
    assert "tanh, true" in names and "fuzzy, true" in names, names


def test_the_saved_path_figure_holds_its_legend(
    runs: dict[str, list[Path]], tmp_path: Path
) -> None:
    """The file is fitted to what is drawn: wider than 7 in by the legend beside the axes,
    so its last word is not cut at the edge (the speed figure keeps 7 x 5 in)."""
    import matplotlib.image as mpimg

    written = plot.plot_runs(runs["eight"], tmp_path, kinds=("path", "speed"), dpi=50)
    path, speed = (mpimg.imread(p) for p in written)
    assert speed.shape[1] == 350 and speed.shape[0] == 250
    assert path.shape[1] > 350, path.shape


def _over_a_line(ax: object, box: object) -> bool:
    """Any drawn vertex of ``ax``'s lines (a reference line: any point along it) inside
    ``box`` (display coordinates)."""
    import numpy as np

    for line in ax.get_lines():  # type: ignore[attr-defined]
        xy = line.get_transform().transform(line.get_xydata())
        if len(xy) == 2:
            xy = xy[0] + np.linspace(0, 1, 200)[:, None] * (xy[1] - xy[0])
        x, y = xy[:, 0], xy[:, 1]
        if np.any((x > box.x0) & (x < box.x1) & (y > box.y0) & (y < box.y1)):  # type: ignore[attr-defined]
            return True
    return False


@pytest.mark.parametrize("kind", ["speed", "error", "vx_ex"])
@pytest.mark.parametrize("traj", ["positioning", "eight"])
@pytest.mark.parametrize("style", ["screen", "paper"])
def test_time_series_legends_leave_the_lines_visible(
    runs: dict[str, list[Path]], kind: str, traj: str, style: str
) -> None:
    """The eight's speed dips under every corner "best" can choose: its legend goes below
    the axes; where a corner is free (the positioning run) it stays inside."""
    fig = _figure(runs[traj], kind, style)
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend()] + list(fig.legends)  # type: ignore[attr-defined]
    assert len(legends) == 1
    box = legends[0].get_window_extent()
    for ax in fig.axes:  # type: ignore[attr-defined]
        assert not _over_a_line(ax, box), (kind, traj, style)
