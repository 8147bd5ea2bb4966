"""The serve loop's clocks on a real pty (issue 18 point 1, issue 15 point 8).

- Paced output goes out in bursts (a packet's writes spread over its line time, at most
  ``_PACE_GRAIN_S`` apart, not one write per byte), never a byte before its line time,
  each SIP whole and in order.
- Faults on the link run on the link's clock: at 10x a ``delay`` of 500 emulated ms holds
  a cycle 5 cycles, not 50 (which a client on the emulated clock took for lost SIPs).
- About 2 KB at most wait unread on the client's side of the pty.

Assertions are one-sided or counted in the serve thread's own events (a late wake-up only
makes fewer, bigger writes and fewer ticks), so a busy machine cannot fail them.
"""

from __future__ import annotations

import array
import contextlib
import fcntl
import math
import os
import select
import termios
import threading
import tty
from collections.abc import Iterator
from functools import partial

import pytest
from testkit import wait_for as _poll

from p3dx.emulator import Emulator, FaultPlan, serve_pty
from p3dx.emulator.serve import _PACE_GRAIN_S
from p3dx.protocol import Command, Deframer, encode_command

pytestmark = pytest.mark.e2e

SIP = (0x32, 0x33)


def cmd(c: int, arg: int | None = None) -> bytes:
    return encode_command(c, arg)


wait_for = partial(_poll, timeout_s=15.0)  # this file's patience, in s


@contextlib.contextmanager
def raw_client(path: str, *, read: bool = True) -> Iterator[tuple[int, list[bytes]]]:
    """Open the pty, start a session; a thread reads SIPs and PULSEs back (unless not
    ``read``: then nobody reads, as after a client crashed)."""
    fd = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)
    os.write(fd, cmd(0) + cmd(1) + cmd(2) + cmd(Command.OPEN))
    sips: list[bytes] = []
    stop = threading.Event()

    def loop() -> None:
        d = Deframer()
        while not stop.is_set():
            if select.select([fd], [], [], 0.05)[0]:
                with contextlib.suppress(BlockingIOError):
                    for p in d.feed(os.read(fd, 4096)):
                        if p[3] in SIP:
                            sips.append(p)
                            os.write(fd, cmd(Command.PULSE))

    t = threading.Thread(target=loop, name="p3dx-test-reader", daemon=True)
    if read:
        t.start()
    try:
        yield fd, sips
    finally:
        stop.set()
        if read:
            t.join(5)
        with contextlib.suppress(OSError):
            os.write(fd, cmd(Command.CLOSE))
        os.close(fd)


@pytest.mark.parametrize("baud", [9600, 38400])
def test_paced_sips_go_out_in_bursts(baud: int) -> None:
    """A handful of writes per SIP (each grain of line time at most twice, once per flush
    of the loop), not one per byte as before; every SIP whole."""
    emu = Emulator(dynamics="ideal")
    emu.host_baud_code = {9600: 0, 38400: 2}[baud]  # the line's start rate (pty set to it)
    writes: list[bytes] = []
    lock = threading.Lock()

    def tap(direction: str, t: float, data: bytes) -> None:
        if direction == "tx":
            with lock:
                writes.append(data)

    with serve_pty(emu, clock="real") as h:  # real time: paced
        h.add_tap(tap)
        with raw_client(h.url) as (_, sips):
            assert wait_for(lambda: len(sips) >= 8)
    with lock:
        chunks = list(writes)
    stream = bytearray()
    owner: list[int] = []  # index of the write that carried each byte
    for i, data in enumerate(chunks):
        stream += data
        owner += [i] * len(data)
    counts: list[tuple[int, int]] = []  # (bytes, writes) per SIP
    i = 0
    while i + 3 < len(stream):
        if stream[i] != 0xFA or stream[i + 1] != 0xFB:
            i += 1
            continue
        n = stream[i + 2] + 3
        if i + n > len(stream):
            break
        if stream[i + 3] in SIP:
            counts.append((n, owner[i + n - 1] - owner[i] + 1))
        i += n
    assert len(counts) >= 8
    for n, w in counts:
        assert w <= 2 * math.ceil(n * 10.0 / baud / _PACE_GRAIN_S) + 3, counts
    assert sum(w for _, w in counts) * 3 < sum(n for n, _ in counts), counts
    assert {len(p) for p in sips} <= {n for n, _ in counts}  # every SIP arrived whole


def test_delay_fault_at_10x_runs_on_the_emulated_clock() -> None:
    """Every cycle delayed 500 emulated ms (5 cycles): at 10x each SIP is written while at
    most ~6 later cycles have been produced; on wall time (the old bug) it was ~50."""
    emu = Emulator(dynamics="ideal", faults=FaultPlan(delay=1.0, delay_ms=500.0))
    lags: list[int] = []
    written = [0]

    def tap(direction: str, t: float, data: bytes) -> None:
        if direction == "tx" and data[:2] == b"\xfa\xfb" and len(data) > 3 and data[3] in SIP:
            written[0] += 1
            lags.append(emu.counters.sips - written[0])

    with serve_pty(emu, clock=10.0) as h:
        h.add_tap(tap)
        with raw_client(h.url) as (_, sips):
            assert wait_for(lambda: len(sips) >= 30)
    assert len(lags) >= 30
    assert max(lags) <= 7, lags
    assert emu.counters.cycles_delayed >= 30


def test_at_most_2kb_wait_unread_on_the_pty() -> None:
    emu = Emulator(dynamics="ideal")
    with serve_pty(emu, clock=10.0) as h, raw_client(h.url, read=False) as (fd, _):
        assert wait_for(lambda: emu.counters.tx_dropped_bytes > 0)
        buf = array.array("i", [0])
        fcntl.ioctl(fd, termios.FIONREAD, buf, True)
        # about 2 KB: FIONREAD does not yet count bytes the kernel is still moving from the
        # master to the slave, so one packet (89 bytes) more can slip in
        assert 2048 - 89 < buf[0] <= 2048 + 89
