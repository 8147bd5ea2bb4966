"""The emulated robot's surroundings for its sonar: walls and boxes in metres.

Layer: ``p3dx.emulator`` (pure geometry, no I/O but :func:`load_map`'s one file read).

A :class:`World` is a set of wall segments in the world frame (the frame of the emulator's
true pose, metres). Sonar discs see along their axis: :meth:`World.ray_m` gives the
distance to the first wall a ray meets, or ``None`` when none is within the range asked.
That is a one-ray sonar, as MobileSim models it; a real transducer's ~30° cone and its
specular misses are not modelled.

Map file format (``*.map``, UTF-8 text, also in docs/emulator-map.md)::

    # p3dx emulator map: metres; '#' starts a comment; blank lines are ignored
    room 6 4                  # a W x H room centred on the origin: its 4 walls
    wall -1 0.5  1 0.5        # one wall segment from (x0, y0) to (x1, y1)
    box  1.5 -1  2.0 -0.4     # a solid box given by two opposite corners (x0 y0 x1 y1)

One item per line, keyword first, numbers separated by spaces (or commas). Any number of
items; ``room`` may appear more than once (e.g. nested rooms). A robot outside a room sees
its outer walls. Errors name the file and line and raise
:class:`~p3dx.errors.ConfigError`.

An ARIA / MobileSim map (first line ``2D-Map``, ``2D-Map-Ex``, ...) is read too: the lines of
its ``LINES`` section (x0 y0 x1 y1 in mm) are the walls; its scan points and cairns are
not used (the start pose is the emulator's, ``--pose``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

from p3dx.errors import ConfigError

Segment = tuple[float, float, float, float]
"""A wall from (x0, y0) to (x1, y1), metres, world frame."""


@dataclass(frozen=True, slots=True)
class World:
    """Wall segments for the sonar; ``name`` says where they came from (for logs)."""

    walls: tuple[Segment, ...] = ()
    name: str = "empty"

    def __post_init__(self) -> None:
        for w in self.walls:
            if len(w) != 4 or not all(math.isfinite(v) for v in w):
                raise ConfigError(f"world {self.name}: a wall needs 4 finite numbers, got {w!r}")

    @classmethod
    def box_room(cls, width_m: float, height_m: float) -> World:
        """A ``width_m`` x ``height_m`` room centred on the origin (walls only)."""
        return cls(_room(width_m, height_m), name=f"room {width_m:g} x {height_m:g} m")

    def ray_m(self, x_m: float, y_m: float, angle_rad: float, max_m: float) -> float | None:
        """Distance (m) along the ray from (x, y) at ``angle_rad`` to the first wall, or
        ``None`` if no wall is met within ``max_m`` (no echo)."""
        dx, dy = math.cos(angle_rad), math.sin(angle_rad)
        best = math.inf
        for x0, y0, x1, y1 in self.walls:
            ex, ey = x1 - x0, y1 - y0
            den = dx * ey - dy * ex
            if abs(den) < 1e-15:
                continue  # parallel (a grazing ray along a wall sees no echo)
            qx, qy = x0 - x_m, y0 - y_m
            t = (qx * ey - qy * ex) / den  # along the ray
            s = (qx * dy - qy * dx) / den  # along the wall, 0..1
            if t >= 0.0 and -1e-12 <= s <= 1.0 + 1e-12 and t < best:
                best = t
        return best if best <= max_m else None


def _room(width_m: float, height_m: float) -> tuple[Segment, ...]:
    if not (math.isfinite(width_m) and math.isfinite(height_m) and width_m > 0 and height_m > 0):
        raise ConfigError(f"room must be width x height > 0 m, got {width_m!r} x {height_m!r}")
    hw, hh = width_m / 2.0, height_m / 2.0
    return _rect(-hw, -hh, hw, hh)


def _rect(x0: float, y0: float, x1: float, y1: float) -> tuple[Segment, ...]:
    return ((x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0))


def _parse_aria_map(lines: list[str], name: str) -> World:
    """An ARIA / MobileSim map (``2D-Map`` header): its ``LINES`` section, x0 y0 x1 y1 in
    mm, becomes the walls; the rest (header, cairns, the scan points under ``DATA``) is
    not needed for a one-ray sonar and is skipped. The start pose stays ``--pose``'s."""
    walls: list[Segment] = []
    section = ""
    for lineno, raw in enumerate(lines, 1):
        line = raw.strip()
        if line in ("LINES", "DATA") or line.endswith("_DATA"):
            section = line
            continue
        if section != "LINES" or not line:
            continue
        try:
            nums = [float(v) / 1000.0 for v in line.split()]
        except ValueError:
            nums = []  # not numbers: the error below
        if len(nums) != 4 or not all(math.isfinite(v) for v in nums):
            raise ConfigError(f"map {name} line {lineno}: LINES takes x0 y0 x1 y1 in mm")
        if (nums[0], nums[1]) != (nums[2], nums[3]):  # a zero-length line echoes nothing
            walls.append((nums[0], nums[1], nums[2], nums[3]))
    if section == "" and not walls:
        raise ConfigError(f"map {name}: an ARIA map with no LINES section (no walls)")
    return World(tuple(walls), name=name)


def parse_map(text: str, name: str = "<map>") -> World:
    """A :class:`World` from map text (format in the module doc), or from an ARIA /
    MobileSim ``.map`` (first line ``2D-Map...``: its LINES, mm, are the walls).

    Raises:
        ConfigError: one line naming ``name`` and the line number.
    """
    lines = text.splitlines()
    first = next((ln.strip() for ln in lines if ln.strip()), "")
    if first.startswith("2D-Map"):
        return _parse_aria_map(lines, name)
    walls: list[Segment] = []
    for lineno, raw in enumerate(lines, 1):
        line = raw.split("#", 1)[0].replace(",", " ").split()
        if not line:
            continue
        key, args = line[0].lower(), line[1:]
        where = f"map {name} line {lineno}"
        want = {"room": 2, "wall": 4, "box": 4}.get(key)
        if want is None:
            raise ConfigError(f"{where}: unknown item {line[0]!r} (use room, wall or box)")
        if len(args) != want:
            raise ConfigError(f"{where}: {key} takes {want} numbers, got {len(args)}")
        try:
            nums = [float(a) for a in args]
        except ValueError:
            raise ConfigError(f"{where}: {key} takes numbers, got {' '.join(args)!r}") from None
        if not all(math.isfinite(v) for v in nums):
            raise ConfigError(f"{where}: numbers must be finite")
        if key == "room":
            if min(nums) <= 0:
                raise ConfigError(f"{where}: room width and height must be > 0 m")
            walls.extend(_room(nums[0], nums[1]))
        elif key == "wall":
            if nums[0] == nums[2] and nums[1] == nums[3]:
                raise ConfigError(f"{where}: wall has zero length")
            walls.append((nums[0], nums[1], nums[2], nums[3]))
        else:
            x0, x1 = sorted((nums[0], nums[2]))
            y0, y1 = sorted((nums[1], nums[3]))
            if x0 == x1 or y0 == y1:
                raise ConfigError(f"{where}: box has zero width or height")
            walls.extend(_rect(x0, y0, x1, y1))
    return World(tuple(walls), name=name)


def load_map(path: str | Path) -> World:
    """Read a map file (format in the module doc) into a :class:`World`.

    Raises:
        ConfigError: unreadable file or a bad line (one line, names the file).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read map file {path}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError:
        raise ConfigError(f"map file {path}: not UTF-8 text") from None
    return parse_map(text, name=str(path))


def parse_room(text: str) -> tuple[float, float]:
    """``"6x4"`` (or ``"6,4"``) -> (6.0, 4.0) m, for a ``--room`` option.

    Raises:
        ConfigError: not two numbers > 0.
    """
    parts = text.lower().replace("x", " ").replace(",", " ").split()
    try:
        w, h = (float(v) for v in parts)
    except ValueError:
        raise ConfigError(f"room must be WIDTHxHEIGHT in m (e.g. 6x4), got {text!r}") from None
    _room(w, h)
    return (w, h)


def parse_pose(text: str) -> tuple[float, float, float]:
    """``"x,y,theta_deg"`` (theta optional, default 0) -> (x m, y m, theta rad), for ``--pose``.

    Raises:
        ConfigError: not 2 or 3 finite numbers.
    """
    parts = text.replace(",", " ").split()
    try:
        vals = [float(v) for v in parts]
    except ValueError:
        vals = []
    if len(vals) not in (2, 3) or not all(math.isfinite(v) for v in vals):
        raise ConfigError(f"pose must be X,Y[,THETA_DEG] in m and degrees, got {text!r}")
    th = math.radians(vals[2]) if len(vals) == 3 else 0.0
    return (vals[0], vals[1], th)


def world_from(
    room: tuple[float, float] | None = None, world: World | str | Path | None = None
) -> World | None:
    """The emulator's world from its ``room`` and ``world`` arguments (at most one given)."""
    if room is not None and world is not None:
        raise ConfigError("give a room or a map, not both")
    if room is not None:
        if len(room) != 2:
            raise ConfigError(f"room must be (width m, height m) > 0, got {room!r}")
        return World.box_room(float(room[0]), float(room[1]))
    if world is None or isinstance(world, World):
        return world
    return load_map(world)


__all__ = [
    "Segment",
    "World",
    "load_map",
    "parse_map",
    "parse_pose",
    "parse_room",
    "world_from",
]
