"""SIP-to-command latency and CPU use of the p3dx client, against the emulator on a pty.

The emulator runs in real time (byte pacing at the line rate) in a *separate process*, so
the CPU figure is the client's alone (reader thread + the SIP-chained loop, which runs the
paper's fuzzy tracker on the figure eight as the real loop does). Latency is measured from
the moment the reader's read() returned the chunk holding a SIP's last byte
(``RobotState.rx_mono_s``) to the moment the matching VEL+RVEL write() returned.

    .venv/bin/python bench/client_latency.py                  # 60 s, switched to 38400
    .venv/bin/python bench/client_latency.py --seconds 10 --switch-baud off   # 9600

Targets (issue 4): p99 <= 2 ms, client CPU <= 5 % of one core at 10 Hz. On a small
shared machine the emulator's paced writes compete for the same cores, which shows in the
tail; ``--no-pace`` takes that out for comparison.
"""

from __future__ import annotations

import argparse
import math
import resource
import subprocess
import sys
import time
from pathlib import Path

# bench/controller.py (another bench) would shadow the controller package: drop bench/.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import p3dx  # noqa: E402
from controller.laws import FuzzyTracker  # noqa: E402
from controller.trajectories import FigureEight  # noqa: E402

_EMULATOR = """
import sys
from p3dx.emulator.serve import serve_pty
from p3dx.emulator.server import Emulator
with serve_pty(Emulator(), clock="real", pace=sys.argv[1] == "pace") as h:
    print(h.url, flush=True)
    sys.stdin.read()
"""


def _cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _pct(sorted_ms: list[float], q: float) -> float:
    if not sorted_ms:
        return math.nan
    i = min(len(sorted_ms) - 1, max(0, math.ceil(q * len(sorted_ms)) - 1))
    return sorted_ms[i]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="driving time (default 60)")
    ap.add_argument("--baud", type=int, default=9600, help="connect rate (default 9600)")
    ap.add_argument("--no-pace", action="store_true",
                    help="emulator writes at once instead of at the line rate")
    ap.add_argument("--switch-baud", default="38400",
                    help="HOSTBAUD target after CONFIG, or 'off' (default 38400)")
    args = ap.parse_args(argv)
    if not args.seconds > 0:
        ap.error("--seconds must be > 0")
    switch = None if args.switch_baud == "off" else int(args.switch_baud)

    pace = "no-pace" if args.no_pace else "pace"
    emu = subprocess.Popen([sys.executable, "-c", _EMULATOR, pace], stdin=subprocess.PIPE,
                           stdout=subprocess.PIPE, text=True)
    try:
        assert emu.stdout is not None
        url = emu.stdout.readline().strip()
        if not url:
            print("emulator did not start", file=sys.stderr)
            return 1
        tracker = FuzzyTracker()
        traj = FigureEight()
        lat_ms: list[float] = []
        with p3dx.connect(url, baud=args.baud, switch_baud=switch) as robot:
            robot.enable_motors()
            st = robot.wait_sip(1.0)
            t0 = st.t_s
            cpu0, wall0 = _cpu_s(), time.monotonic()
            while time.monotonic() - wall0 < args.seconds:
                st = robot.wait_sip(1.0)
                u, w = tracker.command((st.x_m, st.y_m, st.theta_rad), traj.at(st.t_s - t0))
                robot.set_velocity(u, w)
                lat_ms.append((time.monotonic() - st.rx_mono_s) * 1000.0)
            cpu1, wall1 = _cpu_s(), time.monotonic()
            robot.stop()
            stats = robot.stats
            baud = robot.baud
    finally:
        if emu.stdin is not None:
            emu.stdin.close()
        emu.wait(timeout=10)
    lat = sorted(lat_ms)
    cpu_pct = 100.0 * (cpu1 - cpu0) / (wall1 - wall0)
    print(f"client_latency: {len(lat)} cycles in {wall1 - wall0:.1f} s at {baud} baud, "
          f"emulator {'unpaced' if args.no_pace else 'paced'} "
          f"(SIPs {stats.sips}, lost ~{stats.sips_lost}, keep-alives {stats.keepalives})")
    print(f"  SIP last byte -> VEL+RVEL written: p50 {_pct(lat, 0.50):.3f} ms, "
          f"p99 {_pct(lat, 0.99):.3f} ms, max {lat[-1] if lat else math.nan:.3f} ms "
          f"(target p99 <= 2 ms)")
    print(f"  client CPU: {cpu_pct:.2f} % of one core (target <= 5 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
