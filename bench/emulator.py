"""Emulator benchmarks (figures, not tests).

(a) lockstep over a pty with a scripted raw-bytes client (handshake, ENABLE, then VEL+RVEL
    after every SIP, as the 10 Hz loop does): emulated seconds per wall second.
    Target: >= 50x.
(b) real time: ``p3dx emulate --pty`` in its own process (pacing on unless --no-pace), a
    raw-bytes client here answering every SIP with VEL+RVEL, at 9600 baud and after
    HOSTBAUD 38400 (what ARIA, the vendor SDK and p3dx do). Per rate: the emulator's CPU
    (% of one core, /proc/PID/task/*/schedstat over the window), its wake-ups per second
    (voluntary context switches: sleeps it woke from) and, apart, the involuntary ones (the
    machine preempting it: load, not the emulator's doing), the SIP period at the client
    first byte to first byte (p50, p99 of |period - 100 ms|, max), drift (ms per minute
    against the 100 ms schedule), SIPs late on the grid and "slipped" ones (late right after
    a late one: a burst). Targets (issue 18): CPU <= 0.5 %, p99 <= 0.5 ms, nothing slipped.
    Then ``p3dx emulate --tcp`` (no pacing, no line) with the same client: the floor of the
    per-cycle work (physics, SIP, commands) without the serial-line emulation. Then the
    Python floor: the same wake-ups (the tick, the paced writes of a SIP of the emulator's
    size at 30 ms at most apart, the client's command) in a 30-line Python loop with no
    emulator behind it: what the wake-ups alone cost a Python process here. Then the pty
    in this process, timed at the emulator's writes (its taps): what the emulator does,
    without the client's own scheduling.
(c) pacing: SIP first->last byte at the client at 9600, 38400 and 115200 (HOSTBAUD), against
    (n - 1) byte times (a receiver sees byte k once its 10 bits are in). Target: within 2 %.

The machine's load average is printed with each figure: on a shared machine the wake-up
latencies and the CPU per wake-up are the machine's, not the emulator's.

Usage: PYTHONPATH=. python bench/emulator.py [--cycles 1200] [--seconds 30] [--no-pace]
           [--skip-lockstep] [--skip-realtime] [--skip-rates]
"""

from __future__ import annotations

import argparse
import bisect
import itertools
import os
import select
import signal
import socket
import statistics
import subprocess
import sys
import termios
import threading
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path

_HERE = Path(__file__).resolve().parent

from p3dx.emulator import Emulator, serve_pty  # noqa: E402
from p3dx.protocol import BAUD_TO_CODE, Command, Deframer, encode_command  # noqa: E402

ROOT = _HERE.parent
SIP_TYPES = (0x32, 0x33)


def _load() -> str:
    return "load {:.2f} {:.2f} {:.2f}".format(*os.getloadavg())


def _open(path: str) -> int:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd)
    return fd


def _set_speed(fd: int, baud: int) -> None:
    attrs = termios.tcgetattr(fd)
    attrs[4] = attrs[5] = getattr(termios, f"B{baud}")
    termios.tcsetattr(fd, termios.TCSANOW, attrs)


def _handshake(fd: int) -> None:
    for c in (0, 1, 2):
        os.write(fd, encode_command(c))
    os.write(fd, encode_command(Command.OPEN) + encode_command(Command.ENABLE, 1))


def _switch(fd: int, baud: int) -> None:
    """HOSTBAUD as ARIA does it: the command, 10 ms, the local rate, 10 ms, PULSE."""
    os.write(fd, encode_command(Command.HOSTBAUD, BAUD_TO_CODE[baud]))
    time.sleep(0.01)
    _set_speed(fd, baud)
    time.sleep(0.01)
    os.write(fd, encode_command(Command.PULSE))


# ---------------------------------------------------------------------------- (a)
def bench_lockstep(cycles: int, dynamics: str) -> None:
    emu = Emulator(dynamics=dynamics, room=(8.0, 6.0))
    with serve_pty(emu, clock="lockstep") as h:
        fd = _open(h.path or "")
        try:
            d = Deframer()
            _handshake(fd)
            sips = 0
            t0 = time.perf_counter()
            sim0 = None
            while sips < cycles:
                ready, _, _ = select.select([fd], [], [], 5.0)
                if not ready:
                    raise SystemExit("lockstep bench: no SIP for 5 s")
                for p in d.feed(os.read(fd, 65536)):
                    if p[3] in SIP_TYPES:
                        if sim0 is None:
                            sim0, t0 = h.sim_time(), time.perf_counter()
                        sips += 1
                        k = sips % 100
                        os.write(fd, encode_command(Command.VEL, 3 * k)
                                 + encode_command(Command.RVEL, k % 20 - 10))  # fmt: skip
            wall = time.perf_counter() - t0
            sim = h.sim_time() - (sim0 or 0.0)
            os.write(fd, encode_command(Command.CLOSE))
        finally:
            os.close(fd)
    print(f"(a) lockstep, {dynamics} dynamics, room sonar, {cycles} cycles: "
          f"{sim:.1f} s emulated in {wall:.3f} s wall = {sim / wall:.0f}x real time "
          f"({wall / cycles * 1e3:.2f} ms per cycle incl. client)")  # fmt: skip


# ---------------------------------------------------------------------------- (b)
@dataclass
class Client:
    """A raw 10 Hz client: per SIP the time its first byte was read, and its size."""

    fd: int
    starts: list[float] = field(default_factory=list)
    sizes: list[int] = field(default_factory=list)
    reads: int = 0

    def run(self, seconds: float) -> None:
        d = Deframer()
        start = 0.0
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            if not select.select([self.fd], [], [], min(left, 0.2))[0]:
                continue
            data = os.read(self.fd, 4096)
            now = time.monotonic()
            self.reads += 1
            if d.pending == 0:
                start = now  # a packet begins in this read
            for p in d.feed(data):
                if p[3] in SIP_TYPES:
                    self.starts.append(start)
                    self.sizes.append(len(p))
                    os.write(self.fd, encode_command(Command.VEL, 100)
                             + encode_command(Command.RVEL, 5))  # fmt: skip
                start = now


def _cpu_s(pid: int) -> tuple[float, int, int]:
    """(CPU seconds, voluntary, involuntary context switches) of every thread of ``pid``."""
    cpu = 0.0
    vol = invol = 0
    for tid in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{tid}/schedstat") as f:
            cpu += int(f.read().split()[0]) / 1e9
        with open(f"/proc/{pid}/task/{tid}/status") as f:
            for line in f:
                if line.startswith("voluntary_ctxt"):
                    vol += int(line.split()[1])
                elif line.startswith("nonvoluntary_ctxt"):
                    invol += int(line.split()[1])
    return cpu, vol, invol


def _measure(proc: subprocess.Popen[str], fd: int, seconds: float) -> tuple[Client, str]:
    """Settle 2 s, then run a client on ``fd`` for ``seconds``: it and the CPU line."""
    Client(fd).run(2.0)  # settle: connect burst, sonar, watchdog
    c = Client(fd)
    cpu0, vol0, inv0 = _cpu_s(proc.pid)
    t0 = time.monotonic()
    c.run(seconds)
    wall = time.monotonic() - t0
    cpu1, vol1, inv1 = _cpu_s(proc.pid)
    return c, (
        f"emulator CPU {100 * (cpu1 - cpu0) / wall:.2f} % of a core, "
        f"{(vol1 - vol0) / wall:.0f} wake-ups/s (+{(inv1 - inv0) / wall:.0f}/s preempted); "
        f"client read {c.reads / wall:.0f} times/s"
    )


def _periods(what: str, starts: list[float]) -> str:
    """Period figures, and how SIPs sit on the 100 ms grid: late = > 10 ms behind its slot
    (the grid's phase is the median offset); slipped = a late SIP right after a late one
    (the schedule itself moved: a burst follows). Target: no slipped SIPs."""
    periods = [(b - a) * 1e3 for a, b in itertools.pairwise(starts)]
    if len(periods) < 10:
        return f"{what}: only {len(starts)} SIPs"
    dev = sorted(abs(x - 100.0) for x in periods)
    p99 = dev[min(len(dev) - 1, int(0.99 * len(dev)))]
    # drift: the slope of first-byte times against slot numbers (least squares, so one
    # late SIP at either end does not count as drift), in ms per minute
    slots = [round((t - starts[0]) / 0.1) for t in starts]
    slope = statistics.linear_regression(slots, starts).slope
    drift = (slope / 0.1 - 1.0) * 60e3
    offsets = [(t - starts[0] - 0.1 * round((t - starts[0]) / 0.1)) * 1e3 for t in starts]
    base = statistics.median(offsets)
    late = [o - base > 10.0 for o in offsets]
    slipped = sum(1 for a, b in itertools.pairwise(late) if a and b)
    return (f"{what}: n={len(periods)} period p50 {statistics.median(periods):.3f} ms, "
            f"p99 |period-100| {p99:.3f} ms, max {max(periods):.2f} ms, drift "
            f"{drift:+.2f} ms/min; late > 10 ms {sum(late)}, slipped {slipped}")  # fmt: skip


def bench_realtime(seconds: float, pace: bool) -> None:
    for baud in (9600, 38400):
        argv = [sys.executable, "-m", "tools", "emulate", "--pty"] + ([] if pace else ["--no-pace"])
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True)  # fmt: skip
        try:
            assert proc.stdout is not None
            path = proc.stdout.readline().strip()
            fd = _open(path)
            try:
                _handshake(fd)
                if baud != 9600:
                    time.sleep(0.5)
                    _switch(fd, baud)
                c, cpu = _measure(proc, fd, seconds)
                os.write(fd, encode_command(Command.CLOSE))
            finally:
                os.close(fd)
        finally:
            proc.send_signal(signal.SIGINT)
            proc.wait(timeout=10)
        sizes = f"{min(c.sizes)}-{max(c.sizes)}" if c.sizes else "-"
        print(f"(b) real time, `p3dx emulate --pty` (pacing {'on' if pace else 'off'}) at "
              f"{baud} baud, {seconds:g} s, SIPs {sizes} bytes, {_load()}")  # fmt: skip
        print("    " + cpu)
        print("    " + _periods("client, SIP first byte", c.starts))
    bench_tcp(seconds)
    bench_floor(seconds)
    # (b2) in-process, timed at the emulator's own writes (shares the GIL with this client)
    emu = Emulator(dynamics="laser")
    tx: list[tuple[float, bytes]] = []
    lock = threading.Lock()

    def tap(direction: str, t: float, data: bytes) -> None:
        if direction == "tx":
            with lock:
                tx.append((t, data))

    with serve_pty(emu, clock="real", pace=pace) as h:
        h.add_tap(tap)
        fd = _open(h.path or "")
        try:
            _handshake(fd)
            Client(fd).run(seconds)
            os.write(fd, encode_command(Command.CLOSE))
        finally:
            os.close(fd)
    starts = [p.t_first for p in _timed(tx) if p.raw[3] in SIP_TYPES]
    print(
        f"    in-process, emulator side (SIP first byte written; overruns "
        f"{emu.counters.tick_overruns}, line-busy {emu.counters.line_busy_cycles}), {_load()}"
    )
    print("    " + _periods("emulator", starts))


_FLOOR = """
import math, os, select, sys, time, tty
sip, baud, grain = bytes.fromhex(sys.argv[1]), int(sys.argv[2]), 0.030
m, s = os.openpty()
tty.setraw(s)
print(os.ttyname(s), flush=True)
byte_s = 10.0 / baud
span = (len(sip) - 1) * byte_s
steps = max(1, math.ceil(span / grain - 1e-9))
mono = time.monotonic
tick = mono() + 0.1
while True:
    plan = [(tick + j * span / steps, int(j * span / steps / byte_s + 1e-6) + 1)
            for j in range(steps)] + [(tick + span, len(sip))]
    pos = 0
    for t, end in plan:
        while (left := t - mono()) > 0:
            if select.select([m], [], [], left)[0]:
                os.read(m, 4096)  # the client's command, dropped
        os.write(m, sip[pos:end])
        pos = end
    tick += 0.1
"""


def bench_floor(seconds: float) -> None:
    """The emulator's wake-up pattern with no emulator behind it (a Python floor)."""
    emu = Emulator(dynamics="laser")
    emu.feed(b"".join(encode_command(c) for c in (0, 1, 2)) + encode_command(Command.OPEN))
    for _ in range(10):  # past OPEN's first SIPs: one of the usual size
        emu.advance(emu.cycle_s)
        sip = b"".join(chunk for _, chunk in emu.tick_out())
    for baud in (9600, 38400):
        proc = subprocess.Popen([sys.executable, "-c", _FLOOR, sip.hex(), str(baud)],
                                stdout=subprocess.PIPE, text=True)  # fmt: skip
        try:
            assert proc.stdout is not None
            fd = _open(proc.stdout.readline().strip())
            try:
                _, cpu = _measure(proc, fd, seconds)
            finally:
                os.close(fd)
        finally:
            proc.kill()
            proc.wait(timeout=10)
        print(f"(b) the Python floor of those wake-ups at {baud} baud ({len(sip)}-byte SIP, "
              f"paced, no emulator), {seconds:g} s, {_load()}")  # fmt: skip
        print("    " + cpu)


def bench_tcp(seconds: float) -> None:
    """``p3dx emulate --tcp`` with the same client: the per-cycle work without a line."""
    argv = [sys.executable, "-m", "tools", "emulate", "--tcp", "127.0.0.1:0"]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True)  # fmt: skip
    try:
        assert proc.stdout is not None
        host, port = proc.stdout.readline().strip().removeprefix("socket://").rsplit(":", 1)
        with socket.create_connection((host, int(port)), timeout=5.0) as sock:
            sock.setblocking(True)
            fd = sock.fileno()
            _handshake(fd)
            c, cpu = _measure(proc, fd, seconds)
            os.write(fd, encode_command(Command.CLOSE))
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=10)
    print(f"(b) real time, `p3dx emulate --tcp` (no line: the floor of the tick work), "
          f"{seconds:g} s, {_load()}")  # fmt: skip
    print("    " + cpu)
    print("    " + _periods("client, SIP first byte", c.starts))


# ---------------------------------------------------------------------------- (c)
@dataclass(frozen=True)
class Timed:
    raw: bytes
    t_first: float
    t_last: float


def _timed(chunks: list[tuple[float, bytes]]) -> list[Timed]:
    """Deframe time-stamped chunks, keeping when each packet's first and last bytes came."""
    d = Deframer()
    starts: list[int] = []
    times: list[float] = []
    out: list[Timed] = []
    pos = 0
    for t, data in chunks:
        starts.append(pos)
        times.append(t)
        skipped = d.bytes_skipped
        packets = d.feed(data)
        pos += len(data)
        if d.bytes_skipped != skipped:
            continue  # junk in this chunk: the packets' offsets are unknown
        end = pos - d.pending
        found = []
        for p in reversed(packets):
            first = end - len(p)
            found.append(Timed(p, times[bisect.bisect_right(starts, first) - 1],
                               times[bisect.bisect_right(starts, end - 1) - 1]))  # fmt: skip
            end = first
        out.extend(reversed(found))
    return out


def _span_errors(packets: list[Timed], baud: int) -> list[float]:
    """Per SIP: first->last byte against (n - 1) byte times, in %."""
    byte_s = 10.0 / baud
    return sorted(
        100.0 * ((p.t_last - p.t_first) / ((len(p.raw) - 1) * byte_s) - 1.0)
        for p in packets
        if p.raw[3] in SIP_TYPES
    )


def _fmt_errors(errs: list[float]) -> str:
    if not errs:
        return "no SIPs"
    lo, hi = errs[len(errs) // 100], errs[min(len(errs) - 1, 99 * len(errs) // 100)]
    return f"p50 {statistics.median(errs):+.2f} %, p1/p99 {lo:+.1f}/{hi:+.1f} %"


def bench_line_rates(seconds: float = 3.0) -> None:
    """(c) one session: 9600, then HOSTBAUD 38400, then 115200; SIP spans at the client
    (its reads) and at the emulator (its writes, taps: what the pacing itself does)."""
    emu = Emulator(dynamics="ideal", room=(6.0, 4.0))
    tx: list[tuple[float, bytes]] = []
    lock = threading.Lock()

    def tap(direction: str, t: float, data: bytes) -> None:
        if direction == "tx":
            with lock:
                tx.append((t, data))

    results = []
    with serve_pty(emu, clock="real") as h:  # real time: paced
        h.add_tap(tap)
        fd = _open(h.path or "")
        try:
            _handshake(fd)
            for baud in (9600, 38400, 115200):
                if baud != 9600:
                    _switch(fd, baud)
                    time.sleep(0.3)
                    termios.tcflush(fd, termios.TCIFLUSH)
                chunks: list[tuple[float, bytes]] = []
                with lock:
                    tx.clear()
                end = time.monotonic() + seconds
                d = Deframer()
                while (left := end - time.monotonic()) > 0:
                    if not select.select([fd], [], [], min(left, 0.2))[0]:
                        continue
                    data = os.read(fd, 4096)
                    chunks.append((time.monotonic(), data))
                    if any(p[3] in SIP_TYPES for p in d.feed(data)):
                        os.write(fd, encode_command(Command.PULSE))
                with lock:
                    written = list(tx)
                rx = _timed(chunks)[1:]
                sizes = sorted({len(p.raw) for p in rx if p.raw[3] in SIP_TYPES}) or [0]
                results.append(
                    f"    {baud:>6}: {sum(p.raw[3] in SIP_TYPES for p in rx)} SIPs "
                    f"({sizes[0]}-{sizes[-1]} B); client reads "
                    f"{_fmt_errors(_span_errors(rx, baud))}; emulator writes "
                    f"{_fmt_errors(_span_errors(_timed(written)[1:], baud))}"
                )
            os.write(fd, encode_command(Command.CLOSE))
        finally:
            os.close(fd)
    print(f"(c) paced SIP first->last byte vs (n-1) byte times, {_load()}:")
    print("\n".join(results))


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--cycles", type=int, default=1200)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--no-pace", action="store_true")
    parser.add_argument("--skip-lockstep", action="store_true")
    parser.add_argument("--skip-realtime", action="store_true")
    parser.add_argument("--skip-rates", action="store_true")
    args = parser.parse_args()
    if not args.skip_lockstep:
        bench_lockstep(args.cycles, "laser")
        bench_lockstep(args.cycles, "ideal")
    if not args.skip_realtime:
        bench_realtime(args.seconds, pace=not args.no_pace)
    if not args.skip_rates:
        bench_line_rates()


if __name__ == "__main__":
    main()
