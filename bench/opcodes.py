"""Bytecodes per SIP on the three client paths (the per-SIP Python work, without timing noise).

On an idle machine every wake-up after a 100 ms sleep runs with cold caches, where one
bytecode costs ~150 ns: the count of bytecodes executed per SIP is then the client's CPU,
and unlike a CPU percentage it does not depend on the load. This runs a real-time
emulator on a pty (unpaced, in this process, not traced) and counts, with
``f_trace_opcodes``, every bytecode executed by the client's threads over a steady window:

* ``listener``: an ArcosClient listener answering each SIP with VEL + RVEL on the reader
  thread (as ``bench/side_by_side.py``'s listener);
* ``robot``: the Robot API, ``wait_sip`` -> ``set_velocity`` on the main thread (reader
  thread + main thread);
* ``track``: ``p3dx track`` in this process (reader thread + the control loop, its log
  and capture).

    PYTHONPATH=. python bench/opcodes.py                 # all three, 3 s each
    PYTHONPATH=. python bench/opcodes.py --paths robot --top 40
"""

from __future__ import annotations

import argparse
import collections
import math
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType
from typing import Any

_ROOT = Path(__file__).resolve().parent.parent
if str(_ROOT) not in sys.path:
    sys.path.insert(0, str(_ROOT))

from p3dx.emulator import Emulator, serve_pty  # noqa: E402

PATHS = ("listener", "robot", "track")


class Counter:
    """Counts opcodes per (thread, file:function) while ``on``; SIPs counted by the caller."""

    def __init__(self) -> None:
        self.counts: collections.Counter[str] = collections.Counter()
        self.calls: collections.Counter[str] = collections.Counter()
        self.on = False
        self.sips = 0

    def tracer(self, frame: FrameType, event: str, arg: Any) -> Callable[..., Any] | None:
        frame.f_trace_opcodes = True
        counts = self.counts
        code = frame.f_code
        key = f"{code.co_filename.rsplit('/', 1)[-1]}:{code.co_name}"
        if self.on and event == "call":
            self.calls[key] += 1

        def local(frame: FrameType, event: str, arg: Any) -> Callable[..., Any]:
            if event == "opcode" and self.on:
                counts[key] += 1
            return local

        return local

    def start(self) -> None:
        threading.settrace(self.tracer)
        sys.settrace(self.tracer)

    def stop(self) -> None:
        threading.settrace(None)  # type: ignore[arg-type]
        sys.settrace(None)


def _listener(url: str, cnt: Counter, seconds: float) -> None:
    from p3dx.client import ArcosClient, ConnectSettings
    from p3dx.errors import P3dxError
    from p3dx.protocol import Command, encode_command
    from p3dx.transport import open_transport

    c = ArcosClient(open_transport(url, baud=9600))
    c.connect(ConnectSettings(switch_baud=None))
    c.send(Command.ENABLE, 1)
    rvel0 = encode_command(Command.RVEL, 0)

    def on_sip(t: float, raw: bytes, sip: Any) -> None:
        if sip is not None and c.is_open:
            cnt.sips += cnt.on
            try:  # noqa: SIM105 (as bench/side_by_side.py's listener)
                c.send_raw(encode_command(Command.VEL, sip.compass_raw), rvel0)
            except P3dxError:
                pass

    c.add_listener((0x32, 0x33), on_sip)
    time.sleep(1.0)
    cnt.on = True
    time.sleep(seconds)
    cnt.on = False
    c.close()


def _robot(url: str, cnt: Counter, seconds: float) -> None:
    import p3dx

    with p3dx.connect(url) as r:
        r.enable_motors()
        t_on = time.monotonic() + 1.0
        end = t_on + seconds
        while True:
            now = time.monotonic()
            if now >= end:
                break
            cnt.on = now >= t_on
            st = r.wait_sip(1.0)
            c = st.compass_rad
            code = round(math.degrees(c) / 2.0) if c is not None else 0
            r.set_velocity(code / 1000.0, 0.0)
            cnt.sips += cnt.on
        cnt.on = False


def _track(url: str, cnt: Counter, seconds: float) -> None:
    from tools.cli import main

    def on_sips() -> None:  # the SIPs are counted by a timer: 10 per second of window
        time.sleep(3.0)
        cnt.on = True
        time.sleep(seconds)
        cnt.on = False
        cnt.sips = round(seconds / 0.1)

    with tempfile.TemporaryDirectory() as tmp:
        timer = threading.Thread(target=on_sips, daemon=True)
        timer.start()
        main(["track", "--port", url, "--duration", str(seconds + 5.0), "--out", f"{tmp}/run"])
        timer.join()


def run(path: str, seconds: float) -> Counter:
    cnt = Counter()
    fn = {"listener": _listener, "robot": _robot, "track": _track}[path]
    with serve_pty(Emulator(), clock="real", pace=False) as h:
        cnt.start()
        try:
            fn(h.url, cnt, seconds)
        finally:
            cnt.stop()
    return cnt


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--paths", default=",".join(PATHS))
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--top", type=int, default=15)
    a = ap.parse_args()
    for path in a.paths.split(","):
        cnt = run(path, a.seconds)
        n = max(1, cnt.sips)
        tot = sum(cnt.counts.values())
        calls = sum(cnt.calls.values())
        print(f"== {path}: {n} SIPs; per SIP: {tot / n:.0f} bytecodes, {calls / n:.0f} calls")
        for k, v in cnt.counts.most_common(a.top):
            print(f"{v / n:8.1f} {cnt.calls[k] / n:5.1f} {k}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
