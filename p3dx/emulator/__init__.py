"""The software Pioneer: an ARCOS robot emulator that ARIA, p2os, soar and p3dx accept.

Layer: ``p3dx.emulator``; imports only ``p3dx.protocol``, ``p3dx.params`` and
``p3dx.errors`` (DESIGN §1), so it is a real protocol peer, not a mock of the client.

    from p3dx.emulator import Emulator, serve_pty
    with serve_pty(Emulator(dynamics="ideal"), clock="lockstep") as emu:
        robot = p3dx.connect(emu.url, clock=emu.sim_time, lockstep=True)  # /dev/pts/N

- :class:`Emulator` (``server.py``): the sans-I/O robot side and its physics model.
- :class:`RobotModel`, :class:`Dynamics`, :data:`PRESETS` (``model.py``): the physics.
- :class:`FaultPlan` (``faults.py``): scripted faults, ``FaultPlan.parse("drop=0.1,…")``.
- :class:`World`, :func:`load_map` (``world.py``): walls and boxes for the sonar
  (docs/emulator-map.md); :func:`parse_room`, :func:`parse_pose` for CLI options.
- :func:`plan_trapezoid` (``profile.py``): the ARCOS MOVE/HEAD velocity profile.
- :class:`OdometryErrors`, :func:`load_odometry`, :data:`ODOMETRY_PRESETS`
  (``odometry.py``): optional imperfect odometry (``Emulator(odometry="realistic")``).
- :func:`serve_pty`, :func:`serve_tcp`, :class:`EmulatorHandle` (``serve.py``): I/O + clocks.
- ``tomlfile.py``: the preset files behind ``dynamics=`` and ``odometry=`` (errors name
  ``FILE:LINE``).
"""

from __future__ import annotations

from p3dx.emulator.faults import FaultPlan, Window
from p3dx.emulator.model import PRESETS, Dynamics, Limits, RobotModel, load_dynamics
from p3dx.emulator.odometry import ODOMETRY_PRESETS, OdometryErrors, load_odometry
from p3dx.emulator.profile import plan_trapezoid
from p3dx.emulator.serve import ClockSpec, EmulatorHandle, serve_pty, serve_tcp
from p3dx.emulator.server import Counters, Emulator
from p3dx.emulator.world import World, load_map, parse_map, parse_pose, parse_room

__all__ = [
    "ODOMETRY_PRESETS",
    "PRESETS",
    "ClockSpec",
    "Counters",
    "Dynamics",
    "Emulator",
    "EmulatorHandle",
    "FaultPlan",
    "Limits",
    "OdometryErrors",
    "RobotModel",
    "Window",
    "World",
    "load_dynamics",
    "load_map",
    "load_odometry",
    "parse_map",
    "parse_pose",
    "parse_room",
    "plan_trapezoid",
    "serve_pty",
    "serve_tcp",
]
