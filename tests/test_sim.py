"""The pybullet world: scenes, exact motion, collisions, metric depth, edits (real renders)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from topnav.params import D_STEP_M, HFOV_DEG, IMAGE_SIZE, THETA_STEP_RAD
from topnav.sim import (
    AGENT_RADIUS_M,
    CAMERA_HEIGHT_M,
    SCENES,
    build_scene,
    camera_pose_world,
    make_env,
)
from topnav.sim.textures import make_texture, rng_for


@pytest.fixture(scope="module")
def room():
    env = make_env("room", seed=0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def apartment():
    env = make_env("apartment", seed=0)
    yield env
    env.close()


def test_scenes_load_by_name() -> None:
    assert SCENES == ("apartment", "room", "castle", "house")
    for name in SCENES:
        with make_env(name, seed=0) as env:
            assert env.name == name and env.seed == 0
            assert len(env.routes) >= 2
            obs = env.reset()
            assert obs.rgb.shape == (IMAGE_SIZE, IMAGE_SIZE, 3) and obs.rgb.dtype == np.uint8
            assert obs.depth.shape == (IMAGE_SIZE, IMAGE_SIZE)
            assert obs.depth.dtype == np.float32
            np.testing.assert_allclose(obs.pose, next(iter(env.routes.values())).start)
    with pytest.raises(ValueError, match="apartment, room, castle, house"):
        make_env("kitchen")


def test_route_counts_match_the_paper() -> None:
    counts = {name: len(build_scene(name).routes) for name in SCENES}
    assert counts == {"apartment": 2, "room": 5, "castle": 4, "house": 2}
    castle = build_scene("castle").routes
    assert 45.0 <= castle["loop"].length_m <= 55.0


def test_intrinsics_from_fov(room) -> None:
    K = room.intrinsics
    f = (IMAGE_SIZE / 2) / math.tan(math.radians(HFOV_DEG / 2))
    np.testing.assert_allclose(K, [[f, 0, 127.5], [0, f, 127.5], [0, 0, 1]])
    assert f == pytest.approx(128.0)


def test_forward_and_turns_are_exact(room) -> None:
    start = np.array([2.5, 2.0, 0.3])
    room.reset(start)
    obs = room.step("forward")
    assert not obs.blocked
    np.testing.assert_allclose(obs.pose[:2] - start[:2],
                               D_STEP_M * np.array([math.cos(0.3), math.sin(0.3)]), atol=1e-6)
    assert obs.pose[2] == pytest.approx(0.3, abs=1e-9)
    before = room.pose
    assert room.step("left").pose[2] - before[2] == pytest.approx(THETA_STEP_RAD, abs=1e-6)
    room.step("right")
    assert room.step("right").pose[2] - before[2] == pytest.approx(-THETA_STEP_RAD, abs=1e-6)
    for action in ("update", "finish"):
        pose = room.pose
        np.testing.assert_array_equal(room.step(action).pose, pose)
    # yaw stays wrapped to (-pi, pi]
    room.reset((2.5, 2.0, math.pi - 0.05))
    assert room.step("left").pose[2] == pytest.approx(-math.pi + THETA_STEP_RAD - 0.05)
    with pytest.raises(ValueError, match="action 'jump'"):
        room.step("jump")


def test_a_shortened_forward_moves_its_distance_and_is_blocked_only_on_its_way(room) -> None:
    start = np.array([2.5, 2.0, 0.3])
    room.reset(start)
    obs = room.step("forward", 0.1)
    np.testing.assert_allclose(obs.pose[:2] - start[:2],
                               0.1 * np.array([math.cos(0.3), math.sin(0.3)]), atol=1e-6)
    for bad in (0.3, -0.01):
        with pytest.raises(ValueError, match="forward distance"):
            room.step("forward", bad)
    # 0.1 m short of where the disc would touch the west wall (x = 0.06): a whole step
    # collides, a 0.05 m one does not.
    pose = (0.06 + AGENT_RADIUS_M + 0.1, 1.0, math.pi)
    room.reset(pose)
    assert room.forward_blocked() and not room.forward_blocked(distance_m=0.05)
    assert not room.step("forward", 0.05).blocked


def test_forward_into_wall_is_blocked(room) -> None:
    # West wall inner face at x = 0.06; the disc edge is 0.05 m from it.
    pose = (0.06 + AGENT_RADIUS_M + 0.05, 1.0, math.pi)
    room.reset(pose)
    assert not room.collides(pose[0], pose[1])
    obs = room.step("forward")
    assert obs.blocked
    np.testing.assert_array_equal(obs.pose, pose)
    assert room.collides(0.1, 1.0)


def _backproject(depth: np.ndarray, K: np.ndarray, rows: slice, cols: slice) -> np.ndarray:
    v, u = np.mgrid[rows, cols]
    z = depth[rows, cols].astype(np.float64)
    x = (u - K[0, 2]) * z / K[0, 0]
    y = (v - K[1, 2]) * z / K[1, 1]
    return np.stack([x, y, z, np.ones_like(z)], axis=-1).reshape(-1, 4)


def test_depth_is_metric_on_a_flat_wall(apartment) -> None:
    # Hallway (y in [2.5, 4.5], no furniture), facing its south wall: inner face y = 2.56.
    pose = (10.5, 3.5, -math.pi / 2)
    obs = apartment.reset(pose)
    pts = _backproject(obs.depth, apartment.intrinsics, slice(40, 216), slice(40, 216))
    world = (camera_pose_world(pose) @ pts.T).T
    assert np.all(np.abs(world[:, 1] - 2.56) < 0.01)
    assert np.all(np.abs(world[:, 0] - 10.5) < 1.0)


def test_depth_rows_top_is_ceiling_bottom_is_floor(apartment) -> None:
    obs = apartment.reset((10.0, 3.5, 0.0))  # looking east along the hallway
    ray = 127.5 / 128.0  # tangent of the outermost pixel centre's angle
    assert obs.depth[255, 128] == pytest.approx(CAMERA_HEIGHT_M / ray, abs=0.01)
    assert obs.depth[0, 128] == pytest.approx((2.7 - CAMERA_HEIGHT_M) / ray, abs=0.01)


def test_camera_pose_world_axes() -> None:
    T = camera_pose_world((1.0, 2.0, math.pi / 2))
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    np.testing.assert_allclose(T[:3, 2], [0, 1, 0], atol=1e-12)  # forward = heading
    np.testing.assert_allclose(T[:3, 0], [1, 0, 0], atol=1e-12)  # right of heading +y is +x
    np.testing.assert_allclose(T[:3, 1], [0, 0, -1], atol=1e-12)  # image down = world down
    np.testing.assert_allclose(T[:3, 3], [1, 2, CAMERA_HEIGHT_M])
    # Ground-truth relative pose: the keyframe one step ahead sees the observer 0.25 m behind.
    key, obs = (1.0, 2.0, 0.0), (1.0 - D_STEP_M, 2.0, 0.0)
    T_key_obs = np.linalg.inv(camera_pose_world(key)) @ camera_pose_world(obs)
    np.testing.assert_allclose(T_key_obs[:3, 3], [0, 0, -D_STEP_M], atol=1e-12)


def test_same_seed_same_images_other_seed_other_textures(tmp_path, monkeypatch) -> None:
    pose = (4.0, 3.0, 2.0)
    with make_env("apartment", seed=0) as a:
        first = a.reset(pose)
    # A fresh texture cache regenerates every texture: still byte-identical.
    monkeypatch.setenv("TOPNAV_CACHE", str(tmp_path))
    with make_env("apartment", seed=0) as b:
        again = b.reset(pose)
    with make_env("apartment", seed=1) as c:
        other = c.reset(pose)
        assert c.routes == b.routes
    assert first.rgb.tobytes() == again.rgb.tobytes()
    assert first.depth.tobytes() == again.depth.tobytes()
    diff = np.abs(first.rgb.astype(int) - other.rgb.astype(int)).mean()
    assert diff > 20.0
    walls = [(q.center, q.size) for q in build_scene("apartment", 0).parts if q.role == "wall"]
    assert walls == [(q.center, q.size) for q in build_scene("apartment", 1).parts
                     if q.role == "wall"]


def test_texture_generation_is_seeded() -> None:
    a = make_texture("wallpaper", 2.0, 2.6, rng_for(0, "x", "y"))
    b = make_texture("wallpaper", 2.0, 2.6, rng_for(0, "x", "y"))
    c = make_texture("wallpaper", 2.0, 2.6, rng_for(1, "x", "y"))
    assert a.shape == (260, 200, 3) and np.array_equal(a, b) and not np.array_equal(a, c)
    with pytest.raises(ValueError, match="texture kind 'marble'"):
        make_texture("marble", 1.0, 1.0, rng_for(0))


def test_obstacle_add_remove_changes_collision_and_rendering(room) -> None:
    pose = (1.0, 1.4, 0.0)
    before = room.reset(pose)
    assert not room.collides(1.7, 1.4)
    oid = room.add_obstacle(size=(0.4, 0.4, 0.8), pose=(1.7, 1.4, 0.3))
    assert room.collides(1.7, 1.4) and room.collides(1.7 - 0.2 - AGENT_RADIUS_M + 0.01, 1.4)
    seen = room.observe()
    assert np.median(seen.depth[190:250, 110:146]) < 0.7  # the box face ~0.5 m ahead
    assert not np.array_equal(seen.rgb, before.rgb)
    room.step("forward")
    obs = room.step("forward")
    assert obs.blocked
    np.testing.assert_allclose(obs.pose, (1.25, 1.4, 0.0), atol=1e-9)
    room.remove_obstacle(oid)
    assert not room.collides(1.7, 1.4)
    after = room.reset(pose)
    assert after.rgb.tobytes() == before.rgb.tobytes()
    with pytest.raises(KeyError, match="obstacle"):
        room.remove_obstacle(oid)


def test_set_light_changes_the_image_not_the_depth(room) -> None:
    pose = (2.5, 2.0, 1.0)
    base = room.reset(pose)
    room.set_light(direction=(-1.0, 0.5, 0.2), ambient=0.3, diffuse=0.7, specular=0.0)
    lit = room.observe()
    room.set_light()
    assert np.abs(base.rgb.astype(int) - lit.rgb.astype(int)).mean() > 5.0
    np.testing.assert_array_equal(base.depth, lit.depth)
    assert room.observe().rgb.tobytes() == base.rgb.tobytes()
    with pytest.raises(ValueError, match="light direction"):
        room.set_light(direction=(0, 0, 0))


def test_unknown_renderer_is_refused() -> None:
    with pytest.raises(ValueError, match="renderer 'vulkan'"):
        make_env("room", renderer="vulkan")


def test_egl_renderer_when_available() -> None:
    """EGL (asked for explicitly) renders the same geometry; run apart, as EGL may abort."""
    import importlib.util
    import subprocess
    import sys

    if importlib.util.find_spec("eglRenderer") is None:
        pytest.skip("pybullet's eglRenderer plugin is not installed")
    code = (
        "import numpy as np\n"
        "from topnav.sim import make_env\n"
        "pose = (2.5, 2.0, 0.3)\n"
        "a = make_env('room', 0, renderer='egl').reset(pose)\n"
        "b = make_env('room', 0).reset(pose)\n"
        "assert a.rgb.shape == b.rgb.shape and a.depth.dtype == np.float32\n"
        "print(float(np.median(np.abs(a.depth - b.depth))))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=240)
    if proc.returncode != 0 and "renderer 'egl'" in proc.stderr:
        pytest.skip("EGL present but unusable here: " + proc.stderr.strip().splitlines()[-1])
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert float(proc.stdout.strip().splitlines()[-1]) < 0.02


def test_large_floors_are_pieces_with_textures_of_their_own() -> None:
    from topnav.sim.world import part_meshes

    hall = next(q for q in build_scene("castle", 0).parts if q.name == "hall-floor")
    pieces = part_meshes(hall)
    assert hall.tile_m == 6.4 and len(pieces) == 4 * 3  # 24 x 16 m in 6.4 m squares
    area = sum(float(np.prod(np.ptp(np.asarray(m.vertices)[:, :2], axis=0))) for m, _, _ in pieces)
    assert area == pytest.approx(24 * 16)


def test_a_corridor_view_does_not_register_to_the_view_metres_further_along() -> None:
    """Periodic floors and walls once registered the castle corridor to itself 6.4 m on
    (one floor texture further) with 70-90 inliers; the robot then skipped keyframes."""
    from topnav.perception.registration import Registrar
    from topnav.sim.world import intrinsics

    reg = Registrar("disk+lightglue")
    with make_env("castle", seed=0) as env:
        views = {x: env.reset((x, y, 0.0)) for x, y in ((5.0, 12.0), (5.5, 12.0),
                                                        (12.0, 12.0), (7.5, 17.75),
                                                        (14.25, 17.75))}
    K = intrinsics()

    def inliers(a: float, b: float) -> int:
        r = reg.register(views[a].rgb, views[a].depth, reg.features(views[b].rgb),
                         views[b].depth, K)
        return r.inliers if r.ok else 0

    assert inliers(5.0, 5.5) > 100  # half a metre on: the true match
    assert inliers(5.0, 12.0) < 30
    assert inliers(7.5, 14.25) < 30
