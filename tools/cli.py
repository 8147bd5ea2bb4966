"""``p3dx`` entry point: one shared parser, one module per subcommand.

Each subcommand module in ``SUBCOMMANDS`` defines ``add_arguments(parser)`` and
``run(args) -> int``; heavy imports stay inside ``run`` so ``p3dx --help`` is fast.
Exit codes: 0 success, 1 robot/link/data problem (one-line reason), 2 bad usage,
128 + N for a fatal signal N: 130 Ctrl-C, 143 SIGTERM, 129 SIGHUP (a closed terminal),
131 SIGQUIT ... (always after the robot was stopped).

Every subcommand runs under a :class:`controller.loop.SignalGuard`: SIGTERM, SIGHUP and
every other fatal signal unwind like Ctrl-C does (so ``with robot:`` blocks close the link:
VEL 0, RVEL 0, CLOSE), and later signals wait until that is done. Without ``-v`` the log
shows warnings and errors only, each as one ``p3dx: warning: ...`` line; ``-v`` (before or
after the subcommand) adds times, logger names and tracebacks.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import importlib
import importlib.util
import logging
import os
import sys
from collections.abc import Sequence
from types import ModuleType
from typing import Any

# Nothing heavy at import time: ``p3dx`` (numpy, the driver) is imported inside main(), under
# its signal guard, so a Ctrl-C while the program starts is one line and exit 130, not a
# KeyboardInterrupt traceback from an import.

# (name, module, one-line help). Order is the order `p3dx --help` lists them.
SUBCOMMANDS: tuple[tuple[str, str, str], ...] = (
    ("track", "tools.track", "track a trajectory at 10 Hz on the robot or the built-in emulator"),
    ("info", "tools.info", "connect, print identity, limits, battery and flags, disconnect"),
    ("teleop", "tools.teleop", "drive the robot (or the built-in emulator) by keyboard"),
    ("emulate", "tools.emulate", "run the software Pioneer on a pty or TCP"),
    ("experiments", "tools.experiments", "reproduce the paper's Table 2 on the emulator"),
    ("plot", "tools.plot", "plot run directories as the paper's figures (needs [plot])"),
    ("replay", "tools.replay", "replay a capture against the emulator or the control law"),
    ("excite", "tools.excite", "a safe identification run: steps, ramps and chirps"),
    ("identify", "tools.identify", "fit the velocity dynamics to recorded runs"),
    ("export", "tools.export", "write a run folder as a ROS 2 bag (MCAP; needs [ros])"),
)


#: ARIA / RosAria habits (``-rp /dev/ttyUSB0``) and the option of ours they mean.
ARIA_HINTS: dict[str, tuple[str, str]] = {
    "-rp": ("--port", "ARIA's -rp/-robotPort"),
    "-robotport": ("--port", "ARIA's -rp/-robotPort"),
    "-rb": ("--baud", "ARIA's -rb/-robotBaud"),
    "-robotbaud": ("--baud", "ARIA's -rb/-robotBaud"),
    "-rh": ("--port HOST:PORT", "ARIA's -rh/-remoteHost"),
    "-remotehost": ("--port HOST:PORT", "ARIA's -rh/-remoteHost"),
    "-rrtp": ("--port HOST:PORT", "ARIA's -rrtp/-remoteRobotTcpPort"),
    "-remoterobottcpport": ("--port HOST:PORT", "ARIA's -rrtp/-remoteRobotTcpPort"),
}


def suggest(word: str, known: Sequence[str]) -> str | None:
    """The hint for an unknown option or command ``word``: ARIA's name for one of ours, or
    the closest known name (:func:`difflib.get_close_matches`), else ``None``."""
    import difflib

    name = word.split("=", 1)[0]
    aria = ARIA_HINTS.get(name.lower())
    if aria is not None and (aria[0].split()[0] in known or not known):
        return f"{aria[1]} is {aria[0]} here"
    if name.startswith("-") and not name.startswith("--"):
        longer = "-" + name  # -trajectory -> --trajectory
        if longer in known:
            return f"did you mean {longer}?"
    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.7)
    return f"did you mean {close[0]}?" if close else None


def _aria_hint(extras: Sequence[str]) -> str | None:
    """``use --port /dev/ttyUSB0`` for ARIA's ``-rp /dev/ttyUSB0`` (``-rh H -rrtp P``:
    ``--port H:P``), or ``None`` when ``extras`` hold no ARIA option."""
    values: dict[str, str] = {}
    for i, word in enumerate(extras):
        flag = word.lower()
        if flag in ARIA_HINTS:
            nxt = extras[i + 1] if i + 1 < len(extras) else ""
            values[ARIA_HINTS[flag][1]] = "" if nxt.startswith("-") else nxt
    if not values:
        return None
    port = values.get("ARIA's -rp/-robotPort")
    host = values.get("ARIA's -rh/-remoteHost")
    tcp = values.get("ARIA's -rrtp/-remoteRobotTcpPort")
    baud = values.get("ARIA's -rb/-robotBaud")
    ours = []
    if port is not None:
        ours.append(f"--port {port or 'DEVICE'}")
    if host is not None or tcp is not None:
        ours.append(f"--port {host or 'HOST'}:{tcp or '8101'}")
    if baud is not None:
        ours.append(f"--baud {baud or 'BAUD'}")
    return f"is ARIA's name; here: {' '.join(ours)}"


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error and exit code 2 (no usage dump on stderr); unknown
    options are refused by the subcommand itself (``p3dx track: error: ...``) with a hint."""

    def error(self, message: str) -> None:  # type: ignore[override]
        from tools.term import narrow_fold, usage_line

        # one line of at most 80 columns: an 80-column terminal never wraps it (a narrower
        # one shows it wrapped at spaces)
        line = usage_line(f"{self.prog}: error: ", message)
        self.exit(2, "\n".join(narrow_fold(line, sys.stderr)) + "\n")

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[no-untyped-def]
        ns, extras = super().parse_known_args(args, namespace)
        if extras and self.prog != "p3dx":
            self.error(self.unknown_text(extras))
        return ns, extras

    def unknown_text(self, extras: Sequence[str]) -> str:
        """``unknown option --trajectroy (did you mean --trajectory?)``, one line."""
        known = [o for o in self._option_string_actions if o.startswith("--")]
        first = next((e for e in extras if e.startswith("-")), extras[0])
        if not first.startswith("-"):
            return f"unexpected argument {first!r} (options start with --)"
        aria = _aria_hint(extras)
        if aria:
            text = f"{first} {aria}"
        else:
            hint = suggest(first, known)
            text = f"unknown option {first}" + (f" ({hint})" if hint else "")
        rest = [e for e in extras if e != first and e.startswith("-") and e.lower()
                not in ARIA_HINTS]  # fmt: skip
        if rest:
            text += f"; also {' '.join(rest)}"
        return text

    def _check_value(self, action, value):  # type: ignore[no-untyped-def]
        # an unknown subcommand: one line with the closest name
        if action.choices is not None and value not in action.choices and action.dest == "command":
            hint = suggest(value, list(action.choices))
            more = f" ({hint})" if hint else ""
            known = ", ".join(action.choices)
            raise argparse.ArgumentError(action, f"unknown command {value!r}{more}; known: {known}")
        super()._check_value(action, value)


class _Printable(logging.Formatter):
    """A log line with every control character escaped (a message may quote the wire)."""

    def format(self, record: logging.LogRecord) -> str:
        from tools.term import printable

        return printable(super().format(record))


class _OneLine(logging.Formatter):
    """``p3dx: warning: MESSAGE`` on one line: no time, no logger name, no traceback."""

    def format(self, record: logging.LogRecord) -> str:
        from tools.term import printable

        text = " ".join(printable(record.getMessage()).split())
        if record.exc_info and record.exc_info[1] is not None:
            exc = record.exc_info[1]
            text += f" ({type(exc).__name__}: {' '.join(printable(exc).split())})"
        return f"p3dx: {record.levelname.lower()}: {text}"


def _setup_logging(verbose: int, quiet: bool = False) -> None:
    level = logging.ERROR if quiet else logging.WARNING - 10 * min(verbose, 2)
    handler = logging.StreamHandler()
    if verbose:
        handler.setFormatter(_Printable("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    else:
        handler.setFormatter(_OneLine())
    logging.basicConfig(level=level, handlers=[handler])


def _common_parent() -> _Parser:
    """``-v``, ``-q`` and ``--version`` after the subcommand too (``p3dx track -v``)."""
    parent = _Parser(add_help=False)
    parent.add_argument(
        "-v",
        "--verbose",
        dest="verbose_sub",
        action="count",
        default=0,
        help="more output: which config file, times, tracebacks (-vv: wire hex)",
    )
    parent.add_argument(
        "-q",
        "--quiet",
        dest="quiet_sub",
        action="store_true",
        default=False,
        help="no live status line and no warnings; the result and errors only",
    )
    import p3dx

    parent.add_argument("--version", action="version", version=f"p3dx {p3dx.__version__}")
    return parent


def _load(module: str) -> ModuleType | None:
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name == module:
            return None
        raise


def command_in(argv: Sequence[str] | None) -> str:
    """The subcommand ``argv`` names (its first word that is not an option: ``p3dx`` takes
    no option with a value), or ``""`` for none or an unknown one."""
    words = sys.argv[1:] if argv is None else argv
    first = next((w for w in words if not w.startswith("-")), "")
    return first if first in {name for name, _, _ in SUBCOMMANDS} else ""


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The full parser; subcommands whose module is absent are left out.

    ``only``: import only this subcommand's module and add only its options (``""``: none);
    the others are listed by name and help alone, which is all ``p3dx --help`` and an
    unknown command's hint need. ``p3dx track`` thus imports neither ``p3dx plot``'s
    matplotlib nor the emulator's or the identification's modules before its first byte.
    """
    parser = _Parser(
        prog="p3dx",
        description="Drive a Pioneer 3-DX over ARCOS, or its software twin, and run the "
        "fuzzy-gain trajectory tracker.",
        epilog="Without --port, commands that drive a robot start the built-in emulator. "
        "Exit codes: 0 ok, 1 robot/link/data problem, 2 bad usage, 128+N for signal N (130 "
        "Ctrl-C, 143 SIGTERM, 129 SIGHUP), always after the robot was stopped. "
        "'p3dx COMMAND --help' for each command.",
    )
    import p3dx

    parser.add_argument("--version", action="version", version=f"p3dx {p3dx.__version__}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv: wire hex)"
    )
    parser.add_argument("-q", "--quiet", action="store_true", default=False,
                        help="no live status line and no warnings")  # fmt: skip
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    parent = _common_parent()
    for name, module, help_text in SUBCOMMANDS:
        if only is not None and name != only:
            if importlib.util.find_spec(module) is not None:  # present: listed, not imported
                sub.add_parser(name, help=help_text, description=help_text)
            continue
        mod = _load(module)
        if mod is None:
            continue
        p = sub.add_parser(
            name,
            help=help_text,
            description=help_text,
            parents=[parent],
            epilog=getattr(mod, "EPILOG", None),
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def parse_args(
    argv: Sequence[str] | None = None, parser: argparse.ArgumentParser | None = None
) -> argparse.Namespace:
    """Parse ``argv``; ``args.verbose`` counts ``-v`` before and after the subcommand.

    Raises:
        SystemExit: ``--help``, ``--version`` or a usage error (one line, code 2).
    """
    args = (parser or build_parser()).parse_args(argv)
    args.verbose = int(args.verbose or 0) + int(getattr(args, "verbose_sub", 0) or 0)
    args.quiet = bool(getattr(args, "quiet", False) or getattr(args, "quiet_sub", False))
    return args


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``p3dx`` with ``argv`` (default ``sys.argv[1:]``); return the exit code.

    Everything, from the first import on, runs under a :class:`~controller.loop.SignalGuard`:
    a Ctrl-C or a SIGTERM while the program is still starting (nothing is connected yet)
    is one line and 130 / 128 + N, never a traceback.
    """
    try:
        from controller.loop import SignalGuard
    except KeyboardInterrupt:
        _say("p3dx: interrupted (Ctrl-C)")
        return 130
    try:
        return _main(argv, SignalGuard)
    except KeyboardInterrupt:  # pressed again just as the guard was gone: still one line
        _say("p3dx: interrupted (Ctrl-C)")
        return 130
    finally:
        if argv is None:  # the program itself: it ends now, a late Ctrl-C changes nothing
            _ignore_signals()


def _ignore_signals() -> None:
    """Ignore every fatal signal from here to the process's end: a Ctrl-C pressed again
    as the program exits must not print a KeyboardInterrupt traceback."""
    import signal

    from controller.loop import FATAL_SIGNALS

    for signum in FATAL_SIGNALS:
        with contextlib.suppress(OSError, ValueError):
            signal.signal(signum, signal.SIG_IGN)


def _main(argv: Sequence[str] | None, guard_type: Any) -> int:
    try:
        with guard_type() as guard:
            parser = build_parser(command_in(argv))
            try:
                args = parse_args(argv, parser)
            except SystemExit as exc:  # --help, --version, usage errors
                return int(exc.code or 0)
            if not getattr(args, "_run", None):
                parser.print_help()
                return 2
            _setup_logging(args.verbose, args.quiet)
            code = _run_command(args)
            if guard.exit_code is not None and code == 0:
                code = guard.exit_code  # a signal deferred during a subcommand's shutdown
        return code
    except KeyboardInterrupt:
        _say("p3dx: interrupted (Ctrl-C)")
        return 130
    except BaseException as exc:
        from controller.loop import Terminated, signal_exit_code, signal_name

        if not isinstance(exc, Terminated):
            raise
        _say(f"p3dx: terminated ({signal_name(exc.signum)})")
        return signal_exit_code(exc.signum)


def _run_command(args: argparse.Namespace) -> int:
    """``args._run(args)``, with signals, broken pipes and library errors as one line."""
    import p3dx
    from controller.loop import Terminated, signal_exit_code, signal_name

    name = f"p3dx {args.command}"
    try:
        return int(args._run(args))
    except KeyboardInterrupt:
        _say(f"{name}: interrupted (Ctrl-C)")
        return 130
    except Terminated as exc:  # SIGTERM, SIGHUP, SIGQUIT ... (controller.loop.FATAL_SIGNALS)
        _say(f"{name}: terminated ({signal_name(exc.signum)})")
        return signal_exit_code(exc.signum)
    except BrokenPipeError:  # `p3dx ... | head`: the reader left; say nothing more
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):
            pass
        return 1
    except p3dx.P3dxError as exc:
        _say(f"{name}: error: {' '.join(str(exc).split())}")
        return 1
    except OSError as exc:  # a path the OS refuses (a name over 255 bytes ...): one line
        where = f"{exc.filename}: " if exc.filename else ""
        _say(f"{name}: error: {where}{exc.strerror or exc}")
        return 2 if exc.errno in (errno.ENAMETOOLONG, errno.ENOENT, errno.ENOTDIR) else 1
    except Exception as exc:  # a bug: still one line; -v shows the traceback
        logging.getLogger("tools.cli").debug("%s failed", name, exc_info=True)
        _say(f"{name}: internal error: {type(exc).__name__}: {' '.join(str(exc).split())}")
        return 1


def _say(line: str) -> None:
    """One line on stderr, control characters escaped; a hung-up terminal is no error."""
    try:
        from tools.term import column_0, emit
    except KeyboardInterrupt:  # still starting: the plain line will do
        with contextlib.suppress(OSError, ValueError):
            print(line, file=sys.stderr)
        return
    column_0(sys.stderr)  # over a "^C" the terminal echoed
    emit([line], sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
