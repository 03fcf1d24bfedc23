"""Days in the simulator: what changes indoors between a teach run and a repeat.

A day is drawn from (scene, seed, day); day 0 is the teach day, today's world unchanged.
The changes are the kinds that the long-term indoor relocalization benchmarks record
between visits (RIO10, from 3RScan's rescans: lighting, objects moved, added and removed,
surfaces replaced), within the ranges listed in docs/days.md:

- **the light** follows a time of day (07:00 - 21:00): the sun's direction and strength,
  cloud, lamps on in the morning, the evening or a dull day (more ambient light, warmer),
  and a colour from a cool daylight to a warm lamp light; on sunny days the light casts
  shadows;
- **the camera's response** follows the light as an auto-exposure and auto-white-balance
  do, a part of the way (real ones settle short of the change and overshoot in clutter),
  with sensor noise that grows with the gain;
- **the furniture**: each day a few small pieces (chairs, plants, side tables) move up to
  0.3 m and turn up to 30 deg, a few boxes and bags are put down or taken away, and pieces
  moved earlier are sometimes put back: the changes accumulate over the days;
- **the walls**: now and then a poster is put up or replaced.

Nothing that changes may come within ``ROUTE_CLEARANCE_M`` of a teach route, so every
route stays drivable on every day. A scanned room (topnav.sim.scan) is one mesh: its days
change the light and the camera, not its furniture or walls.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass, replace

import numpy as np

from topnav.sim.scenes import WALL_THICKNESS_M, Part, SceneSpec, disc_clearance, footprint_array
from topnav.sim.textures import rng_for

# A piece of furniture that may move: a solid box no larger than this footprint and height
# (chairs, plants, side tables; not beds, counters, shelves or the walls' fittings).
MOVABLE_AREA_M2 = 1.0
MOVABLE_HEIGHT_M = 1.6
MOVE_M = 0.3
TURN_DEG = 30.0
# What a changed piece keeps from the teach routes: the agent's radius (0.2 m) and a margin.
ROUTE_CLEARANCE_M = 0.35
# Nor may it narrow a passage (a doorway, between two pieces) below this, unless the teach
# day's was already narrower: the agent (0.4 m across) passes with room to turn.
PASSAGE_M = 0.7
ROUTE_SAMPLE_M = 0.05
PLACE_TRIES = 20
# Per day: pieces moved, put back (of those moved before), objects put down / taken away.
MOVES_PER_DAY = (1, 3)
PUT_BACK = 0.25
ADD_PER_DAY = (0, 2)
TAKE_AWAY = 0.3
MAX_ADDED = 8
POSTER_CHANCE = 0.3
MAX_POSTERS = 4
# The light over a day: hours, and what the lamps add.
FIRST_HOUR, LAST_HOUR = 7.0, 21.0
CLOUDY = 0.4
# The camera: how much of the light's change its auto-exposure and white balance undo, the
# spread of their error (log), and the sensor noise (digital numbers at unit gain).
EXPOSURE_FOLLOWS = 0.7
EXPOSURE_SPREAD = 0.12
WHITE_BALANCE_FOLLOWS = 0.6
NOISE_DN = (1.0, 3.0)
# Day 0's light (sim/world.py's DEFAULT_LIGHT): what the auto-exposure is calibrated to.
TEACH_BRIGHTNESS = 0.6 + 0.35 * 0.5


@dataclass(frozen=True)
class Light:
    """A day's light: direction (towards the light), shading coefficients and colour."""

    direction: tuple[float, float, float]
    ambient: float
    diffuse: float
    specular: float
    colour: tuple[float, float, float]
    shadows: bool
    lamps: bool

    @property
    def brightness(self) -> float:
        """What a surface half turned to the light receives (the auto-exposure's measure)."""
        return (self.ambient + 0.5 * self.diffuse) * float(np.mean(self.colour))


@dataclass(frozen=True)
class CameraResponse:
    """Per-channel gain (exposure times white balance) and the sensor noise's sigma (DN)."""

    gain: tuple[float, float, float]
    noise_dn: float


@dataclass(frozen=True)
class Day:
    """One day of a scene: its number, hour, light, camera response, and its parts."""

    number: int
    hour: float
    light: Light | None  # None on day 0: the renderer's own light
    camera: CameraResponse | None  # None on day 0: the image as rendered
    moved: tuple[str, ...] = ()
    added: tuple[str, ...] = ()
    removed: tuple[str, ...] = ()
    posters: tuple[str, ...] = ()

    def describe(self) -> str:
        """One line for people."""
        if self.number == 0:
            return "day 0 (the teach day): today's world"
        light = self.light
        hours, minutes = divmod(round(self.hour * 60), 60)
        lamps = "lamps on" if light.lamps else "lamps off"
        return (f"day {self.number}, {hours:02d}:{minutes:02d}: light ambient "
                f"{light.ambient:.2f} diffuse {light.diffuse:.2f}, {lamps}"
                f"{', shadows' if light.shadows else ''}; camera gain "
                f"{', '.join(f'{g:.2f}' for g in self.camera.gain)}, noise "
                f"{self.camera.noise_dn:.1f}; {len(self.moved)} pieces moved, "
                f"{len(self.added)} objects added, {len(self.removed)} taken away, "
                f"{len(self.posters)} posters")


TEACH_DAY = Day(0, 12.0, None, None)  # today's world: the renderer's light, the image as rendered


def check_day(day: object) -> int:
    """``day`` as an int >= 0, else ValueError naming it."""
    if isinstance(day, bool) or not isinstance(day, (int, np.integer)) or day < 0:
        raise ValueError(f"day {day!r}: expected a whole number >= 0 (0: the teach day)")
    return int(day)


# ---------------------------------------------------------------- the light and the camera


def day_light(scene: str, seed: int, day: int) -> tuple[float, Light]:
    """(hour, light) of ``day`` (>= 1): the sun by the hour, cloud, lamps, colour."""
    rng = rng_for(seed, scene, "day-light", day)
    hour = float(rng.uniform(FIRST_HOUR, LAST_HOUR))
    # The sun rises at 06:00 and sets at 22:00 (a long day), highest at 14:00.
    phase = math.pi * (hour - 6.0) / 16.0
    elevation = math.radians(8.0 + 52.0 * math.sin(phase))
    azimuth = math.radians(90.0 - 180.0 * (hour - 6.0) / 16.0) + float(rng.normal(0.0, 0.2))
    direction = (math.cos(elevation) * math.cos(azimuth),
                 math.cos(elevation) * math.sin(azimuth), math.sin(elevation))
    cloudy = bool(rng.random() < CLOUDY)
    sun = math.sin(phase) * (0.35 if cloudy else 1.0)
    lamps = cloudy or hour < 9.0 or hour > 18.0
    ambient = float(rng.uniform(0.32, 0.45) + (0.25 if lamps else 0.0))
    diffuse = float(np.clip(0.1 + 0.45 * sun + rng.normal(0.0, 0.03), 0.05, 0.6))
    # Colour: a warm lamp (2700 K-ish) to a cool overcast or north-sky daylight.
    warmth = float(np.clip((0.6 if lamps else 0.0) + rng.normal(0.0, 0.25), -0.5, 1.0))
    colour = (1.0 + 0.12 * warmth, 1.0, 1.0 - 0.22 * warmth)
    return hour, Light(tuple(round(v, 4) for v in direction), round(ambient, 4),
                       round(diffuse, 4), 0.05, tuple(round(v, 4) for v in colour),
                       shadows=not cloudy and sun > 0.5, lamps=lamps)


def camera_response(scene: str, seed: int, day: int, light: Light) -> CameraResponse:
    """An auto-exposure and white balance that undo a part of the light's change."""
    rng = rng_for(seed, scene, "day-camera", day)
    exposure = (TEACH_BRIGHTNESS / light.brightness) ** EXPOSURE_FOLLOWS
    exposure *= math.exp(float(rng.normal(0.0, EXPOSURE_SPREAD)))
    balance = np.power(1.0 / np.asarray(light.colour), WHITE_BALANCE_FOLLOWS)
    balance /= balance.mean()
    gain = tuple(round(float(exposure * b), 4) for b in balance)
    noise = float(rng.uniform(*NOISE_DN)) * math.sqrt(max(1.0, exposure))
    return CameraResponse(gain, round(noise, 3))


def respond(rgb: np.ndarray, camera: CameraResponse, rng: np.random.Generator) -> np.ndarray:
    """The rendered image as the day's camera takes it: gain per channel, then noise."""
    out = rgb.astype(np.float32) * np.asarray(camera.gain, np.float32)
    out += rng.normal(0.0, camera.noise_dn, out.shape).astype(np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


# ---------------------------------------------------------------- the furniture and walls


def _route_points(spec: SceneSpec) -> np.ndarray:
    """Points every ROUTE_SAMPLE_M along every teach route."""
    points = []
    for route in spec.routes.values():
        pts = np.array([route.start[:2], *route.waypoints], float)
        for a, b in zip(pts[:-1], pts[1:], strict=True):
            n = max(1, int(math.ceil(np.linalg.norm(b - a) / ROUTE_SAMPLE_M)))
            points.append(a + (b - a) * np.linspace(0.0, 1.0, n + 1)[:, None])
    return np.concatenate(points) if points else np.zeros((0, 2))


def _corners(part: Part) -> np.ndarray:
    cx, cy, hx, hy, yaw = part.footprint()
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
    return local @ np.array([[c, s], [-s, c]]) + (cx, cy)


def _gap(a: Part, b: Part) -> float:
    """The distance between two footprints (0 where they touch or overlap)."""
    if _overlaps(a, b):
        return 0.0
    ca, cb = _corners(a), _corners(b)
    return float(min(disc_clearance(ca[:, 0], ca[:, 1], footprint_array([b])).min(),
                     disc_clearance(cb[:, 0], cb[:, 1], footprint_array([a])).min()))


def _overlaps(a: Part, b: Part) -> bool:
    """Whether two footprints intersect (separating axes of both rectangles)."""
    ca, cb = _corners(a), _corners(b)
    for corners in (ca, cb):
        for k in range(4):
            edge = corners[(k + 1) % 4] - corners[k]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = ca @ axis, cb @ axis
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


class _Furniture:
    """The scene's parts as a day changes them, and the test a change must pass."""

    def __init__(self, spec: SceneSpec) -> None:
        self.spec = spec
        self.home = {q.name: q for q in spec.parts}
        self.parts = dict(self.home)
        self.route = _route_points(spec)
        xmin, ymin, xmax, ymax = spec.bounds
        self.bounds = (xmin + WALL_THICKNESS_M, ymin + WALL_THICKNESS_M,
                       xmax - WALL_THICKNESS_M, ymax - WALL_THICKNESS_M)
        self.movable = sorted(q.name for q in spec.parts if q.role == "box" and q.solid
                              and q.size[0] * q.size[1] <= MOVABLE_AREA_M2
                              and q.size[2] <= MOVABLE_HEIGHT_M and q.z0 == 0.0)

    def fits(self, part: Part, anchor: str | None = None) -> bool:
        """Inside the plan, clear of the routes, and neither into nor within PASSAGE_M of a
        wall or another solid part (but ``anchor``, what it stands against, and where the
        teach day's piece already stood nearer)."""
        corners = _corners(part)
        xmin, ymin, xmax, ymax = self.bounds
        if corners[:, 0].min() < xmin or corners[:, 0].max() > xmax:
            return False
        if corners[:, 1].min() < ymin or corners[:, 1].max() > ymax:
            return False
        if len(self.route) and disc_clearance(self.route[:, 0], self.route[:, 1],
                                              footprint_array([part])).min() < ROUTE_CLEARANCE_M:
            return False
        home = self.home.get(part.name)
        for q in self.parts.values():
            if q.name == part.name or not q.solid or q.role not in ("wall", "box"):
                continue
            gap = _gap(q, part)
            if gap == 0.0 and q.name != anchor:
                return False
            if gap < PASSAGE_M and q.name != anchor and (
                    home is None or gap < _gap(self.home.get(q.name, q), home)):
                return False
        return True


def _moved(part: Part, rng: np.random.Generator) -> Part:
    r = MOVE_M * math.sqrt(float(rng.random()))
    a = float(rng.uniform(-math.pi, math.pi))
    return replace(part, center=(part.center[0] + r * math.cos(a),
                                 part.center[1] + r * math.sin(a)),
                   yaw=part.yaw + math.radians(float(rng.uniform(-TURN_DEG, TURN_DEG))))


def _new_object(name: str, furniture: _Furniture, rng: np.random.Generator) -> Part | None:
    """A box or bag put down beside a wall or a piece of furniture, clear of the routes."""
    anchors = [q for q in furniture.parts.values() if q.role in ("wall", "box") and q.solid]
    for _ in range(PLACE_TRIES):
        anchor = anchors[int(rng.integers(len(anchors)))]
        corners = _corners(anchor)
        k = int(rng.integers(4))
        a, b = corners[k], corners[(k + 1) % 4]
        side = b - a
        out = np.array([side[1], -side[0]]) / (np.linalg.norm(side) or 1.0)
        sx, sy = (float(v) for v in rng.uniform(0.3, 0.55, 2))
        sz = float(rng.uniform(0.25, 0.7))
        where = a + side * float(rng.uniform(0.2, 0.8)) + out * (sy / 2 + 0.03)
        kind = "cabinet" if rng.random() < 0.6 else "fabric"
        part = Part(name, "box", kind, (float(where[0]), float(where[1])), (sx, sy, sz),
                    math.atan2(side[1], side[0]) + float(rng.normal(0.0, 0.15)))
        if furniture.fits(part, anchor=anchor.name):
            return part
    return None


def _poster(name: str, furniture: _Furniture, rng: np.random.Generator) -> Part | None:
    """A poster on a wall, its centre 1.2 - 1.8 m up, clear of the routes' views of doors."""
    walls = [q for q in furniture.home.values() if q.role == "wall" and q.size[0] > 1.2]
    if not walls:
        return None
    wall = walls[int(rng.integers(len(walls)))]
    w, h = (float(v) for v in rng.uniform(0.5, 0.9, 2))
    along = float(rng.uniform(-(wall.size[0] - w) / 2, (wall.size[0] - w) / 2))
    side = 1.0 if rng.random() < 0.5 else -1.0
    ex = np.array([math.cos(wall.yaw), math.sin(wall.yaw)])
    ey = np.array([-ex[1], ex[0]])
    centre = np.array(wall.center) + ex * along + ey * side * (WALL_THICKNESS_M / 2 + 0.011)
    return Part(name, "box", "poster", (float(centre[0]), float(centre[1])), (w, 0.02, h),
                wall.yaw, z0=float(rng.uniform(1.2, 1.8)) - h / 2, solid=False)


def _evolving(spec: SceneSpec) -> Iterator[tuple[dict[str, Part], dict[str, set[str]]]]:
    """Days 1, 2, ... of the scene's parts: each day's parts by name (the changes of the days
    before accumulated), and the names of what differs from the teach day: ``moved``,
    ``added``, ``removed``, ``posters``."""
    furniture = _Furniture(spec)
    moved: set[str] = set()
    added: list[str] = []
    posters: list[str] = []
    removed: set[str] = set()
    for d in itertools.count(1):
        rng = rng_for(spec.seed, spec.name, "day-parts", d)
        for name in sorted(moved):
            if rng.random() < PUT_BACK:
                furniture.parts[name] = furniture.home[name]
                moved.discard(name)
        for name in sorted(removed):
            if rng.random() < PUT_BACK and furniture.fits(furniture.home[name]):
                furniture.parts[name] = furniture.home[name]
                removed.discard(name)
        for _ in range(int(rng.integers(MOVES_PER_DAY[0], MOVES_PER_DAY[1] + 1))):
            present = [n for n in furniture.movable if n not in removed]
            if not present:
                break
            name = present[int(rng.integers(len(present)))]
            for _ in range(PLACE_TRIES):
                candidate = _moved(furniture.parts[name], rng)
                if furniture.fits(candidate):
                    furniture.parts[name] = candidate
                    moved.add(name)
                    break
        if furniture.movable and rng.random() < TAKE_AWAY / 2:
            name = furniture.movable[int(rng.integers(len(furniture.movable)))]
            if name not in removed:
                del furniture.parts[name]
                removed.add(name)
                moved.discard(name)
        for name in list(added):
            if rng.random() < TAKE_AWAY:
                del furniture.parts[name]
                added.remove(name)
        for _ in range(int(rng.integers(ADD_PER_DAY[0], ADD_PER_DAY[1] + 1))):
            if len(added) >= MAX_ADDED:
                break
            part = _new_object(f"day{d}-object{len(added)}", furniture, rng)
            if part is not None:
                furniture.parts[part.name] = part
                added.append(part.name)
        if rng.random() < POSTER_CHANCE:
            # A new poster, or one replaced: the oldest comes down when the walls hold enough.
            if len(posters) >= MAX_POSTERS:
                del furniture.parts[posters.pop(0)]
            part = _poster(f"day{d}-poster", furniture, rng)
            if part is not None:
                furniture.parts[part.name] = part
                posters.append(part.name)
        yield dict(furniture.parts), {"moved": set(moved), "added": set(added),
                                      "removed": set(removed), "posters": set(posters)}


def _day(spec: SceneSpec, day: int, parts: dict[str, Part] | None,
         changed: dict[str, set[str]] | None) -> tuple[SceneSpec, Day]:
    hour, light = day_light(spec.name, spec.seed, day)
    camera = camera_response(spec.name, spec.seed, day, light)
    if parts is None or changed is None:
        return spec, Day(day, hour, light, camera)
    # Parts keep the teach day's order; the day's own come last.
    order = [q.name for q in spec.parts if q.name in parts]
    order += sorted(set(parts) - set(order))
    day_spec = replace(spec, parts=tuple(parts[n] for n in order))
    return day_spec, Day(day, hour, light, camera,
                         *(tuple(sorted(changed[k])) for k in ("moved", "added", "removed",
                                                                "posters")))


def days(spec: SceneSpec, last: int) -> Iterator[tuple[SceneSpec, Day]]:
    """Days 1..``last`` of the scene, each as :func:`day_of` gives it (in one pass)."""
    last = check_day(last)
    if spec.mesh is not None:  # a scan: one mesh, only the light and the camera change
        for d in range(1, last + 1):
            yield _day(spec, d, None, None)
        return
    for d, (parts, changed) in zip(range(1, last + 1), _evolving(spec), strict=False):
        yield _day(spec, d, parts, changed)


def day_of(spec: SceneSpec, day: int) -> tuple[SceneSpec, Day]:
    """The scene as it is on ``day`` and what that day is; day 0 returns ``spec`` itself."""
    day = check_day(day)
    if day == 0:
        return spec, TEACH_DAY
    return next(itertools.islice(days(spec, day), day - 1, None))
