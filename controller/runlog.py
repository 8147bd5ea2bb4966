"""The files a control run leaves: log.csv (one row per cycle) and summary.json (DESIGN.md §8).

Layer: controller. log.csv has a header of :class:`controller.loop.CycleRow` field names
(units in the names) and one line per cycle, written whole and flushed every cycle, so a
run killed at any moment leaves a CSV whose complete lines all parse; :func:`read_log`
drops a cut-off last line. Floats are written with ``repr``, which round-trips exactly, so
the IAE/ITAE in summary.json are the same numbers :func:`controller.metrics.iae` gives
from log.csv.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import IO

import numpy as np
from numpy.typing import NDArray

from controller import metrics
from controller.loop import CycleRow, RunResult

log = logging.getLogger(__name__)

LOG_NAME = "log.csv"
SUMMARY_NAME = "summary.json"
COLUMNS: tuple[str, ...] = CycleRow._fields


class LogFormatError(ValueError):
    """A log.csv that is not a run log (names the file and line)."""


def _cell(v: float) -> str:
    return repr(float(v))


def _json_safe(obj: object) -> object:
    """Non-finite floats become None (strict JSON); tuples become lists; others as str."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, bool | int | str) or obj is None:
        return obj
    if isinstance(obj, Mapping):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.generic):
        return _json_safe(obj.item())
    return str(obj)


class RunLog:
    """Writes ``out_dir/log.csv`` row by row and ``out_dir/summary.json`` at the end.

    Usable as ``ControlLoop(..., on_cycle=runlog.write)`` and as a context manager. Keeps the
    rows in memory too, for the summary (10 Hz x 27 floats: about 8 MB an hour).

    Args:
        out_dir: the run directory, created if missing.
        overwrite: replace an existing log.csv (default: refuse, never lose a run).
        fsync: also ``os.fsync`` each row (survives power loss; a flush survives SIGKILL).

    Raises:
        FileExistsError: log.csv exists and ``overwrite`` is false.
        OSError: the directory or file cannot be created.
    """

    def __init__(
        self, out_dir: str | Path, *, overwrite: bool = False, fsync: bool = False
    ) -> None:
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.out_dir / LOG_NAME
        self.summary_path = self.out_dir / SUMMARY_NAME
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path} already exists: choose another output directory")
        self._fsync = fsync
        self._rows: list[CycleRow] = []
        self._file: IO[str] | None = open(self.path, "w", encoding="utf-8", newline="")  # noqa: SIM115
        self._file.write(",".join(COLUMNS) + "\n")
        self._file.flush()

    @property
    def rows(self) -> Sequence[CycleRow]:
        """The rows written so far."""
        return self._rows

    def write(self, row: CycleRow) -> None:
        """Append one row as a whole line and flush it.

        Raises:
            ValueError: the log is closed.
            OSError: the write failed (disk full, ...).
        """
        if self._file is None:
            raise ValueError(f"{self.path}: run log is closed")
        self._file.write(",".join(map(_cell, row)) + "\n")
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())
        self._rows.append(row)

    __call__ = write

    def close(self) -> None:
        """Close log.csv (idempotent)."""
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> RunLog:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def summary(
        self,
        result: RunResult | None = None,
        settings: Mapping[str, object] | None = None,
        *,
        faults: Sequence[str] = (),
        extra: Mapping[str, object] | None = None,
        t1: float | None = None,
        t2: float | None = None,
    ) -> dict[str, object]:
        """The summary as a dict (see :func:`summarise`)."""
        return summarise(self._rows, result, settings, faults=faults, extra=extra, t1=t1, t2=t2)

    def write_summary(
        self,
        result: RunResult | None = None,
        settings: Mapping[str, object] | None = None,
        *,
        faults: Sequence[str] = (),
        extra: Mapping[str, object] | None = None,
        t1: float | None = None,
        t2: float | None = None,
    ) -> Path:
        """Write summary.json (atomically: a temporary file, then rename) and return its path.

        ``settings`` is what produced the run (e.g. ``ControlLoop.settings()`` plus CLI
        options), ``faults`` extra faults seen (e.g. the link's bad checksums), ``extra``
        more keys (e.g. ``Robot.stats``). IAE and ITAE are over ``[t1, t2]`` (default: the
        logged span).

        Raises:
            OSError: the file cannot be written.
        """
        data = self.summary(result, settings, faults=faults, extra=extra, t1=t1, t2=t2)
        tmp = self.summary_path.with_suffix(".json.tmp")
        text = json.dumps(_json_safe(data), indent=2, allow_nan=False) + "\n"
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, self.summary_path)
        return self.summary_path


def summarise(
    rows: Sequence[CycleRow],
    result: RunResult | None = None,
    settings: Mapping[str, object] | None = None,
    *,
    faults: Sequence[str] = (),
    extra: Mapping[str, object] | None = None,
    t1: float | None = None,
    t2: float | None = None,
) -> dict[str, object]:
    """Settings, exit reason, IAE, ITAE, peak speeds and counts of a run from its rows.

    Peak speeds (m/s): of the point of interest measured (``|C(psi) [u, w]|`` from the SIP
    velocities) and per axis, of its reference velocity ``vD + nu`` per axis, and of the
    trajectory per axis.
    """
    if rows:
        arr = np.array(rows, dtype=np.float64)
    else:
        arr = np.zeros((0, len(COLUMNS)), dtype=np.float64)
    cols = {name: arr[:, i] for i, name in enumerate(COLUMNS)}
    return _summary_from_columns(cols, result, settings, faults=faults, extra=extra, t1=t1, t2=t2)


def _summary_from_columns(
    cols: Mapping[str, NDArray[np.float64]],
    result: RunResult | None,
    settings: Mapping[str, object] | None,
    *,
    faults: Sequence[str],
    extra: Mapping[str, object] | None,
    t1: float | None,
    t2: float | None,
) -> dict[str, object]:
    t = cols["t_s"]
    n = int(t.size)
    e = cols["e_m"]
    ref_x = cols["xdot_d_m_s"] + cols["nux_m_s"]
    ref_y = cols["ydot_d_m_s"] + cols["nuy_m_s"]
    lat = cols["latency_ms"]
    out: dict[str, object] = {
        "p3dx_summary": 1,
        "exit": None,
        "settings": dict(settings or {}),
        "cycles_logged": n,
        "t_first_s": float(t[0]) if n else None,
        "t_last_s": float(t[-1]) if n else None,
        "iae": metrics.iae(t, e, t1, t2) if n else None,
        "itae": metrics.itae(t, e, t1, t2) if n else None,
        "metric_window_s": [t1 if t1 is not None else (float(t[0]) if n else None),
                            t2 if t2 is not None else (float(t[-1]) if n else None)],
        "final_error_m": float(e[-1]) if n else None,
        "max_error_m": float(np.max(e)) if n else None,
        "peak_speeds_m_s": {
            "poi_measured": metrics.peak_speed(cols["vpx_m_s"], cols["vpy_m_s"]),
            "poi_measured_x": metrics.peak_abs(cols["vpx_m_s"]),
            "poi_measured_y": metrics.peak_abs(cols["vpy_m_s"]),
            "poi_reference": metrics.peak_speed(ref_x, ref_y),
            "poi_reference_x": metrics.peak_abs(ref_x),
            "poi_reference_y": metrics.peak_abs(ref_y),
            "trajectory_x": metrics.peak_abs(cols["xdot_d_m_s"]),
            "trajectory_y": metrics.peak_abs(cols["ydot_d_m_s"]),
            "u_commanded": metrics.peak_abs(cols["u_cmd_m_s"]),
        },
        "latency_ms": {
            "p50": float(np.percentile(lat, 50)) if n else None,
            "p99": float(np.percentile(lat, 99)) if n else None,
            "max": float(np.max(lat)) if n else None,
        },
        "battery_v": {
            "first": float(cols["battery_v"][0]) if n else None,
            "last": float(cols["battery_v"][-1]) if n else None,
        },
        "faults_seen": list(faults),
    }
    if result is not None:
        out["exit"] = {"reason": result.reason, "kind": result.exit.name,
                       "code": result.exit_code, "detail": result.detail}  # fmt: skip
        out.update(
            cycles=result.cycles,
            saturations=result.saturations,
            lost_sips=result.lost_sips,
            sip_gaps=result.sip_gaps,
            overruns=result.overruns,
            stop_error=result.stop_error,
        )
        out["faults_seen"] = [*result.faults_seen, *faults]
    if extra:
        for key, value in extra.items():
            # extras never overwrite a measured figure, but may fill an empty one (a run
            # that never started has no RunResult: its caller says why in "exit")
            if out.get(key) is None:
                out[key] = value
    return out


@dataclass(frozen=True)
class LogData:
    """A parsed log.csv: ``columns[name]`` is a float array per column (units in names)."""

    path: str
    header: tuple[str, ...]
    columns: dict[str, NDArray[np.float64]]
    rows: int
    truncated: bool

    def __getitem__(self, name: str) -> NDArray[np.float64]:
        return self.columns[name]


def read_log(path: str | Path) -> LogData:
    """Parse a log.csv, dropping a cut-off last line (no newline, or too few fields).

    Raises:
        LogFormatError: (a ValueError) no header, or a bad line other than the last
            (named by number).
        OSError: the file cannot be read.
    """
    p = Path(path)
    if p.is_dir():
        p = p / LOG_NAME
    text = p.read_text(encoding="utf-8")
    lines = text.split("\n")
    # `text` ends with "\n" when every line is whole: the split leaves a final "".
    cut = lines.pop()
    if not lines or not lines[0]:
        raise LogFormatError(f"{p}: not a run log: no header line")
    header = tuple(lines[0].split(","))
    if "t_s" not in header or "e_m" not in header:
        raise LogFormatError(f"{p}:1: not a run log header (no t_s / e_m column)")
    width = len(header)
    data: list[list[float]] = []
    for lineno, line in enumerate(lines[1:], start=2):
        cells = line.split(",")
        try:
            if len(cells) != width:
                raise ValueError(f"{len(cells)} fields where the header has {width}")
            data.append([float(c) for c in cells])
        except ValueError as exc:
            raise LogFormatError(f"{p}:{lineno}: bad log line: {exc}") from None
    truncated = bool(cut)
    if truncated:
        log.info("%s: dropped a cut-off last line (%d characters)", p, len(cut))
    arr = np.array(data, dtype=np.float64).reshape(len(data), width)
    columns = {name: arr[:, i].copy() for i, name in enumerate(header)}
    return LogData(str(p), header, columns, len(data), truncated)


def summary_from_log(
    path: str | Path, *, t1: float | None = None, t2: float | None = None
) -> dict[str, object]:
    """IAE, ITAE and peak speeds recomputed from a log.csv alone (no exit information).

    Raises:
        LogFormatError: see :func:`read_log`.
        KeyError: the log lacks a column the summary needs.
    """
    data = read_log(path)
    return _summary_from_columns(data.columns, None, None, faults=(), extra=None, t1=t1, t2=t2)


__all__ = [
    "COLUMNS",
    "LOG_NAME",
    "SUMMARY_NAME",
    "LogData",
    "LogFormatError",
    "RunLog",
    "read_log",
    "summarise",
    "summary_from_log",
]
