"""Hashes of the emulator's bytes and floats over 18 scripted scenarios, for refactors.

Each scenario drives the sans-I/O :class:`Emulator` cycle by cycle as a lockstep client
would (random set-points, silences past the watchdog, position commands, sonar, odometry
errors, every fault kind, uneven advances as a real clock makes them) and prints one hash
of every byte it sent and of its final state. Issue 18 keeps lockstep byte streams
identical: run this before and after a change to the emulator's hot path and diff the
output; every line must match. (The hashes depend on the platform's libm, so they are
compared between two trees on one machine, not stored.)

    PYTHONPATH=. python bench/emulator_golden.py > before.txt   # on the old tree
    PYTHONPATH=. python bench/emulator_golden.py | diff before.txt -
"""

from __future__ import annotations

import hashlib
import random
from collections.abc import Callable

from p3dx.emulator.faults import FaultPlan
from p3dx.emulator.server import Emulator
from p3dx.protocol import Command, encode_command

Script = Callable[[int, random.Random], bytes | None]
"""Cycle ``k``'s bytes from the client (None: silent this cycle)."""


def c(k: int, a: int | bytes | None = None) -> bytes:
    return encode_command(k, a)


def run(
    name: str,
    cycles: int = 400,
    seed: int = 0,
    script: Script | None = None,
    split: bool = False,
    **kw: object,
) -> None:
    """One scenario: ``cycles`` SIP cycles, the client's bytes after each SIP (``split``:
    the cycle advanced in two uneven parts around the SIP and the reply)."""
    em = Emulator(seed=seed, **kw)  # type: ignore[arg-type]
    h = hashlib.sha256()
    h.update(em.feed(c(0) + c(1) + c(2)))
    h.update(em.feed(c(Command.OPEN)))
    h.update(em.feed(c(Command.ENABLE, 1)))
    rng = random.Random(seed)
    for k in range(cycles):
        cmds = script(k, rng) if script else b""
        if split:
            a = rng.uniform(0.0, em.cycle_s)
            em.advance(a)
            h.update(em.tick())
            if cmds is not None:
                h.update(em.feed(cmds))
            em.advance(em.cycle_s - a)
        else:
            em.advance(em.cycle_s)
            h.update(em.tick())
            if cmds is not None:
                h.update(em.feed(cmds))
    m = em.model
    h.update(
        repr(
            (
                m.x_m,
                m.y_m,
                m.theta_rad,
                m.u_m_s,
                m.w_rad_s,
                m.left_travel_m,
                m.right_travel_m,
                m.path_m,
                em.time_s,
            )
        ).encode()
    )
    print(f"{name:28s} {h.hexdigest()[:24]}")


def vel(k: int, rng: random.Random) -> bytes | None:
    return c(Command.VEL, 3 * k % 700 - 200) + c(Command.RVEL, k % 40 - 20)


def randvel(k: int, rng: random.Random) -> bytes:
    return c(Command.VEL, rng.randint(-800, 800)) + c(Command.RVEL, rng.randint(-120, 120))


def steady(k: int, rng: random.Random) -> bytes | None:
    return c(Command.VEL, 100) + c(Command.RVEL, 5)


def gaps(k: int, rng: random.Random) -> bytes | None:  # silence > watchdog now and then
    if 100 <= k % 150 < 130:
        return None
    return randvel(k, rng)


def pos(k: int, rng: random.Random) -> bytes | None:
    if k % 60 == 0:
        return c(Command.MOVE, rng.randint(-900, 900))
    if k % 60 == 30:
        return c(Command.HEAD, rng.randint(0, 359))
    if k % 60 == 45:
        return c(Command.DHEAD, rng.randint(-90, 90))
    return c(Command.PULSE)


def mixed(k: int, rng: random.Random) -> bytes | None:
    r = k % 80
    if r == 0:
        return c(Command.VEL2, bytes((rng.randint(0, 120), rng.randint(0, 120))))
    if r == 20:
        return c(Command.STOP)
    if r == 40:
        return c(Command.ROTATE, rng.randint(-50, 50))
    if r == 60:
        return c(Command.SETA, rng.randint(100, 900)) + c(Command.VEL, rng.randint(-500, 500))
    return randvel(k, rng) if r > 60 else c(Command.PULSE)


def sonar(k: int, rng: random.Random) -> bytes | None:
    b = c(Command.SONAR, 1) if k == 0 else b""
    return b + randvel(k, rng)


def main() -> None:
    run("vel laser", script=vel)
    run("randvel laser", script=randvel, seed=3)
    run("steady laser", script=steady)
    run("randvel nolaser", script=randvel, dynamics="no-laser", seed=4)
    run("randvel ideal", script=randvel, dynamics="ideal", seed=5)
    run("gaps watchdog", script=gaps, seed=6)
    run("position cmds", script=pos, seed=7)
    run("mixed", script=mixed, seed=8)
    run("sonar room", script=sonar, room=(6.0, 4.0), seed=9)
    run("odometry realistic", script=randvel, odometry="realistic", seed=10)
    run(
        "faults drop/corrupt",
        script=randvel,
        faults=FaultPlan(drop=0.1, corrupt=0.05, garbage=0.05, split=0.1, delay=0.1),
        seed=11,
    )
    run(
        "faults estop/stall",
        script=randvel,
        faults=FaultPlan.parse("estop=5-8,stall=left@12-15,stall=right@20-22,disconnect=30-31"),
        seed=12,
    )
    run("cycle 50ms", script=randvel, sip_cycle_ms=50, seed=13)
    run("watchdog 300", script=gaps, watchdog_ms=300, seed=14)
    run("split randvel", script=randvel, split=True, seed=15)
    run("split gaps", script=gaps, split=True, seed=16)
    run("split position", script=pos, split=True, seed=17)
    run(
        "split faults",
        script=randvel,
        split=True,
        faults=FaultPlan.parse("estop=5-8,stall=left@12-15,disconnect=30-31"),
        seed=18,
    )


if __name__ == "__main__":
    main()
