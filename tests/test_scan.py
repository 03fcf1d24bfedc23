"""A scanned room as a scene (topnav.sim.scan), on a synthetic scan written here: a textured
OBJ room with a table, tilted and moved off the origin as a scanner's first frame would have
it, and the scanning camera's poses in a zip. Loaded, aligned, mapped and routed for real,
then driven with real renders."""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import refused, run_topnav

from topnav.sim import (
    ScanError,
    apply_scene_edits,
    build_scene,
    drive_route,
    load_scan,
    make_env,
    plan_route,
)
from topnav.sim.scan import MIN_ROUTE_M, MIN_VIEW_COVERAGE, ROUTE_CLEARANCE_M

ROOM = (6.0, 3.5, 2.6)  # x, y, height (m)
TABLE = (2.6, 1.2, 3.4, 2.3, 0.75)  # x0, y0, x1, y1, height: in the room's middle


def _tilt() -> np.ndarray:
    """The scanner's frame: the room turned 25 deg about z, 12 deg about x, and moved."""
    a, b = math.radians(25.0), math.radians(12.0)
    Rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, math.cos(b), -math.sin(b)], [0, math.sin(b), math.cos(b)]])
    T = np.eye(4)
    T[:3, :3] = Rx @ Rz
    T[:3, 3] = (-2.0, 0.7, -1.3)
    return T


def _box_faces(x0: float, y0: float, x1: float, y1: float, z0: float, z1: float,
               inward: bool) -> list[list[tuple[float, float, float]]]:
    """The six sides of a box as quads (counter-clockwise seen from the side they face:
    inside for the room, outside for furniture)."""
    c = [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0),
         (x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)]
    quads = [(0, 3, 2, 1), (4, 5, 6, 7), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    faces = [[c[i] for i in q] for q in quads]
    return [f[::-1] for f in faces] if inward else faces


def _split(quad: list[tuple[float, float, float]], step: float = 0.5
           ) -> list[list[np.ndarray]]:
    """A quad cut into pieces of at most ``step`` (the renderer prefers small triangles)."""
    a, b, _, d = (np.asarray(q, float) for q in quad)
    nu = max(1, math.ceil(np.linalg.norm(b - a) / step))
    nv = max(1, math.ceil(np.linalg.norm(d - a) / step))
    u, v = (b - a) / nu, (d - a) / nv
    return [[a + u * i + v * j, a + u * (i + 1) + v * j, a + u * (i + 1) + v * (j + 1),
             a + u * i + v * (j + 1)] for i in range(nu) for j in range(nv)]


def write_scan(folder: Path, with_poses: bool = True) -> Path:
    """A synthetic scan in ``folder``: room.obj, room.mtl, room.png and poses.zip."""
    folder.mkdir(parents=True, exist_ok=True)
    T = _tilt()
    quads = _box_faces(0, 0, ROOM[0], ROOM[1], 0, ROOM[2], inward=True)
    quads += _box_faces(*TABLE[:4], 0.0, TABLE[4], inward=False)
    lines = ["mtllib room.mtl", "usemtl material0"]
    faces, uv = [], 0
    for quad in quads:
        for piece in _split(quad):
            for p in piece:
                q = T[:3, :3] @ p + T[:3, 3]
                lines.append(f"v {q[0]:.6f} {q[1]:.6f} {q[2]:.6f}")
            rng = np.random.default_rng(uv)
            u0, v0 = rng.uniform(0.0, 0.8, 2)
            lines += [f"vt {u0:.4f} {v0:.4f}", f"vt {u0 + 0.2:.4f} {v0:.4f}",
                      f"vt {u0 + 0.2:.4f} {v0 + 0.2:.4f}", f"vt {u0:.4f} {v0 + 0.2:.4f}"]
            base = 4 * uv + 1
            faces.append(f"f {base}/{base} {base + 1}/{base + 1} {base + 2}/{base + 2}")
            faces.append(f"f {base}/{base} {base + 2}/{base + 2} {base + 3}/{base + 3}")
            uv += 1
    (folder / "room.obj").write_text("\n".join(lines + faces) + "\n")
    (folder / "room.mtl").write_text("newmtl material0\nKd 1 1 1\nmap_Kd room.png\n")
    texture = np.random.default_rng(7).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    cv2.imwrite(str(folder / "room.png"), cv2.resize(texture, (512, 512),
                                                     interpolation=cv2.INTER_NEAREST))
    if with_poses:
        with zipfile.ZipFile(folder / "poses.zip", "w") as archive:
            for k, yaw in enumerate(np.linspace(0, 2 * math.pi, 12, endpoint=False)):
                cam = np.eye(4)  # OpenCV axes: x right, y down, z forward, 1.4 m up
                f = np.array([math.cos(yaw), math.sin(yaw), 0.0])
                cam[:3, 0] = np.cross(f, [0, 0, 1])
                cam[:3, 1] = (0, 0, -1)
                cam[:3, 2] = f
                cam[:3, 3] = (ROOM[0] / 2, ROOM[1] / 2, 1.4)
                pose = T @ cam
                archive.writestr(f"poses/frame-{k:06d}.pose.txt",
                                 "\n".join(" ".join(f"{v:.6f}" for v in row) for row in pose))
    return folder


@pytest.fixture(scope="module")
def scan(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_scan(tmp_path_factory.mktemp("scan") / "office")


def test_a_scan_is_gravity_aligned_and_its_free_space_is_the_room_less_its_furniture(
        scan: Path) -> None:
    loaded = load_scan(scan)
    # The alignment undoes the scanner's tilt: the room's floor at z = 0, its walls along the
    # axes, the room's corner at the origin (up to a cell of the grid).
    world_from_room = loaded.alignment @ _tilt()
    assert np.allclose(world_from_room[:3, 2], (0, 0, 1), atol=1e-3)
    assert abs(abs(world_from_room[0, 0]) - 1) < 1e-3 or abs(world_from_room[0, 0]) < 1e-3
    assert loaded.name == "office"
    x0, y0, x1, y1 = loaded.bounds
    assert x1 - x0 == pytest.approx(ROOM[0], abs=0.15)
    assert y1 - y0 == pytest.approx(ROOM[1], abs=0.15)
    occ = loaded.occupancy

    def free_at(x: float, y: float) -> bool:
        """Free in the grid at the room's own (x, y)."""
        w = world_from_room @ np.array([x, y, 0.0, 1.0])
        return bool(occ.clearance(w[0], w[1])[0] > 0)

    assert free_at(1.0, 1.0) and free_at(5.0, 2.5) and free_at(3.0, 0.6)
    assert not free_at(3.0, 1.75)  # under the table
    assert not free_at(-0.5, 1.0) and not free_at(3.0, 4.0)  # beyond the walls


def test_its_routes_are_long_enough_drivable_and_see_the_scan(scan: Path) -> None:
    spec = build_scene(str(scan))
    assert len(spec.routes) >= 3
    with make_env(str(scan)) as env:
        for route in spec.routes.values():
            assert route.length_m >= MIN_ROUTE_M
            poses = [pose for _, pose in plan_route(env, route)]  # raises where it collides
            assert min(env.clearance(x, y) for x, y, _ in poses) >= ROUTE_CLEARANCE_M - 0.1
        steps = drive_route(env, next(iter(spec.routes.values())))
    seen = [float(np.mean(s.obs.depth > 0)) for s in steps]
    assert min(seen) >= MIN_VIEW_COVERAGE
    # The camera stands at the height of the other scenes, 1 m: the bottom row looks 45 deg
    # down, onto the floor 1 m ahead (depth is along the optical axis).
    obs = steps[0].obs
    assert np.median(obs.depth[-1, 96:160]) == pytest.approx(1.0, abs=0.05)


def test_the_scan_is_the_collision_world_and_obstacles_stand_in_it(scan: Path) -> None:
    with make_env(str(scan)) as env:
        route = next(iter(env.routes.values()))
        x, y, _ = route.start
        assert not env.collides(x, y)
        assert env.collides(*env.spec.bounds[:2])  # in the room's corner, against two walls
        env.add_obstacle(pose=(x, y, 0.0))
        assert env.collides(x, y)


def test_a_change_stands_along_the_nearest_edge_of_the_free_space(scan: Path) -> None:
    with make_env(str(scan)) as env:
        loaded = load_scan(scan)
        corner = loaded.alignment @ _tilt() @ np.array([1.0, 0.45, 0.0, 1.0])  # by a wall
        along = (loaded.alignment @ _tilt())[:3, 0]  # the room's x axis, in the scene
        apply_scene_edits(env, [], [[corner[0], corner[1]]])
        yaw = env.obstacle_footprints()[0].yaw
        wall = math.atan2(along[1], along[0])
        assert abs(math.remainder(yaw - wall, math.pi)) < math.radians(10)


def test_sim_show_draws_the_scan_plan_and_views(scan: Path, tmp_path: Path) -> None:
    done = run_topnav("sim", "show", "--scan", str(scan), "--out", str(tmp_path),
                      "--per-route", "2")
    assert done.returncode == 0, done.stderr
    for name in ("topdown.png", "views.png"):
        image = cv2.imread(str(tmp_path / name))
        assert image is not None and image.std() > 10


def test_a_scan_is_cached_and_loaded_again_the_same(scan: Path) -> None:
    first, again = build_scene(str(scan)), build_scene(str(scan), seed=3)
    assert first.routes == again.routes and first.bounds == again.bounds


def test_a_folder_that_is_not_a_scan_is_refused_in_one_line(tmp_path: Path) -> None:
    with pytest.raises(ScanError, match="expected one textured .obj"):
        load_scan(tmp_path)
    bare = write_scan(tmp_path / "bare", with_poses=False)
    with pytest.raises(ScanError, match="no scanning camera poses"):
        load_scan(bare)
    line = refused(["sim", "show", "--scan", str(bare), "--out", str(tmp_path / "show")],
                   "bare", tmp_path / "show")
    assert "poses" in line
