"""``p3dx export RUN_DIR --ros2 OUT``, and the outputs every run command can add.

Layer: tools (the command-line half). The work is :mod:`tools.jobs.ros2bag` (the bag) and
:mod:`tools.jobs.live` (the Foxglove view). A run command (``track``, ``excite``, and
``teleop`` when it comes) gets ``--ros2-bag PATH`` and ``--live [HOST:]PORT`` with one line
in ``add_arguments`` and one ``with`` in ``run``::

    def add_arguments(parser):
        ...
        add_run_outputs(parser)

    def run(args):
        ...
        with run_outputs(args, COMMAND) as outputs:
            result = run_track(settings, on_cycle=outputs.chain(show))
        outputs.finish(result.out_dir)

``--ros2-bag`` is exported from the run folder when the run ends (also a failed run: the
folder is what the run left), not streamed: the run folder is the durable record, and a
bag written as it goes is unreadable after a crash. ``--live`` streams: the view is fed
from the robot's SIP callback (every robot a :class:`tools.jobs.session.RobotSession`
opens) and the cycle rows, through a bounded queue the control loop never waits on.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

from tools.jobs.live import DEFAULT_HOST, DEFAULT_PORT, LiveError, LiveView, parse_address
from tools.jobs.ros2bag import ExportError, need_rosbags, write_bag
from tools.jobs.session import EXIT_FAILURE, EXIT_OK, EXIT_USAGE, on_robot_open
from tools.options import UsageError
from tools.term import emit, emit_folded, error_line

COMMAND = "export"

EPILOG = """examples:
  p3dx export runs/20250101-120000-eight-fuzzy --ros2 eight.mcap
  p3dx track --lockstep --ros2-bag eight.mcap   the same, as the run ends"""


# --- p3dx export -------------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``p3dx export``."""
    parser.add_argument("run_dir", metavar="RUN_DIR", help="a run folder (p3dx track, excite)")
    parser.add_argument(
        "--ros2", metavar="OUT", required=True,
        help="write a ROS 2 bag (rosbag2, MCAP storage) into the new folder OUT: /odom /tf "
             "/cmd_vel /sonar /battery /reference /point_of_interest /tracking_error "
             '(needs pip install "p3dx[ros]")',
    )  # fmt: skip


def run(args: argparse.Namespace) -> int:
    """``p3dx export``: 0 written; 1 an unreadable run or a failed write; 2 no rosbags."""
    try:
        report = write_bag(args.run_dir, args.ros2)
    except ExportError as exc:
        code = EXIT_USAGE if "rosbags package" in str(exc) else EXIT_FAILURE
        return error_line(COMMAND, str(exc), code)
    emit_folded([report.describe()])
    return EXIT_OK


# --- the outputs of run commands ------------------------------------------------------------------
def _bag_path(text: str) -> str:
    """argparse type of ``--ros2-bag``: refused before the run, not after it."""
    try:
        need_rosbags()
    except ExportError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if Path(text).exists():
        raise argparse.ArgumentTypeError(f"{text} exists already (a bag goes to a new folder)")
    return text


def _live_address(text: str) -> str:
    try:
        parse_address(text)
    except LiveError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--live ")) from None
    return text


def add_live_option(parser: argparse.ArgumentParser) -> None:
    """``--live [HOST:]PORT`` (``p3dx emulate`` has it without ``--ros2-bag``)."""
    parser.add_argument(
        "--live", metavar="[HOST:]PORT", type=_live_address, default=None,
        help=f"serve the run live over the Foxglove WebSocket protocol (Foxglove: Open "
             f"connection -> ws://localhost:PORT); on {DEFAULT_HOST} unless HOST is given, "
             f"e.g. --live {DEFAULT_PORT} (needs [live])",
    )  # fmt: skip


def add_run_outputs(parser: argparse.ArgumentParser) -> None:
    """Add ``--ros2-bag PATH`` and ``--live [HOST:]PORT`` to a run command's parser."""
    parser.add_argument(
        "--ros2-bag", metavar="PATH", type=_bag_path, default=None,
        help="also write the run as a ROS 2 bag (rosbag2, MCAP) in the new folder PATH, "
             "exported from the run folder when the run ends, as p3dx export does "
             "(needs [ros])",
    )  # fmt: skip
    add_live_option(parser)


def start_live_view(address: str | None, **kwargs: Any) -> LiveView | None:
    """The started view for a ``--live`` value (``None`` without); says where on stderr.

    Raises:
        UsageError: no foxglove-sdk, or the port cannot be bound (one line).
    """
    if address is None:
        return None
    host, port = parse_address(address)
    try:
        view = LiveView(host, port, **kwargs).start()
    except LiveError as exc:
        raise UsageError(str(exc)) from None
    emit([f"live view: {view.url} (Foxglove: Open connection -> Foxglove WebSocket)"],
         sys.stderr)  # fmt: skip
    return view


class RunOutputs:
    """What ``--ros2-bag`` and ``--live`` add to one run (:func:`run_outputs`)."""

    def __init__(self, args: argparse.Namespace, command: str) -> None:
        self.command = command
        #: a run without a reference (excite) shows no tracking on the live view
        self.tracking = command != "excite"
        self.bag: str | None = getattr(args, "ros2_bag", None)
        self.live: LiveView | None = None

    def chain(self, on_cycle: Callable[..., object] | None) -> Callable[..., object] | None:
        """``on_cycle`` that also offers each row (its first argument) to the live view."""
        view = self.live
        if view is None:
            return on_cycle

        def cycle(row: Any, *more: Any) -> None:
            view.offer_cycle(row)
            if on_cycle is not None:
                on_cycle(row, *more)

        return cycle

    def finish(self, out_dir: Path | None) -> bool:
        """After the run: write ``--ros2-bag`` from ``out_dir``; True if written or none.

        A failed export is one ``p3dx COMMAND: warning: ...`` line; the run's outcome (and
        exit code) stands and ``p3dx export`` can retry from the intact folder.
        """
        if self.bag is None or out_dir is None:
            return True
        try:
            report = write_bag(out_dir, self.bag)
        except ExportError as exc:
            emit([f"p3dx {self.command}: warning: ROS 2 bag not written: {exc}"], sys.stderr)
            return False
        emit_folded([f"ros2 bag: {report.describe()}"])
        return True


@contextmanager
def run_outputs(args: argparse.Namespace, command: str) -> Iterator[RunOutputs]:
    """Start ``--live`` (fed by every robot a session opens inside) for the block.

    Raises:
        UsageError: the live view cannot start (before the run).
    """
    outputs = RunOutputs(args, command)
    with ExitStack() as stack:
        outputs.live = start_live_view(getattr(args, "live", None), tracking=outputs.tracking)
        if outputs.live is not None:
            stack.callback(outputs.live.close)
            stack.enter_context(on_robot_open(outputs.live.attach_robot))
        yield outputs


@contextmanager
def live_emulator(args: argparse.Namespace, handle: Any) -> Iterator[LiveView | None]:
    """``p3dx emulate --live``: serve what goes over the emulator's link, decoded as a
    client reads it (SIPs: pose, speeds, sonar, battery, e-stop; VEL/RVEL: commands),
    stamped with the emulator's clock. The link's tap only queues the bytes.

    Raises:
        UsageError: the live view cannot start.
    """
    view = start_live_view(getattr(args, "live", None))
    if view is None:
        yield None
        return
    side = {"tx": "robot", "rx": "client"}

    def tap(direction: str, _t_mono: float, data: bytes) -> None:
        view.offer_wire(side.get(direction, direction), float(handle.sim_time()), data)

    try:
        handle.add_tap(tap)
        yield view
    finally:
        view.close()


__all__ = [
    "RunOutputs",
    "add_arguments",
    "add_live_option",
    "add_run_outputs",
    "live_emulator",
    "run",
    "run_outputs",
    "start_live_view",
]
