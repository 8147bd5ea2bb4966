"""Shared pieces of the ``p3dx`` subcommands that drive a robot (track, experiments, excite).

Layer: tools (CLI glue; may print). One option table per command, built from
:class:`Option` rows, gives both the argparse flags and the TOML keys, so the two never
drift apart. Values are resolved with the precedence of STYLE.md habit 9:

    command line > environment (``P3DX_PORT``, ``P3DX_BAUD``) > ``--config FILE.toml`` > defaults

A TOML file holds the keys at top level (``tv_max = 0.3``; ``-`` and ``_`` are the same) and
optionally in a table named after the command (``[track]``), which wins over the top level.
Tables named after other subcommands are skipped, so one file can serve several commands;
any other unknown key is a one-line error. No eval or shell anywhere: TOML is read with
:mod:`tomllib` and every value goes through the same converter as its flag.

Also here: starting the built-in emulator on a pty (``serve_pty``) with the right clock,
the client clock to inject, the run-directory name, and the one-line live status that
stays quiet when stdout is not a terminal.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import shutil
import stat
import sys
import time
import tomllib
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from p3dx.errors import ConfigError

if TYPE_CHECKING:
    from p3dx.emulator.faults import FaultPlan

#: Exit codes shared by the subcommands (tools/cli.py documents the same ones).
EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_SIGINT = 130
EXIT_SIGTERM = 143

#: The host baud rates ARCOS knows (docs/arcos-protocol.md §2.8).
BAUD_RATES: tuple[int, ...] = (9600, 19200, 38400, 57600, 115200)

#: Every subcommand name: their ``[table]`` in a shared TOML file is not ours to check.
_SUBCOMMAND_TABLES = ("track", "info", "emulate", "experiments", "plot", "replay", "excite",
                      "identify")  # fmt: skip


class UsageError(ConfigError):
    """A bad option value, config file or combination: one line, exit code 2."""


# --- converters: str (command line, environment) or a TOML value -> checked value --------
def _text(value: object, what: str) -> str:
    if isinstance(value, str):
        return value.strip()
    raise ValueError(f"{what} must be a string, got {value!r}")


def to_str(value: object) -> str:
    """A non-empty string."""
    text = _text(value, "value")
    if not text:
        raise ValueError("must not be empty")
    return text


def to_float(
    *, lo: float | None = None, hi: float | None = None, lo_open: bool = False
) -> Callable[[object], float]:
    """A finite float in ``[lo, hi]`` (``(lo, hi]`` with ``lo_open``)."""

    def convert(value: object) -> float:
        if isinstance(value, bool):
            raise ValueError(f"expected a number, got {value!r}")
        if isinstance(value, int | float):
            x = float(value)
        else:
            text = _text(value, "a number")
            try:
                x = float(text)
            except ValueError:
                raise ValueError(f"expected a number, got {text!r}") from None
        if not math.isfinite(x):
            raise ValueError(f"expected a finite number, got {value!r}")
        if lo is not None and (x <= lo if lo_open else x < lo):
            raise ValueError(f"must be {'>' if lo_open else '>='} {lo:g}, got {x:g}")
        if hi is not None and x > hi:
            raise ValueError(f"must be <= {hi:g}, got {x:g}")
        return x

    return convert


def to_int(*, lo: int | None = None, hi: int | None = None) -> Callable[[object], int]:
    """An int in ``[lo, hi]``."""

    def convert(value: object) -> int:
        if isinstance(value, bool):
            raise ValueError(f"expected an integer, got {value!r}")
        if isinstance(value, int):
            n = value
        else:
            text = _text(value, "an integer")
            try:
                n = int(text)
            except ValueError:
                raise ValueError(f"expected an integer, got {text!r}") from None
        if lo is not None and n < lo:
            raise ValueError(f"must be >= {lo}, got {n}")
        if hi is not None and n > hi:
            raise ValueError(f"must be <= {hi}, got {n}")
        return n

    return convert


def to_bool(value: object) -> bool:
    """A TOML boolean, or true/false/yes/no/1/0 from the environment."""
    if isinstance(value, bool):
        return value
    text = _text(value, "true or false").lower()
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"expected true or false, got {text!r}")


def to_choice(*choices: str) -> Callable[[object], str]:
    """One of ``choices``."""

    def convert(value: object) -> str:
        text = _text(value, "a name")
        if text not in choices:
            raise ValueError(f"expected one of {', '.join(choices)}, got {text!r}")
        return text

    return convert


def to_floats(
    n: int, *, lo_open: float | None = None, hi: float | None = None
) -> Callable[[object], tuple[float, ...]]:
    """``n`` finite floats, as ``"A,B,C"`` or a TOML array (each in (``lo_open``, ``hi``])."""
    one = to_float(lo=lo_open, hi=hi, lo_open=lo_open is not None)

    def convert(value: object) -> tuple[float, ...]:
        if isinstance(value, list | tuple):
            items: Sequence[object] = value
        else:
            items = [c for c in _text(value, f"{n} numbers").split(",")]
        if len(items) != n:
            raise ValueError(f"expected {n} comma-separated numbers, got {value!r}")
        return tuple(one(c) for c in items)

    return convert


def to_port(value: object) -> str:
    """A robot port: a device path or a URL (``socket://HOST:PORT`` checked here)."""
    from p3dx.errors import TransportError
    from p3dx.robot import check_url

    text = to_str(value)
    try:
        check_url(text)
    except TransportError as exc:
        raise ValueError(str(exc)) from None
    return text


def to_baud(value: object) -> int:
    """One of the ARCOS host rates (9600 ... 115200)."""
    n = to_int()(value)
    if n not in BAUD_RATES:
        raise ValueError(f"expected one of {', '.join(map(str, BAUD_RATES))}, got {n}")
    return n


def to_switch_baud(value: object) -> int | None:
    """A HOSTBAUD target rate, or ``off`` (``None``: stay at the start rate)."""
    if isinstance(value, bool) and not value:
        return None
    if isinstance(value, str) and value.strip().lower() in ("off", "none", "no", "0"):
        return None
    return to_baud(value)


def to_faults(value: object) -> str:
    """A fault spec for the built-in emulator, checked by :meth:`FaultPlan.parse`."""
    from p3dx.emulator.faults import FaultPlan

    text = _text(value, "a fault spec")
    try:
        return FaultPlan.parse(text).spec()
    except ConfigError as exc:
        raise ValueError(str(exc)) from None


def to_dynamics(value: object) -> str:
    """A dynamics preset name or a ``.toml`` file (checked by the emulator's loader)."""
    from p3dx.emulator.model import load_dynamics

    text = _text(value, "a dynamics name")
    try:
        load_dynamics(text)
    except ConfigError as exc:
        raise ValueError(str(exc)) from None
    return text


# --- the option table --------------------------------------------------------------------
@dataclass(frozen=True)
class Option:
    """One setting: its key (settings and TOML), its flags, converter, default and help.

    ``switch=True`` makes a ``--name/--no-name`` pair. ``env`` names an environment
    variable that overrides the TOML file. ``cli_only`` keys (``--config``) are not read
    from a file.
    """

    key: str
    flags: tuple[str, ...]
    convert: Callable[[object], Any]
    default: Any
    help: str
    metavar: str | None = None
    env: str | None = None
    switch: bool = False
    cli_only: bool = False


#: How to reach the robot; the built-in emulator when no port is given.
LINK_OPTIONS: tuple[Option, ...] = (
    Option("port", ("--port",), to_port, None,
           "the robot's port or URL (/dev/ttyUSB0, socket://host:8101); without it the "
           "built-in emulator runs on a pty [env P3DX_PORT]", metavar="URL", env="P3DX_PORT"),
    Option("baud", ("--baud",), to_baud, 9600,
           "start baud rate (9600 ... 115200) [env P3DX_BAUD]", metavar="N", env="P3DX_BAUD"),
    Option("switch_baud", ("--switch-baud",), to_switch_baud, 38400,
           "HOSTBAUD rate to switch to after connecting, or off", metavar="RATE|off"),
    Option("config", ("--config",), to_str, None,
           "TOML file of settings (the command line wins over it)", metavar="FILE.toml",
           cli_only=True),
)  # fmt: skip

#: Settings of the built-in emulator (refused together with --port).
EMULATOR_OPTIONS: tuple[Option, ...] = (
    Option("lockstep", ("--lockstep",), to_bool, False,
           "built-in emulator in lockstep: emulated time, as fast as the loop runs",
           switch=True),
    Option("speed", ("--speed",), to_float(lo=0.0, hi=1000.0, lo_open=True), None,
           "built-in emulator at N x real time", metavar="N"),
    Option("dynamics", ("--dynamics",), to_dynamics, "laser",
           "built-in emulator's velocity dynamics: a preset name or a .toml file",
           metavar="NAME"),
    Option("faults", ("--faults",), to_faults, "",
           "faults for the built-in emulator, e.g. drop=0.1,estop=5-8 (see p3dx emulate)",
           metavar="SPEC"),
    Option("pace", ("--pace",), to_bool, None,
           "built-in emulator sends its bytes at the line rate, 10 bits each (default: on in "
           "real time, off in lockstep and at --speed N)", switch=True),
)  # fmt: skip


def add_options(parser: argparse.ArgumentParser, options: Sequence[Option]) -> None:
    """Add ``options`` to ``parser``; defaults stay ``None`` so precedence can be resolved.

    A bad value is refused by argparse with one line and exit code 2.
    """
    for opt in options:
        if opt.switch:
            parser.add_argument(
                *opt.flags,
                dest=opt.key,
                action=argparse.BooleanOptionalAction,
                default=None,
                help=_help(opt),
            )
            continue
        parser.add_argument(
            *opt.flags,
            dest=opt.key,
            type=_argtype(opt),
            default=None,
            metavar=opt.metavar,
            help=_help(opt),
        )


def _help(opt: Option) -> str:
    if opt.default is None or opt.default == "" or "default" in opt.help:
        return opt.help
    return f"{opt.help} (default: {_show(opt.default)})"


def _show(value: object) -> str:
    if value is None:
        return "none"
    if value is True or value is False:
        return "on" if value else "off"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple):
        return ",".join(_show(v) for v in value)
    return str(value)


class _GivenNone:
    """A flag given with a value that converts to ``None`` (``--switch-baud off``).

    argparse's "not given" is ``None`` too; this marker keeps the two apart, so the command
    line still wins over the file and the default. :func:`resolve` turns it into ``None``.
    """

    __slots__ = ()

    def __repr__(self) -> str:
        return "None (given)"


_GIVEN_NONE = _GivenNone()


def _argtype(opt: Option) -> Callable[[str], Any]:
    def convert(text: str) -> Any:
        try:
            value = opt.convert(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
        return _GIVEN_NONE if value is None else value

    convert.__name__ = opt.key  # argparse names the type in some messages
    return convert


def load_toml(path: str, command: str, options: Sequence[Option]) -> dict[str, Any]:
    """The settings of a TOML file for ``command``, converted and checked.

    Raises:
        UsageError: unreadable file, bad TOML, unknown key, or a bad value (names the key).
    """
    text = _read_config(path)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"config {path}: not valid TOML ({exc})") from None
    by_key = {o.key: o for o in options if not o.cli_only}
    raw: dict[str, tuple[str, object]] = {}
    table = data.get(command, {})
    if not isinstance(table, dict):
        raise UsageError(f"config {path}: {command} must be a table ([{command}])")
    for where, items in (("", data), (f"[{command}] ", table)):
        for name, value in items.items():
            if where == "" and isinstance(value, dict) and name in _SUBCOMMAND_TABLES:
                continue
            key = name.replace("-", "_")
            if key not in by_key:
                known = ", ".join(sorted(by_key))
                raise UsageError(f"config {path}: unknown key {where}{name!r} (known: {known})")
            raw[key] = (f"{where}{name}", value)
    out: dict[str, Any] = {}
    for key, (label, value) in raw.items():
        try:
            out[key] = by_key[key].convert(value)
        except ValueError as exc:
            raise UsageError(f"config {path}: {label}: {exc}") from None
    return out


#: A config file larger than this is refused (a settings file is a few hundred bytes).
MAX_CONFIG_BYTES = 1 << 20


def _read_config(path: str) -> str:
    """The text of a config file; only a regular, UTF-8 file of at most 1 MiB is read.

    Opened non-blocking and checked with ``fstat`` before reading, so a FIFO or a device
    (``/dev/zero``) is refused at once instead of hanging or reading forever.

    Raises:
        UsageError: missing or unreadable, not a regular file, too large, or not UTF-8.
    """
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise UsageError(f"cannot read config {path}: {exc.strerror or exc}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            kind = "a directory" if stat.S_ISDIR(info.st_mode) else "not a regular file"
            raise UsageError(f"config {path}: {kind} (give a .toml file)")
        if info.st_size > MAX_CONFIG_BYTES:
            raise UsageError(
                f"config {path}: {info.st_size} bytes is too large for a settings file "
                f"(at most {MAX_CONFIG_BYTES})"
            )
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise UsageError(f"cannot read config {path}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UsageError(
            f"config {path}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
            f"{exc.start}); TOML files are UTF-8"
        ) from None


def resolve(
    args: argparse.Namespace,
    command: str,
    options: Sequence[Option],
    *,
    environ: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """Every option's value: command line > environment > TOML (``args.config``) > default.

    Raises:
        UsageError: a bad TOML file or a bad environment value (names the variable).
    """
    env = os.environ if environ is None else environ
    config = getattr(args, "config", None)
    from_file = load_toml(config, command, options) if config else {}
    out: dict[str, Any] = {}
    for opt in options:
        cli = getattr(args, opt.key, None)
        if cli is _GIVEN_NONE:
            out[opt.key] = None
        elif cli is not None:
            out[opt.key] = cli
        elif opt.env and env.get(opt.env, "").strip():
            try:
                out[opt.key] = opt.convert(env[opt.env])
            except ValueError as exc:
                raise UsageError(f"environment {opt.env}={env[opt.env]!r}: {exc}") from None
        elif opt.key in from_file:
            out[opt.key] = from_file[opt.key]
        else:
            out[opt.key] = opt.default
    return out


# --- link settings and the built-in emulator ----------------------------------------------
@dataclass(frozen=True)
class LinkSettings:
    """Where the robot is: a port URL, or the built-in emulator and its settings.

    Attributes:
        port: the robot's URL; ``None`` starts the built-in emulator on a pty.
        baud: the start rate (bit/s).
        switch_baud: HOSTBAUD target (bit/s) or ``None`` to stay at ``baud``.
        lockstep: built-in emulator in lockstep (emulated time is the client's clock).
        speed: built-in emulator at this many times real time (``None``: real time).
        dynamics: the built-in emulator's dynamics preset or file.
        faults: the built-in emulator's fault spec (``""``: none).
        seed: the built-in emulator's random seed.
        pace: the built-in emulator paces its output at the line rate (``None``: on in real
            time, off in lockstep and at N x, as :func:`~p3dx.emulator.serve_pty` does).
    """

    port: str | None = None
    baud: int = 9600
    switch_baud: int | None = 38400
    lockstep: bool = False
    speed: float | None = None
    dynamics: str = "laser"
    faults: str = ""
    seed: int = 0
    pace: bool | None = None

    def __post_init__(self) -> None:
        if self.port is not None:
            given = [
                name
                for name, on in (
                    ("--lockstep", self.lockstep),
                    ("--speed", self.speed is not None),
                    ("--faults", bool(self.faults)),
                    ("--dynamics", self.dynamics != "laser"),
                    ("--pace/--no-pace", self.pace is not None),
                )
                if on
            ]
            if given:
                raise UsageError(
                    f"{', '.join(given)} apply only to the built-in emulator, not to a "
                    f"robot port ({self.port}, from --port or P3DX_PORT)"
                )
        if self.lockstep and self.speed is not None:
            raise UsageError("--lockstep and --speed exclude each other")

    @property
    def builtin(self) -> bool:
        """True when the built-in emulator is used."""
        return self.port is None

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> LinkSettings:
        """From :func:`resolve`'s output (missing keys take the defaults).

        Raises:
            UsageError: emulator options together with a port, or lockstep with speed.
        """
        kw = {k: values[k] for k in ("port", "baud", "switch_baud", "lockstep", "speed",
                                     "dynamics", "faults", "pace") if k in values}  # fmt: skip
        return cls(**kw)

    def describe(self) -> dict[str, object]:
        """JSON-ready, for summary.json and capture headers."""
        out: dict[str, object] = {
            "port": self.port or "built-in emulator (pty)",
            "baud": self.baud,
            "switch_baud": self.switch_baud,
        }
        if self.builtin:
            out["emulator"] = {
                "clock": self.clock_name,
                "dynamics": self.dynamics,
                "faults": self.faults,
                "seed": self.seed,
                "pace": self.paced,
            }
        return out

    @property
    def paced(self) -> bool:
        """Whether the built-in emulator paces its bytes (``pace``, else on in real time)."""
        if self.pace is not None:
            return self.pace
        return not self.lockstep and self.speed in (None, 1.0)

    @property
    def clock_name(self) -> str:
        """``lockstep``, ``real`` or ``Nx``."""
        if self.lockstep:
            return "lockstep"
        return "real" if self.speed is None else f"{self.speed:g}x"


def fault_plan(spec: str) -> FaultPlan | None:
    """The parsed fault plan, ``None`` for an empty spec.

    Raises:
        ConfigError: a bad spec.
    """
    from p3dx.emulator.faults import FaultPlan

    return FaultPlan.parse(spec) if spec else None


def start_emulator(
    link: LinkSettings, *, pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> Any:
    """Start the built-in emulator on a pty with ``link``'s clock, dynamics, faults and pacing.

    Returns the emulator handle (a context manager; ``.url``, ``.sim_time()``, ``.emulator``).

    Raises:
        ConfigError: bad dynamics or faults; TransportError: no pty could be opened.
    """
    from p3dx.emulator import Emulator, serve_pty

    emulator = Emulator(
        dynamics=link.dynamics, faults=fault_plan(link.faults), seed=link.seed, pose=pose
    )
    clock: str | float = "lockstep" if link.lockstep else (link.speed or "real")
    if clock == 1.0:
        clock = "real"
    return serve_pty(emulator, clock=clock, pace=link.pace)


def client_clock(link: LinkSettings, handle: Any) -> Callable[[], float]:
    """The clock the client stamps SIPs with: emulated time unless real time is real.

    In lockstep or at N x, the emulator's ``sim_time`` (so the reference time is emulated
    time); on a robot or a real-time emulator, :func:`time.monotonic`.
    """
    if handle is not None and (link.lockstep or link.speed is not None):
        return handle.sim_time  # type: ignore[no-any-return]
    return time.monotonic


# --- output --------------------------------------------------------------------------------
def run_dir(base: str | Path, *parts: str, now: datetime | None = None) -> Path:
    """A fresh ``base/<YYYYmmdd-HHMMSS>-<parts...>`` (``-2``, ``-3`` ... if taken); not created."""
    stamp = (now or datetime.now()).strftime("%Y%m%d-%H%M%S")
    name = "-".join([stamp, *(_slug(p) for p in parts if p)])
    path = Path(base) / name
    n = 2
    while path.exists():
        path = Path(base) / f"{name}-{n}"
        n += 1
    return path


def _slug(text: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in text) or "run"


class StatusLine:
    """A one-line live status on a terminal, rewritten in place; silent when not a TTY.

    Updates are rate-limited by wall time (``min_interval_s``), so a lockstep run at many
    times real time does not flood the terminal. :meth:`close` ends the line.

    Args:
        stream: where to write (default ``sys.stdout``).
        enabled: force on or off; default: ``stream.isatty()``.
        min_interval_s: the shortest time between two redraws (s).
    """

    def __init__(
        self,
        stream: IO[str] | None = None,
        *,
        enabled: bool | None = None,
        min_interval_s: float = 0.1,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._stream = sys.stdout if stream is None else stream
        if enabled is None:
            try:
                enabled = self._stream.isatty()
            except (AttributeError, ValueError):
                enabled = False
        self.enabled = enabled
        self._interval = min_interval_s
        self._clock = clock
        self._last = -math.inf
        self._shown = 0

    def update(self, text: str, *, force: bool = False) -> None:
        """Show ``text`` (cut to the terminal width) unless the last redraw was too recent."""
        if not self.enabled:
            return
        now = self._clock()
        if not force and now - self._last < self._interval:
            return
        self._last = now
        width = max(shutil.get_terminal_size((100, 24)).columns - 1, 20)
        line = text[:width]
        pad = max(self._shown - len(line), 0)
        try:
            self._stream.write("\r" + line + " " * pad)
            self._stream.flush()
        except (OSError, ValueError):
            self.enabled = False
            return
        self._shown = len(line)

    def close(self) -> None:
        """End the status line (a newline if anything was shown); idempotent."""
        if self.enabled and self._shown:
            try:
                self._stream.write("\n")
                self._stream.flush()
            except (OSError, ValueError):
                pass
        self._shown = 0

    def __enter__(self) -> StatusLine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@contextmanager
def loop_logs_quiet(verbose: int) -> Iterator[None]:
    """Without ``-v``, the loop's own report of why it stopped is left out of stderr.

    The tool prints that reason as its one line; the loop's log record would be a second
    line (and, for an unexpected error, a traceback). ``-v`` shows them again.
    """
    logger = logging.getLogger("controller.loop")
    old = logger.level
    if not verbose:
        logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(old)


def error_line(command: str, message: str, code: int = EXIT_USAGE) -> int:
    """Print ``p3dx COMMAND: error: MESSAGE`` (one line) on stderr and return ``code``."""
    first = " ".join(str(message).split())
    emit([f"p3dx {command}: error: {first}"], sys.stderr)
    return code


def emit(lines: Sequence[str], stream: IO[str] | None = None) -> bool:
    """Print ``lines`` and flush; False if the reader has gone (a broken pipe).

    ``p3dx track ... | head`` must not turn a completed run into a failure: a broken pipe
    is swallowed here, and the stream's descriptor is pointed at /dev/null so the final
    flush at exit does not fail either. The caller keeps its own exit code.
    """
    out = sys.stdout if stream is None else stream
    try:
        for line in lines:
            out.write(line + "\n")
        out.flush()
        return True
    except BrokenPipeError:
        _silence(out)
        return False
    except (OSError, ValueError):  # a closed or failing terminal: nothing more to say
        return False


def _silence(stream: IO[str]) -> None:
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stream.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass
