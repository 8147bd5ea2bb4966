"""The emulator's real-time hot path does less work per SIP cycle, with the same physics.

- ``Emulator.advance`` hands a whole advance's chunks to the model in one call when no fault
  window is set; it must give the bytes and floats of the chunk-by-chunk loop (which still
  runs whenever a fault window exists).
- The serve loop defers a 10 Hz client's set-points (VEL, RVEL, PULSE...) to the next tick
  and applies each at its arrival time: the model must end exactly where applying them at
  once leaves it. Anything that needs a reply, or a partial packet, is not deferred.
"""

from __future__ import annotations

import os
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from p3dx.emulator import Emulator, FaultPlan
from p3dx.emulator.faults import Window
from p3dx.emulator.serve import _Link, _Runner, _setpoints_only
from p3dx.protocol import Command, encode_command

STATE = ("u_m_s", "w_rad_s", "x_m", "y_m", "theta_rad", "left_travel_m", "right_travel_m")


def cmd(c: int, arg: int | None = None) -> bytes:
    return encode_command(c, arg)


def opened(**kw: object) -> Emulator:
    em = Emulator(**kw)  # type: ignore[arg-type]
    em.feed(cmd(0) + cmd(1) + cmd(2))
    em.feed(cmd(Command.OPEN) + cmd(Command.ENABLE, 1))
    assert em.is_open
    return em


def state(em: Emulator) -> list[float]:
    return [getattr(em.model, a) for a in STATE] + [em.time_s]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), silent_from=st.integers(5, 60))
def test_one_call_per_advance_gives_the_bytes_of_the_chunk_loop(
    seed: int, silent_from: int
) -> None:
    """A fault window far in the future changes nothing a client can see, but it keeps the
    chunk-by-chunk loop: both emulators must send the same bytes and end in the same
    state, through random set-points, uneven advances (a real clock's), sonar firing on
    its own 40 ms cycle, and a silence long enough for the watchdog to trip."""
    far = FaultPlan(estop=(Window(1e6),))
    fused, chunked = opened(seed=seed), opened(seed=seed, faults=far)
    rng = random.Random(seed)
    for k in range(80):
        a = rng.uniform(0.0, 0.1)
        data = b""
        if not silent_from <= k < silent_from + 25:
            data = cmd(Command.VEL, rng.randint(-700, 700)) + cmd(
                Command.RVEL, rng.randint(-90, 90)
            )
        out = []
        for em in (fused, chunked):
            em.advance(a)
            sip = em.tick()
            em.feed(data)
            em.advance(0.1 - a)
            out.append(sip)
        assert out[0] == out[1]
        assert state(fused) == state(chunked)
    assert fused.counters.watchdog_trips == chunked.counters.watchdog_trips >= 1


def runner(em: Emulator) -> tuple[_Runner, int]:
    """A real-clock serve loop on a pty, driven by hand (no thread), with a settable clock."""
    master, slave = os.openpty()
    r = _Runner(
        em,
        kind="pty",
        lockstep=False,
        speed=1.0,
        lockstep_timeout_s=1.0,
        pace=False,
        check_baud=False,
        link=_Link(master, slave_fd=slave),
    )
    return r, slave


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    batches=st.lists(
        st.tuples(
            st.floats(0.0, 0.1),
            st.sampled_from(["velrvel", "pulse", "stop", "vel2", "config", "move"]),
        ),
        min_size=1,
        max_size=30,
    ),
)
def test_deferred_set_points_leave_the_model_where_applying_them_at_once_does(
    seed: int, batches: list[tuple[float, str]]
) -> None:
    """Each batch arrives at a random time inside a 100 ms cycle, then the cycle's tick
    syncs the model: the runner (which defers set-points) and a reference emulator fed
    at once at the same emulated times must agree bit for bit, SIPs included."""
    em, ref = opened(seed=seed), opened(seed=seed)
    r, slave = runner(em)
    rng = random.Random(seed)
    clock = [em.time_s]
    r.sim_time = lambda: clock[0]  # type: ignore[method-assign]
    try:
        for at, kind in batches:
            data = {
                "velrvel": cmd(Command.VEL, rng.randint(-700, 700))
                + cmd(Command.RVEL, rng.randint(-90, 90)),
                "pulse": cmd(Command.PULSE),
                "stop": cmd(Command.STOP),
                "vel2": cmd(Command.VEL2, rng.randint(0, 0x3FFF)),
                "config": cmd(Command.CONFIG),
                "move": cmd(Command.MOVE, rng.randint(-500, 500)),
            }[kind]
            t0 = clock[0]
            clock[0] = t0 + at
            r._feed(data, None)
            ref.advance(clock[0] - ref.time_s)
            replies = ref.feed(data)
            # CONFIG needs a reply and MOVE is not a set-point: applied at once
            assert bool(r._deferred) == (kind not in ("config", "move"))
            clock[0] = t0 + 0.1
            r._sync()
            ref.advance(clock[0] - ref.time_s)
            assert em.tick() == ref.tick()
            assert state(em) == state(ref)
            assert b"".join(p.data for p in r.queue) == replies
            r.queue.clear()
    finally:
        r.close()
        os.close(slave)
        os.close(r.link.fd)  # type: ignore[union-attr]


def test_only_whole_set_point_packets_are_deferred() -> None:
    vel, rvel = cmd(Command.VEL, 100), cmd(Command.RVEL, -5)
    assert _setpoints_only(vel + rvel)
    assert _setpoints_only(cmd(Command.PULSE) + cmd(Command.STOP) + cmd(Command.VEL2, 0x0102))
    assert not _setpoints_only(vel + cmd(Command.CONFIG))  # CONFIG has a reply
    assert not _setpoints_only(cmd(Command.CLOSE))  # ends the session
    assert not _setpoints_only(vel[:-1])  # a partial packet
    assert not _setpoints_only(vel + rvel[:4])  # a whole packet and the start of one
    assert not _setpoints_only(b"\x00" + vel)  # not at a packet start
    assert not _setpoints_only(cmd(Command.MOVE, 300))  # plans from the pose now


def test_a_partial_packet_in_the_emulator_stops_deferral() -> None:
    """Bytes that complete a packet begun in an earlier read are fed at once, in order."""
    em = opened()
    r, slave = runner(em)
    try:
        vel = cmd(Command.VEL, 250)
        r._feed(vel[:4], None)
        assert em.rx_pending == 4 and not r._deferred
        r._feed(vel[4:] + cmd(Command.RVEL, 10), None)
        assert not r._deferred and em.rx_pending == 0
        assert em.model._v_cmd == 0.25
    finally:
        r.close()
        os.close(slave)
        os.close(r.link.fd)  # type: ignore[union-attr]


def test_set_points_read_before_the_loop_stops_are_applied() -> None:
    """A real-clock loop stopped between a client's VEL and the next tick still applies
    (and counts, in what `p3dx emulate` prints at exit) that VEL, at its arrival time."""
    em = opened()
    r, slave = runner(em)
    try:
        r.sim_time = lambda: em.time_s + 0.03  # type: ignore[method-assign]
        before = em.counters.commands
        r._feed(cmd(Command.VEL, 300), None)
        assert r._deferred
        r.stop.set()
        r._loop_real()  # returns at once: the loop is stopping
        assert em.counters.commands == before + 1
        assert em.model._v_cmd == 0.3
    finally:
        r.close()
        os.close(slave)
        os.close(r.link.fd)  # type: ignore[union-attr]


CONTROLS = {
    "cut after a stop": (
        lambda em: None,
        lambda em: em.disconnect(),
    ),
    "e-stop held while a VEL came, released before the tick": (
        lambda em: em.press_estop(),
        lambda em: em.release_estop(),
    ),
    "stall after a VEL": (
        lambda em: None,
        lambda em: em.stall(True, False),
    ),
}


@pytest.mark.parametrize("name", sorted(CONTROLS))
def test_a_control_set_after_deferred_set_points_applies_after_them(name: str) -> None:
    """A runtime control (another thread's disconnect(), press_estop()...) set between a
    set-point's arrival and the next tick applies after that set-point, as it would if
    the set-point had been applied at once: the deferral must not move it earlier."""
    before, after = CONTROLS[name]
    em, ref = opened(), opened()
    for e in (em, ref):
        e.feed(cmd(Command.VEL, 400))
        e.advance(2.0)
    r, slave = runner(em)
    clock = [em.time_s]
    r.sim_time = lambda: clock[0]  # type: ignore[method-assign]
    try:
        data = cmd(Command.VEL, 0) if name.startswith("cut") else cmd(Command.VEL, -200)
        before(em)
        before(ref)
        clock[0] += 0.03
        r._feed(data, None)
        ref.advance(clock[0] - ref.time_s)
        ref.feed(data)
        after(em)
        after(ref)
        clock[0] += 0.07
        r._sync()
        ref.advance(clock[0] - ref.time_s)
        assert state(em) == state(ref)
        assert em.model._v_cmd == ref.model._v_cmd
        assert em.counters == ref.counters
        assert em.motors_enabled == ref.motors_enabled
    finally:
        r.close()
        os.close(slave)
        os.close(r.link.fd)  # type: ignore[union-attr]
