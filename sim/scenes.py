"""The four scenes as plain data: walls, furniture, floors, ceilings and teach routes.

Named after the paper's Habitat scenes (section 5.2.2) and comparable in size and
structure. Coordinates are metres in the world frame (x, y on the floor, z up).
A scene is built from a seed: seed 0 is the canonical layout; other seeds move
and turn the furniture a little (a few centimetres) and draw other textures.
Floor plans and routes never change.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from topnav.sim.textures import rng_for

WALL_THICKNESS_M = 0.12
# A non-canonical seed moves furniture by up to this much and turns it by up to JITTER_YAW:
# routes keep >= 0.45 m from furniture, so the agent disc (0.2 m) still passes freely.
JITTER_M = 0.04
JITTER_YAW = math.radians(2.0)


@dataclass(frozen=True)
class Part:
    """One rendered surface or solid of a scene.

    role "wall": a vertical slab from ``a`` to ``b`` (centre line), both sides textured;
    role "box": furniture (``center``, ``size`` = (sx, sy, sz) in the part's frame, ``yaw``,
    bottom at ``z0``); role "floor" / "ceiling": a horizontal rectangle at height ``z0``.
    ``solid`` parts block the agent. ``theme`` makes surfaces share a wallpaper pattern;
    ``tile_m`` covers a floor with square pieces of that size, each with its own texture
    (full texture density on a large floor, no repetition).
    """

    name: str
    role: str
    kind: str
    center: tuple[float, float]
    size: tuple[float, float, float]
    yaw: float = 0.0
    z0: float = 0.0
    solid: bool = True
    theme: str | None = None
    tile_m: float | None = None

    def footprint(self) -> tuple[float, float, float, float, float]:
        """(cx, cy, half_x, half_y, yaw) of the oriented rectangle the part covers."""
        return (self.center[0], self.center[1], self.size[0] / 2, self.size[1] / 2, self.yaw)


def footprint_array(parts: list[Part]) -> np.ndarray:
    """(N, 5) rows of cx, cy, half_x, half_y, yaw."""
    rows = [part.footprint() for part in parts]
    return np.asarray(rows, float).reshape(-1, 5)


def disc_clearance(x: float | np.ndarray, y: float | np.ndarray,
                   footprints: np.ndarray) -> np.ndarray:
    """Distance from each point to the nearest footprint (0 inside one); shape of x."""
    px = np.atleast_1d(np.asarray(x, float))[:, None]
    py = np.atleast_1d(np.asarray(y, float))[:, None]
    if len(footprints) == 0:
        return np.full(px.shape[0], np.inf)
    cx, cy, hx, hy, yaw = footprints.T
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = px - cx, py - cy
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    ex = np.maximum(np.abs(lx) - hx, 0.0)
    ey = np.maximum(np.abs(ly) - hy, 0.0)
    return np.hypot(ex, ey).min(axis=1)


@dataclass(frozen=True)
class Occupancy:
    """A floor plan grid: ``free`` cells (rows along y, columns along x) of ``cell_m`` with
    cell (0, 0) centred at ``origin``; ``clearance_m``: each cell's distance to the nearest
    cell that is not free (0 in those)."""

    origin: tuple[float, float]
    cell_m: float
    free: np.ndarray
    clearance_m: np.ndarray

    def _cells(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        col = np.rint((x - self.origin[0]) / self.cell_m).astype(int)
        row = np.rint((y - self.origin[1]) / self.cell_m).astype(int)
        rows, cols = self.free.shape
        inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
        return np.clip(row, 0, rows - 1), np.clip(col, 0, cols - 1), inside

    def clearance(self, x: float | np.ndarray, y: float | np.ndarray) -> np.ndarray:
        """Clearance at each point (metres; 0 outside the grid); shape of ``x``, 1-D."""
        px = np.atleast_1d(np.asarray(x, float))
        py = np.atleast_1d(np.asarray(y, float))
        row, col, inside = self._cells(px, py)
        return np.where(inside, self.clearance_m[row, col], 0.0)

    def wall_yaw(self, x: float, y: float) -> float:
        """The direction along the nearest boundary of the free space at (x, y): across the
        clearance's gradient (0 where the clearance is flat)."""
        row, col, _ = self._cells(np.array([x]), np.array([y]))
        r, c = int(row[0]), int(col[0])
        cl = self.clearance_m
        gy = float(cl[min(r + 1, cl.shape[0] - 1), c] - cl[max(r - 1, 0), c])
        gx = float(cl[r, min(c + 1, cl.shape[1] - 1)] - cl[r, max(c - 1, 0)])
        if gx == 0.0 and gy == 0.0:
            return 0.0
        return math.atan2(gy, gx) + math.pi / 2


@dataclass(frozen=True)
class Route:
    """A teach route: start pose (x, y, yaw) and the waypoints the expert drives through."""

    name: str
    start: tuple[float, float, float]
    waypoints: tuple[tuple[float, float], ...]
    length_m: float

    def to_json(self) -> dict:
        return {"start": list(self.start), "waypoints": [list(w) for w in self.waypoints],
                "length_m": self.length_m}


@dataclass(frozen=True)
class SceneSpec:
    """Everything that makes a scene; ``bounds`` = (xmin, ymin, xmax, ymax) of the floor plan.

    A scanned room (topnav.sim.scan) has no parts: ``mesh`` is its aligned, textured OBJ and
    ``occupancy`` its floor plan grid, the collision world."""

    name: str
    seed: int
    parts: tuple[Part, ...]
    routes: dict[str, Route] = field(default_factory=dict)
    wall_height: float = 2.6
    bounds: tuple[float, float, float, float] = (0.0, 0.0, 1.0, 1.0)
    mesh: Path | None = None
    occupancy: Occupancy | None = None


def make_route(name: str, points: list[tuple[float, float]], yaw: float | None = None) -> Route:
    """A route through ``points``; the start pose faces the first waypoint unless ``yaw`` given."""
    (x0, y0), rest = points[0], points[1:]
    if not rest:
        raise ValueError(f"route {name!r}: needs a start and at least one waypoint")
    if yaw is None:
        yaw = math.atan2(rest[0][1] - y0, rest[0][0] - x0)
    pts = np.asarray(points, float)
    length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    return Route(name, (float(x0), float(y0), float(yaw)),
                 tuple((float(x), float(y)) for x, y in rest), round(length, 3))


class _Builder:
    """Collects the parts of one scene."""

    def __init__(self, name: str, seed: int, wall_height: float) -> None:
        self.name, self.seed, self.h = name, seed, wall_height
        self.parts: list[Part] = []
        self.jitter = rng_for(seed, name, "layout") if seed != 0 else None

    def wall(self, name: str, a: tuple[float, float], b: tuple[float, float],
             doors: tuple[tuple[float, float], ...] = (), kind: str = "wallpaper",
             theme: str | None = None) -> None:
        """A straight wall from a to b with door gaps (distance of the centre from a, width)."""
        ax, ay = a
        length = math.hypot(b[0] - ax, b[1] - ay)
        ux, uy = (b[0] - ax) / length, (b[1] - ay) / length
        cuts, s = [], 0.0
        for centre, width in sorted(doors):
            cuts.append((s, centre - width / 2))
            s = centre + width / 2
        cuts.append((s, length))
        for k, (s0, s1) in enumerate(cuts):
            if s1 - s0 < 0.05:
                continue
            pa = (ax + ux * s0, ay + uy * s0)
            pb = (ax + ux * s1, ay + uy * s1)
            self.parts.append(Part(
                f"{name}{k}", "wall", kind, ((pa[0] + pb[0]) / 2, (pa[1] + pb[1]) / 2),
                (s1 - s0, WALL_THICKNESS_M, self.h), math.atan2(uy, ux), theme=theme))

    def room(self, name: str, x0: float, y0: float, x1: float, y1: float, floor: str,
             tile_m: float | None = None) -> None:
        """Floor and ceiling of a rectangular room (walls are added separately)."""
        c, size = ((x0 + x1) / 2, (y0 + y1) / 2), (x1 - x0, y1 - y0, 0.0)
        self.parts.append(Part(f"{name}-floor", "floor", floor, c, size, solid=False,
                               tile_m=tile_m))
        self.parts.append(Part(f"{name}-ceiling", "ceiling", "ceiling", c, size, z0=self.h,
                               solid=False))

    def box(self, name: str, kind: str, x0: float, y0: float, x1: float, y1: float,
            height: float, z0: float = 0.0, solid: bool = True, yaw: float = 0.0) -> None:
        """Furniture filling the axis-aligned rectangle [x0, x1] x [y0, y1] (before jitter)."""
        cx, cy, dyaw = (x0 + x1) / 2, (y0 + y1) / 2, 0.0
        if self.jitter is not None:
            cx += float(self.jitter.uniform(-JITTER_M, JITTER_M))
            cy += float(self.jitter.uniform(-JITTER_M, JITTER_M))
            dyaw = float(self.jitter.uniform(-JITTER_YAW, JITTER_YAW))
        self.parts.append(Part(name, "box", kind, (cx, cy), (x1 - x0, y1 - y0, height),
                               yaw + dyaw, z0, solid))

    def spec(self, routes: list[Route], bounds: tuple[float, float, float, float]) -> SceneSpec:
        return SceneSpec(self.name, self.seed, tuple(self.parts), {r.name: r for r in routes},
                         self.h, bounds)


def room(seed: int) -> SceneSpec:
    """The Van Gogh bedroom: a confined 5 x 4 m room with a bed, chairs, a table, pictures."""
    b = _Builder("room", seed, 2.7)
    W, H = 5.0, 4.0
    b.room("bedroom", 0, 0, W, H, "wood")
    b.wall("south", (0, 0), (W, 0))
    b.wall("east", (W, 0), (W, H))
    b.wall("north", (W, H), (0, H))
    b.wall("west", (0, H), (0, 0))
    t = WALL_THICKNESS_M / 2
    b.box("bed", "fabric", 3.55, 1.9, W - t, H - t, 0.55)
    b.box("headboard", "cabinet", 3.55, H - t - 0.08, W - t, H - t, 1.1)
    b.box("table", "cabinet", t + 0.1, 2.95, 0.95, H - t - 0.15, 0.75)
    b.box("chair-1", "cabinet", 1.2, 3.3, 1.65, H - t - 0.1, 0.9)
    b.box("chair-2", "fabric", t + 0.05, 2.15, 0.55, 2.6, 0.9)
    b.box("dresser", "cabinet", 1.7, t, 2.6, 0.5, 0.85)
    b.box("washstand", "cabinet", W - t - 0.45, t, W - t, 0.45, 0.8)
    b.box("rug", "rug", 1.3, 1.2, 3.3, 2.7, 0.01, solid=False)
    centre = (2.5, 2.0)
    routes = [
        make_route("left", [(0.7, 1.0), (1.05, 1.8), (1.8, 2.5), centre]),
        make_route("right-south", [(4.35, 0.95), (3.4, 0.9), centre], yaw=math.pi),
        make_route("right-bed", [(4.45, 1.35), (3.3, 1.4), centre], yaw=math.pi),
        make_route("right-top", [(3.0, 3.3), (2.9, 2.6), centre], yaw=-math.pi / 2),
        make_route("right-corner", [(3.95, 0.75), (3.2, 1.5), centre], yaw=2.4),
    ]
    return b.spec(routes, (0, 0, W, H))


def apartment(seed: int) -> SceneSpec:
    """A living room with furniture and plants, an empty hallway with open doors at both
    ends, and a dining room around a large table."""
    b = _Builder("apartment", seed, 2.7)
    t = WALL_THICKNESS_M / 2
    b.room("living", 0, 0, 8, 7, "wood")
    b.room("hallway", 8, 2.5, 13, 4.5, "tiles")
    b.room("dining", 13, 0, 20, 7, "wood")
    b.wall("living-south", (0, 0), (8, 0))
    b.wall("living-west", (0, 7), (0, 0))
    b.wall("living-north", (8, 7), (0, 7))
    b.wall("living-east", (8, 0), (8, 7), doors=((3.5, 1.2),))
    b.wall("hall-south", (8, 2.5), (13, 2.5))
    b.wall("hall-north", (13, 4.5), (8, 4.5))
    b.wall("dining-west", (13, 7), (13, 0), doors=((3.5, 1.2),))
    b.wall("dining-south", (13, 0), (20, 0))
    b.wall("dining-east", (20, 0), (20, 7))
    b.wall("dining-north", (20, 7), (13, 7))
    # living room
    b.box("sofa", "fabric", 1.0, 5.9, 3.4, 7 - t, 0.8)
    b.box("coffee-table", "cabinet", 1.6, 4.5, 2.9, 5.2, 0.45)
    b.box("armchair", "fabric", 4.2, 5.9, 5.0, 6.7, 0.85)
    b.box("side-table", "cabinet", 5.3, 6.3, 5.8, 7 - t, 0.6)
    b.box("tv-stand", "cabinet", t, 2.2, 0.5, 3.8, 0.55)
    b.box("tv", "obstacle", t + 0.03, 2.5, 0.2, 3.5, 0.7, z0=0.55)
    b.box("bookshelf", "cabinet", 3.6, t, 5.6, 0.45, 2.0)
    b.box("plant-1", "foliage", 7.2, 6.3, 8 - t, 7 - t, 1.5)
    b.box("plant-2", "foliage", t + 0.1, t + 0.1, 0.7, 0.7, 1.2)
    b.box("plant-3", "foliage", 7.3, 0.2, 8 - t, 0.75, 1.3)
    b.box("living-rug", "rug", 1.2, 3.9, 4.2, 5.6, 0.01, solid=False)
    # dining room
    b.box("dining-rug", "rug", 14.4, 2.0, 18.6, 5.0, 0.01, solid=False)
    b.box("dining-table", "cabinet", 15.0, 2.8, 18.0, 4.2, 0.76)
    for k, (x, y) in enumerate(((15.5, 2.4), (16.5, 2.4), (17.5, 2.4), (15.5, 4.6),
                                (16.5, 4.6), (17.5, 4.6), (14.55, 3.5), (18.3, 3.5))):
        b.box(f"dining-chair-{k}", "fabric", x - 0.225, y - 0.225, x + 0.225, y + 0.225, 0.95)
    b.box("sideboard", "cabinet", 14.0, 6.5, 16.0, 7 - t, 0.9)
    b.box("cabinet", "cabinet", 19.55, 0.8, 20 - t, 2.6, 1.8)
    b.box("plant-4", "foliage", 19.3, 6.3, 20 - t, 7 - t, 1.4)
    routes = [
        make_route("right", [(6.8, 0.9), (6.9, 5.1), (4.5, 3.2), (1.2, 3.2), (1.2, 1.4),
                             (3.2, 1.1), (4.6, 2.4), (6.0, 1.5), (7.0, 3.5), (8.5, 3.5),
                             (12.5, 3.5), (13.7, 3.5), (14.0, 1.4), (19.0, 1.4), (19.0, 5.5),
                             (14.2, 5.6)]),
        make_route("left", [(1.05, 4.9), (1.1, 1.6), (3.0, 2.2), (5.8, 2.0), (7.0, 3.5),
                            (12.5, 3.5), (13.7, 3.5), (14.0, 5.7), (19.0, 5.7), (19.0, 1.4),
                            (16.0, 1.3)]),
    ]
    return b.spec(routes, (0, 0, 20, 7))


def _ellipse(cx: float, cy: float, a: float, b: float, start_deg: float, step_deg: float,
             count: int) -> list[tuple[float, float]]:
    angles = np.radians(start_deg + step_deg * np.arange(count + 1))
    return [(round(cx + a * math.cos(t), 3), round(cy + b * math.sin(t), 3)) for t in angles]


def castle(seed: int) -> SceneSpec:
    """A 24 x 16 m hall with a central table and a repetitive floor, similar opposing walls,
    a corridor along its north side and a gallery along its east side."""
    b = _Builder("castle", seed, 5.0)
    t = WALL_THICKNESS_M / 2
    b.room("hall", 0, 0, 24, 16, "castle_floor", tile_m=6.4)
    b.room("corridor", 0, 16, 24, 19.5, "castle_floor", tile_m=6.4)
    b.room("gallery", 24, 0, 28, 19.5, "wood")
    # Opposing walls share a theme: the same stonework and frieze, different portraits.
    b.wall("hall-south", (0, 0), (24, 0), kind="stone", theme="hall-long")
    b.wall("hall-north", (24, 16), (0, 16), doors=((4.0, 2.0), (20.0, 2.0)), kind="stone",
           theme="hall-long")
    b.wall("hall-west", (0, 16), (0, 0), kind="stone", theme="hall-short")
    b.wall("hall-east", (24, 0), (24, 16), doors=((4.0, 2.0), (12.0, 2.0)), kind="stone",
           theme="hall-short")
    b.wall("corridor-north", (28, 19.5), (0, 19.5), kind="stone", theme="corridor")
    b.wall("corridor-west", (0, 19.5), (0, 16), kind="stone", theme="corridor")
    b.wall("gallery-east", (28, 0), (28, 19.5), kind="stone", theme="corridor")
    b.wall("gallery-south", (24, 0), (28, 0), kind="stone", theme="corridor")
    b.box("table", "cabinet", 8.5, 7.2, 15.5, 8.8, 0.8)
    for k, x in enumerate((9.5, 11.0, 12.5, 14.0)):
        b.box(f"chair-s{k}", "fabric", x - 0.25, 6.5, x + 0.25, 7.0, 1.1)
        b.box(f"chair-n{k}", "fabric", x - 0.25, 9.0, x + 0.25, 9.5, 1.1)
    for k, (x0, y0, x1, y1) in enumerate(((5, t, 7, 0.6), (17, t, 19, 0.6),
                                          (9, 15.4, 11, 16 - t), (13, 15.4, 15, 16 - t))):
        b.box(f"cabinet-{k}", "cabinet", x0, y0, x1, y1, 2.2)
    for k, (x, y) in enumerate(((1.0, 1.0), (23.0, 1.0), (1.0, 15.0), (23.0, 15.0))):
        b.box(f"armour-{k}", "obstacle", x - 0.3, y - 0.3, x + 0.3, y + 0.3, 2.0)
    b.box("fireplace", "stone", t, 6.5, 0.8, 9.5, 1.6)
    for k, (y0, y1) in enumerate(((2, 4), (8, 10), (14.5, 16.5))):
        b.box(f"display-{k}", "cabinet", 27.3, y0, 28 - t, y1, 1.2)
    b.box("bench-0", "cabinet", 6, 18.9, 9, 19.5 - t, 0.5)
    b.box("bench-1", "cabinet", 15, 18.9, 18, 19.5 - t, 0.5)
    b.box("hall-rug", "rug", 7.5, 6.0, 16.5, 10.0, 0.01, solid=False)
    loop = _ellipse(12.0, 8.0, 10.0, 5.8, -90.0, -15.0, 24)
    routes = [
        make_route("loop", loop),
        make_route("door-to-door", [(1.8, 12.5), (6.0, 12.5), (12.0, 12.2), (18.0, 12.5),
                                    (22.5, 12.0), (26.0, 12.0), (26.0, 4.0), (21.0, 4.0),
                                    (12.0, 4.5), (3.0, 4.0), (2.2, 6.0)]),
        make_route("north-corridor", [(12.0, 11.5), (12.0, 13.0), (20.0, 13.5), (20.0, 17.75),
                                      (4.0, 17.75), (4.0, 13.0), (8.0, 11.0), (10.0, 11.5)]),
        make_route("gallery", [(2.0, 17.75), (22.0, 17.75), (26.0, 17.75), (26.0, 2.0)]),
    ]
    return b.spec(routes, (0, 0, 28, 19.5))


def house(seed: int) -> SceneSpec:
    """Ten rooms on both sides of a main corridor: family room, kitchen, dining, entry to the
    south; bedroom, two bathrooms, toilet, TV room, living room to the north."""
    b = _Builder("house", seed, 2.6)
    t = WALL_THICKNESS_M / 2
    south = (("family", 0, 6, "wood", 3.0), ("kitchen", 6, 11, "tiles", 8.5),
             ("dining", 11, 16, "wood", 13.5), ("entry", 16, 22, "tiles", 19.0))
    north = (("bedroom", 0, 5, "rug", 2.5), ("bath-1", 5, 7.5, "tiles", 6.25),
             ("toilet", 7.5, 9.5, "tiles", 8.5), ("bath-2", 9.5, 12, "tiles", 10.75),
             ("tv", 12, 16.5, "wood", 14.25), ("living", 16.5, 22, "wood", 19.25))
    for name, x0, x1, floor, _ in south:
        b.room(name, x0, 0, x1, 5, floor)
    for name, x0, x1, floor, _ in north:
        b.room(name, x0, 6.8, x1, 12, floor)
    b.room("corridor", 0, 5, 22, 6.8, "wood")
    b.wall("outer-south", (0, 0), (22, 0))
    b.wall("outer-east", (22, 0), (22, 12))
    b.wall("outer-north", (22, 12), (0, 12))
    b.wall("outer-west", (0, 12), (0, 0))
    b.wall("corridor-south", (22, 5), (0, 5), doors=tuple((22 - d, 1.2) for *_, d in south))
    b.wall("corridor-north", (0, 6.8), (22, 6.8),
           doors=tuple((d, 1.2 if n in ("bedroom", "living", "tv") else 1.0)
                       for n, *_, d in north))
    for x in (6, 11, 16):
        b.wall(f"divider-s{x}", (x, 0), (x, 5))
    for x in (5, 7.5, 9.5, 12, 16.5):
        b.wall(f"divider-n{x}", (x, 12), (x, 6.8))
    boxes = [
        ("family-sofa", "fabric", 0.5, t, 3.0, 1.0, 0.8),
        ("family-armchair", "fabric", 4.6, 0.4, 5.5, 1.3, 0.85),
        ("family-table", "cabinet", 4.5, 3.4, 5.8, 4.6, 0.7),
        ("family-shelf", "cabinet", t, 2.0, 0.5, 4.0, 1.8),
        ("counter", "tiles", 6.1, t, 11 - t, 0.7, 0.9),
        ("island", "cabinet", 7.5, 2.0, 9.5, 3.0, 0.9),
        ("fridge", "obstacle", 10.2, 3.8, 11 - t, 4.6, 1.9),
        ("dining-table", "cabinet", 12.3, 1.6, 14.7, 2.8, 0.76),
        ("sideboard", "cabinet", 15.4, 0.5, 16 - t, 2.5, 0.9),
        ("shoe-cabinet", "cabinet", 16 + t, 0.5, 16.5, 2.0, 1.0),
        ("entry-bench", "cabinet", 20.0, t, 22 - t, 0.5, 0.45),
        ("entry-plant", "foliage", 21.3, 4.3, 22 - t, 5 - t, 1.3),
        ("bed", "fabric", t, 9.5, 2.0, 12 - t, 0.55),
        ("nightstand", "cabinet", 2.1, 11.4, 2.6, 12 - t, 0.6),
        ("wardrobe", "cabinet", 3.6, 11.3, 5 - t, 12 - t, 2.0),
        ("desk", "cabinet", 4.3, 7.5, 5 - t, 9.0, 0.75),
        ("tub", "tiles", 5 + t, 11.2, 7.5 - t, 12 - t, 0.6),
        ("sink-1", "tiles", 6.8, 8.0, 7.5 - t, 8.8, 0.85),
        ("toilet-bowl", "tiles", 8.2, 11.3, 8.8, 12 - t, 0.45),
        ("shower", "tiles", 10.8, 10.8, 12 - t, 12 - t, 2.0),
        ("sink-2", "tiles", 9.5 + t, 9.0, 10.2, 9.8, 0.85),
        ("tv-stand", "cabinet", 12 + t, 8.5, 12.5, 10.5, 0.5),
        ("tv-sofa", "fabric", 15.3, 8.0, 16.5 - t, 10.5, 0.8),
        ("tv-table", "cabinet", 13.6, 8.8, 14.6, 10.0, 0.45),
        ("living-sofa", "fabric", 18.0, 11.1, 20.5, 12 - t, 0.8),
        ("living-armchair", "fabric", 21.0, 8.0, 22 - t, 9.0, 0.85),
        ("living-table", "cabinet", 18.5, 9.5, 20.0, 10.3, 0.45),
        ("living-plant", "foliage", 16.5 + t, 11.4, 17.1, 12 - t, 1.4),
        ("bookshelf", "cabinet", 21.5, 9.8, 22 - t, 11.0, 1.9),
    ]
    for name, kind, x0, y0, x1, y1, h in boxes:
        b.box(name, kind, x0, y0, x1, y1, h)
    b.box("tv-screen", "obstacle", 12 + t + 0.03, 8.9, 12.2, 10.1, 0.6, z0=0.5)
    for k, (x, y) in enumerate(((12.8, 1.2), (14.2, 1.2), (12.8, 3.2), (14.2, 3.2))):
        b.box(f"dining-chair-{k}", "fabric", x - 0.225, y - 0.225, x + 0.225, y + 0.225, 0.95)
    b.box("living-rug", "rug", 17.8, 8.8, 20.8, 10.9, 0.01, solid=False)
    b.box("family-rug", "rug", 1.0, 1.6, 4.0, 3.8, 0.01, solid=False)
    y = 5.9  # corridor centre line
    routes = [
        make_route("family-dining", [(3.0, 2.5), (3.0, y), (2.5, y), (2.5, 8.6), (2.5, y),
                                     (19.25, y), (19.25, 8.3), (19.25, y), (13.5, y),
                                     (13.5, 4.0)]),
        make_route("bedroom-entry", [(1.5, 8.0), (2.5, 7.4), (2.5, y), (19.25, y),
                                     (19.25, 8.0), (19.25, y), (13.5, y), (13.5, 4.0),
                                     (13.5, y), (19.0, y), (19.0, 2.5), (19.5, 1.5)]),
    ]
    return b.spec(routes, (0, 0, 22, 12))


BUILDERS = {"apartment": apartment, "room": room, "castle": castle, "house": house}
SCENES: tuple[str, ...] = ("apartment", "room", "castle", "house")
