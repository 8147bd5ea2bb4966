"""The run folder, both ways: writing and reading log.csv, capture.jsonl and
summary.json. Every tool, job and user reads runs through here, so a format change is made
in one place.

Layer: controller, with one exception to its rule (tests/test_layering.py): reading a
capture needs the driver's decoding and SI conversion, so the *readers* here import
``p3dx.recording``, ``p3dx.protocol`` and ``p3dx.robot`` lazily, inside the functions; the
writer and the laws never do, and ``import controller`` never loads ``p3dx``.

Files and their versions:

- ``log.csv``: a header of :class:`controller.loop.CycleRow` field names (units in the
  names; :data:`LOG_VERSION` names this set of columns) and one line per cycle, written
  whole and flushed every cycle, so a run killed at any moment leaves a CSV whose complete
  lines all parse; :func:`read_log` drops a cut-off last line. The file stays plain CSV
  (one header line) so spreadsheets and ``pandas.read_csv`` read it as is; its version is
  recorded in summary.json's ``formats``. Floats are written with ``repr``, which
  round-trips exactly, so the IAE/ITAE in summary.json are the same numbers
  :func:`controller.metrics.iae` gives from log.csv.
- ``capture.jsonl``: written by :class:`p3dx.recording.CaptureWriter` (``p3dx.connect(...,
  capture=RunLog.capture_path)``), header ``{"p3dx_capture": 1, ...}``.
- ``summary.json``: ``{"p3dx_summary": 2, "formats": {...}, ...}``, readable on its own:
  when the run started (``start_time_utc``, ISO 8601), with what (``software``: p3dx and
  Python versions), and every number with its unit in its key (``iae_m_s``, ``itae_m_s2``,
  ``wall_time_s``; counts are bare). Lost SIPs are counted twice, over two spans, and named
  so: ``sips_lost_in_loop`` (by the control loop, from its first SIP to its end) and
  ``robot_stats.sips_lost_in_session`` (by the client, connect to close, so also the
  handshake, the baud switch and the final stop). Version 1 files (``iae``, ``itae``,
  ``lost_sips``, ``sip_gaps``, ``robot_stats.sips_lost``) are read as version 2 by
  :func:`read_summary`.

Reading: :func:`load_run` gives a :class:`Run`: the cycle log, the SIPs decoded to SI rows
by :class:`p3dx.Robot`'s own conversion, the client's commands, the summary; numpy arrays,
and ``Run.to_pandas()`` with the ``[pandas]`` extra.
"""

from __future__ import annotations

import io
import json
import logging
import math
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from datetime import UTC, datetime
from functools import cached_property
from pathlib import Path
from types import TracebackType
from typing import IO, TYPE_CHECKING, Any, cast

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray
else:  # numpy on first use (controller.lazy): the control cycle runs without it
    from controller.lazy import numpy as np

from controller import metrics
from controller.loop import CycleRow, RunResult
from controller.safeio import (
    MAX_NESTING,
    InputFileError,
    bounded_lines,
    check_nesting,
    nesting_depth,
    open_regular,
    read_bounded,
)

log = logging.getLogger(__name__)

LOG_NAME = "log.csv"
CAPTURE_NAME = "capture.jsonl"
SUMMARY_NAME = "summary.json"
COLUMNS: tuple[str, ...] = CycleRow._fields
#: The columns of a run without a reference (``p3dx excite``): pose, commands, measurements.
EXCITE_COLUMNS: tuple[str, ...] = (
    "t_s", "x_m", "y_m", "psi_rad", "u_ref_m_s", "w_ref_rad_s", "u_cmd_m_s", "w_cmd_rad_s",
    "u_meas_m_s", "w_meas_rad_s", "battery_v", "latency_ms",
)  # fmt: skip
#: Extra log.csv columns of a run on the built-in emulator, after the others: the true pose
#: in the odometry frame (what perfect odometry would report; compare with x_m, y_m,
#: psi_rad) and in the emulator's world frame. A robot's log has none.
TRUTH_COLUMNS: tuple[str, ...] = (
    "x_true_m", "y_true_m", "psi_true_rad", "x_world_m", "y_world_m", "psi_world_rad",
)  # fmt: skip
#: Versions of the three files (log.csv: this set of :data:`COLUMNS`; capture.jsonl: the
#: ``p3dx_capture`` header of :mod:`p3dx.recording`; summary.json: its ``p3dx_summary`` key).
LOG_VERSION = 2  # 2: a log may hold a subset of COLUMNS (EXCITE_COLUMNS)
CAPTURE_VERSION = 1
SUMMARY_VERSION = 2  # 2: units in every key, start time, software, named lost-SIP counts
#: Version 1 summary keys and their version 2 names (:func:`read_summary` renames them).
_V1_KEYS = {"iae": "iae_m_s", "itae": "itae_m_s2", "lost_sips": "sips_lost_in_loop",
            "sip_gaps": "sip_gaps_in_loop"}  # fmt: skip
FORMATS: Mapping[str, int] = {"log": LOG_VERSION, "capture": CAPTURE_VERSION,
                              "summary": SUMMARY_VERSION}  # fmt: skip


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


#: The files that make a folder a run folder: ``--out`` refuses a folder holding any of them.
RUN_FILES: tuple[str, ...] = (LOG_NAME, CAPTURE_NAME, SUMMARY_NAME)
#: Lines longer than this in a log.csv are not a run log (a row is about 600 characters).
MAX_LOG_LINE = 64 * 1024
#: A summary.json larger than this is not one (a summary is a few kB).
MAX_SUMMARY_BYTES = 16 * 1024 * 1024

_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_CLOEXEC = getattr(os, "O_CLOEXEC", 0)


def create_exclusive(path: str | Path, mode: int = 0o644) -> int:
    """A new file's descriptor, write-only: ``O_CREAT | O_EXCL | O_NOFOLLOW``.

    Never opens an existing file and never follows a symbolic link (a planted
    ``capture.jsonl -> ~/.bashrc`` fails with ``FileExistsError`` instead of overwriting its
    target), so a run never writes anywhere but into files it made itself.

    Raises:
        FileExistsError: the name exists (a file, a directory or a symlink, even dangling).
        OSError: cannot create it.
    """
    return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW | _CLOEXEC, mode)


def _lexists(path: Path) -> bool:
    """Like :func:`os.path.lexists`, but a too-long name is an error, not "missing"."""
    try:
        os.lstat(path)
    except FileNotFoundError:
        return False
    except NotADirectoryError:
        return False
    return True


def run_files_in(out_dir: str | Path) -> list[str]:
    """The run files (:data:`RUN_FILES`) in ``out_dir``, by name (a symlink counts too).

    A summary's leftover temporary (``summary.json.tmp`` of a killed run) does not count:
    :func:`write_atomic` removes it (the name, never a link's target) before writing.

    Raises:
        OSError: the folder cannot be inspected (a name too long, no permission).
    """
    p = Path(out_dir)
    return [n for n in RUN_FILES if _lexists(p / n)]


class RunMetrics:
    """The summary's figures, accumulated as rows are written: O(1) memory for any run.

    Rows are buffered in chunks of :attr:`CHUNK` and folded with the same numpy operations
    :mod:`controller.metrics` uses on whole columns; the IAE and ITAE terms go into an
    :class:`~controller.metrics.ExactSum`, so the figures equal ``metrics.iae(t, e)`` /
    ``itae`` over log.csv exactly; peaks, first/last values are exact; the latency
    percentiles come from a :class:`~controller.metrics.QuantileSketch` (within 1 %).
    """

    CHUNK = 512

    def __init__(self, *, tracking: bool = True) -> None:
        #: whether the rows carry a reference: without one (an excite run) there is no
        #: IAE, ITAE, error or point-of-interest figure, only commands and measurements
        self.tracking = tracking
        self._buf: list[tuple[float, ...]] = []
        self.count = 0
        self._first: tuple[float, ...] | None = None
        self._last: tuple[float, ...] | None = None
        self._prev: tuple[float, float, float] | None = None  # t, |e|, t|e| of the last sample
        self._iae = metrics.ExactSum()
        self._itae = metrics.ExactSum()
        self._bad: str | None = None
        self._peaks: dict[str, float] = {}
        self._max_e = -math.inf
        self._latency = metrics.QuantileSketch()
        self._i = {name: i for i, name in enumerate(COLUMNS)}

    def add(self, row: Sequence[float]) -> None:
        """One row (:data:`COLUMNS` order)."""
        self._buf.append(tuple(row))
        self.count += 1
        if len(self._buf) >= self.CHUNK:
            self._fold()

    def _fold(self) -> None:
        if not self._buf:
            return
        arr = np.array(self._buf, dtype=np.float64).reshape(len(self._buf), len(COLUMNS))
        self._buf = []
        col = self._i
        if self._first is None:
            self._first = tuple(arr[0].tolist())
        self._last = tuple(arr[-1].tolist())
        t, e = arr[:, col["t_s"]], arr[:, col["e_m"]]
        if self._bad is None:
            if not (np.all(np.isfinite(t)) and np.all(np.isfinite(e))):
                self._bad = "t and |E| must be finite"
            elif np.any(np.diff(t) < 0) or (self._prev is not None and t[0] < self._prev[0]):
                self._bad = "sample times must not decrease"
        if self._bad is None:
            ea = np.abs(e)
            te = t * ea
            if self._prev is not None:
                pt, pe, pte = self._prev
                t_all = np.concatenate(([pt], t))
                self._iae.extend(metrics.trapezoid_terms(t_all, np.concatenate(([pe], ea))))
                self._itae.extend(metrics.trapezoid_terms(t_all, np.concatenate(([pte], te))))
            else:
                self._iae.extend(metrics.trapezoid_terms(t, ea))
                self._itae.extend(metrics.trapezoid_terms(t, te))
            self._prev = (float(t[-1]), float(ea[-1]), float(te[-1]))
        self._max_e = float(np.maximum(self._max_e, np.max(e)))
        ref_x = arr[:, col["xdot_d_m_s"]] + arr[:, col["nux_m_s"]]
        ref_y = arr[:, col["ydot_d_m_s"]] + arr[:, col["nuy_m_s"]]
        vpx, vpy = arr[:, col["vpx_m_s"]], arr[:, col["vpy_m_s"]]
        chunk = {
            "poi_measured": metrics.peak_speed(vpx, vpy),
            "poi_measured_x": metrics.peak_abs(vpx),
            "poi_measured_y": metrics.peak_abs(vpy),
            "poi_reference": metrics.peak_speed(ref_x, ref_y),
            "poi_reference_x": metrics.peak_abs(ref_x),
            "poi_reference_y": metrics.peak_abs(ref_y),
            "trajectory_x": metrics.peak_abs(arr[:, col["xdot_d_m_s"]]),
            "trajectory_y": metrics.peak_abs(arr[:, col["ydot_d_m_s"]]),
            "u_commanded": metrics.peak_abs(arr[:, col["u_cmd_m_s"]]),
            "u_measured": metrics.peak_abs(arr[:, col["u_meas_m_s"]]),
            "w_commanded": metrics.peak_abs(arr[:, col["w_cmd_rad_s"]]),
            "w_measured": metrics.peak_abs(arr[:, col["w_meas_rad_s"]]),
        }
        for key, value in chunk.items():
            old = self._peaks.get(key)
            self._peaks[key] = value if old is None else float(np.maximum(old, value))
        self._latency.extend(arr[:, col["latency_ms"]])

    def figures(self) -> dict[str, object]:
        """The summary's measured keys (``None`` where no row was written)."""
        self._fold()
        col = self._i
        first, last = self._first, self._last
        if self._bad is not None and self.count and self.tracking:
            log.warning("IAE/ITAE not computed: %s", self._bad)

        def at(row: tuple[float, ...] | None, name: str) -> float | None:
            return row[col[name]] if row is not None else None

        done = first is not None and self._bad is None
        peak_names = ("poi_measured", "poi_measured_x", "poi_measured_y", "poi_reference",
                      "poi_reference_x", "poi_reference_y", "trajectory_x", "trajectory_y",
                      "u_commanded")  # fmt: skip
        out: dict[str, object] = {
            "cycles_logged": self.count,
            "t_first_s": at(first, "t_s"),
            "t_last_s": at(last, "t_s"),
        }
        if self.tracking:
            out.update({
                "iae_m_s": self._iae.value / 2.0 if done else None,
                "itae_m_s2": self._itae.value / 2.0 if done else None,
                "metric_window_s": [at(first, "t_s"), at(last, "t_s")],
                "final_error_m": at(last, "e_m"),
                "max_error_m": self._max_e if first is not None else None,
                "peak_speeds_m_s": {k: self._peaks.get(k, 0.0) for k in peak_names},
            })  # fmt: skip
        else:
            out["peak_speeds_m_s"] = {k: self._peaks.get(k, 0.0)
                                      for k in ("u_commanded", "u_measured")}  # fmt: skip
            out["peak_rates_rad_s"] = {k: self._peaks.get(k, 0.0)
                                       for k in ("w_commanded", "w_measured")}  # fmt: skip
        return {
            **out,
            "latency_ms": {
                "p50": self._latency.percentile(50),
                "p99": self._latency.percentile(99),
                "max": self._latency.max if self._latency.count else None,
            },
            "battery_v": {"first": at(first, "battery_v"), "last": at(last, "battery_v")},
        }


class RunLog:
    """Writes ``out_dir/log.csv`` row by row and ``out_dir/summary.json`` at the end.

    Usable as ``ControlLoop(..., on_cycle=runlog.write)`` and as a context manager. Memory
    stays O(1) for any run length: the summary's figures accumulate as rows are written
    (:class:`RunMetrics`), and :attr:`rows` reads log.csv back when asked.

    Files are only ever created, never reopened: log.csv, capture.jsonl
    (:meth:`open_capture`) and summary.json's temporary are made with ``O_CREAT | O_EXCL |
    O_NOFOLLOW`` (:func:`create_exclusive`), and a folder that already holds any run file
    (:data:`RUN_FILES`) is refused, so no run is lost and no planted symlink is followed.

    Args:
        out_dir: the run directory, created if missing.
        overwrite: remove the run files already there first (default: refuse, never lose a
            run). Only those names are removed (a symlink itself, never its target).
        fsync: also ``os.fsync`` each row (survives power loss; a flush survives SIGKILL).
        columns: the :data:`COLUMNS` to write (default all; :data:`EXCITE_COLUMNS` for a run
            without a reference, whose summary then has no IAE, ITAE or errors).
        extra_columns: more columns after them (e.g. :data:`TRUTH_COLUMNS`, the built-in
            emulator's true pose), each row's values given to :meth:`write`.

    Raises:
        FileExistsError: the folder holds a run file and ``overwrite`` is false.
        OSError: the directory or file cannot be created.
    """

    def __init__(
        self,
        out_dir: str | Path,
        *,
        overwrite: bool = False,
        fsync: bool = False,
        columns: Sequence[str] = COLUMNS,
        extra_columns: Sequence[str] = (),
    ) -> None:
        unknown = [c for c in columns if c not in COLUMNS]
        if unknown or "t_s" not in columns:
            raise ValueError(f"log columns must be CycleRow fields with t_s, got {unknown}")
        #: the columns written, in :data:`COLUMNS` order
        self.columns: tuple[str, ...] = tuple(c for c in COLUMNS if c in columns)
        self._index = tuple(COLUMNS.index(c) for c in self.columns)
        self._all = self.columns == tuple(COLUMNS)  # every column, in order: the row itself
        self.extra_columns: tuple[str, ...] = tuple(extra_columns)
        self._staged: tuple[float, ...] = ()
        #: when the log was opened (UTC): the run's start time in summary.json
        self.started = datetime.now(UTC)
        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.out_dir / LOG_NAME
        self.summary_path = self.out_dir / SUMMARY_NAME
        #: where the run's capture goes (``p3dx.connect(..., capture=runlog.open_capture())``)
        self.capture_path = self.out_dir / CAPTURE_NAME
        present = run_files_in(self.out_dir)
        if present and not overwrite:
            raise FileExistsError(
                f"{self.out_dir / present[0]} already exists ({self.out_dir} holds a run: "
                f"{', '.join(present)}): choose another output directory"
            )
        for name in present:
            os.unlink(self.out_dir / name)
        self._fsync = fsync
        self._metrics = RunMetrics(tracking="e_m" in self.columns)
        self._capture: IO[str] | None = None
        fd = create_exclusive(self.path)
        self._file: IO[str] | None = os.fdopen(fd, "w", encoding="utf-8", newline="")
        self._file.write(",".join((*self.columns, *self.extra_columns)) + "\n")
        self._file.flush()
        self._fd = fd

    @property
    def count(self) -> int:
        """How many rows were written."""
        return self._metrics.count

    @property
    def rows(self) -> list[CycleRow]:
        """The rows written so far, read back from log.csv (O(rows): for tests and tools
        that need them all; the summary does not)."""
        return list(self.iter_rows())

    def iter_rows(self) -> Iterator[CycleRow]:
        """The rows written so far, read back from log.csv one at a time (O(1) memory);
        columns not logged (an excite run's tracking columns) read as 0.0."""
        if self._file is not None:
            self._file.flush()
        full = [0.0] * len(COLUMNS)
        with open(self.path, encoding="utf-8", newline="") as fh:
            fh.readline()
            for line in fh:
                if not line.endswith("\n"):
                    break
                cells = line.split(",")[: len(self._index)]
                for i, cell in zip(self._index, cells, strict=True):
                    full[i] = float(cell)
                yield CycleRow(*full)

    def open_capture(self) -> IO[str]:
        """capture.jsonl, created exclusively, as a text stream for ``p3dx.connect(capture=)``;
        closed by :meth:`close`.

        Raises:
            FileExistsError: capture.jsonl appeared since the folder was checked.
            OSError: cannot be created.
        """
        if self._capture is None:
            fd = create_exclusive(self.capture_path)
            self._capture = os.fdopen(fd, "w", encoding="utf-8")
        return self._capture

    def stage_extra(self, values: Sequence[float]) -> None:
        """The :attr:`extra_columns` values of the next :meth:`write` (so ``write(row)``
        keeps its one-argument form for callers and wrappers)."""
        self._staged = tuple(values)

    def write(self, row: CycleRow, extra: Sequence[float] | None = None) -> None:
        """Append one row (and its :attr:`extra_columns` values: ``extra``, else those of
        :meth:`stage_extra`) as a whole line, flush it.

        Raises:
            ValueError: the log is closed, or the extra values do not match the columns.
            OSError: the write failed (disk full, ...).
        """
        if self._file is None:
            raise ValueError(f"{self.path}: run log is closed")
        if extra is None:
            extra, self._staged = self._staged, ()
        if len(extra) != len(self.extra_columns):
            raise ValueError(f"{self.path}: {len(extra)} extra values for "
                             f"{len(self.extra_columns)} extra columns")  # fmt: skip
        values = row if self._all else [row[i] for i in self._index]
        try:  # floats (the loop's rows): repr each, as _cell does, without a call each
            line = ",".join(map(float.__repr__, values))
            if extra:
                line += "," + ",".join(map(float.__repr__, extra))
        except TypeError:  # ints, numpy scalars that are not floats ...
            line = ",".join([_cell(row[i]) for i in self._index] + [_cell(v) for v in extra])
        # one write(2) of the whole line, past the text layer (nothing is buffered there:
        # the header was flushed and every row goes this way)
        data = (line + "\n").encode()
        fd = self._fd
        while data:
            data = data[os.write(fd, data) :]
        if self._fsync:
            os.fsync(fd)
        self._metrics.add(row)

    __call__ = write

    def close(self) -> None:
        """Close log.csv and capture.jsonl (idempotent; a failing close still closes both).

        Raises:
            OSError: the last buffered bytes could not be written.
        """
        error: OSError | None = None
        for name in ("_file", "_capture"):
            fh = getattr(self, name)
            if fh is None:
                continue
            setattr(self, name, None)
            try:
                fh.close()
            except OSError as exc:
                error = error or exc
            except ValueError:
                pass
        if error is not None:
            raise error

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
        """The summary as a dict (see :func:`summarise`).

        Over the whole run the figures are the accumulated ones; a window ``[t1, t2]``
        reads log.csv's columns back.
        """
        if t1 is None and t2 is None:
            figures = self._metrics.figures()
        else:
            if self._file is not None:
                self._file.flush()
            data = read_log(self.path)
            figures = _figures_from_columns(data.columns, t1, t2)
        return _assemble(figures, result, settings, faults=faults, extra=extra,
                         started=self.started)  # fmt: skip

    def write_summary(
        self,
        result: RunResult | None = None,
        settings: Mapping[str, object] | None = None,
        **options: Any,
    ) -> Path:
        """Write summary.json (atomically: a temporary file, then rename) and return its path.

        ``settings`` is what produced the run (e.g. ``ControlLoop.settings()`` plus CLI
        options); ``options`` are :meth:`summary`'s: ``faults`` extra faults seen (e.g. the
        link's bad checksums), ``extra`` more keys (e.g. ``Robot.stats``), IAE and ITAE over
        ``[t1, t2]`` (default: the logged span). The temporary file is created exclusively
        and removed if anything fails (a full disk leaves no ``summary.json.tmp`` behind).

        Raises:
            OSError: the file cannot be written.
        """
        data = self.summary(result, settings, **options)
        text = json.dumps(_json_safe(data), indent=2, allow_nan=False) + "\n"
        write_atomic(self.summary_path, text)
        return self.summary_path


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through ``path.tmp`` (exclusive, no symlink) and a rename.

    A stale temporary from a killed run is removed first (the name only, never a link's
    target); on any failure the temporary is removed and ``path`` is left as it was.

    Raises:
        OSError: the file cannot be written.
    """
    tmp = path.with_name(path.name + ".tmp")
    with suppress(FileNotFoundError):
        os.unlink(tmp)
    fd = create_exclusive(tmp)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        with suppress(OSError):
            os.unlink(tmp)
        raise


def summarise(
    rows: Iterable[CycleRow],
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
    trajectory per axis. Over the whole run the rows are streamed (O(1) memory); a window
    ``[t1, t2]`` needs them as columns.
    """
    if t1 is None and t2 is None:
        acc = RunMetrics()
        for row in rows:
            acc.add(row)
        figures = acc.figures()
    else:
        listed = list(rows)
        if listed:
            arr = np.array(listed, dtype=np.float64)
        else:
            arr = np.zeros((0, len(COLUMNS)), dtype=np.float64)
        figures = _figures_from_columns({name: arr[:, i] for i, name in enumerate(COLUMNS)}, t1, t2)
    return _assemble(figures, result, settings, faults=faults, extra=extra)


def _figures_from_columns(
    cols: Mapping[str, NDArray[np.float64]], t1: float | None, t2: float | None
) -> dict[str, object]:
    """The measured keys of a summary from whole columns, over the window ``[t1, t2]``."""
    t = cols["t_s"]
    n = int(t.size)
    lat = cols["latency_ms"]
    head: dict[str, object] = {
        "cycles_logged": n,
        "t_first_s": float(t[0]) if n else None,
        "t_last_s": float(t[-1]) if n else None,
    }
    tail: dict[str, object] = {
        "latency_ms": {
            "p50": float(np.percentile(lat, 50)) if n else None,
            "p99": float(np.percentile(lat, 99)) if n else None,
            "max": float(np.max(lat)) if n else None,
        },
        "battery_v": {
            "first": float(cols["battery_v"][0]) if n else None,
            "last": float(cols["battery_v"][-1]) if n else None,
        },
    }
    if "e_m" not in cols:  # no reference (an excite run): commands and measurements only
        return {
            **head,
            "peak_speeds_m_s": {"u_commanded": metrics.peak_abs(cols["u_cmd_m_s"]),
                                "u_measured": metrics.peak_abs(cols["u_meas_m_s"])},
            "peak_rates_rad_s": {"w_commanded": metrics.peak_abs(cols["w_cmd_rad_s"]),
                                 "w_measured": metrics.peak_abs(cols["w_meas_rad_s"])},
            **tail,
        }  # fmt: skip
    e = cols["e_m"]
    ref_x = cols["xdot_d_m_s"] + cols["nux_m_s"]
    ref_y = cols["ydot_d_m_s"] + cols["nuy_m_s"]
    return {
        **head,
        "iae_m_s": metrics.iae(t, e, t1, t2) if n else None,
        "itae_m_s2": metrics.itae(t, e, t1, t2) if n else None,
        "metric_window_s": [
            t1 if t1 is not None else (float(t[0]) if n else None),
            t2 if t2 is not None else (float(t[-1]) if n else None),
        ],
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
        **tail,
    }


def software_versions() -> dict[str, str | None]:
    """The p3dx, Python and numpy versions of this process, for summary.json.

    p3dx's own ``__version__`` when it is loaded (a run always has it: it drove the robot);
    else the installed distribution's; ``None`` if neither is known. (The controller layer
    never imports p3dx, so it looks, it does not import.)
    """
    import importlib.metadata
    import platform
    import sys

    version = getattr(sys.modules.get("p3dx"), "__version__", None)
    if not isinstance(version, str):
        try:
            version = importlib.metadata.version("p3dx")
        except importlib.metadata.PackageNotFoundError:
            version = None
    return {"p3dx": version, "python": platform.python_version(),
            "numpy": np.__version__}  # fmt: skip


def _iso_utc(when: datetime) -> str:
    return when.astimezone(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _upgrade_stats(key: str, value: object) -> object:
    """The client's counters under their summary names (``sips_lost_in_session``)."""
    if key == "robot_stats" and isinstance(value, Mapping) and "sips_lost" in value:
        return {("sips_lost_in_session" if k == "sips_lost" else k): v for k, v in value.items()}
    return value


def upgrade_summary(data: dict[str, Any]) -> dict[str, Any]:
    """A version 1 summary under the version 2 names (a version 2 one as it is).

    Version 1 had ``iae``, ``itae``, ``lost_sips``, ``sip_gaps`` and
    ``robot_stats.sips_lost``; it had no start time or software versions (``None`` here).
    """
    if data.get("p3dx_summary") != 1:
        return data
    out: dict[str, Any] = {_V1_KEYS.get(k, k): _upgrade_stats(k, v) for k, v in data.items()}
    out.setdefault("start_time_utc", None)
    out.setdefault("software", None)
    out["upgraded_from"] = 1
    return out


def _assemble(
    figures: Mapping[str, object],
    result: RunResult | None,
    settings: Mapping[str, object] | None,
    *,
    faults: Sequence[str],
    extra: Mapping[str, object] | None,
    started: datetime | None = None,
) -> dict[str, object]:
    out: dict[str, object] = {
        "p3dx_summary": SUMMARY_VERSION,
        "formats": dict(FORMATS),
        "start_time_utc": _iso_utc(started) if started is not None else None,
        "software": software_versions(),
        "exit": None,
        "settings": dict(settings or {}),
        **figures,
        "faults_seen": list(faults),
    }
    if result is not None:
        out["exit"] = {"reason": result.reason, "kind": result.exit.name,
                       "code": result.exit_code, "detail": result.detail}  # fmt: skip
        out.update(
            cycles=result.cycles,
            saturations=result.saturations,
            sips_lost_in_loop=result.lost_sips,
            sip_gaps_in_loop=result.sip_gaps,
            overruns=result.overruns,
            stop_error=result.stop_error,
        )
        out["faults_seen"] = [*result.faults_seen, *faults]
    if extra:
        for key, value in extra.items():
            # extras never overwrite a measured figure, but may fill an empty one (a run
            # that never started has no RunResult: its caller says why in "exit")
            if out.get(key) is None:
                out[key] = _upgrade_stats(key, value)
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


def _log_path(path: str | Path) -> Path:
    p = Path(path)
    return p / LOG_NAME if p.is_dir() else p


def _parse_log(path: Path) -> Iterator[tuple[tuple[str, ...], list[float] | None, str]]:
    """``(header, cells, cut)``: each whole row's floats, then ``(header, None, cut)`` with the
    cut-off last line (``""`` if none). Regular files only; lines bounded."""
    with open_regular(path, what="run log") as fh:
        lines = bounded_lines(fh, max_line=MAX_LOG_LINE, name=str(path))
        first = next(lines, None)
        if first is None or not first[1].rstrip(b"\r\n"):
            raise LogFormatError(f"{path}: not a run log: no header line")
        head = first[1]
        if not head.endswith(b"\n"):
            raise LogFormatError(f"{path}: not a run log: no header line")
        try:
            header = tuple(head[:-1].decode("utf-8").split(","))
        except UnicodeDecodeError:
            raise LogFormatError(f"{path}:1: not a run log header (not UTF-8)") from None
        if "t_s" not in header or not set(header) <= {*COLUMNS, *TRUTH_COLUMNS}:
            raise LogFormatError(f"{path}:1: not a run log header (no t_s, or unknown columns)")
        width = len(header)
        for lineno, raw in lines:
            if not raw.endswith(b"\n"):
                yield header, None, raw.decode("utf-8", "replace")
                return
            cells = raw[:-1].split(b",")
            try:
                if len(cells) != width:
                    raise ValueError(f"{len(cells)} fields where the header has {width}")
                yield header, [float(c) for c in cells], ""
            except ValueError as exc:
                raise LogFormatError(f"{path}:{lineno}: bad log line: {exc}") from None
        yield header, None, ""


def iter_log(path: str | Path) -> Iterator[CycleRow]:
    """The rows of a log.csv with :data:`COLUMNS`, one at a time (O(1) memory); a cut-off
    last line is dropped.

    Raises:
        LogFormatError: see :func:`read_log`, or other columns than :data:`COLUMNS`.
        InputFileError: not a regular file, or a line over :data:`MAX_LOG_LINE` bytes.
        OSError: the file cannot be read.
    """
    p = _log_path(path)
    for header, cells, _cut in _parse_log(p):
        if header[: len(COLUMNS)] != COLUMNS:
            raise LogFormatError(f"{p}:1: not this version's columns")
        if cells is not None:
            yield CycleRow(*cells[: len(COLUMNS)])  # extra columns (truth) after them


def read_log(path: str | Path) -> LogData:
    """Parse a log.csv, dropping a cut-off last line (no newline, or too few fields).

    Raises:
        LogFormatError: (a ValueError) no header, or a bad line other than the last
            (named by number).
        InputFileError: (a ValueError) not a regular file (a FIFO, a device), or a line over
            :data:`MAX_LOG_LINE` bytes.
        OSError: the file cannot be read.
    """
    p = _log_path(path)
    data: list[list[float]] = []
    header: tuple[str, ...] = ()
    cut = ""
    for head, cells, tail in _parse_log(p):
        header, cut = head, tail
        if cells is not None:
            data.append(cells)
    width = len(header)
    truncated = bool(cut)
    if truncated:
        log.info("%s: dropped a cut-off last line (%d characters)", p, len(cut))
    arr = np.array(data, dtype=np.float64).reshape(len(data), width)
    columns = {name: arr[:, i].copy() for i, name in enumerate(header)}
    return LogData(str(p), header, columns, len(data), truncated)


def summary_from_log(
    path: str | Path, *, t1: float | None = None, t2: float | None = None
) -> dict[str, object]:
    """IAE, ITAE and peak speeds recomputed from a log.csv alone (no exit information; no
    IAE for a log without ``e_m``).

    Raises:
        LogFormatError: see :func:`read_log`.
        KeyError: the log lacks a column the summary needs.
    """
    data = read_log(path)
    return _assemble(_figures_from_columns(data.columns, t1, t2), None, None, faults=(),
                     extra=None)  # fmt: skip


# --- reading a run folder -----------------------------------------------------------------
class RunFolderError(ValueError):
    """A run folder, or one of its files, that cannot be read (one line, names the file)."""


def read_summary(path: str | Path) -> dict[str, Any] | None:
    """summary.json of a run folder (or the file itself); ``None`` when there is none.

    Raises:
        RunFolderError: the file exists but is not a JSON object (names it).
    """
    p = Path(path)
    if p.is_dir():
        p = p / SUMMARY_NAME
    try:
        raw = read_bounded(p, max_bytes=MAX_SUMMARY_BYTES, what="summary")
        check_nesting(raw, name=str(p))
        data = json.loads(raw.decode("utf-8"))
    except FileNotFoundError:
        return None
    except InputFileError as exc:
        raise RunFolderError(str(exc)) from None
    except OSError as exc:
        raise RunFolderError(f"{p}: unreadable: {exc.strerror or exc}") from None
    except json.JSONDecodeError as exc:  # a damaged file, not json's own jargon
        raise RunFolderError(
            f"{p}: unreadable: not valid JSON at line {exc.lineno}, column {exc.colno}"
        ) from None
    except (ValueError, RecursionError) as exc:
        raise RunFolderError(f"{p}: unreadable: {' '.join(str(exc).split())}") from None
    if not isinstance(data, dict):
        raise RunFolderError(f"{p}: not a run summary")
    return upgrade_summary(data)


def _first_text(*values: Any) -> str:
    for v in values:
        if isinstance(v, str) and v:
            return v
    return ""


def find_setting(settings: Mapping[str, Any] | None, *path: str) -> Any:
    """``settings[path[0]][path[1]]...``, or ``None`` where a level is missing."""
    node: Any = settings
    for key in path:
        if not isinstance(node, Mapping):
            return None
        node = node.get(key)
    return node


@dataclass(frozen=True)
class LoadedCapture:
    """A capture's usable records, its header settings and what was wrong with it.

    ``problem`` is a one-line ``path:line: reason`` when the file is damaged (a truncated last
    line, bad hex, wrong fields, an undecodable client packet); ``records`` then holds only
    the records before that line, which are always safe to use (a prefix of a capture is a
    capture of a shorter session). ``records`` are :class:`p3dx.recording.CaptureRecord`.
    """

    path: Path
    settings: Mapping[str, Any]
    records: tuple[Any, ...]
    problem: str | None = None
    problem_line: int | None = None


def _header_settings(path: Path) -> Mapping[str, Any]:
    try:
        with open(path, "rb") as fh:
            for raw in fh:
                if raw.strip():
                    obj = json.loads(raw.decode("utf-8"))
                    settings = obj.get("settings") if isinstance(obj, dict) else None
                    return settings if isinstance(settings, dict) else {}
    except (OSError, ValueError):
        pass
    return {}


class _DropTruncationWarning(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return "last line unreadable" not in record.getMessage()


@contextmanager
def _quiet_truncation_warning() -> Iterator[None]:
    """Mute p3dx.recording's warning about a cut-off last line while we read: the caller
    reports it itself (in ``LoadedCapture.problem``), so stderr stays one line."""
    logger = logging.getLogger("p3dx.recording")
    flt = _DropTruncationWarning()
    logger.addFilter(flt)
    try:
        yield
    finally:
        logger.removeFilter(flt)


def _line_of(text: str) -> int | None:
    for part in text.split(":")[1:]:
        if part.strip().isdigit():
            return int(part)
    return None


#: Bounds on a capture line: the header (settings) and a record of undecodable bytes are
#: the longest (the writer caps what it records); anything longer is damage.
MAX_CAPTURE_LINE = 8 * 1024 * 1024


class _NamedText(io.StringIO):
    """A capture's text with its file name, for read_capture's ``path:line:`` messages."""

    def __init__(self, text: str, name: str) -> None:
        super().__init__(text)
        self.name = name


def _scan_capture(path: Path) -> tuple[Any, tuple[int, str] | None]:
    """What to hand ``read_capture``: the path, or the text before the first line that is
    too long or nested too deeply, and that line (``(number, reason)``).

    Reads a regular file only (a FIFO or device is refused without waiting), one bounded
    line at a time, so no line can take more than :data:`MAX_CAPTURE_LINE` of memory and no
    line reaches the JSON parser's recursion limit.
    """
    kept: list[bytes] = []
    with open_regular(path, what="capture") as fh:
        lines = bounded_lines(fh, max_line=MAX_CAPTURE_LINE, name=str(path))
        while True:
            try:
                item = next(lines, None)
            except InputFileError:
                reason = f"line longer than {MAX_CAPTURE_LINE} bytes"
                return _prefix(kept, path), (len(kept) + 1, reason)
            if item is None:
                return path, None
            lineno, raw = item
            if raw.count(b"[") + raw.count(b"{") > MAX_NESTING:
                depth = nesting_depth(raw)
                if depth > MAX_NESTING:
                    reason = f"nested {depth} levels deep (at most {MAX_NESTING})"
                    return _prefix(kept, path), (lineno, reason)
            kept.append(raw)


def _prefix(kept: list[bytes], path: Path) -> Any:
    return _NamedText(b"".join(kept).decode("utf-8", "replace"), str(path))


def load_capture(path: str | Path, *, tolerate: bool = True) -> LoadedCapture:
    """Read a capture.jsonl (or a run folder's) with :func:`p3dx.recording.read_capture`.

    With ``tolerate`` (the default) a damaged file gives the records before the damage and
    names it in ``problem``; client (tx) packets must decode as commands, the first that does
    not ends the usable part, like a bad line does (a replay without it would not be the same
    run). Without ``tolerate`` only a cut-off last line is accepted (in ``problem``).

    Raises:
        RunFolderError: the file cannot be opened, or has no usable header.
        p3dx.recording.CaptureError: without ``tolerate``, a bad line before the last.
    """
    from p3dx.errors import ProtocolError
    from p3dx.protocol import decode_command
    from p3dx.recording import CaptureError, read_capture

    p = Path(path)
    if p.is_dir():
        p = p / CAPTURE_NAME
    problem: str | None = None
    line: int | None = None
    try:
        source, bad = _scan_capture(p)
    except InputFileError as exc:
        raise RunFolderError(str(exc)) from None
    except FileNotFoundError:
        raise RunFolderError(f"{p}: no such capture") from None
    except OSError as exc:
        raise RunFolderError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if bad is not None:
        bad_line, reason = bad
        if bad_line <= 1:
            raise RunFolderError(f"{p}:{bad_line}: {reason}")
        if not tolerate:
            raise CaptureError(f"{p}:{bad_line}: {reason}", line=bad_line)
    try:
        with _quiet_truncation_warning():
            cap = read_capture(source)
        records: tuple[Any, ...] = cap.records
        settings: Mapping[str, Any] = cap.settings
        if cap.truncated is not None:
            problem = f"{cap.truncated} (a cut-off last line)"
            line = _line_of(cap.truncated)
    except CaptureError as exc:
        if not tolerate:
            raise
        if exc.line <= 1 and not exc.records:
            raise RunFolderError(" ".join(str(exc).split())) from None
        records, settings = exc.records, _header_settings(p)
        problem, line = " ".join(str(exc).split()), exc.line
    except FileNotFoundError:
        raise RunFolderError(f"{p}: no such capture") from None
    except OSError as exc:
        raise RunFolderError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except RecursionError:  # not reached after the scan; a last guard all the same
        raise RunFolderError(f"{p}: nested too deeply to read") from None
    if bad is not None and problem is None:
        problem, line = f"{p}:{bad[0]}: {bad[1]}", bad[0]
    if tolerate:
        for i, rec in enumerate(records):
            if rec.direction != "tx":
                continue
            try:
                decode_command(rec.raw)
            except ProtocolError as exc:
                reason = " ".join(str(exc).split())
                problem = f"{p}:{rec.line}: client packet does not decode: {reason}"
                line, records = rec.line, records[:i]
                break
    return LoadedCapture(p, settings, tuple(records), problem, line)


def recorded_dynamics(settings: Mapping[str, Any] | None) -> str | None:
    """The built-in emulator's dynamics a capture header names, if it was one."""
    for path in (("p3dx_track", "link", "emulator", "dynamics"), ("link", "emulator", "dynamics"),
                 ("emulator", "dynamics"), ("dynamics",)):  # fmt: skip
        v = find_setting(settings, *path)
        if isinstance(v, str) and v:
            return v
    return None


def decode_sip_record(rec: Any) -> Any:
    """The :class:`p3dx.protocol.MotorSIP` of a capture record, or ``None`` if it is none.

    A SIP corrupted on the wire was recorded as it arrived: ``None`` too, not an error.
    """
    from p3dx.errors import ProtocolError
    from p3dx.protocol import PacketType, decode_sip

    raw = rec.raw
    if (
        rec.direction != "rx"
        or len(raw) < 6
        or raw[:2] != b"\xfa\xfb"
        or raw[3] not in (PacketType.SIP_STOPPED, PacketType.SIP_MOVING)
    ):
        return None
    try:
        return decode_sip(raw)
    except ProtocolError:
        return None


def identity_and_config(records: Sequence[Any]) -> tuple[Any, Any]:
    """The first SYNC2 identity and CONFIG packet the robot sent (each ``None`` if absent)."""
    from p3dx.errors import ProtocolError
    from p3dx.protocol import PacketType, decode_config, decode_identity

    ident: Any = None
    cfg: Any = None
    for rec in records:
        raw = rec.raw
        if rec.direction != "rx" or len(raw) < 6 or raw[:2] != b"\xfa\xfb":
            continue
        try:
            if raw[3] == PacketType.IDENTITY and len(raw) > 6 and ident is None:
                ident = decode_identity(raw)
            elif raw[3] == PacketType.CONFIG and cfg is None:
                cfg = decode_config(raw)
        except ProtocolError:
            continue
    return ident, cfg


class RecordedClient:
    """Recorded SIPs in the place of :class:`p3dx.client.ArcosClient` under a real Robot.

    ``p3dx.Robot(RecordedClient(...))`` converts every recorded SIP with the driver's own
    code (odometry unwrapping, ROTVEL, battery, flags), and collects what the Robot sends
    (quantised, clamped commands) in :attr:`sent`. Only the members Robot uses are here.

    ``sips`` are ``(t_s, raw, MotorSIP)``; ``cycles`` the indices of the SIPs that
    :meth:`wait_sip` hands out in turn (default: all), each after every SIP before it went
    through the Robot's hook; after the last one, the last SIP again at ``end_t_s`` (so a
    control loop ends as it did on the run).
    """

    def __init__(
        self,
        url: str,
        sips: Sequence[tuple[float, bytes, Any]],
        cycles: Sequence[int] | None = None,
        identity: Any = None,
        config: Any = None,
        *,
        end_t_s: float = math.inf,
    ) -> None:
        from p3dx.client import ClientStats

        self.url = url
        self.identity = identity
        self.config = config
        self.baud = 9600
        self.closed = False
        self.stats = ClientStats()
        self.latest_sip: Any = None
        #: ``(cycle index the packet followed, packet bytes)`` for everything sent
        self.sent: list[tuple[int, bytes]] = []
        self._hook: Any = None
        self._sips = sips
        self._cycles = list(range(len(sips)) if cycles is None else cycles)
        self._next_sip = 0  # index of the next SIP not yet through the hook
        self._next_cycle = 0
        self._seq = 0
        self._end_t_s = end_t_s
        self.cycle = -1

    def set_sip_hook(self, hook: Any) -> None:
        self._hook = hook

    def _event(self, t: float, raw: bytes, sip: Any) -> Any:
        from p3dx.client import SipEvent

        self._seq += 1
        ev = SipEvent(self._seq, t, 0.0, raw, sip)
        if self._hook is not None:
            ev = SipEvent(ev.seq, ev.t_s, ev.rx_mono, ev.raw, ev.sip, self._hook(ev))
        self.latest_sip = ev
        return ev

    def _through_hook(self, upto: int) -> Any:
        ev = None
        while self._next_sip <= upto:
            ev = self._event(*self._sips[self._next_sip])
            self._next_sip += 1
        return ev

    def wait_sip(self, timeout_s: float, *, after: int = 0) -> Any:
        if self._next_cycle >= len(self._cycles):
            return self._end_event()
        index = self._cycles[self._next_cycle]
        self.cycle = self._next_cycle
        self._next_cycle += 1
        return self._through_hook(index)

    def _end_event(self) -> Any:
        from p3dx.errors import LinkLostError

        self.cycle = len(self._cycles)
        if not self._sips:
            raise LinkLostError(f"{self.url}: no recorded SIPs")
        _, raw, sip = self._sips[min(self._next_sip, len(self._sips)) - 1]
        return self._event(self._end_t_s, raw, sip)

    def send_raw(self, *packets: bytes) -> None:
        self.sent.extend((self.cycle, p) for p in packets)

    def send(self, command: int, arg: int | bytes | None = None) -> None:
        from p3dx.protocol import encode_command

        self.send_raw(encode_command(command, arg))

    def add_tap(self, tap: Any) -> Any:
        return lambda: None

    def close(self) -> None:
        self.closed = True


#: The SI columns of :attr:`Run.sips` (one row per readable SIP; see p3dx.RobotState).
SIP_COLUMNS: tuple[str, ...] = (
    "t_s", "x_m", "y_m", "theta_rad", "v_m_s", "omega_rad_s", "left_m_s", "right_m_s",
    "battery_v", "motors_enabled", "estop", "stall_left", "stall_right", "flags", "bytes",
    "line",
)  # fmt: skip
#: The columns of :attr:`Run.commands` (one row per client packet; ``value`` NaN if none).
COMMAND_COLUMNS: tuple[str, ...] = ("t_s", "command", "value", "bytes", "line")


def sip_table(capture: LoadedCapture) -> dict[str, NDArray[Any]]:
    """The capture's SIPs in SI units, converted by :class:`p3dx.Robot` (:data:`SIP_COLUMNS`).

    ``t_s`` is the capture time (s), the pose is the robot's odometry (m, rad; unwrapped
    across roll-over from the first SIP), flags are bool arrays, ``flags`` the raw bits,
    ``bytes`` the packet length and ``line`` the capture line. Corrupted SIPs are left out.
    """
    from p3dx.robot import Robot

    sips = [(rec.t_s, rec.raw, sip, rec.line) for rec in capture.records
            if (sip := decode_sip_record(rec)) is not None]  # fmt: skip
    ident, cfg = identity_and_config(capture.records)
    client = RecordedClient(
        str(capture.path), [(t, raw, sip) for t, raw, sip, _ in sips], identity=ident, config=cfg
    )
    robot = Robot(cast(Any, client))
    rows = []
    for t, raw, _sip, line in sips:
        st = robot.wait_sip(0.0)
        rows.append((t, st.x_m, st.y_m, st.theta_rad, st.v_m_s, st.omega_rad_s, st.left_m_s,
                     st.right_m_s, st.battery_v, st.motors_enabled, st.estop, st.stall_left,
                     st.stall_right, st.flags, len(raw), line))  # fmt: skip
    out: dict[str, NDArray[Any]] = {}
    for i, name in enumerate(SIP_COLUMNS):
        kind: Any = (
            np.bool_
            if name in ("motors_enabled", "estop", "stall_left", "stall_right")
            else np.int64
            if name in ("flags", "bytes", "line")
            else np.float64
        )
        out[name] = np.array([r[i] for r in rows], dtype=kind)
    return out


#: The columns of :attr:`Run.sonar` (one row per sonar reading a SIP carried).
SONAR_COLUMNS: tuple[str, ...] = (
    "t_s", "disc", "range_m", "x_m", "y_m", "echo", "sip",
)  # fmt: skip


def sonar_table(capture: LoadedCapture) -> dict[str, NDArray[Any]]:
    """Every sonar reading the SIPs carried, in SI units and in the robot's frame.

    ``t_s`` is the capture time (s) of the SIP, ``disc`` the disc number, ``range_m`` the
    range (m, the robot's RangeConvFactor); ``x_m``, ``y_m`` the echo point in the robot
    frame (axle centre, x forward, y left; the disc's ARIA pose plus the range along its
    axis); ``echo`` false for a no-echo reading (5 m or more: the range is then the maximum);
    ``sip`` the SIP's index among the readable SIPs (:attr:`Run.sips` row).
    """
    from p3dx.params import params_for
    from p3dx.robot import NO_ECHO_MM

    ident, _cfg = identity_and_config(capture.records)
    subclass = getattr(ident, "subclass", None) or "p3dx-sh"
    params = params_for(subclass)
    rows: list[tuple[float, int, float, float, float, bool, int]] = []
    index = -1
    for rec in capture.records:
        sip = decode_sip_record(rec)
        if sip is None:
            continue
        index += 1
        for disc, rng in sip.sonar:
            if not 0 <= disc < params.sonar_num:
                continue
            pose = params.sonar_poses[disc]
            r = params.range_m(rng)
            th = math.radians(pose.th_deg)
            x = pose.x_mm / 1000.0 + r * math.cos(th)
            y = pose.y_mm / 1000.0 + r * math.sin(th)
            rows.append((rec.t_s, int(disc), r, x, y, rng < NO_ECHO_MM, index))
    kinds: tuple[Any, ...] = (np.float64, np.int64, np.float64, np.float64, np.float64,
                              np.bool_, np.int64)  # fmt: skip
    return {name: np.array([r[i] for r in rows], dtype=kinds[i])
            for i, name in enumerate(SONAR_COLUMNS)}  # fmt: skip


def cycle_clock_offset(
    log_cols: Mapping[str, NDArray[np.float64]], sips: Mapping[str, NDArray[Any]]
) -> float | None:
    """The capture time (s) of the SIP that was log.csv's ``t_s = 0``, or ``None``.

    log.csv's times count from the loop's first SIP; the capture's from its first packet.
    The offset is the capture time of the SIP whose pose is the first row's and after which
    every row's pose is the SIP's ``t_s`` later (within 1 µs of time, 1e-9 of pose), so it
    is found from the two files alone, also for a run with lost SIPs.
    """
    t_log = log_cols.get("t_s")
    if t_log is None or t_log.size == 0 or sips["t_s"].size == 0:
        return None
    t_sip = sips["t_s"]
    pose_log = np.column_stack([log_cols["x_m"], log_cols["y_m"]])
    pose_sip = np.column_stack([sips["x_m"], sips["y_m"]])
    probe = sorted({0, int(t_log.size) // 2, int(t_log.size) - 1})
    for i in np.flatnonzero(np.all(np.abs(pose_sip - pose_log[0]) < 1e-9, axis=1)):
        t0 = float(t_sip[i]) - float(t_log[0])
        ok = True
        for k in probe:
            j = int(np.searchsorted(t_sip, t0 + t_log[k] - 2e-6))
            if (j >= t_sip.size or abs(t_sip[j] - (t0 + t_log[k])) > 2e-6
                    or np.any(np.abs(pose_sip[j] - pose_log[k]) > 1e-9)):  # fmt: skip
                ok = False
                break
        if ok:
            return t0
    return None


def command_table(capture: LoadedCapture) -> tuple[dict[str, NDArray[Any]], tuple[str, ...]]:
    """The client's packets: :data:`COMMAND_COLUMNS` arrays and each command's name.

    ``command`` is the ARCOS command number, ``value`` its integer argument (NaN for none or
    a string argument), ``t_s`` the capture time (s). Packets that do not decode are left out.
    """
    from p3dx.errors import ProtocolError
    from p3dx.protocol import Command, decode_command
    from p3dx.recording import describe

    rows: list[tuple[float, int, float, int, int]] = []
    names: list[str] = []
    handshake = True  # until the session's OPEN, packets 0/1/2 are SYNC0/1/2 (as recorded)
    for rec in capture.records:
        if rec.direction != "tx":
            continue
        try:
            cmd = decode_command(rec.raw)
        except ProtocolError:
            continue
        value = float(cmd.value) if isinstance(cmd.value, int) else math.nan
        rows.append((rec.t_s, int(cmd.command), value, len(rec.raw), rec.line))
        names.append(describe("tx", rec.raw, cmd, handshake=handshake).split(" ")[0])
        if len(rec.raw) > 6 and cmd.command == Command.OPEN:
            handshake = False
    kinds = (np.float64, np.int64, np.float64, np.int64, np.int64)
    table = {name: np.array([r[i] for r in rows], dtype=kinds[i])
             for i, name in enumerate(COMMAND_COLUMNS)}  # fmt: skip
    return table, tuple(names)


@dataclass(frozen=True)
class RunFrames:
    """A run as pandas DataFrames (:meth:`Run.to_pandas`); ``None`` where a file is missing."""

    cycles: Any
    sips: Any
    commands: Any
    summary: dict[str, Any] | None


@dataclass(frozen=True)
class Run:
    """A run folder read back (:func:`load_run`); numpy arrays, SI units (names carry them).

    Attributes:
        path: the run folder.
        log: log.csv parsed (``None`` without one).
        summary: summary.json (``None`` without one).

    The capture is read when first asked for (:attr:`capture`, :attr:`sips`,
    :attr:`commands`), so reading a run for its log alone stays cheap.
    """

    path: Path
    log: LogData | None
    summary: dict[str, Any] | None

    @cached_property
    def capture(self) -> LoadedCapture | None:
        """capture.jsonl, tolerantly read (``None`` without one; ``.problem`` names damage).

        Raises:
            RunFolderError: a capture without a usable header.
        """
        path = self.path / CAPTURE_NAME
        return load_capture(path) if path.exists() else None

    @property
    def controller(self) -> str:
        """The tracking law that ran (``fuzzy``, ``tanh``), ``""`` if not recorded."""
        return _first_text(
            find_setting(self.summary, "settings", "controller"),
            find_setting(self.summary, "settings", "loop", "controller", "controller"),
        )

    @property
    def trajectory(self) -> str:
        """The trajectory's kind (``positioning``, ``line``, ``eight``, a file), or ``""``."""
        return _first_text(
            find_setting(self.summary, "settings", "trajectory_params", "kind"),
            find_setting(self.summary, "settings", "loop", "trajectory", "kind"),
            find_setting(self.summary, "settings", "trajectory"),
        )

    @property
    def cycles(self) -> dict[str, NDArray[np.float64]]:
        """log.csv's columns (:data:`COLUMNS`), one row per control cycle; empty without one."""
        if self.log is None:
            return {}
        return {k: v for k, v in self.log.columns.items() if k not in TRUTH_COLUMNS}

    @property
    def truth(self) -> dict[str, NDArray[np.float64]]:
        """The built-in emulator's true pose per cycle (:data:`TRUTH_COLUMNS`); empty for a
        robot's run."""
        if self.log is None:
            return {}
        return {k: v for k, v in self.log.columns.items() if k in TRUTH_COLUMNS}

    @property
    def settings(self) -> Mapping[str, Any]:
        """What produced the run: summary.json's settings, else the capture header's."""
        s = find_setting(self.summary, "settings")
        if isinstance(s, Mapping) and s:
            return s
        return self.capture.settings if self.capture is not None else {}

    @cached_property
    def sips(self) -> dict[str, NDArray[Any]]:
        """The recorded SIPs in SI units (:func:`sip_table`); empty without a capture."""
        if self.capture is None:
            return {name: np.zeros(0) for name in SIP_COLUMNS}
        return sip_table(self.capture)

    @cached_property
    def _commands(self) -> tuple[dict[str, NDArray[Any]], tuple[str, ...]]:
        if self.capture is None:
            return {name: np.zeros(0) for name in COMMAND_COLUMNS}, ()
        return command_table(self.capture)

    @property
    def commands(self) -> dict[str, NDArray[Any]]:
        """The client's packets (:func:`command_table`); empty without a capture."""
        return self._commands[0]

    @property
    def command_names(self) -> tuple[str, ...]:
        """The name of each row of :attr:`commands` (``"VEL"``, ``"RVEL"``, ...)."""
        return self._commands[1]

    @cached_property
    def sonar(self) -> dict[str, NDArray[Any]]:
        """The sonar readings the SIPs carried (:func:`sonar_table`); empty without a capture."""
        if self.capture is None:
            return {name: np.zeros(0) for name in SONAR_COLUMNS}
        return sonar_table(self.capture)

    @cached_property
    def cycle_t0_s(self) -> float | None:
        """Capture time (s) of log.csv's ``t_s = 0`` (:func:`cycle_clock_offset`), if known.

        ``capture t = log t + cycle_t0_s``: both files on one clock, the robot's.
        """
        if self.log is None or self.capture is None:
            return None
        return cycle_clock_offset(self.log.columns, self.sips)

    def to_pandas(self) -> RunFrames:
        """The cycles, SIPs and commands as DataFrames (needs the ``[pandas]`` extra).

        Raises:
            ImportError: pandas is not installed (the message names the extra).
        """
        try:
            import pandas as pd
        except ImportError:
            raise ImportError('pandas is not installed: pip install "p3dx[pandas]"') from None
        cycles = pd.DataFrame(self.cycles) if self.log is not None else None
        sips = commands = None
        if self.capture is not None:
            sips = pd.DataFrame(self.sips)
            commands = pd.DataFrame(self.commands)
            commands.insert(2, "name", list(self.command_names))
        return RunFrames(cycles, sips, commands, self.summary)


def load_run(run_dir: str | Path) -> Run:
    """Read a run folder: log.csv, capture.jsonl and summary.json, whichever are there.

    A damaged capture is read up to the damage (``run.capture.problem`` says where), when
    first used; a log.csv's cut-off last line is dropped.

    Raises:
        RunFolderError: not a directory, none of the three files, or a log.csv / summary.json
            that cannot be parsed (names the file).
    """
    p = Path(run_dir)
    if not p.is_dir():
        raise RunFolderError(f"{p}: not a run folder (no such directory)")
    log_data: LogData | None = None
    if (p / LOG_NAME).exists():
        try:
            log_data = read_log(p / LOG_NAME)
        except (LogFormatError, OSError) as exc:
            raise RunFolderError(str(exc)) from None
    summary = read_summary(p)
    if log_data is None and summary is None and not (p / CAPTURE_NAME).exists():
        raise RunFolderError(
            f"{p}: not a run folder (no {LOG_NAME}, {CAPTURE_NAME} or {SUMMARY_NAME})"
        )
    return Run(p, log_data, summary)


__all__ = [
    "CAPTURE_NAME",
    "CAPTURE_VERSION",
    "COLUMNS",
    "COMMAND_COLUMNS",
    "EXCITE_COLUMNS",
    "FORMATS",
    "LOG_NAME",
    "LOG_VERSION",
    "RUN_FILES",
    "SIP_COLUMNS",
    "SONAR_COLUMNS",
    "SUMMARY_NAME",
    "SUMMARY_VERSION",
    "TRUTH_COLUMNS",
    "LoadedCapture",
    "LogData",
    "LogFormatError",
    "RecordedClient",
    "Run",
    "RunFolderError",
    "RunFrames",
    "RunLog",
    "RunMetrics",
    "command_table",
    "create_exclusive",
    "cycle_clock_offset",
    "decode_sip_record",
    "find_setting",
    "identity_and_config",
    "iter_log",
    "load_capture",
    "load_run",
    "read_log",
    "read_summary",
    "recorded_dynamics",
    "run_files_in",
    "sip_table",
    "software_versions",
    "sonar_table",
    "summarise",
    "summary_from_log",
    "upgrade_summary",
    "write_atomic",
]
