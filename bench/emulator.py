"""Emulator benchmarks (figures, not tests).

(a) lockstep over a pty with a scripted raw-bytes client (handshake, ENABLE, then VEL+RVEL
    after every SIP, as the 10 Hz loop does): emulated seconds per wall second.
    Target: >= 50x.
(b) real time over a pty: the period between consecutive SIPs as the client receives them
    (last byte to last byte), p50/p99/max over 30 s. Target: p99 within +-2 ms of 100 ms.
    With pacing on (the default) every SIP is also timed first byte to last byte.

Usage: .venv/bin/python bench/emulator.py [--cycles 1200] [--seconds 30] [--no-pace]
"""

from __future__ import annotations

import argparse
import itertools
import os
import select
import signal
import statistics
import subprocess
import sys
import termios
import time
import tty
from pathlib import Path

from p3dx.emulator import Emulator, serve_pty
from p3dx.protocol import Command, Deframer, encode_command


def _open(path: str) -> int:
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
    tty.setraw(fd)
    return fd


def _handshake(fd: int) -> None:
    for c in (0, 1, 2):
        os.write(fd, encode_command(c))
    os.write(fd, encode_command(Command.OPEN) + encode_command(Command.ENABLE, 1))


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
                    if p[3] in (0x32, 0x33):
                        if sim0 is None:
                            sim0, t0 = h.sim_time(), time.perf_counter()
                        sips += 1
                        k = sips % 100
                        os.write(fd, encode_command(Command.VEL, 3 * k)
                                 + encode_command(Command.RVEL, k % 20 - 10))
            wall = time.perf_counter() - t0
            sim = h.sim_time() - (sim0 or 0.0)
            os.write(fd, encode_command(Command.CLOSE))
        finally:
            os.close(fd)
    print(f"(a) lockstep, {dynamics} dynamics, 16 sonar, {cycles} cycles: "
          f"{sim:.1f} s emulated in {wall:.3f} s wall = {sim / wall:.0f}x real time "
          f"({wall / cycles * 1e3:.2f} ms per cycle incl. client)")


def _client_periods(path: str, seconds: float) -> tuple[list[float], list[float]]:
    """Open ``path``, start a session, read SIPs for ``seconds``: (last-byte times, wire times)."""
    fd = _open(path)
    try:
        _handshake(fd)
        buf = bytearray()
        first_at: float | None = None
        ends: list[float] = []
        wire: list[float] = []
        last_pulse = time.monotonic()
        end = time.monotonic() + seconds + 0.5
        while time.monotonic() < end:
            ready, _, _ = select.select([fd], [], [], 0.5)
            if not ready:
                continue
            chunk = os.read(fd, 4096)
            now = time.monotonic()
            if not buf:
                first_at = now
            buf += chunk
            while len(buf) >= 3 and len(buf) >= buf[2] + 3:
                if buf[3] in (0x32, 0x33):
                    ends.append(now)
                    if first_at is not None:
                        wire.append(now - first_at)
                del buf[: buf[2] + 3]
                first_at = now if buf else None
            if now - last_pulse > 0.5:
                os.write(fd, encode_command(Command.PULSE))
                last_pulse = now
        os.write(fd, encode_command(Command.CLOSE))
    finally:
        os.close(fd)
    return ends, wire


def bench_realtime(seconds: float, pace: bool) -> None:
    label = "on (9600 baud)" if pace else "off"
    # (b1) `p3dx emulate` in its own process, the client here: what a user's program sees.
    argv = [sys.executable, "-m", "tools", "emulate", "--pty"] + ([] if pace else ["--no-pace"])
    proc = subprocess.Popen(argv, cwd=Path(__file__).resolve().parents[1],
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        assert proc.stdout is not None
        path = proc.stdout.readline().strip()
        ends, wire = _client_periods(path, seconds)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=10)
    print(f"(b) real time, pacing {label}, {seconds:g} s")
    _report("emulator process, client side (last byte read)", ends)
    if pace and wire:
        w = sorted(x * 1e3 for x in wire[1:])
        print(f"    SIP wire time first->last byte (89 bytes): p50 {statistics.median(w):.1f} ms"
              f" (10 bits/byte at 9600 = {89 * 10 / 9600 * 1e3:.1f} ms)")
    # (b2) in-process (shares the GIL with this client), timed at the emulator's writes.
    emu = Emulator(dynamics="laser")
    tx: list[tuple[float, bytes]] = []
    with serve_pty(emu, clock="real", pace=pace) as h:
        h.add_tap(lambda d, t, data: tx.append((t, data)) if d == "tx" else None)
        _client_periods(h.path or "", seconds)
    starts: list[float] = []
    stream = bytearray()
    times: list[float] = []
    for t, data in tx:
        stream += data
        times += [t] * len(data)
    i = 0
    while i + 3 < len(stream):
        if stream[i] == 0xFA and stream[i + 1] == 0xFB:
            if stream[i + 3] in (0x32, 0x33):
                starts.append(times[i])
            i += stream[i + 2] + 3
        else:
            i += 1
    _report(f"in-process, emulator side (first byte written; overruns "
            f"{emu.counters.tick_overruns}, line-busy {emu.counters.line_busy_cycles})", starts)


def bench_line_rates() -> None:
    """(c) pacing: SIP wire time first->last byte at 9600, then after HOSTBAUD 38400/115200."""
    emu = Emulator(dynamics="ideal")
    with serve_pty(emu, clock="real") as h:
        fd = _open(h.path or "")
        try:
            _handshake(fd)
            results = []
            for code, baud, speed in ((0, 9600, termios.B9600), (2, 38400, termios.B38400),
                                      (4, 115200, termios.B115200)):
                if code:
                    os.write(fd, encode_command(Command.HOSTBAUD, code))
                    time.sleep(0.01)
                    attrs = termios.tcgetattr(fd)
                    attrs[4] = attrs[5] = speed
                    termios.tcsetattr(fd, termios.TCSANOW, attrs)
                    time.sleep(0.3)
                    termios.tcflush(fd, termios.TCIFLUSH)
                wire: list[float] = []
                buf = bytearray()
                first = 0.0
                end = time.monotonic() + 2.0
                while time.monotonic() < end:
                    ready, _, _ = select.select([fd], [], [], 0.2)
                    if not ready:
                        continue
                    chunk = os.read(fd, 4096)
                    now = time.monotonic()
                    if not buf:
                        first = now
                    buf += chunk
                    while buf and buf[0] != 0xFA:
                        del buf[:1]
                    while len(buf) >= 3 and len(buf) >= buf[2] + 3:
                        if buf[3] in (0x32, 0x33) and buf[2] + 3 == 89:
                            wire.append((now - first) * 1e3)
                        del buf[: buf[2] + 3]
                        first = now
                os.write(fd, encode_command(Command.PULSE))
                ideal = 89 * 10 / baud * 1e3
                results.append(f"{baud}: p50 {statistics.median(wire[1:]):.1f} ms "
                               f"(ideal {ideal:.1f})")
            os.write(fd, encode_command(Command.CLOSE))
        finally:
            os.close(fd)
    print("(c) paced 16-sonar SIP (89 bytes), first->last byte at the client: "
          + "; ".join(results))


def _report(what: str, stamps: list[float]) -> None:
    periods = sorted((b - a) * 1e3 for a, b in itertools.pairwise(stamps))
    if len(periods) < 10:
        raise SystemExit("real-time bench: too few SIPs")
    p50 = statistics.median(periods)
    p99 = periods[min(len(periods) - 1, int(0.99 * len(periods)))]
    p01 = periods[int(0.01 * len(periods))]
    dev = sorted(abs(x - 100.0) for x in periods)
    dev99 = dev[min(len(dev) - 1, int(0.99 * len(dev)))]
    print(f"    {what}: n={len(periods)} p50 {p50:.2f} ms, p1 {p01:.2f} ms, p99 {p99:.2f} ms,"
          f" min {periods[0]:.2f} ms, max {periods[-1]:.2f} ms; p99 |period-100| "
          f"{dev99:.2f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cycles", type=int, default=1200)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--no-pace", action="store_true")
    parser.add_argument("--skip-realtime", action="store_true")
    args = parser.parse_args()
    bench_lockstep(args.cycles, "laser")
    bench_lockstep(args.cycles, "ideal")
    if not args.skip_realtime:
        bench_realtime(args.seconds, pace=not args.no_pace)
        bench_line_rates()


if __name__ == "__main__":
    main()
