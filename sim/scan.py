"""A scanned room as a scene: a textured OBJ scan, gravity-aligned, with its free space at the
robot's body height and teach routes drawn through it.

A scan's folder holds one textured Wavefront OBJ (its ``mtllib`` and texture images beside
it) and the scanning camera's poses: ``*.pose.txt`` files (4 x 4 camera-to-world, OpenCV
axes, metres), in the folder, in a sub-folder or in a zip archive, as BundleFusion and
7-Scenes publish them. Loading it (:func:`load_scan`):

1. **Gravity**: the scanning camera's mean "up" (-y in OpenCV axes) gives a first up
   direction; the floor is the lowest large cluster of mesh faces facing it, and the plane
   fitted to that cluster (area-weighted, refined on its inliers) is z = 0. The plan is
   turned so that the walls' dominant direction is the x axis, and moved so that the floor
   starts at (0, 0).
2. **Free space**: points sampled on every face are binned on a 5 cm grid. A cell is free
   where the floor was seen and no surface lies between BODY_MIN_M and BODY_MAX_M above it
   (the robot's body); unseen floor (holes, beyond the scan) is not free. The collision
   world is that grid: the agent disc collides where the clearance (distance to the nearest
   cell not free) is below its radius.
3. **Routes**: ends of the drivable space (clearance at least ROUTE_CLEARANCE_M) are found
   by farthest-point sampling on geodesic distance; the routes go from the ends on one side
   of its longest path to those on the other, and back, so that the routes of one way share
   stretches as the human-driven routes of the other scenes do, and a robot facing either
   way knows where it is. Each route keeps to the middle of the free space, is at least
   MIN_ROUTE_M long, and the scripted expert drives it without a collision; the longest
   MAX_ROUTES are kept.

The result (the aligned OBJ, the grid, the routes) is cached under $TOPNAV_CACHE/scans,
keyed by the scan's files and SCAN_VERSION. A scan has no variants: every seed gives the same
world (only the textures of obstacles and changes placed in it depend on the seed).
"""

from __future__ import annotations

import functools
import hashlib
import heapq
import io
import json
import math
import re
import shutil
import tempfile
import zipfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from topnav.files import atomic_write_bytes, atomic_write_files
from topnav.params import HFOV_DEG
from topnav.sim.expert import expert_drive
from topnav.sim.scenes import Occupancy
from topnav.sim.textures import cache_dir
from topnav.sim.world import AGENT_RADIUS_M, camera_pose_world, p, sweep

SCAN_VERSION = 1
CELL_M = 0.05
FLOOR_TOL_M = 0.04  # floor samples lie this close to the fitted plane
FLOOR_NORMAL_DEG = 20.0  # faces this close to "up" may be floor
# The robot's body: surfaces between these heights above the floor block it (a threshold
# or a cable below, a shelf above the camera do not).
BODY_MIN_M = 0.06
BODY_MAX_M = 1.1
ROUTE_CLEARANCE_M = 0.3  # routes keep this far from anything (the agent's radius is 0.2 m)
MIN_ROUTE_M = 2.0
MAX_ENDS = 5
MIN_END_GAP_M = 0.75  # ends of the drivable space at least this far apart (geodesic)
MAX_ROUTES = 4
SAME_ROUTE_M = 0.5  # routes starting and ending this close are one
# A route's every view sees the scan on at least this share of its pixels; where the views
# ahead run into what it never saw (an open door, a hole), the route turns back.
MIN_VIEW_COVERAGE = 0.7
COVERAGE_PX = 64
SAMPLE_M = 0.015  # spacing of the points sampled on faces

Coverage = Callable[[np.ndarray], float]
_POSE_NAME = re.compile(r"pose\.txt$")


class ScanError(ValueError):
    """A scan folder that cannot be loaded; the message names the folder and the fault."""


@dataclass(frozen=True)
class Scan:
    """A loaded scan: the aligned mesh file, its free space, its routes' waypoints."""

    name: str
    source: Path  # the scan's folder
    mesh: Path
    occupancy: Occupancy
    bounds: tuple[float, float, float, float]
    height_m: float
    routes: dict[str, list[tuple[float, float]]]
    alignment: np.ndarray  # 4 x 4: scan frame -> scene frame


def is_scan_folder(ref: str) -> bool:
    """Whether the scene reference ``ref`` names a folder (a scan) rather than a built-in
    scene."""
    return Path(ref).is_dir()


def scan_files(folder: Path) -> tuple[Path, list[Path]]:
    """The scan's OBJ and the files of its poses (or the one zip holding them)."""
    if not folder.is_dir():
        raise ScanError(f"scan {folder}: not a folder")
    objs = sorted(folder.glob("*.obj"))
    if len(objs) != 1:
        raise ScanError(f"scan {folder}: expected one textured .obj file, found {len(objs)}")
    poses = sorted(q for q in folder.rglob("*.pose.txt"))
    if not poses:
        poses = sorted(folder.glob("*.zip"))
    if not poses:
        raise ScanError(f"scan {folder}: no scanning camera poses (*.pose.txt files, or a zip "
                        "of them)")
    return objs[0], poses


def _read_poses(files: list[Path]) -> np.ndarray:
    """The scanning camera's 4 x 4 camera-to-world poses (invalid ones, such as BundleFusion's
    -inf rows for lost frames, left out)."""
    texts: list[str] = []
    for path in files:
        if path.suffix == ".zip":
            with zipfile.ZipFile(path) as archive:
                texts += [archive.read(n).decode("ascii", "replace")
                          for n in sorted(archive.namelist()) if _POSE_NAME.search(n)]
        else:
            texts.append(path.read_text(encoding="ascii", errors="replace"))
    poses = []
    for text in texts:
        try:
            T = np.loadtxt(io.StringIO(text), dtype=np.float64)
        except ValueError:
            continue
        if T.shape == (4, 4) and np.all(np.isfinite(T)):
            poses.append(T)
    return np.asarray(poses).reshape(-1, 4, 4)


def _read_obj(path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The OBJ's lines, its vertices (N, 3) and triangles (M, 3, zero-based; polygons fanned)."""
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    vertices, faces = [], []
    for line in lines:
        if line.startswith("v "):
            vertices.append([float(v) for v in line.split()[1:4]])
        elif line.startswith("f "):
            idx = [int(t.split("/")[0]) for t in line.split()[1:]]
            idx = [i - 1 if i > 0 else len(vertices) + i for i in idx]
            faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
    if not vertices or not faces:
        raise ScanError(f"scan {path}: no vertices or faces in the OBJ")
    return lines, np.asarray(vertices, float), np.asarray(faces, int)


def _faces(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per triangle: centroid, unit normal, area."""
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    return (a + b + c) / 3, n / np.maximum(norm, 1e-12)[:, None], norm / 2


def _plane(points: np.ndarray, weights: np.ndarray, up: np.ndarray) -> tuple[np.ndarray,
                                                                            np.ndarray]:
    """Weighted least-squares plane: (a point on it, its unit normal on ``up``'s side)."""
    mu = (points * weights[:, None]).sum(0) / weights.sum()
    d = points - mu
    _, vecs = np.linalg.eigh((d * weights[:, None]).T @ d)
    normal = vecs[:, 0]
    return mu, normal if normal @ up >= 0 else -normal


def gravity_alignment(V: np.ndarray, F: np.ndarray, camera_poses: np.ndarray,
                      where: str) -> np.ndarray:
    """The 4 x 4 transform taking the scan's frame to one with the floor at z = 0, z up and
    the walls' dominant direction along x (see the module text)."""
    if len(camera_poses) == 0:
        raise ScanError(f"scan {where}: none of its camera poses is a valid 4 x 4 matrix")
    up = -camera_poses[:, :3, 1].mean(axis=0)
    up /= np.linalg.norm(up)
    centre, normal, area = _faces(V, F)
    facing = normal @ up > math.cos(math.radians(FLOOR_NORMAL_DEG))
    height = centre @ up
    top = float(np.median(camera_poses[:, :3, 3] @ up))
    bins = np.arange(height.min(), top, CELL_M)
    if facing.sum() == 0 or len(bins) < 2:
        raise ScanError(f"scan {where}: no floor below the scanning camera")
    hist, edges = np.histogram(height[facing], bins=bins, weights=area[facing])
    # The floor: the lowest bin holding a quarter of the largest (a table top may hold more).
    low = int(np.flatnonzero(hist >= 0.25 * hist.max())[0])
    floor = facing & (np.abs(height - (edges[low] + CELL_M / 2)) < 2 * CELL_M)
    mu, z = _plane(centre[floor], area[floor], up)
    for _ in range(3):
        floor = facing & (np.abs((centre - mu) @ z) < FLOOR_TOL_M)
        mu, z = _plane(centre[floor], area[floor], up)
    x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    # Walls: vertical faces' normals, their direction modulo 90 deg (angles times four).
    level = normal @ R.T
    wall = np.abs(level[:, 2]) < 0.3
    quad = np.sum(area[wall] * np.exp(4j * np.arctan2(level[wall, 1], level[wall, 0])))
    yaw = float(np.angle(quad)) / 4 if abs(quad) > 0 else 0.0
    c, s = math.cos(-yaw), math.sin(-yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ mu
    floor_xy = (V[np.unique(F[floor])] @ R.T + T[:3, 3])[:, :2]
    T[:2, 3] -= floor_xy.min(axis=0)
    return T


def _samples(W: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points spread over every face (about one per SAMPLE_M squared, at least three per
    face, deterministic) and the normal of the face each lies on."""
    _, normal, area = _faces(W, F)
    count = np.maximum(np.ceil(area / SAMPLE_M ** 2), 3).astype(int)
    face = np.repeat(np.arange(len(F)), count)
    rng = np.random.default_rng(0)
    r1, r2 = np.sqrt(rng.random(len(face))), rng.random(len(face))
    a, b, c = W[F[face, 0]], W[F[face, 1]], W[F[face, 2]]
    pts = (1 - r1)[:, None] * a + (r1 * (1 - r2))[:, None] * b + (r1 * r2)[:, None] * c
    return pts, normal[face]


def free_space(W: np.ndarray, F: np.ndarray) -> Occupancy:
    """The grid of cells the robot's body fits in (see the module text)."""
    from scipy import ndimage

    pts, normal = _samples(W, F)
    floor_xy = pts[(np.abs(pts[:, 2]) < FLOOR_TOL_M) & (normal[:, 2] > 0.9), :2]
    lo = floor_xy.min(axis=0) - 2 * CELL_M
    hi = floor_xy.max(axis=0) + 2 * CELL_M
    cols, rows = (np.ceil((hi - lo) / CELL_M).astype(int) + 1).tolist()

    def cells(xy: np.ndarray) -> np.ndarray:
        rc = np.rint((xy - lo) / CELL_M).astype(int)[:, ::-1]
        keep = (rc[:, 0] >= 0) & (rc[:, 0] < rows) & (rc[:, 1] >= 0) & (rc[:, 1] < cols)
        grid = np.zeros((rows, cols), bool)
        grid[rc[keep, 0], rc[keep, 1]] = True
        return grid

    floor = ndimage.binary_closing(cells(floor_xy), structure=np.ones((3, 3)))
    body = cells(pts[(pts[:, 2] > BODY_MIN_M) & (pts[:, 2] < BODY_MAX_M), :2])
    free = floor & ~body
    clearance = np.maximum(ndimage.distance_transform_edt(free) * CELL_M - CELL_M / 2, 0.0)
    return Occupancy((float(lo[0]), float(lo[1])), CELL_M, free,
                     clearance.astype(np.float32))


# ---------------------------------------------------------------- routes

_NEIGHBOURS = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]


def _geodesic(ok: np.ndarray, sources: list[tuple[int, int]],
              cost: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Dijkstra over the ``ok`` cells (8-connected): distance (metres, times ``cost`` per
    cell if given) from the nearest source, and each cell's predecessor (flat index, -1)."""
    rows, cols = ok.shape
    dist = np.full(ok.shape, np.inf)
    prev = np.full(ok.shape, -1, int)
    heap = [(0.0, r, c) for r, c in sources]
    for _, r, c in heap:
        dist[r, c] = 0.0
    heapq.heapify(heap)
    while heap:
        d, r, c = heapq.heappop(heap)
        if d > dist[r, c]:
            continue
        for dr, dc in _NEIGHBOURS:
            nr, nc = r + dr, c + dc
            if 0 <= nr < rows and 0 <= nc < cols and ok[nr, nc]:
                step = CELL_M * math.hypot(dr, dc) * (1.0 if cost is None else cost[nr, nc])
                if d + step < dist[nr, nc]:
                    dist[nr, nc] = d + step
                    prev[nr, nc] = r * cols + c
                    heapq.heappush(heap, (d + step, nr, nc))
    return dist, prev


def _path(prev: np.ndarray, end: tuple[int, int]) -> list[tuple[int, int]]:
    cols = prev.shape[1]
    out, k = [end], prev[end]
    while k >= 0:
        out.append((int(k // cols), int(k % cols)))
        k = prev[out[-1]]
    return out[::-1]


def _compass(xy: np.ndarray, centre: np.ndarray) -> str:
    names = ("east", "northeast", "north", "northwest", "west", "southwest", "south",
             "southeast")
    a = math.atan2(xy[1] - centre[1], xy[0] - centre[0])
    return names[int(round(a / (math.pi / 4))) % 8]


def _segment_clear(occ: Occupancy, a: np.ndarray, b: np.ndarray, margin_m: float) -> bool:
    n = max(2, int(np.linalg.norm(b - a) / 0.02) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    pts = a + (b - a) * t
    return bool(np.all(occ.clearance(pts[:, 0], pts[:, 1]) >= margin_m))


def _waypoints(occ: Occupancy, xy: np.ndarray, margin_m: float) -> list[np.ndarray]:
    """The path ``xy`` (cell centres) cut to the fewest straight stretches that keep
    ``margin_m`` from anything."""
    out, i = [xy[0]], 0
    while i < len(xy) - 1:
        j = len(xy) - 1
        while j > i + 1 and not _segment_clear(occ, xy[i], xy[j], margin_m):
            j -= 1
        out.append(xy[j])
        i = j
    return out


def _expert_poses(occ: Occupancy, start: tuple[float, float, float],
                  waypoints: list[tuple[float, float]]) -> list[np.ndarray] | None:
    """The scripted expert's poses along the route (topnav.sim.expert), or None where a
    forward step's sweep comes nearer than the agent's radius to anything."""

    def blocked(pose: np.ndarray) -> bool:
        return bool(np.any(occ.clearance(*sweep(pose)) < AGENT_RADIUS_M))

    try:
        return [pose for _, pose in expert_drive(start, waypoints, blocked, "a scan route")]
    except RuntimeError:
        return None


def _length(points: list[tuple[float, float]]) -> float:
    return float(np.sum(np.linalg.norm(np.diff(np.asarray(points), axis=0), axis=1)))


def _route(occ: Occupancy, xy: np.ndarray, coverage: Coverage | None
           ) -> list[tuple[float, float]] | None:
    """Waypoints along the grid path ``xy`` that the expert drives without a collision,
    seeing the scan in every view; where the views ahead run into what the scan never saw,
    the route turns back there (out and back)."""
    for margin in (AGENT_RADIUS_M + 0.05, ROUTE_CLEARANCE_M):
        points = [(float(x), float(y)) for x, y in _waypoints(occ, xy, margin)]
        yaw = math.atan2(points[1][1] - points[0][1], points[1][0] - points[0][0])
        poses = _expert_poses(occ, (*points[0], yaw), points[1:])
        if poses is None:
            continue
        if coverage is None:
            return points
        seen = [coverage(q) >= MIN_VIEW_COVERAGE for q in poses]
        if all(seen):
            return points
        # Out to the last pose before the first poor view, and back to the start.
        turn = tuple(float(v) for v in poses[max(seen.index(False) - 1, 0)][:2])
        out = [q for q in points[1:] if _length([points[0], q]) < _length([points[0], turn])]
        route = [points[0], *out, turn, *out[::-1], points[0]]
        if _length([points[0], *out, turn]) < MIN_ROUTE_M / 2:
            return None
        poses = _expert_poses(occ, (*route[0], yaw), route[1:])
        if poses is not None and all(coverage(q) >= MIN_VIEW_COVERAGE for q in poses):
            return route
    return None


def draw_routes(occ: Occupancy, where: str, coverage: Coverage | None = None
                ) -> dict[str, list[tuple[float, float]]]:
    """Teach routes through the free space (see the module text): name -> points, the first
    being the start. ``coverage(pose)``: the share of a view from (x, y, yaw) that sees the
    scan (None: every view counts as seen)."""
    from scipy import ndimage

    drivable = occ.clearance_m >= ROUTE_CLEARANCE_M
    labels, count = ndimage.label(drivable, structure=np.ones((3, 3)))
    if count == 0:
        raise ScanError(f"scan {where}: no place keeps {ROUTE_CLEARANCE_M} m from the scan's "
                        "surfaces")
    sizes = ndimage.sum(drivable, labels, range(1, count + 1))
    drivable = labels == 1 + int(np.argmax(sizes))
    cells = np.argwhere(drivable)
    centre = cells.mean(axis=0)
    first = tuple(cells[np.argmin(np.linalg.norm(cells - centre, axis=1))])
    # Ends by farthest-point sampling: each the drivable cell farthest from the ends so far.
    dist, _ = _geodesic(drivable, [first])
    ends = [np.unravel_index(np.argmax(np.where(np.isfinite(dist), dist, -1)), dist.shape)]
    from_end = []
    gap = np.full(drivable.shape, np.inf)
    while len(ends) < MAX_ENDS:
        d, _ = _geodesic(drivable, [tuple(int(v) for v in ends[-1])])
        from_end.append(d)
        gap = np.minimum(gap, d)
        nxt = np.unravel_index(np.argmax(np.where(np.isfinite(gap), gap, -1)), gap.shape)
        if gap[nxt] < MIN_END_GAP_M:
            break
        ends.append(nxt)
    ends = [tuple(int(v) for v in e) for e in ends]
    from_end += [_geodesic(drivable, [e])[0] for e in ends[len(from_end):]]
    # Sides of the longest path (ends 0 and 1): sources nearer end 0, destinations nearer 1.
    sources = [k for k in range(len(ends)) if from_end[k][ends[1]] >= from_end[k][ends[0]]
               and k != 1]
    dests = [k for k in range(len(ends)) if k not in sources]
    # Each way along them: a small room's drivable space is a corridor or two, and a robot
    # placed in it may face either way.
    pairs = sorted(((a, b, back) for s in sources for d in dests
                    if from_end[s][ends[d]] >= MIN_ROUTE_M
                    for back, (a, b) in enumerate(((s, d), (d, s)))),
                   key=lambda p: (-round(float(from_end[p[0]][ends[p[1]]]), 3), p[2]))
    # Paths keep to the middle: a cell costs more the nearer it is to a surface.
    cost = 1.0 + ROUTE_CLEARANCE_M / np.maximum(occ.clearance_m, 1e-3)
    xy_of = np.array([occ.origin[0], occ.origin[1]])
    plan_centre = xy_of + centre[::-1] * CELL_M
    routes: dict[str, list[tuple[float, float]]] = {}
    for s, d, _ in pairs:
        _, prev = _geodesic(drivable, [ends[s]], cost)
        xy = xy_of + np.array(_path(prev, ends[d]), float)[:, ::-1] * CELL_M
        points = _route(occ, xy, coverage)
        if points is None or any(_same_route(points, other) for other in routes.values()):
            continue
        name = f"{_compass(xy[0], plan_centre)}-{_compass(xy[-1], plan_centre)}"
        name += "-and-back" if points[-1] == points[0] else ""
        while name in routes:
            name += "-2"
        routes[name] = points
        if len(routes) == MAX_ROUTES:
            break
    if len(routes) < 3:
        raise ScanError(f"scan {where}: its free space holds {len(routes)} drivable routes of "
                        f"at least {MIN_ROUTE_M} m that see the scan, 3 are needed")
    return routes


def _same_route(a: list[tuple[float, float]], b: list[tuple[float, float]]) -> bool:
    """Two routes that start and turn or end within SAME_ROUTE_M of each other."""
    far_a = max(a, key=lambda q: math.dist(q, a[0]))
    far_b = max(b, key=lambda q: math.dist(q, b[0]))
    return math.dist(a[0], b[0]) < SAME_ROUTE_M and math.dist(far_a, far_b) < SAME_ROUTE_M


@contextmanager
def view_coverage(mesh: Path) -> Iterator[Coverage]:
    """``coverage(pose)``: the share of a small render from the robot's camera at (x, y,
    yaw) that hits the mesh in ``mesh`` (what is not hit, the scan never saw); its pybullet
    client is closed when the block ends."""
    client = p.connect(p.DIRECT)
    shape = p.createVisualShape(p.GEOM_MESH, fileName=str(mesh), physicsClientId=client)
    p.createMultiBody(0, -1, shape, physicsClientId=client)
    proj = p.computeProjectionMatrixFOV(HFOV_DEG, 1.0, 0.05, 40.0, physicsClientId=client)

    def coverage(pose: np.ndarray) -> float:
        T = camera_pose_world(pose)
        eye = T[:3, 3]
        view = p.computeViewMatrix(eye.tolist(), (eye + T[:3, 2]).tolist(), [0, 0, 1],
                                   physicsClientId=client)
        _, _, _, depth, _ = p.getCameraImage(COVERAGE_PX, COVERAGE_PX, view, proj,
                                             renderer=p.ER_TINY_RENDERER,
                                             flags=p.ER_NO_SEGMENTATION_MASK,
                                             physicsClientId=client)
        return float(np.mean(np.asarray(depth) < 1.0 - 1e-6))

    try:
        yield coverage
    finally:
        p.disconnect(physicsClientId=client)


# ---------------------------------------------------------------- loading and the cache


def _mtl_files(folder: Path, obj_lines: list[str]) -> list[Path]:
    """The material files the OBJ names and the images they name (paths in ``folder``)."""
    out: list[Path] = []
    for line in obj_lines:
        if line.startswith("mtllib "):
            mtl = folder / line.split(maxsplit=1)[1].strip()
            if not mtl.is_file():
                raise ScanError(f"scan {folder}: its OBJ names {mtl.name}, which is not there")
            out.append(mtl)
            for entry in mtl.read_text(encoding="utf-8", errors="replace").splitlines():
                if entry.strip().startswith("map_"):
                    image = folder / entry.split()[-1]
                    if not image.is_file():
                        raise ScanError(f"scan {folder}: {mtl.name} names {image.name}, "
                                        "which is not there")
                    out.append(image)
    if not any(p.suffix.lower() != ".mtl" for p in out):
        raise ScanError(f"scan {folder}: its OBJ has no texture (a mtllib naming an image)")
    return out


def _cache_key(files: list[Path]) -> str:
    h = hashlib.sha1(f"scan {SCAN_VERSION}".encode())
    for path in files:
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _scans_dir() -> Path:
    return cache_dir().parent / "scans"


def _build(folder: Path, target: Path) -> None:
    """Align, map and route the scan in ``folder``; write the cache entry ``target`` (built
    in a folder of its own and renamed: processes that load one scan at once do not meet)."""
    obj, pose_files = scan_files(folder)
    lines, V, F = _read_obj(obj)
    extras = _mtl_files(folder, lines)
    T = gravity_alignment(V, F, _read_poses(pose_files), str(folder))
    W = V @ T[:3, :3].T + T[:3, 3]
    occ = free_space(W, F)
    k, text = 0, []
    for line in lines:
        if line.startswith("v "):
            rest = line.split()[4:]  # per-vertex colours, if any, stay
            x, y, z = W[k]
            k += 1
            text.append(" ".join([f"v {x:.6f} {y:.6f} {z:.6f}", *rest]))
        elif line.startswith("vn "):
            n = T[:3, :3] @ np.array([float(v) for v in line.split()[1:4]])
            text.append(f"vn {n[0]:.6f} {n[1]:.6f} {n[2]:.6f}")
        else:
            text.append(line)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    try:
        for path in extras:
            copy = tmp / path.relative_to(folder)
            copy.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(path, copy)
        atomic_write_bytes(tmp / "scene.obj", ("\n".join(text) + "\n").encode())
        with view_coverage(tmp / "scene.obj") as coverage:
            routes = draw_routes(occ, str(folder), coverage)
        floor = np.argwhere(occ.free)
        lo = np.array(occ.origin) + floor.min(axis=0)[::-1] * CELL_M
        hi = np.array(occ.origin) + floor.max(axis=0)[::-1] * CELL_M
        meta = {"name": folder.name, "bounds": [*lo.round(3).tolist(), *hi.round(3).tolist()],
                "height_m": round(float(W[:, 2].max()), 3), "alignment": T.tolist(),
                "routes": routes, "origin": list(occ.origin), "cell_m": occ.cell_m}
        grid = io.BytesIO()
        np.savez_compressed(grid, free=occ.free, clearance=occ.clearance_m)
        atomic_write_files({tmp / "grid.npz": grid.getvalue(),
                            tmp / "scene.json": json.dumps(meta).encode()})
        try:
            tmp.rename(target)
        except OSError:
            if not (target / "scene.json").is_file():  # not another process's entry
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@functools.lru_cache(maxsize=8)
def _load(folder: str, key: str) -> Scan:
    target = _scans_dir() / f"{Path(folder).name}-{key}"
    if not (target / "scene.json").is_file():
        _build(Path(folder), target)
    meta = json.loads((target / "scene.json").read_text())
    with np.load(target / "grid.npz") as grid:
        occ = Occupancy(tuple(meta["origin"]), float(meta["cell_m"]), grid["free"],
                        grid["clearance"])
    routes = {name: [tuple(p) for p in pts] for name, pts in meta["routes"].items()}
    return Scan(meta["name"], Path(folder), target / "scene.obj", occ, tuple(meta["bounds"]),
                float(meta["height_m"]), routes, np.asarray(meta["alignment"]))


def load_scan(folder: str | Path) -> Scan:
    """The scan in ``folder``, aligned, mapped and routed (cached; see the module text);
    a folder that is not such a scan raises ScanError naming it and what is missing."""
    path = Path(folder).expanduser().resolve()
    obj, pose_files = scan_files(path)
    lines = obj.read_text(encoding="utf-8", errors="replace").splitlines()
    files = [obj, *pose_files, *_mtl_files(path, lines)]
    return _load(str(path), _cache_key(files))
