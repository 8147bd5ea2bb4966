"""Terminal output of the ``p3dx`` commands: the live status line, one-line errors, and
output that survives a reader going away (``p3dx track ... | head``).

Layer: tools (the command line). Jobs (:mod:`tools.jobs`) never print; they report through
their results and callbacks, and the command modules print with these.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import shutil
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, suppress
from typing import IO, Any

from tools.jobs.session import EXIT_USAGE


def terminal_width(stream: IO[str] | None = None, fallback: int = 80) -> int:
    """The width of the terminal ``stream`` is on (columns), else ``$COLUMNS``, else 80
    (also for a terminal that reports 0 columns)."""
    out = sys.stdout if stream is None else stream
    try:
        columns = os.get_terminal_size(out.fileno()).columns
    except (OSError, ValueError, AttributeError):
        columns = 0
    if columns <= 0:  # not a terminal, or one that never set its size (a bare pty: 0 x 0)
        columns = shutil.get_terminal_size((fallback, 24)).columns
    return max(columns, 1)


def wrap(text: str, width: int) -> list[str]:
    """``text`` in lines of at most ``width`` columns, broken at spaces (a long word such as
    a path stays whole, never split; a number stays with its unit: "0.50 s"), the rest
    indented two spaces."""
    import re
    import textwrap

    glued = re.sub(_NUMBER_UNIT, "\\1\x00\\2", text)  # \x00: no break here
    lines = textwrap.wrap(glued, width, break_long_words=False, break_on_hyphens=False,
                          subsequent_indent="  ")  # fmt: skip
    return [line.replace("\x00", " ") for line in lines] or [""]


#: A number and the unit after it ("2 s", "0.318 m/s", "13.0 V", "12 %"), kept on one line.
_NUMBER_UNIT = r"(\d) (ms|s|m|mm|m/s|m/s\^2|rad|rad/s|deg|deg/s|V|%|Hz|baud|KB|MB)(?![\w/])"


def fold(line: str, stream: IO[str] | None = None) -> list[str]:
    """``line`` as a terminal shows it whole: on a terminal, wrapped at spaces to its width
    (one column to spare) with the rest indented, so a run's outcome or a warning is never
    cut and never crosses the edge; elsewhere (a file, a pipe) the one line as it is."""
    out = sys.stderr if stream is None else stream
    return wrap(line, max(terminal_width(out) - 1, 20)) if _is_tty(out) else [line]


def _is_tty(stream: IO[str]) -> bool:
    """``stream`` is a terminal (False for a file, a pipe, a closed or odd stream)."""
    try:
        return stream.isatty()
    except (AttributeError, ValueError):
        return False


def fit(parts: Sequence[str], width: int, sep: str = "  ") -> str:
    """``parts`` joined by ``sep``, most important first, leaving out what does not fit.

    Parts are kept whole: a part that would cross ``width`` is dropped (and so is every part
    after it that does not fit either), so a line never ends in half a number. A first part
    longer than ``width`` alone is cut.
    """
    line = ""
    for part in parts:
        if not part:
            continue
        candidate = part if not line else line + sep + part
        if len(candidate) <= width:
            line = candidate
        elif not line:
            line = part[:width]
    return line


#: What a status line shows: one string, fields most important first, or a function
#: giving either (called only when the line is drawn).
StatusText = str | Sequence[str] | Callable[[], str | Sequence[str]]


class StatusLine:
    """A one-line live status on a terminal, rewritten in place; silent when not a TTY.

    The line always fits the terminal (one column to spare, so the cursor never wraps);
    give :meth:`update` the fields most important first (a sequence) and those that do not
    fit are left out whole. Updates are rate-limited by wall time (``min_interval_s``), so a
    lockstep run at many times real time does not flood the terminal. :meth:`say` prints a
    line of its own (a warning) above the status, never glued onto it; :meth:`close` draws
    the last state (or clears the line) and ends it.

    Args:
        stream: where to write (default ``sys.stdout``).
        enabled: force on or off; default: ``stream.isatty()``.
        min_interval_s: the shortest time between two redraws (s).
        width: columns to fit (default: the terminal's, asked at every redraw).
    """

    def __init__(
        self,
        stream: IO[str] | None = None,
        *,
        enabled: bool | None = None,
        min_interval_s: float = 0.1,
        clock: Callable[[], float] = time.monotonic,
        width: int | None = None,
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
        self._width = width
        self._last = -math.inf
        self._shown = 0
        self._col = 0  # the cursor's column after the last write
        self._text: StatusText = ""
        self._drawn: StatusText = ""

    @property
    def width(self) -> int:
        """The columns a line may take (the terminal's less one, at least 20)."""
        if self._width is not None:
            return self._width
        return max(terminal_width(self._stream) - 1, 20)

    def update(self, text: StatusText, *, force: bool = False) -> None:
        """Show ``text`` (fields most important first, or one string cut to the width)
        unless the last redraw was too recent; the latest text is kept for :meth:`close`.

        ``text`` may be a function returning them: it is called only when the line is
        drawn (at most once per ``min_interval_s``, and by :meth:`close`), so a 10 Hz
        caller does not format fields that are never shown."""
        if not self.enabled:
            return
        if not text:  # an empty status: the line is cleared, the cursor back at its start
            self.clear()
            self._text = self._drawn = ""
            return
        self._text = text
        now = self._clock()
        if not force and now - self._last < self._interval:
            return
        self._last = now
        self._draw(text)

    def _draw(self, text: StatusText, erase: str = "") -> None:
        width = self.width
        given = text
        if callable(text):
            text = text()
        line = text[:width] if isinstance(text, str) else fit(text, width)
        pad = max(min(self._shown, width) - len(line), 0)
        # a line out to the width leaves the cursor on its last character, not in the
        # terminal's last column: the "^C" echoed there then stays on this row, never
        # wraps, and covering it needs no guess whether an echo came (kill -INT, stty
        # -echoctl: none)
        back = "\b" if len(line) + pad >= width else ""
        # the state first: a Ctrl-C that lands in the write must still find the line to
        # clear (or to cover the echo of)
        self._shown = len(line)
        self._col = len(line) + pad - len(back)
        self._drawn = given
        try:
            self._stream.write("\r" + line + " " * pad + erase + back)
            self._stream.flush()
        except (OSError, ValueError):
            self.enabled = False

    def clear(self) -> None:
        """Blank the line and put the cursor at its start (nothing is left behind)."""
        if not (self.enabled and self._shown):
            return
        try:
            self._stream.write("\r" + " " * min(self._shown, self.width) + "\r")
            self._stream.flush()
        except (OSError, ValueError):
            self.enabled = False
        self._shown = self._col = 0

    def say(self, line: str, stream: IO[str] | None = None) -> None:
        """Print ``line`` on a line of its own (to ``stream``, default stderr), then redraw."""
        had = self._shown
        self.clear()
        out = sys.stderr if stream is None else stream
        emit(fold(line, out), out)
        if had and self.enabled and self._text:
            self._draw(self._text)

    def cover_echo(self) -> None:
        """Redraw the latest state over what the terminal echoed after it (the ``^C`` of a
        Ctrl-C), out to the line's full width, so no leftover sits at the end of the line
        that stays on screen."""
        if not (self.enabled and self._shown and self._text):
            return
        width = self.width
        col = self._col  # where the echo began: two columns, "^C"; never past width - 1
        if col + 2 <= width or os.environ.get("TERM") == "dumb":
            # inside the line: spaces to its end cover it (and more ^C); a dumb terminal
            # gets no escape sequence
            self._shown = width
            self._draw(self._text)
            return
        # it reached the terminal's last column ("C" there): erase the rest of the line
        # (ANSI EL, as every terminal since the VT100 has)
        self._shown = 0
        self._draw(self._text, erase="\x1b[K")

    def close(self, *, keep: bool = True) -> None:
        """End the status line; idempotent.

        ``keep``: draw the latest state (also one the rate limit held back) and end the line
        with a newline, so the screen shows how the run ended; else clear it (a progress
        line that has served its purpose).
        """
        if self.enabled and (self._shown or self._text):
            if keep and self._text:
                if self._text != self._drawn or not self._shown:
                    self._draw(self._text)
                try:
                    self._stream.write("\n")
                    self._stream.flush()
                except (OSError, ValueError):
                    pass
            else:
                self.clear()
        self._shown = self._col = 0
        self._text = self._drawn = ""

    def __enter__(self) -> StatusLine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RawKeys:
    """A terminal in key-at-a-time mode for ``p3dx teleop``, restored on every way out.

    Entering saves the termios attributes of ``fd`` and switches off line buffering, echo
    and the signal keys (so Ctrl-C arrives as the byte 0x03 and the job stops the robot
    itself), keeping output processing so lines still end properly. The saved attributes
    are put back by :meth:`restore`, called on leaving the block (a ``finally``, so also on
    an exception from a signal the :class:`~controller.loop.SignalGuard` raised) and from
    :mod:`atexit` (an exit that skips the block); restoring twice is harmless.

    Raises:
        OSError: ``fd`` is not a terminal (check :func:`os.isatty` first).
    """

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self.saved: list[Any] | None = None

    def __enter__(self) -> RawKeys:
        import atexit
        import termios

        self.saved = termios.tcgetattr(self.fd)
        mode = termios.tcgetattr(self.fd)
        mode[0] &= ~(termios.IXON | termios.ICRNL | termios.INLCR)  # iflag
        mode[3] &= ~(termios.ICANON | termios.ECHO | termios.ISIG | termios.IEXTEN)  # lflag
        mode[6] = list(mode[6])
        mode[6][termios.VMIN] = 0  # reads return at once, with what was typed
        mode[6][termios.VTIME] = 0
        atexit.register(self.restore)
        termios.tcsetattr(self.fd, termios.TCSANOW, mode)
        return self

    def read(self) -> bytes:
        """The bytes typed since the last call (``b""``: none); never blocks."""
        try:
            return os.read(self.fd, 256)
        except (BlockingIOError, InterruptedError):
            return b""

    def restore(self) -> None:
        """Put the saved attributes back (idempotent; never raises)."""
        import termios

        saved, self.saved = self.saved, None
        if saved is None:
            return
        with suppress(OSError, termios.error):
            termios.tcsetattr(self.fd, termios.TCSADRAIN, saved)

    def __exit__(self, *exc: object) -> None:
        import atexit

        self.restore()
        atexit.unregister(self.restore)


class _AroundStatus(logging.Handler):
    """A root log handler's records printed above the status line, not glued onto it."""

    def __init__(self, inner: logging.Handler, status: StatusLine) -> None:
        super().__init__(inner.level)
        self.inner = inner
        self.status = status

    def emit(self, record: logging.LogRecord) -> None:
        had = self.status._shown
        self.status.clear()
        self.inner.handle(record)
        if had and self.status.enabled and self.status._text:
            self.status._draw(self.status._text)


class LiveWarnings:
    """Warnings drawn from the live rows: a flag while the condition lasts (for the status
    line) and one line when it starts (printed above the status line).

    Args:
        low_battery_v: below this battery voltage (V) the run is warned of (the loop
            reports it in summary.json's faults too).
    """

    def __init__(self, low_battery_v: float = 11.0) -> None:
        self.low_battery_v = low_battery_v
        self._low = False

    def flags(self, t_s: float, battery_v: float, status: StatusLine, command: str) -> list[str]:
        """The flags for the row at ``t_s`` (s), ``battery_v`` (V); a warning that starts is
        printed above ``status`` as ``p3dx COMMAND: warning: ...``."""
        flags, new = self(t_s, battery_v)
        for text in new:
            status.say(f"p3dx {command}: warning: {text}")
        return flags

    def __call__(self, t_s: float, battery_v: float) -> tuple[list[str], list[str]]:
        """``(flags, new lines)`` for the row at ``t_s`` (s) with ``battery_v`` (V)."""
        flags: list[str] = []
        new: list[str] = []
        low = math.isfinite(battery_v) and 0 < battery_v < self.low_battery_v
        if low:
            flags.append("LOW BATTERY")
            if not self._low:
                new.append(f"battery {battery_v:.1f} V, below {self.low_battery_v:g} V "
                           f"(t {t_s:.1f} s)")  # fmt: skip
        self._low = low
        return flags, new


@contextmanager
def live(status: StatusLine, *, keep: bool = True) -> Iterator[StatusLine]:
    """While the block runs, log records (warnings) appear live on lines of their own above
    ``status``; at the end the status is closed (its last state kept on screen, or with
    ``keep=False`` cleared: a progress line)."""
    root = logging.getLogger()
    old = list(root.handlers)
    if status.enabled:
        root.handlers = [_AroundStatus(h, status) for h in old]
    try:
        yield status
    finally:
        root.handlers = old
        status.close(keep=keep)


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


#: Library phrases a CLI user cannot act on, and what to say instead.
_FOR_CLI: tuple[tuple[str, str], ...] = (
    ("call enable_motors() again", "run the command again"),
    ("call enable_motors()", "run the command again"),
    ("enable_motors()", "enabling the motors"),
    # the emulator's refusal of a second TCP client, short enough to survive the cut
    (
        "refused: another session is open (one client at a time)",
        "refused: another client is connected",
    ),
)


def cli_message(
    message: str,
    args: object = None,
    *,
    width: int = 79,
    builtin: bool = False,
    cut: bool = False,
    lead: int = 14,
) -> str:
    """A library message as a CLI user should read it: one line, no Python calls, no
    internal pty path of the built-in emulator (with ``builtin``), short without ``-v``.

    With ``cut`` and without ``-v``, a message that does not fit ``width`` after ``lead``
    columns of prefix (``p3dx COMMAND: ``; 14 fits every command that connects) is
    shortened and says ``-v`` shows all: for a failed connect, whose tail is advice; a
    run's outcome is never cut (its tail says what was stopped and what was logged). A
    failed open keeps what failed and why (``cannot open socket://localhost:1: connection
    refused``): the advice goes first, then the -v note, then the middle of a long URL or
    device path.
    """
    import re

    text = " ".join(str(message).split())
    for old, new in _FOR_CLI:
        text = text.replace(old, new)
    if builtin:  # its pty is an internal detail: "/dev/pts/7: the e-stop ..." -> "the e-stop"
        text = re.sub(r"/dev/pts/\d+: ", "", text)
        text = re.sub(r"/dev/pts/\d+", "the built-in emulator", text)
    room = width - lead
    if not cut or getattr(args, "verbose", False) or len(text) <= room:
        return text
    more = " (-v: more)"
    opened = re.match(r"^cannot (\w+) (\S+): (.*)$", text)
    if opened:
        return _cut_open(opened.group(1), opened.group(2), opened.group(3), room, more)
    budget = room - len(more)
    cuts = [m.start() for m in re.finditer(r"; | \(|: ", text) if 0 < m.start() <= budget]
    if not cuts:
        return _cut_words(text[: room - 3], room - 3, keep=16) + "..."
    return text[: cuts[-1]] + more


def _cut_open(action: str, url: str, rest: str, room: int, more: str) -> str:
    """``cannot ACTION URL: REASON[; advice]`` in ``room`` columns: the reason stays whole
    (the hint's words when the OS's are followed by one: ``Connection refused (connection
    refused; is the server running?)``), the advice goes clause by clause, then the URL is
    cut in its middle (``/dev/serial/by-id/usb-Pro...-port0``)."""
    import re

    hint = re.match(r"^[^(]+\((.*)\)$", rest)
    clauses = (hint.group(1) if hint else rest).split("; ")
    head = f"cannot {action} {url}: "
    line = head + clauses[0]
    kept = 1
    for clause in clauses[1:]:  # advice, while it fits with room for the -v note
        if len(line) + 2 + len(clause) + len(more) > room:
            break
        line += "; " + clause
        kept += 1
    if (kept < len(clauses) or (hint is None and line != head + rest)) and (
        len(line) + len(more) <= room
    ):  # the -v note, unless it would cost the URL its middle
        line += more
    over = len(line) - room
    if over > 0 and len(url) > 12:  # the URL's middle: its start and its end say which
        n = max(len(url) - over - 3, 12)
        url_cut = url[: (n + 1) // 2] + "..." + url[len(url) - n // 2 :]
        line = line.replace(f"cannot {action} {url}", f"cannot {action} {url_cut}", 1)
    if len(line) > room:  # a reason longer than a line: it is cut at its end
        line = line[: room - 3] + "..."
    return line


#: Characters never written to a terminal as they are: C0 controls but tab and newline
#: (ESC starts a terminal escape sequence), DEL, the C1 controls (0x9b is a one-byte CSI),
#: and the Unicode bidirectional overrides and isolates (they reorder what is shown).
_UNSAFE = frozenset(
    [*range(0x00, 0x09), *range(0x0B, 0x20), 0x7F, *range(0x80, 0xA0),
     *range(0x202A, 0x202F), *range(0x2066, 0x206A), 0x200E, 0x200F, 0x061C]
)  # fmt: skip


def printable(text: object) -> str:
    """``text`` safe for a terminal: every control character is shown escaped (``\\x1b``).

    Everything that came off the wire (the robot's name, class and subclass, a library
    message quoting a packet) goes through here before it is printed: a robot named
    ``"\\x1b]2;pwned\\x07"`` must not retitle, recolour or clear the user's terminal.
    Tabs and newlines stay (callers that want one line fold whitespace themselves).
    """
    s = str(text)
    if not any(ord(c) in _UNSAFE for c in s):
        return s
    out = []
    for c in s:
        n = ord(c)
        if n in _UNSAFE:
            out.append(f"\\x{n:02x}" if n < 0x100 else f"\\u{n:04x}")
        else:
            out.append(c)
    return "".join(out)


#: argparse's wording, and what a CLI user reads instead (shorter: an error fits one line).
_ARGPARSE_WORDS: tuple[tuple[str, str], ...] = (
    (r"^argument COMMAND: ", ""),
    (r"^argument (\S+): expected one argument$", r"\1 needs a value"),
    (r"^argument (\S+): expected (\d+) arguments$", r"\1 needs \2 values"),
    (r"^argument (\S+): ignored explicit argument (.*)$", r"\1 takes no value (got \2)"),
    (r"^argument (\S+): ", r"\1: "),
    (r"^unrecognized arguments: ", "unknown option "),
    (r"^the following arguments are required: (.*)$", r"missing \1 (see --help)"),
    (r"^one of the arguments (.*) is required$", r"give one of \1"),
)


def usage_line(prefix: str, message: str, width: int = 80) -> str:
    """``prefix`` + ``message`` as one line of at most ``width`` columns: a usage error.

    argparse's wording is shortened first (``unrecognized arguments:`` -> ``unknown
    option``, ``argument --x: expected one argument`` -> ``--x needs a value``); a line
    still too long is cut by :func:`shorten` (``--faults: bad item 'x': unknown fault 'x'``
    keeps the option and the precise reason; a list of names keeps its first names).
    """
    import re

    text = " ".join(printable(message).split())
    for pattern, repl in _ARGPARSE_WORDS:
        text = re.sub(pattern, repl, text)
    room = width - len(prefix)
    if len(text) > room:
        text = shorten(text, room)
    return prefix + text


def _clauses(text: str) -> list[str]:
    """``text`` split at each ``": "`` outside brackets (``(known: a, b)`` stays whole)."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        if ch in "([":
            depth += 1
        elif ch in ")]":
            depth = max(depth - 1, 0)
        elif ch == ":" and depth == 0 and text[i + 1 : i + 2] == " ":
            parts.append(text[start:i])
            start = i + 2
    parts.append(text[start:])
    return parts


def shorten(text: str, width: int) -> str:
    """``text`` in at most ``width`` columns, keeping what was wrong and why.

    Each step runs only while the text is still too long: a config file's ``FILE:LINE``
    loses its directory, then what comes before it (:func:`_shorten_place`); long words
    (paths) cut in the middle to 24 characters; a wrapper clause (``bad item 'x': ...``)
    dropped; lists of names cut (``a, b, ...``); closing advice dropped (``: use ...``, a
    closing ``(...)``), but advice that names an option kept as that option
    (:func:`_keep_advice`: ``(--force)``); long words cut to 10, or if that is not enough,
    other middle clauses dropped first (a path in one stays), then remarks in brackets; the
    end cut.
    """
    import re

    text = _shorten_place(text, width)
    text = _cut_words(text, width, keep=24)
    text = _drop_middle(text, width, lambda c: c.startswith("bad "))
    text = _cut_lists(text, width)
    if len(text) > width:
        parts = _clauses(text)
        if len(parts) > 2 and parts[-1].startswith("use "):
            text = _cut_lists(": ".join(parts[:-1]), width)
        else:  # advice naming an option stays as the option alone, other remarks go
            kept = _keep_advice(text, width)
            text = kept if kept is not None else re.sub(r" \([^()]*\)$", "", text)
    cut = _cut_words(text, width, keep=10)
    if len(cut) > width:  # the path alone does not make it fit: context goes, then the path
        text = _drop_middle(text, width, lambda c: " " in c, paths=True)
        cut = _cut_words(text, width, keep=10)
        if len(cut) > width:  # remarks in brackets: "a FIFO (named pipe), not a file"
            cut = _cut_words(re.sub(r" \([^()]*\)", "", text), width, keep=10)
    text = cut
    if len(text) > width:
        text = text[: max(width - 3, 0)].rstrip() + "..."
    return text


def _shorten_place(text: str, width: int) -> str:
    """A ``[CONTEXT: ]FILE:LINE: REASON`` message (a config file's error) made to fit
    ``width``: first the file's directory goes (``.../bot.toml:3``), then the context
    before it (``--dynamics``, or ``cfg.toml:2: dynamics`` that named the file: the file
    and line say where), then a closing remark, then the end of the reason. Other
    messages are returned as they are."""
    import re

    parts = _clauses(text)
    # bot.toml:3, data.csv:12 (never host:8101), or a TOML file's own error: bot.toml
    place = re.compile(r"[^\s:]+\.[A-Za-z]\w{0,5}:\d+|[^\s:]+\.toml")
    places = [i for i, p in enumerate(parts[:-1]) if place.fullmatch(p)]
    if not places:
        return text
    at = places[-1]
    if len(text) > width and "/" in parts[at]:
        parts[at] = ".../" + parts[at].rsplit("/", 1)[1]
        text = ": ".join(parts)
    if len(text) > width and at:
        text = ": ".join(parts[at:])
    if len(text) > width:  # a hint shrinks to its answer: "(did you mean x?)" -> "(x?)"
        text = re.sub(r" \(did you mean ([^()]*)\)$", r" (\1)", text)
    if len(text) > width:  # the file and line stay whole: a closing remark goes, then the end
        text = re.sub(r" \([^()]*\)$", "", text)
    if len(text) > width:
        text = text[: max(width - 3, 0)].rstrip() + "..."
    return text


#: Advice that names an option, as a closing bracket holds it (alone or as one of its
#: ``; `` clauses): ``or pass --force``, ``add --emulator to rehearse``; group 1: the option.
_ADVICE = r"^(?:(?:or )?(?:add|pass|give|use) )?(--[a-z][\w-]*)"


def _keep_advice(text: str, width: int) -> str | None:
    """``text`` with its closing bracket cut to the option its advice names (``(add
    --emulator to rehearse; ...)`` -> ``(--emulator)``, ``(or pass --force)`` ->
    ``(--force)``) if the rest then fits ``width`` whole, or without a closing
    ``at ...`` qualifier (``0.65 m/s at |vD| = 0.15 (--force)`` -> ``0.65 m/s (--force)``);
    else None (the bracket goes: the reason before it is never cut for the advice)."""
    import re

    m = re.search(r" \(([^()]*)\)$", text)
    if m is None:
        return None
    options = [a.group(1) for c in m.group(1).split("; ") if (a := re.match(_ADVICE, c))]
    if not options:
        return None
    body, advice = text[: m.start()], f" ({options[0]})"
    if len(body) + len(advice) > width:  # a closing qualifier may go: "0.65 m/s at |vD| = 0.15"
        body = re.sub(r" (?:at|when) [^:;()]*$", "", body)
    line = body + advice
    return line if len(line) <= width else None


def _cut_lists(text: str, width: int) -> str:
    """``text`` with the tails of its lists of names cut (``known: drop, corrupt, ...``),
    the longest list first, until it fits ``width`` (one name of each list stays)."""
    import re

    item = r"[^\s,;()]+"
    done: set[str] = set()
    while len(text) > width:
        lists = [m for m in re.finditer(rf"{item}(?:, {item}){{2,}}(?=[,;)]|$)", text)
                 if m.group(0) not in done]  # fmt: skip
        if not lists:
            break
        m = max(lists, key=lambda m: len(m.group(0)))
        items = m.group(0).split(", ")
        keep = len(items) - 1
        rest = len(text) - len(m.group(0))
        while keep > 1 and rest + len(", ".join(items[:keep])) + 5 > width:
            keep -= 1
        short = ", ".join([*items[:keep], "..."])
        done.add(short)
        text = text[: m.start()] + short + text[m.end() :]
    return text


def _drop_middle(
    text: str, width: int, droppable: Callable[[str], bool], *, paths: bool = False
) -> str:
    """``text`` without its middle clauses that are ``droppable``, leftmost first, until it
    fits ``width``; the first clause (the option) and the last stay, and with ``paths``
    the paths in a dropped clause (``cannot read map file PATH`` -> ``PATH``)."""
    parts = _clauses(text)
    for i in range(1, len(parts) - 1):
        if len(text) <= width:
            break
        if droppable(parts[i]):
            parts[i] = " ".join(w for w in parts[i].split() if paths and _is_path(w))
            text = ": ".join(p for p in parts if p)
    return text


def _is_path(word: str) -> bool:
    """``word`` names a file: it has a ``/`` or ends in an extension (``no-such.map``)."""
    import re

    return "/" in word or re.search(r"\w\.[A-Za-z]\w*$", word) is not None


def _cut_words(text: str, width: int, keep: int) -> str:
    """``text`` with its longest words cut in the middle (``/dev/ser...port0``), each to no
    fewer than ``keep`` characters, until it fits ``width``."""
    for word in sorted(set(text.split()), key=len, reverse=True):
        over = len(text) - width
        if over <= 0 or len(word) <= keep + 3:
            break
        n = max(len(word) - over - 3, keep)
        head = (n + 1) // 2
        text = text.replace(word, word[:head] + "..." + word[len(word) - (n - head) :], 1)
    return text


def narrow_fold(line: str, stream: IO[str] | None = None) -> list[str]:
    """``line`` (a usage error, at most 80 columns) as a terminal narrower than it shows it
    whole: wrapped at spaces, the rest indented, instead of broken mid-word at the edge;
    on an 80-column terminal, and to a file or a pipe, the one line as it is."""
    out = sys.stderr if stream is None else stream
    return fold(line, out) if len(line) > terminal_width(out) else [line]


def column_0(stream: IO[str] | None = None) -> None:
    """On a terminal, put the cursor back at column 0 before a line of news: over the
    ``^C`` a terminal echoed (or anything else left on the line), never after it. Where
    the cursor is already there, as it is but after a Ctrl-C, nothing changes."""
    out = sys.stderr if stream is None else stream
    if _is_tty(out):
        with contextlib.suppress(OSError, ValueError):
            out.write("\r")


def failed_run(
    command: str, message: str, args: object, *, cut: bool = False, builtin: bool = False
) -> None:
    """A failed run's reason, once, on stderr: as a CLI user reads it (:func:`cli_message`;
    ``cut`` for a failed connect) and whole on a terminal (:func:`fold`: wrapped, never cut,
    because its tail says what to do)."""
    line = cli_message(message, args, cut=cut, builtin=builtin)
    column_0(sys.stderr)
    emit(fold(f"p3dx {command}: {line}", sys.stderr), sys.stderr)


def error_line(command: str, message: str, code: int = EXIT_USAGE, width: int = 80) -> int:
    """Print ``p3dx COMMAND: error: MESSAGE`` (one line) on stderr and return ``code``.

    On a terminal the line takes at most ``width`` columns (:func:`usage_line`: the option
    and the reason stay, wrapper clauses, list tails and closing advice go first), so an
    80-column terminal never wraps it; to a file or a pipe the whole message is written.
    """
    prefix = f"p3dx {command}: error: "
    text = " ".join(printable(message).split())
    line = usage_line(prefix, text, width) if _is_tty(sys.stderr) else prefix + text
    column_0(sys.stderr)
    emit(narrow_fold(line, sys.stderr), sys.stderr)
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
            out.write(printable(line) + "\n")
        out.flush()
        return True
    except BrokenPipeError:
        _silence(out)
        return False
    except OSError:  # a hung-up terminal (EIO): nothing more to say, and nothing at exit
        _silence(out)
        return False
    except ValueError:  # a closed stream
        return False


def emit_folded(lines: Sequence[str], stream: IO[str] | None = None) -> bool:
    """:func:`emit`, each line longer than the terminal wrapped at spaces (:func:`fold`), so
    a report's long lines never break mid-word at the edge; lines that fit, lines with a
    word (a path) wider than the terminal, which wraps it anyway, and all lines to a file
    or a pipe are written as they are."""
    out = sys.stdout if stream is None else stream
    room = max(terminal_width(out) - 1, 20)
    shown: list[str] = []
    for line in lines:
        parts = fold(line, out) if len(line) > room else [line]
        shown.extend(parts if all(len(p) <= room for p in parts) else [line])
    return emit(shown, out)


def _silence(stream: IO[str]) -> None:
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, stream.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass


__all__ = [
    "LiveWarnings",
    "RawKeys",
    "StatusLine",
    "cli_message",
    "column_0",
    "emit",
    "emit_folded",
    "error_line",
    "failed_run",
    "fit",
    "fold",
    "live",
    "loop_logs_quiet",
    "narrow_fold",
    "printable",
    "shorten",
    "terminal_width",
    "usage_line",
    "wrap",
]
