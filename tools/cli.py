"""``p3dx`` entry point: one shared parser, one module per subcommand.

Each subcommand module in ``SUBCOMMANDS`` defines ``add_arguments(parser)`` and
``run(args) -> int``; heavy imports stay inside ``run`` so ``p3dx --help`` is fast.
Exit codes: 0 success, 1 robot/link/data problem (one-line reason), 2 bad usage,
130 interrupted by Ctrl-C (after the robot was stopped).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence
from types import ModuleType

import p3dx

# (name, module, one-line help). Order is the order `p3dx --help` lists them.
SUBCOMMANDS: tuple[tuple[str, str, str], ...] = (
    ("track", "tools.track", "track a trajectory at 10 Hz on the robot or the built-in emulator"),
    ("info", "tools.info", "connect, print identity, limits, battery and flags, disconnect"),
    ("emulate", "tools.emulate", "run the software Pioneer on a pty or TCP"),
    ("experiments", "tools.experiments", "reproduce the paper's Table 2 on the emulator"),
    ("plot", "tools.plot", "plot run directories as the paper's figures (needs [plot])"),
    ("replay", "tools.replay", "replay a capture against the emulator or the control law"),
    ("excite", "tools.excite", "a safe identification run: steps, ramps and chirps"),
    ("identify", "tools.identify", "fit the velocity dynamics to recorded runs"),
)


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error and exit code 2 (no usage dump on stderr)."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def _load(module: str) -> ModuleType | None:
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        if exc.name == module:
            return None
        raise


def build_parser() -> argparse.ArgumentParser:
    """The full parser; subcommands whose module is absent are left out."""
    parser = _Parser(
        prog="p3dx",
        description="Drive a Pioneer 3-DX over ARCOS, or its software twin, and run the "
        "fuzzy-gain trajectory tracker.",
        epilog="Without --port, commands that drive a robot start the built-in emulator. "
        "Exit codes: 0 ok, 1 robot/link/data problem, 2 bad usage, 130 Ctrl-C, 143 SIGTERM "
        "(always after the robot was stopped). 'p3dx COMMAND --help' for each command.",
    )
    parser.add_argument("--version", action="version", version=f"p3dx {p3dx.__version__}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv: wire hex)"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for name, module, help_text in SUBCOMMANDS:
        mod = _load(module)
        if mod is None:
            continue
        p = sub.add_parser(name, help=help_text, description=help_text)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``p3dx`` with ``argv`` (default ``sys.argv[1:]``); return the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, usage errors
        return int(exc.code or 0)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return int(args._run(args))
    except KeyboardInterrupt:
        print("p3dx: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `p3dx ... | head`: the reader left; say nothing more
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1
    except p3dx.P3dxError as exc:
        print(f"p3dx {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
