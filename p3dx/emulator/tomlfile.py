"""The TOML file behind ``--dynamics FILE`` and ``--odometry FILE``: one table, read and
checked so that every error says ``FILE:LINE: what is wrong`` on one line.

Layer: ``p3dx.emulator``, the lowest layer both loaders (``model.load_dynamics``,
``odometry.load_odometry``) may import (DESIGN §1). The command line's ``--config`` reader
uses :func:`syntax_error` and :func:`key_line` too, so all config errors read alike: the
compiler's ``FILE:LINE:`` form, which an editor jumps to, before the reason.
"""

from __future__ import annotations

import os
import re
import stat
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from p3dx.errors import ConfigError

#: A preset file larger than this is refused (one is a few hundred bytes).
MAX_BYTES = 1 << 20


def syntax_error(path: str, text: str, exc: tomllib.TOMLDecodeError, what: str) -> str:
    """``PATH:LINE: not valid TOML: REASON`` for a parse error (tomllib's ``Invalid value
    (at line 3, column 9)`` becomes ``...:3: not valid TOML: invalid value``); the line
    comes before the reason so a line cut at its end still says where. Without a line in
    tomllib's message: ``WHAT PATH: not valid TOML (MESSAGE)``."""
    message = str(exc)
    m = re.match(r"^(.*?) \(at (?:line (\d+), column \d+|end of document)\)$", message)
    if m is None:
        return f"{what} {path}: not valid TOML ({message})"
    reason = m.group(1)[:1].lower() + m.group(1)[1:]
    line = m.group(2) or str(text.count("\n") + (0 if text.endswith("\n") else 1))
    return f"{path}:{line}: not valid TOML: {reason}"


def key_line(text: str, name: str, table: str) -> int | None:
    """The line of ``text`` (1-based) where key ``name`` is set in ``[table]`` (``""``: at
    the top level), or None if it is not found there (a dotted key, an inline table)."""
    current = ""
    pattern = re.compile(rf"""^\s*["']?{re.escape(name)}["']?\s*=""")
    for n, line in enumerate(text.splitlines(), 1):
        header = re.match(r"^\s*\[\s*([^\[\]]+?)\s*\]", line)
        if header:
            current = header.group(1)
        elif current == table and pattern.match(line):
            return n
    return None


def _read(path: Path, what: str) -> str:
    """The text of a regular UTF-8 file of at most :data:`MAX_BYTES`; a FIFO or a device
    is refused at once (opened non-blocking, checked with ``fstat``), never waited on."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise ConfigError(f"cannot read {what} file {path}: {exc.strerror or exc}") from exc
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            kind = "a directory" if stat.S_ISDIR(info.st_mode) else "not a regular file"
            raise ConfigError(f"{path}: {kind}, not a {what} file")
        if info.st_size > MAX_BYTES:
            raise ConfigError(f"{path}: too large for a {what} file ({info.st_size} bytes)")
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(MAX_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"cannot read {what} file {path}: {exc.strerror or exc}") from exc
    finally:
        os.close(fd)
    try:
        return data.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{path}: not valid TOML (not UTF-8: byte 0x{data[exc.start]:02x} "
            f"at offset {exc.start})"
        ) from None


@dataclass(frozen=True)
class PresetFile:
    """The ``[WHAT]`` table of a preset TOML file, with the text to find a key's line in.

    Build with :meth:`read`; :meth:`error` makes the one-line error for a key.
    """

    path: Path
    what: str  # the table's name, and the kind of file in messages: "dynamics"
    text: str
    table: Mapping[str, Any]  # TOML values: str, int, float, bool, list, dict, dates

    @classmethod
    def read(cls, path: str | Path, what: str, unknown: str) -> PresetFile:
        """Read ``path`` and take its ``[what]`` table; ``unknown`` is the message for a
        name that is neither a file nor ends in ``.toml`` (a mistyped preset name).

        Raises:
            ConfigError: unknown, unreadable, not TOML (its line), or no ``[what]`` table.
        """
        path = Path(path)
        if path.suffix.lower() != ".toml" and not path.is_file():
            raise ConfigError(unknown)
        text = _read(path, what)
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(syntax_error(str(path), text, exc, f"{what} file")) from exc
        except RecursionError:  # tomllib recurses per nested bracket
            raise ConfigError(f"{path}: not valid TOML (nested too deeply)") from None
        table = data.get(what)
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: no [{what}] table (a {what} file needs one)")
        return cls(path, what, text, table)

    def where(self, key: str | None = None) -> str:
        """``PATH:LINE`` of ``key`` (else of the table's header), or ``WHAT file PATH``."""
        line = key_line(self.text, key, self.what) if key is not None else None
        if line is None:
            header = re.compile(rf"^\s*\[\s*{re.escape(self.what)}\s*\]")
            lines = enumerate(self.text.splitlines(), 1)
            line = next((n for n, ln in lines if header.match(ln)), None)
        return f"{self.path}:{line}" if line is not None else f"{self.what} file {self.path}"

    def error(self, reason: str, key: str | None = None) -> ConfigError:
        """``PATH:LINE: REASON``, the line being ``key``'s (or the table's)."""
        return ConfigError(f"{self.where(key)}: {reason}")


def is_number(value: object) -> bool:
    """A TOML integer or float (a bool is not a number here)."""
    return isinstance(value, int | float) and not isinstance(value, bool)


__all__ = ["MAX_BYTES", "PresetFile", "is_number", "key_line", "syntax_error"]
