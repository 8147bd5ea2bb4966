"""The option vocabulary of the ``p3dx`` commands and config loading (TOML, environment).

Layer: tools (the command line). One table per command, built from :class:`Option` rows,
gives both the argparse flags and the TOML keys, so the two never drift apart; the jobs
(:mod:`tools.jobs`) use the same converters to check settings built in code. Values are
resolved with this precedence:

    command line > environment (``P3DX_PORT``, ``P3DX_BAUD``) > ``--config FILE.toml`` > defaults

A TOML file holds the keys at top level (``tv_max = 0.3``; ``-`` and ``_`` are the same) and
optionally in a table named after the command (``[track]``), which wins over the top level.
Tables named after other subcommands are skipped, so one file can serve several commands;
any other unknown key is a one-line error. No eval or shell anywhere: TOML is read with
:mod:`tomllib` and every value goes through the same converter as its flag.

Nothing here prints; nothing here touches a robot.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import re
import stat
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from controller.safeio import InputFileError, check_nesting
from p3dx.errors import ConfigError

log = logging.getLogger(__name__)

#: The host baud rates ARCOS knows.
BAUD_RATES: tuple[int, ...] = (9600, 19200, 38400, 57600, 115200)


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
    n: int,
    *,
    lo_open: float | None = None,
    hi: float | None = None,
    lo: float | None = None,
) -> Callable[[object], tuple[float, ...]]:
    """``n`` finite floats, as ``"A,B,C"`` or a TOML array (each in (``lo_open``, ``hi``],
    or in [``lo``, ``hi``])."""
    if lo is not None:
        one = to_float(lo=lo, hi=hi)
    else:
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


#: ``HOST:PORT`` as RosAria/ARIA users type it (``localhost:8101``, ``10.0.0.5:8101``,
#: ``[::1]:8101``): a device path never has this shape (no ``/``, ends in ``:digits``).
_HOST_PORT = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9][A-Za-z0-9.-]*):(\d+)$")

#: The port value that means the built-in emulator (also ``--emulator``).
EMULATOR_PORT = "emulator"


def port_url(text: str) -> str:
    """The URL pyserial opens for a port as a user types it.

    ``HOST:PORT`` and ``tcp://HOST:PORT`` become ``socket://HOST:PORT``; device paths and
    other URLs (``socket://``, ``rfc2217://``) are kept as given.
    """
    if text.lower().startswith("tcp://"):
        return "socket://" + text[len("tcp://") :]
    if _HOST_PORT.match(text):
        return "socket://" + text
    return text


def _port_guess(text: str) -> str | None:
    """What a port that cannot be a device path most likely meant (MobileSim's bare 8101,
    a bare host, a device name without /dev/), or None."""
    import os

    if "/" in text or os.path.exists(text):
        return None
    if re.fullmatch(r":?\d{1,5}", text):
        return f"a TCP port? give HOST:PORT, e.g. localhost:{text.lstrip(':')}"
    if re.fullmatch(r"localhost|\d{1,3}(\.\d{1,3}){3}|[A-Za-z0-9-]+(\.[A-Za-z0-9-]+)+", text):
        return f"a host? give HOST:PORT, e.g. {text}:8101"
    if re.fullmatch(r"(tty|cu\.)\S+", text):
        return f"a device? give its path, /dev/{text}"
    return None


def to_port(value: object) -> str | None:
    """A robot port: a device path, ``HOST:PORT``, ``tcp://``/``socket://HOST:PORT``, an
    ``rfc2217://`` URL, or ``emulator`` (``None``: the built-in emulator)."""
    from p3dx.errors import TransportError
    from p3dx.robot import check_url

    text = to_str(value)
    if text.lower() == EMULATOR_PORT:
        return None
    guess = _port_guess(text)
    if guess is not None:
        raise ValueError(f"{text!r} is not a port name: {guess}")
    url = port_url(text)
    try:
        check_url(url)
    except TransportError as exc:
        raise ValueError(str(exc)) from None
    return url


def to_baud(value: object) -> int:
    """One of the ARCOS host rates (9600 ... 115200)."""
    n = to_int()(value)
    if n not in BAUD_RATES:
        # worded to keep the whole list within an 80-column error line
        *rest, last = map(str, BAUD_RATES)
        raise ValueError(f"got {n}; use {', '.join(rest)} or {last}")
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


def _text_or_list(value: object, what: str) -> str:
    """A TOML array of numbers as ``"a,b,c"``; else the text."""
    if isinstance(value, list | tuple) and all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in value
    ):
        return ",".join(repr(float(v)) for v in value)
    return _text(value, what)


def to_room(value: object) -> tuple[float, float]:
    """``WxH`` in m (``6x4``), or a TOML array ``[6, 4]``: a room around the origin."""
    from p3dx.emulator import parse_room

    try:
        return parse_room(_text_or_list(value, "a room WxH"))
    except ConfigError as exc:
        raise ValueError(str(exc)) from None


def to_map(value: object) -> str:
    """A map file that loads (docs/emulator-map.md); kept as its path."""
    from p3dx.emulator import load_map

    text = to_str(value)
    try:
        load_map(text)
    except ConfigError as exc:
        raise ValueError(str(exc)) from None
    return text


def to_pose(value: object) -> tuple[float, float, float]:
    """``X,Y,DEG`` (m, m, degrees) or a TOML array of three -> (x m, y m, theta rad)."""
    from p3dx.emulator import parse_pose

    text = _text_or_list(value, "a pose X,Y,DEG")
    if len(text.replace(",", " ").split()) != 3:
        raise ValueError(f"pose must be X,Y,DEG (m, m, degrees), got {text!r}")
    try:
        return parse_pose(text)
    except ConfigError as exc:
        raise ValueError(str(exc)) from None


def to_odometry(value: object) -> str:
    """An odometry error model: ``none``, a preset (``realistic``) or an ``[odometry]`` TOML
    file, checked by the emulator's loader."""
    from p3dx.emulator import load_odometry

    text = to_str(value)
    try:
        load_odometry(text)
    except ConfigError as exc:
        raise ValueError(str(exc)) from None
    return text


# --- the option table --------------------------------------------------------------------
@dataclass(frozen=True)
class Option:
    """One setting: its key (settings and TOML), its flags, converter, default and help.

    ``switch=True`` makes a ``--name/--no-name`` pair, ``flag=True`` a plain ``--name``.
    ``env`` names an environment variable that overrides the TOML file. ``cli_only`` keys
    (``--config``, ``--emulator``) are not read from a file.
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
    flag: bool = False


#: How to reach the robot; the built-in emulator when no port is given.
LINK_OPTIONS: tuple[Option, ...] = (
    Option("port", ("--port",), to_port, None,
           "the robot: a serial device (/dev/ttyUSB0), HOST:PORT or tcp://HOST:PORT (both "
           "mean socket://HOST:PORT), rfc2217://HOST:PORT, or 'emulator'; without it the "
           "built-in emulator runs [env P3DX_PORT]", metavar="PORT", env="P3DX_PORT"),
    Option("emulator", ("--emulator",), to_bool, False,
           "use the built-in emulator whatever --port, P3DX_PORT or the config file say",
           flag=True, cli_only=True),
    Option("baud", ("--baud",), to_baud, 9600,
           "start baud rate, bit/s: 9600, 19200, 38400, 57600 or 115200 [env P3DX_BAUD]",
           metavar="BAUD", env="P3DX_BAUD"),
    Option("switch_baud", ("--switch-baud",), to_switch_baud, 38400,
           "HOSTBAUD rate (bit/s) to switch to after connecting, or off", metavar="BAUD|off"),
    Option("config", ("--config",), to_str, None,
           "TOML file of settings (default: $P3DX_CONFIG, ./p3dx.toml, "
           "$XDG_CONFIG_HOME/p3dx/config.toml; the command line wins over it)",
           metavar="FILE.toml", cli_only=True),
)  # fmt: skip

#: The emulator's world and odometry: shared by every command that runs the built-in
#: emulator (track, excite, info, teleop) and by ``p3dx emulate``.
WORLD_OPTIONS: tuple[Option, ...] = (
    Option("room", ("--room",), to_room, None,
           "emulator: a W m x H m room centred on the origin for the sonar, e.g. 6x4 (not "
           "with --map)", metavar="WxH"),
    Option("map", ("--map",), to_map, None,
           "emulator: walls and boxes for the sonar, in m, or a MobileSim/ARIA .map "
           "(docs/emulator-map.md; not with --room)", metavar="FILE"),
    Option("pose", ("--pose",), to_pose, None,
           "emulator: the start pose in its world, x m, y m, heading deg (default 0,0,0)",
           metavar="X,Y,DEG"),
    Option("odometry", ("--odometry",), to_odometry, None,
           "emulator: odometry errors, none (perfect, default), realistic, or an [odometry] "
           "TOML file (docs/emulator-odometry.md)", metavar="NAME|FILE.toml"),
)  # fmt: skip

#: Settings of the built-in emulator (refused together with --port).
EMULATOR_OPTIONS: tuple[Option, ...] = (
    Option("lockstep", ("--lockstep",), to_bool, False,
           "built-in emulator in lockstep: emulated time, as fast as the loop runs",
           switch=True),
    Option("speed", ("--speed",), to_float(lo=0.01, hi=1000.0), None,
           "built-in emulator at N x real time", metavar="N"),
    Option("dynamics", ("--dynamics",), to_dynamics, "laser",
           "built-in emulator's velocity dynamics: a preset name or a .toml file",
           metavar="NAME|FILE.toml"),
    Option("faults", ("--faults",), to_faults, "",
           "faults for the built-in emulator, e.g. drop=0.1,estop=5-8 (grammar below)",
           metavar="SPEC"),
    Option("seed", ("--seed",), to_int(lo=0), 0,
           "seed of every random choice: the built-in emulator's faults and noise (and "
           "excite's step levels)", metavar="N"),
    Option("pace", ("--pace",), to_bool, None,
           "built-in emulator sends its bytes at the line rate, 10 bits each (default: on in "
           "real time, off in lockstep and at --speed N)", switch=True),
    *WORLD_OPTIONS,
)  # fmt: skip


#: The whole ``--faults`` grammar (p3dx.emulator.faults), for ``--help`` epilogs (80 columns).
FAULTS_HELP = """--faults SPEC: comma-separated faults of the built-in emulator, e.g.
  drop=0.1,corrupt=0.02,estop=5-8,stall=left@10-12,battery=10.5@20
  rates, per SIP cycle (0-1):
    drop=P         the cycle's SIP is not sent
    corrupt=P      one SIP byte flipped (fails its checksum)
    garbage=P      1-16 random bytes before the SIP
    delay=P        the cycle's packets held delay_ms before writing
    delay_ms=MS    that hold, ms (default 50)
    split=P        per packet: written in two parts 2 ms apart
  times, emulated s since OPEN (A-B a window, a bare A: to the end):
    disconnect=A[-B]          the link is cut (TCP: closed at A)
    estop=A[-B]               the STOP button is held
    stall=left|right|both@A[-B]  wheels stalled
    battery=V[@T]             the battery reads V volts from T s on
  other: ignore_hostbaud (stay at the start rate), seed=N (fault randomness)
  windows may repeat: estop=2-3,estop=8-9."""


def add_options(parser: argparse.ArgumentParser, options: Sequence[Option]) -> None:
    """Add ``options`` to ``parser``; defaults stay ``None`` so precedence can be resolved.

    A bad value is refused by argparse with one line and exit code 2.
    """
    for opt in options:
        if opt.flag:
            parser.add_argument(
                *opt.flags, dest=opt.key, action="store_true", default=None, help=opt.help
            )
            continue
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


def argtype(convert: Callable[[object], Any]) -> Callable[[str], Any]:
    """An argparse ``type=`` from a converter: its ValueError becomes argparse's one-line
    error (exit code 2), so flags outside the option tables check values the same way."""

    def parse(text: str) -> Any:
        try:
            return convert(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = getattr(convert, "__name__", "value")  # argparse names it in messages
    return parse


def to_auto(convert: Callable[[object], Any]) -> Callable[[object], Any]:
    """``auto`` (``None``: let the job choose) or what ``convert`` accepts."""

    def auto(value: object) -> Any:
        if isinstance(value, str) and value.strip() == "auto":
            return None
        try:
            return convert(value)
        except ValueError as exc:
            raise ValueError(f"expected auto or a value: {exc}") from None

    return auto


def _argtype(opt: Option) -> Callable[[str], Any]:
    parse = argtype(opt.convert)

    def convert(text: str) -> Any:
        value = parse(text)
        return _GIVEN_NONE if value is None else value

    convert.__name__ = opt.key  # argparse names the type in some messages
    return convert


def load_toml(path: str, command: str, options: Sequence[Option]) -> dict[str, Any]:
    """The settings of a TOML file for ``command``, converted and checked.

    Raises:
        UsageError: unreadable file, bad TOML, unknown key, or a bad value (names the key).
    """
    text = _read_config(path)
    if text.startswith("\ufeff"):  # a UTF-8 byte-order mark (Windows editors write one)
        text = text[1:]
    try:
        check_nesting(text, name=f"config {path}")
        data = tomllib.loads(text)
    except InputFileError as exc:
        raise UsageError(str(exc)) from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(toml_error(path, text, exc)) from None
    except RecursionError:
        raise UsageError(f"config {path}: nested too deeply") from None
    from tools.cli import SUBCOMMANDS  # every subcommand: its [table] is not ours to check

    tables = {name for name, _, _ in SUBCOMMANDS}
    by_key = {o.key: o for o in options if not o.cli_only}
    raw: dict[str, tuple[str, object]] = {}
    table = data.get(command, {})
    if not isinstance(table, dict):
        raise UsageError(f"config {path}: {command} must be a table ([{command}])")
    for where, items in (("", data), (f"[{command}] ", table)):
        for name, value in items.items():
            if where == "" and isinstance(value, dict) and name in tables:
                continue
            key = name.replace("-", "_")
            if where == "" and key not in by_key and key in _known_keys():
                continue  # another command's setting in a shared file
            if key not in by_key:
                known = ", ".join(sorted(by_key))
                import difflib

                close = difflib.get_close_matches(key, list(by_key), n=1, cutoff=0.7)
                hint = f"did you mean {close[0]}?" if close else f"known: {known}"
                at = _key_line(text, name, command if where else "")
                raise UsageError(f"{_where(path, at)}: unknown key {where}{name!r} ({hint})")
            raw[key] = (f"{where}{name}", value)
    out: dict[str, Any] = {}
    for key, (label, value) in raw.items():
        try:
            out[key] = by_key[key].convert(value)
        except ValueError as exc:
            at = _key_line(text, label.split("] ")[-1], command if label.startswith("[") else "")
            raise UsageError(f"{_where(path, at)}: {label}: {exc}") from None
    return out


def _where(path: str, at: str) -> str:
    """``FILE:LINE`` (the compiler's form: an editor jumps there), or ``config FILE``."""
    return f"{path}{at}" if at else f"config {path}"


def toml_error(where: str, text: str, exc: tomllib.TOMLDecodeError) -> str:
    """``FILE:LINE: not valid TOML: REASON`` for a parse error, as the emulator's preset
    files say it (:func:`p3dx.emulator.tomlfile.syntax_error`)."""
    from p3dx.emulator.tomlfile import syntax_error

    return syntax_error(where, text, exc, "config")


def _key_line(text: str, name: str, table: str) -> str:
    """``:N``, the line of ``text`` where key ``name`` is set (in ``[table]``, or at the top
    level for ``""``), or ``""`` if it is not found (a dotted or quoted key)."""
    from p3dx.emulator.tomlfile import key_line

    n = key_line(text, name, table)
    return "" if n is None else f":{n}"


def check_input_path(path: str | os.PathLike[str], what: str = "input") -> None:
    """Refuse at once an input that would hang or never end, or a name the OS refuses.

    ``path`` may be a file or a run folder; a folder's run files (log.csv, capture.jsonl,
    summary.json) are checked too. A FIFO, a device (``/dev/zero``), a socket, or a name
    too long (a component over 255 bytes) is a usage error; a missing path is left for
    the caller to report as it does.

    Raises:
        UsageError: one line naming the path and what is wrong.
    """
    from controller.runfolder import RUN_FILES

    def kind(p: str | os.PathLike[str]) -> int | None:
        try:
            return os.stat(p).st_mode
        except (FileNotFoundError, NotADirectoryError):
            return None
        except OSError as exc:
            raise UsageError(f"{what} {p}: {exc.strerror or exc}") from None
        except ValueError as exc:  # a NUL byte
            raise UsageError(f"{what} {p!r}: {exc}") from None

    mode = kind(path)
    if mode is None:
        return
    if stat.S_ISDIR(mode):
        for name in RUN_FILES:
            sub = os.path.join(path, name)
            m = kind(sub)
            if m is not None and not stat.S_ISREG(m):
                raise UsageError(f"{what} {sub}: not a regular file")
        return
    if not stat.S_ISREG(mode):
        kind_text = ("a FIFO (named pipe)" if stat.S_ISFIFO(mode) else
                     "a device" if stat.S_ISCHR(mode) or stat.S_ISBLK(mode) else
                     "a socket" if stat.S_ISSOCK(mode) else "not a file")  # fmt: skip
        raise UsageError(f"{what} {path}: {kind_text}, not a regular file")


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
    found = find_config(getattr(args, "config", None), env)
    if found is None:
        log.info("config: none (no --config, P3DX_CONFIG, %s)", " or ".join(
            str(p) for p in config_candidates(env)))  # fmt: skip
        from_file: dict[str, Any] = {}
    else:
        log.info("config: %s (from %s)", found[0], found[1])
        from_file = load_toml(found[0], command, options)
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
    if getattr(args, "emulator", None):
        out["port"] = None  # --emulator: the built-in emulator whatever the rest says
    return out


def config_candidates(environ: Mapping[str, str] | None = None) -> tuple[Path, ...]:
    """Where a config file is looked for when neither ``--config`` nor ``P3DX_CONFIG`` name
    one, in order: ``./p3dx.toml``, then ``$XDG_CONFIG_HOME/p3dx/config.toml`` (XDG base
    directory spec; ``~/.config`` when the variable is unset or empty)."""
    env = os.environ if environ is None else environ
    xdg = env.get("XDG_CONFIG_HOME", "").strip()
    base = Path(xdg) if xdg else Path.home() / ".config"
    return (Path("p3dx.toml"), base / "p3dx" / "config.toml")


def find_config(
    explicit: str | None, environ: Mapping[str, str] | None = None
) -> tuple[str, str] | None:
    """The config file to read and where it came from, or ``None``.

    ``--config FILE`` first, then ``$P3DX_CONFIG`` (both must exist: a missing one is an
    error when read), then the first of :func:`config_candidates` that is a file.
    """
    env = os.environ if environ is None else environ
    if explicit:
        return explicit, "--config"
    named = env.get("P3DX_CONFIG", "").strip()
    if named:
        return named, "P3DX_CONFIG"
    for path in config_candidates(env):
        if path.is_file():
            return str(path), "default location"
    return None


# --- the tables of the commands that drive a robot ------------------------------------------
def to_stall_limit(value: object) -> float | None:
    """Seconds (0.1 ... 60) a wheel may stay stalled before the run ends, or ``off``."""
    if isinstance(value, bool) and not value:
        return None
    if isinstance(value, str) and value.strip().lower() in ("off", "none", "no"):
        return None
    return to_float(lo=0.1, hi=60.0)(value)


#: ``--stall-limit``: shared by every command that drives the robot (track, excite, teleop).
STALL_LIMIT = Option(
    "stall_limit", ("--stall-limit",), to_stall_limit, 1.0,
    "end the run (stop first, exit 1) when a wheel stays stalled for longer than S s, or off",
    metavar="S|off",
)  # fmt: skip

#: ``--stale``: the same limit for every command that drives the robot (track says more).
STALE = Option(
    "stale", ("--stale",), to_float(lo=0.15, hi=10.0), 0.5,
    "stop and report when no SIP arrives for this long, s", metavar="S",
)  # fmt: skip

#: ``--capture-max-mb``: shared by every command that records a capture (track, excite,
#: teleop).
CAPTURE_MAX_MB = Option(
    "capture_max_mb", ("--capture-max-mb",), to_float(lo=1.0, hi=1e6), 512.0,
    "size cap of capture.jsonl in MB (past it only the last records are kept; "
    "undecodable bytes are recorded up to 256 KiB, the rest counted)", metavar="MB",
)  # fmt: skip


def run_folder_options(command: str, record_help: str) -> tuple[Option, ...]:
    """``--out``, ``--record`` and ``--capture-max-mb`` of a command that writes a run
    folder ``runs/<YYYYmmdd-HHMMSS>-COMMAND/``."""
    return (
        Option("out", ("--out",), to_str, None,
               f"run directory (default: runs/<YYYYmmdd-HHMMSS>-{command}/)", metavar="DIR"),
        Option("record", ("--record",), to_bool, True, record_help, switch=True),
        CAPTURE_MAX_MB,
    )  # fmt: skip


#: The tracking laws ``p3dx track`` knows.
CONTROLLERS = ("fuzzy", "tanh")


def to_trajectory(value: object) -> str:
    """``positioning``, ``line``, ``eight`` or a CSV file that loads."""
    from controller.trajectories import by_name

    text = to_str(value)
    try:
        by_name(text)
    except ValueError as exc:  # TrajectoryFileError is a ValueError
        raise ValueError(str(exc)) from None
    return text


#: Ranges (SI): a P3-DX tops out near 1.2 m/s; a day is the longest run; the point of
#: interest sits within a metre of the axle. Lower bounds are physical too, not just "> 0"
#: (``--tanh-l 1e-308`` passed "> 0" and failed later): 1 mm/s is VEL's resolution on the
#: wire, 1 cm the smallest sensible point-of-interest offset (the law divides by it), a
#: gain below 0.001 1/s would take hours to act, and 0.1 s is one SIP cycle.
_SPEED = to_float(lo=0.001, hi=2.0)
_GAIN = to_float(lo=0.001, hi=100.0)

#: The options of ``p3dx track`` (after the link and emulator options).
TRACK_OPTIONS: tuple[Option, ...] = (
    Option("controller", ("--controller",), to_choice(*CONTROLLERS), "fuzzy",
           "the law: fuzzy gains (the paper) or tanh saturation (Martins et al. 2008)",
           metavar="fuzzy|tanh"),
    Option("trajectory", ("--trajectory",), to_trajectory, "eight",
           "positioning (to 2,3 m), line (0.2 t, 1), eight (sin 0.3t, cos 0.15t - 1) or a "
           "CSV file of t,x,y[,xdot,ydot]", metavar="NAME|FILE.csv"),
    Option("duration", ("--duration",), to_float(lo=0.1, hi=86400.0), None,
           "run length in s (default: 40 positioning, 30 line, 42 eight, a file's last time)",
           metavar="S"),
    Option("a", ("--a",), to_float(lo=0.01, hi=1.0), 0.15,
           "distance of the point of interest ahead of the axle, m", metavar="M"),
    Option("tv_max", ("--tv-max",), _SPEED, 0.3,
           "the paper's TVmax: the trajectory's per-axis speed limit, m/s (not ARIA's "
           "TransVelMax)", metavar="M_S"),
    Option("rv_max", ("--rv-max",), _SPEED, 0.4,
           "the paper's RVmax: the point of interest's per-axis speed limit when tracking, "
           "m/s (not ARIA's RotVelMax, deg/s)", metavar="M_S"),
    Option("v_pos", ("--v-pos",), _SPEED, 0.3,
           "Vpos: the point of interest's per-axis limit when positioning, m/s",
           metavar="M_S"),
    Option("eta", ("--eta",), to_floats(3, lo=0.001, hi=100.0), (0.025, 0.3, 20.0),
           "fuzzy error breakpoints eta1,eta2,eta3 in m (increasing)", metavar="E1,E2,E3"),
    Option("a1", ("--a1",), _GAIN, 2.0,
           "fuzzy rule-1 gain a1, 1/s (at most Vpos/eta1)", metavar="G"),
    Option("tanh_k", ("--tanh-k",), _GAIN, 2.0, "tanh law gain k, 1/s", metavar="K"),
    Option("tanh_l", ("--tanh-l",), _SPEED, None,
           "tanh law saturation l, m/s (default: RVmax - TVmax)", metavar="L"),
    replace(STALE, help="stop and report when no SIP arrives for this long (by the wall "
            "clock or the robot's), s"),
    STALL_LIMIT,
    *run_folder_options("<trajectory>-<controller>",
                        "write capture.jsonl, every packet on the wire"),
    Option("force", ("--force",), to_bool, False,
           "run anyway a trajectory faster than TVmax per axis, or fuzzy limits with "
           "Vpos > RVmax (no 'at most RVmax while tracking' bound)", switch=True),
    Option("reset_odometry", ("--reset-odometry",), to_bool, True,
           "SETO before the run, so the robot starts at (0, 0, 0) as in the paper",
           switch=True),
)  # fmt: skip

#: The options of ``p3dx excite`` (after the link and emulator options).
EXCITE_OPTIONS: tuple[Option, ...] = (
    Option("v_max", ("--v-max",), to_float(lo=0.001, hi=1.5), 0.3,
           "translational speed limit of the run, m/s (never commanded beyond)",
           metavar="M_S"),
    Option("w_max", ("--w-max",), to_float(lo=0.0175, hi=6.0), 0.8,
           "rotational speed limit of the run, rad/s (never commanded beyond)",
           metavar="RAD_S"),
    Option("box", ("--box",), to_float(lo=0.5, hi=100.0), 2.0,
           "side of the square around the start pose the robot stays in, m", metavar="SIDE_M"),
    Option("duration", ("--duration",), to_float(lo=10.0, hi=3600.0), 90.0,
           "run length, s", metavar="S"),
    STALE,
    STALL_LIMIT,
    *run_folder_options("excite", "write capture.jsonl (identify needs it)"),
)  # fmt: skip

#: The options of ``p3dx teleop`` (after the link and emulator options); speeds in SI,
#: turn rates in deg/s as on the live line. Lower bounds are physical, as for track: VEL's
#: resolution on the wire is 1 mm/s and RVEL's 1 deg/s, so a smaller step or limit would
#: never reach the robot; the upper ones are past what a P3-DX can do (1.2 m/s, ~300 deg/s).
TELEOP_OPTIONS: tuple[Option, ...] = (
    Option("v_step", ("--v-step",), to_float(lo=0.001, hi=0.5), 0.05,
           "translational speed step per key press (Up/W, Down/S), m/s", metavar="M_S"),
    Option("w_step", ("--w-step",), to_float(lo=1.0, hi=90.0), 5.0,
           "turn rate step per key press (Left/A, Right/D), deg/s", metavar="DEG_S"),
    Option("v_max", ("--v-max",), to_float(lo=0.001, hi=1.5), 0.5,
           "translational speed limit, m/s (the robot's CONFIG limit applies too)",
           metavar="M_S"),
    Option("w_max", ("--w-max",), to_float(lo=1.0, hi=360.0), 45.0,
           "turn rate limit, deg/s", metavar="DEG_S"),
    Option("deadman", ("--deadman",), to_float(lo=0.1, hi=5.0), 0.5,
           "stop when no key came for this long (a terminal sends no key-up), s",
           metavar="S"),
    STALE,
    STALL_LIMIT,
    *run_folder_options("teleop", "write capture.jsonl (replay and identify need it)"),
)  # fmt: skip

#: The options of ``p3dx info`` (after the link and emulator options).
INFO_OPTIONS: tuple[Option, ...] = (
    Option("sips", ("--sips",), to_int(lo=0, hi=1000), 5, "SIPs to print", metavar="N"),
    Option("timeout", ("--timeout",), to_float(lo=0.1, hi=600.0), 10.0,
           "connect time limit, s (at least one SIP cycle, 0.1)", metavar="S"),
    Option("enable_check", ("--enable-check",), to_bool, False,
           "also check that the motors can be enabled (ENABLE 1, then ENABLE 0 at once; the "
           "robot is never told to move)", switch=True),
)  # fmt: skip

#: The law options of ``p3dx track`` that apply here (same flags, same TOML keys).
LAW_KEYS = ("a", "tv_max", "rv_max", "v_pos", "eta", "a1", "tanh_k", "tanh_l", "stale", "force")


#: The experiments of ``p3dx experiments`` by name (their trajectory), numbered 1, 2, 3.
EXPERIMENT_NAMES: tuple[str, ...] = ("positioning", "line", "eight")


def _per_experiment(value: object, what: str, one: Callable[[object], Any]) -> dict[str, Any]:
    """``NAME=VALUE[,NAME=VALUE...]`` (or a TOML table) by experiment name or number."""
    if isinstance(value, Mapping):
        items = [(str(k), v) for k, v in value.items()]
    else:
        text = _text(value, f"EXPERIMENT={what}")
        items = []
        for part in (p.strip() for p in text.split(",")):
            name, eq, rest = part.partition("=")
            if not eq or not name.strip():
                raise ValueError(f"expected EXPERIMENT={what}[,...], got {part!r}")
            items.append((name.strip(), rest.strip()))
    out: dict[str, Any] = {}
    for name, raw in items:
        key = name.lower()
        if key in ("1", "2", "3"):
            key = EXPERIMENT_NAMES[int(key) - 1]
        if key not in EXPERIMENT_NAMES:
            raise ValueError(
                f"unknown experiment {name!r}: use positioning, line or eight (or 1, 2, 3)"
            )
        if key in out:
            raise ValueError(f"experiment {key} given twice")
        try:
            out[key] = one(raw)
        except ValueError as exc:
            raise ValueError(f"{key}: {exc}") from None
    return out


def to_durations(value: object) -> dict[str, float]:
    """Run length (s, in (0, 3600]) per experiment: ``eight=60,line=30``."""
    return _per_experiment(value, "S", to_float(lo=0.0, hi=3600.0, lo_open=True))


def _window(value: object) -> tuple[float | None, float | None]:
    if isinstance(value, list | tuple):
        if len(value) != 2:
            raise ValueError(f"expected [T1, T2], got {value!r}")
        parts: list[object] = list(value)
    else:
        text = _text(value, "T1:T2")
        if ":" not in text:
            raise ValueError(
                f"expected T1:T2 (s from the start; either may be empty), got {text!r}"
            )
        parts = [p.strip() for p in text.split(":", 1)]
    sec = to_float(lo=0.0, hi=3600.0)
    t1 = None if parts[0] in ("", None) else sec(parts[0])
    t2 = None if parts[1] in ("", None) else sec(parts[1])
    if t1 is not None and t2 is not None and not t2 > t1:
        raise ValueError(f"need T1 < T2, got {t1:g}:{t2:g}")
    return t1, t2


def to_windows(value: object) -> dict[str, tuple[float | None, float | None]]:
    """IAE/ITAE window (s from the start) per experiment: ``eight=0:60,line=5:``."""
    return _per_experiment(value, "T1:T2", _window)


def experiments_options() -> tuple[Option, ...]:
    """The options of ``p3dx experiments``: the emulator's dynamics, faults, seed and world
    (``--odometry`` ...), the law
    options of ``p3dx track`` (same flags, same TOML keys), and its own."""
    law = tuple(o for o in TRACK_OPTIONS if o.key in LAW_KEYS)
    emu = tuple(
        o
        for o in EMULATOR_OPTIONS
        if o.key in ("dynamics", "faults", "seed", *(w.key for w in WORLD_OPTIONS))
    )
    own = (
        Option("out", ("--out",), to_str, None,
               "output directory (default: runs/<YYYYmmdd-HHMMSS>-experiments/)",
               metavar="DIR"),
        Option("record", ("--record",), to_bool, True,
               "write each run's capture.jsonl", switch=True),
        Option("durations", ("--duration",), to_durations, None,
               "run length per experiment, s: NAME=S[,NAME=S] with NAME positioning, line "
               "or eight (default 40, 30, 42; the paper gives none)", metavar="EXP=S"),
        Option("windows", ("--window",), to_windows, None,
               "IAE/ITAE window per experiment, s from the start: NAME=T1:T2[,...], either "
               "end may be empty (default: the whole run; the paper gives none)",
               metavar="EXP=T1:T2"),
        Option("figures", ("--figures",), to_bool, True,
               "draw the paper's figures (needs the [plot] extra)", switch=True),
        Option("style", ("--style",), to_choice("screen", "paper"), "screen",
               "figure style: screen (PNG, titles) or paper (3.5 in column, fonts >= 8 pt, "
               "mathtext labels, vector PDF, no titles)", metavar="screen|paper"),
        Option("titles", ("--titles",), to_bool, None,
               "draw the figure titles (default: on for screen, off for paper)", switch=True),
        Option("path_panels", ("--path-panels",), to_bool, False,
               "also draw Figs. 6, 10 and 12 as the paper does, one panel per law ((a) "
               "tanh, (b) fuzzy), beside the overlay", switch=True),
        Option("config", ("--config",), to_str, None,
               "TOML file of settings (the command line wins over it)", metavar="FILE.toml",
               cli_only=True),
    )  # fmt: skip
    return (*emu, *law, *own)


#: Every option of ``p3dx track`` and of ``p3dx excite``, in ``--help`` order.
TRACK_ALL: tuple[Option, ...] = (*LINK_OPTIONS, *EMULATOR_OPTIONS, *TRACK_OPTIONS)
EXCITE_ALL: tuple[Option, ...] = (*LINK_OPTIONS, *EMULATOR_OPTIONS, *EXCITE_OPTIONS)
INFO_ALL: tuple[Option, ...] = (*LINK_OPTIONS, *EMULATOR_OPTIONS, *INFO_OPTIONS)
TELEOP_ALL: tuple[Option, ...] = (*LINK_OPTIONS, *EMULATOR_OPTIONS, *TELEOP_OPTIONS)


#: Keys other commands read from a shared config file (their own flags, not in the tables).
OTHER_KEYS: tuple[str, ...] = ("sips", "timeout")


def _known_keys() -> set[str]:
    """Every key some ``p3dx`` command reads from a config file."""
    tables = (LINK_OPTIONS, EMULATOR_OPTIONS, TRACK_OPTIONS, EXCITE_OPTIONS, TELEOP_OPTIONS,
              INFO_OPTIONS, experiments_options())  # fmt: skip
    return {o.key for t in tables for o in t if not o.cli_only} | set(OTHER_KEYS)


def check_ranges(options: Sequence[Option], values: Mapping[str, Any]) -> None:
    """Each given value within its option's range (settings built in code skip argparse).

    Raises:
        UsageError: names the option's flag and the range.
    """
    by_key = {o.key: o for o in options}
    for key, value in values.items():
        if value is None:
            continue
        opt = by_key[key]
        try:
            opt.convert(value)
        except ValueError as exc:
            raise UsageError(f"{opt.flags[0]}: {exc}") from None


__all__ = [
    "BAUD_RATES",
    "CAPTURE_MAX_MB",
    "CONTROLLERS",
    "EMULATOR_OPTIONS",
    "EMULATOR_PORT",
    "EXCITE_ALL",
    "EXCITE_OPTIONS",
    "EXPERIMENT_NAMES",
    "FAULTS_HELP",
    "INFO_ALL",
    "INFO_OPTIONS",
    "LAW_KEYS",
    "LINK_OPTIONS",
    "MAX_CONFIG_BYTES",
    "STALE",
    "STALL_LIMIT",
    "TELEOP_ALL",
    "TELEOP_OPTIONS",
    "TRACK_ALL",
    "TRACK_OPTIONS",
    "WORLD_OPTIONS",
    "Option",
    "UsageError",
    "add_options",
    "argtype",
    "check_input_path",
    "check_ranges",
    "config_candidates",
    "experiments_options",
    "find_config",
    "load_toml",
    "port_url",
    "resolve",
    "run_folder_options",
    "to_auto",
    "to_baud",
    "to_bool",
    "to_choice",
    "to_durations",
    "to_dynamics",
    "to_faults",
    "to_float",
    "to_floats",
    "to_int",
    "to_map",
    "to_odometry",
    "to_port",
    "to_pose",
    "to_room",
    "to_stall_limit",
    "to_str",
    "to_switch_baud",
    "to_trajectory",
    "to_windows",
]
