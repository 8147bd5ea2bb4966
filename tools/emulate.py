"""``p3dx emulate``: run the software Pioneer on a pty or on TCP until Ctrl-C or SIGTERM.

Layer: tools (CLI glue). The first line on stdout is where to connect (the pty path, e.g.
``/dev/pts/5``, or ``socket://127.0.0.1:8101``), so scripts can read it; connects,
disconnects and the closing counters go to stderr. Exit 0 on Ctrl-C/SIGTERM (the pty is
closed), 2 for a bad option (one line), 1 if the server cannot start.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time
from types import FrameType

from p3dx.errors import ConfigError, TransportError
from tools.export import add_live_option, live_emulator
from tools.options import WORLD_OPTIONS, add_options
from tools.term import column_0, emit_folded


def _epilog() -> str:
    from tools.options import FAULTS_HELP

    return f"""{FAULTS_HELP}

examples:
  p3dx emulate --link /tmp/robot             a pty, also named /tmp/robot
  p3dx emulate --tcp :8101 --lockstep        then: --port localhost:8101
  p3dx emulate --faults estop=5-8 --room 6x4"""


EPILOG = _epilog()


#: How the closing block names the counters (the rest: their field name, spaced).
_COUNTER_NAMES = {
    "sips": "SIPs sent", "sips_dropped": "SIPs dropped", "sips_corrupted": "SIPs corrupted",
    "packets_in": "packets in", "bytes_in": "bytes in", "commands": "commands",
    "sessions": "sessions", "hostbaud_switches": "HOSTBAUD switches",
    "hostbaud_ignored": "HOSTBAUD ignored", "estop_presses": "e-stop presses",
}  # fmt: skip


def counter_lines(counters: dict[str, int], width: int = 79) -> list[str]:
    """The closing block: ``p3dx emulate: stopped`` and the nonzero counters, a few per
    line (``  sessions 1 · SIPs sent 423 · commands 856``), each line within ``width``."""
    items = [f"{_COUNTER_NAMES.get(k, k.replace('_', ' '))} {v}" for k, v in counters.items()
             if v]  # fmt: skip
    lines = ["p3dx emulate: stopped" + ("" if items else " (no client came)")]
    line = ""
    for item in items:
        if line and len(line) + 3 + len(item) > width:
            lines.append(line)
            line = ""
        line = f"  {item}" if not line else f"{line} · {item}"
    if line:
        lines.append(line)
    return lines


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``p3dx emulate``."""
    link = parser.add_mutually_exclusive_group()
    link.add_argument("--pty", action="store_true", help="serve on a new pty (default)")
    link.add_argument(
        "--tcp",
        metavar="HOST:PORT",
        nargs="?",
        const="127.0.0.1:8101",
        help="serve on TCP (default 127.0.0.1:8101; ':0' picks a free port)",
    )
    clock = parser.add_mutually_exclusive_group()
    clock.add_argument(
        "--lockstep",
        action="store_true",
        help="advance one SIP cycle per client cycle (deterministic, fast)",
    )
    clock.add_argument(
        "--speed", metavar="N", type=float, default=None, help="run N times faster than real time"
    )
    parser.add_argument(
        "--dynamics",
        metavar="NAME|FILE.toml",
        default="laser",
        help="laser (default), no-laser, laut, ideal, or an identified [dynamics] theta TOML file",
    )
    parser.add_argument(
        "--faults",
        metavar="SPEC",
        default="",
        help="e.g. drop=0.1,corrupt=0.02,estop=5-8,stall=left@10-12,"
        "battery=11.5@20,disconnect=30,ignore_hostbaud",
    )
    parser.add_argument("--name", default="p3dx-emulator", help="robot name in SYNC2/CONFIG")
    add_options(parser, WORLD_OPTIONS)  # --room, --map, --pose, --odometry: shared rows
    parser.add_argument(
        "--seed",
        metavar="N",
        type=int,
        default=0,
        help="seed of the fault generators and the odometry noise",
    )
    parser.add_argument(
        "--pace",
        dest="pace",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="pty: send bytes at the line rate, 10 bits each "
        "(default: on in real time, off in lockstep and at --speed N)",
    )
    parser.add_argument(
        "--handshake-timeout",
        metavar="S",
        type=float,
        default=5.0,
        help="TCP: close a connection with no session open after S wall "
        "seconds (default 5; 0 = never)",
    )
    parser.add_argument(
        "--link",
        metavar="PATH",
        default=None,
        help="pty: also a symlink PATH to it, a fixed name for a client's port setting (a "
        "ROS launch file, ARIA's -rp); removed at exit",
    )
    add_live_option(parser)


def _check_link(path: str) -> None:
    """Refuse a --link PATH that is a file or the live link of another emulator."""
    import os

    if os.path.islink(path):
        if os.path.exists(path):  # it resolves: another emulator's pty, perhaps
            raise ConfigError(f"--link: {path} points to {os.readlink(path)}, which is in use")
    elif os.path.lexists(path):
        raise ConfigError(f"--link: {path} exists and is not a symlink")


def _make_link(path: str, target: str) -> None:
    """``path`` -> ``target``, replacing a dangling symlink left by an earlier run."""
    import os

    tmp = f"{path}.{os.getpid()}.tmp"
    os.symlink(target, tmp)
    os.replace(tmp, path)


def _drop_link(path: str, target: str) -> None:
    """Remove ``path`` if it still points to ``target`` (ours; never someone else's)."""
    import contextlib
    import os

    with contextlib.suppress(OSError):
        if os.readlink(path) == target:
            os.unlink(path)


def _address(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "127.0.0.1", text
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 <= number <= 65535:
        raise ConfigError(f"--tcp must be HOST:PORT with a port 0-65535, got {text!r}")
    return host or "127.0.0.1", number


class _StopServing(BaseException):
    """Ctrl-C or SIGTERM while serving (raised by the signal handler, out of the sleep)."""


def run(args: argparse.Namespace) -> int:
    """Start the emulator, print where it is, and serve until Ctrl-C or SIGTERM."""
    from p3dx.emulator import Emulator, FaultPlan, serve_pty, serve_tcp
    from p3dx.emulator.model import load_dynamics

    try:
        if args.speed is not None and not (
            math.isfinite(args.speed) and 0.01 <= args.speed <= 1000
        ):
            raise ConfigError(f"--speed must be 0.01-1000, got {args.speed:g}")
        if not (math.isfinite(args.handshake_timeout) and 0 <= args.handshake_timeout <= 3600):
            raise ConfigError(
                f"--handshake-timeout must be 0-3600 s, got {args.handshake_timeout:g}"
            )
        try:
            faults = FaultPlan.parse(args.faults)
        except ConfigError as exc:  # the option first, as for track's --faults
            raise ConfigError(f"--faults: {exc}") from None
        pose = args.pose or (0.0, 0.0, 0.0)
        try:  # loaded here so its error names the option, as track's --dynamics does
            dynamics = load_dynamics(args.dynamics)
        except ConfigError as exc:
            raise ConfigError(f"--dynamics: {exc}") from None
        emulator = Emulator(
            name=args.name,
            dynamics=dynamics,
            pose=pose,
            room=args.room,
            world=args.map,
            odometry=args.odometry,
            faults=faults,
            seed=args.seed,
        )
        clock: str | float = (
            "lockstep"
            if args.lockstep
            else ("real" if args.speed in (None, 1.0) else float(args.speed))
        )
        address = _address(args.tcp) if args.tcp is not None else None
        if args.link is not None:
            if address is not None:
                raise ConfigError("--link: for a pty (--pty), not --tcp")
            _check_link(args.link)
    except ConfigError as exc:
        from tools.term import error_line

        text = str(exc)
        if text.startswith("robot name"):  # the Emulator's check of --name
            text = f"--name: {text}"
        return error_line("emulate", text, 2)

    received: list[int] = []
    serving = [False]
    linked = [""]  # the pty --link points to, once made (removed at exit)

    def on_signal(signum: int, frame: FrameType | None) -> None:
        # Not threading.Event.set(): the handler runs on the main thread, and if that
        # thread holds the Event's lock (inside wait()) at that moment, set() waits for
        # it forever (seen once: SIGTERM left the process hanging).
        received.append(signum)
        if serving[0]:
            serving[0] = False
            raise _StopServing

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            if address is None:
                handle = serve_pty(emulator, clock=clock, pace=args.pace)
            else:
                handle = serve_tcp(
                    *address,
                    emulator=emulator,
                    clock=clock,
                    handshake_timeout_s=args.handshake_timeout or None,
                )
        except (TransportError, ConfigError) as exc:
            emit_folded([f"p3dx emulate: error: {exc}"], sys.stderr)  # wrapped at spaces
            return 1
        if args.link is not None:
            try:
                _make_link(args.link, handle.url)
                linked[0] = handle.url
            except OSError as exc:
                handle.close()
                emit_folded([f"p3dx emulate: error: --link: cannot create {args.link}: "
                             f"{exc.strerror or exc}"], sys.stderr)  # fmt: skip
                return 1

        def on_event(text: str) -> None:  # on a terminal a long one wraps at a space
            emit_folded([f"{time.strftime('%H:%M:%S')} {text}"], sys.stderr)

        with handle, live_emulator(args, handle):
            handle.on_event(on_event)
            print(handle.url, flush=True)
            odo = emulator.model.odometry_errors
            extras = (f"{odo.name} odometry, " if odo else "") + (
                f"{emulator.world.name}, " if emulator.world else ""
            )
            # the URL is the line above (stdout); this one fits a terminal without it. One
            # write with its newline: print() writes the end apart, and an event line of a
            # client that connects at once would land between the two ("...to stop19:00").
            sys.stderr.write(
                f"p3dx emulate: {emulator.name}, {emulator.model.dynamics.name} dynamics, "
                f"{extras}{clock if isinstance(clock, str) else f'{clock:g}x'} clock; "
                "Ctrl-C to stop\n"
            )
            sys.stderr.flush()
            if linked[0]:
                emit_folded([f"p3dx emulate: {args.link} -> {handle.url}"], sys.stderr)
            serving[0] = not received
            try:
                while serving[0]:
                    time.sleep(0.5)  # a signal's handler ends it at once (_StopServing)
                    if handle.error is not None:
                        serving[0] = False
                        print(
                            f"p3dx emulate: error: the server stopped: {handle.error}",
                            file=sys.stderr,
                        )
                        return 1
            except _StopServing:
                pass
        column_0(sys.stderr)  # on a terminal, over the "^C" it echoed
        print("\n".join(counter_lines(emulator.counters.as_dict())), file=sys.stderr, flush=True)
        return 0
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        if args.link is not None and linked[0]:
            _drop_link(args.link, linked[0])
