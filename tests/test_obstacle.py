"""Frontal obstacle test on synthetic depth images (paper 4.3.3)."""

from __future__ import annotations

import numpy as np
import pytest

from topnav.navigation.obstacle import (
    AGENT_RADIUS_M,
    CAMERA_HEIGHT_M,
    MAX_RANGE_M,
    blocking_depth,
    frontal_obstacle,
    turn_away,
)
from topnav.params import D_STEP_M, EPS_DISTANCE_M
from topnav.perception.geometry import intrinsics_from_fov

K = intrinsics_from_fov(256, 256, 90.0)
U, V = np.meshgrid(np.arange(256), np.arange(256))
XR = (U - K[0, 2]) / K[0, 0]  # X / Z per pixel
YR = (V - K[1, 2]) / K[1, 1]  # Y / Z per pixel (down)


def scene(*boxes: tuple, floor: bool = True, far: float = 8.0) -> np.ndarray:
    """Depth of front faces ``(z, x0, x1, h0, h1)`` (depth, lateral span, height span above the
    floor) in front of a far wall, plus the floor plane, for the camera at CAMERA_HEIGHT_M."""
    depth = np.full((256, 256), far, dtype=np.float64)
    if floor:
        with np.errstate(divide="ignore"):
            z_floor = np.where(YR > 0, CAMERA_HEIGHT_M / YR, np.inf)
        depth = np.minimum(depth, z_floor)
    for z, x0, x1, h0, h1 in boxes:
        x = z * XR
        height = CAMERA_HEIGHT_M - z * YR
        hit = (x >= x0) & (x <= x1) & (height >= h0) & (height <= h1)
        depth = np.where(hit, np.minimum(depth, z), depth)
    return depth.astype(np.float32)


def test_blocking_depth_is_front_plus_step_plus_eps() -> None:
    assert blocking_depth() == pytest.approx(AGENT_RADIUS_M + D_STEP_M + EPS_DISTANCE_M)
    assert blocking_depth(lookahead_m=0.0) == pytest.approx(AGENT_RADIUS_M + EPS_DISTANCE_M)


@pytest.mark.parametrize("z, blocked", [(0.30, True), (0.50, True), (0.54, True), (0.56, False),
                                        (1.5, False)])
def test_wall_ahead(z: float, blocked: bool) -> None:
    got, nearest = frontal_obstacle(scene((z, -5, 5, 0, 3)), K)
    assert got is blocked
    assert nearest == pytest.approx(z, abs=1e-6)


def test_floor_and_far_wall_are_free() -> None:
    blocked, nearest = frontal_obstacle(scene(), K)
    assert not blocked
    assert nearest > 1.0  # the nearest corridor point is far floor-free wall / edge of view


def test_floor_does_not_block_with_a_low_camera() -> None:
    # a camera 0.3 m above the floor sees the floor from 0.3 m: it must not count
    z_floor = np.where(YR > 0, 0.3 / np.maximum(YR, 1e-9), 8.0)
    depth = np.minimum(z_floor, 8.0).astype(np.float32)
    assert frontal_obstacle(depth, K, camera_height_m=0.3) == (False, pytest.approx(8.0))
    # the same image read with a wrong, higher camera would call the floor an obstacle
    assert frontal_obstacle(depth, K, camera_height_m=1.0)[0]


def test_box_beside_the_corridor_does_not_block() -> None:
    side = AGENT_RADIUS_M + 0.05 + 0.02
    assert not frontal_obstacle(scene((0.4, side, side + 0.5, 0, 2)), K)[0]
    assert not frontal_obstacle(scene((0.4, -side - 0.5, -side, 0, 2)), K)[0]
    # just inside the corridor's edge: blocked
    assert frontal_obstacle(scene((0.4, side - 0.05, side + 0.5, 0, 2)), K)[0]


def test_overhang_above_the_robot_does_not_block() -> None:
    # a shelf from 1.2 m up, 0.4 m ahead (the camera at 1.0 m sees up to 1.4 m there)
    shelf = scene((0.4, -1, 1, 1.2, 3))
    assert frontal_obstacle(shelf, K)[0]
    assert not frontal_obstacle(shelf, K, max_height_m=1.1)[0]  # a robot 1.1 m tall passes


def test_lookahead_zero_is_the_paper_literal_test() -> None:
    depth = scene((0.4, -1, 1, 0, 3))
    assert frontal_obstacle(depth, K)[0]
    assert not frontal_obstacle(depth, K, lookahead_m=0.0)[0]  # front clearance 0.2 m > 0.1
    assert frontal_obstacle(scene((0.25, -1, 1, 0, 3)), K, lookahead_m=0.0)[0]


def test_invalid_depth_is_ignored_and_min_points() -> None:
    depth = scene()
    depth[100:140, 100:140] = 0.0
    depth[60:70, 120:130] = np.nan
    assert not frontal_obstacle(depth, K)[0]
    depth[128, 128] = 0.3  # one isolated pixel: below min_points
    depth[128, 129] = 0.3
    blocked, nearest = frontal_obstacle(depth, K)
    assert not blocked and nearest == pytest.approx(0.3)
    assert frontal_obstacle(depth, K, min_points=1)[0]
    depth[128, 130] = 0.3
    assert frontal_obstacle(depth, K)[0]


def test_nothing_valid_reports_max_range() -> None:
    assert frontal_obstacle(np.zeros((256, 256), np.float32), K) == (False, MAX_RANGE_M)


def test_eps_distance_moves_the_threshold() -> None:
    depth = scene((0.7, -1, 1, 0, 3))
    assert not frontal_obstacle(depth, K)[0]
    assert frontal_obstacle(depth, K, eps_distance=0.3)[0]


@pytest.mark.parametrize("depth, k, words", [
    (np.zeros((256,), np.float32), K, "depth"),
    (np.zeros((4, 4), np.uint16), K, "float"),
    (np.zeros((4, 4), np.float32), np.eye(2), "K"),
])
def test_bad_input(depth: np.ndarray, k: np.ndarray, words: str) -> None:
    with pytest.raises(ValueError, match=words):
        frontal_obstacle(depth, k)
    with pytest.raises(ValueError, match="eps_distance"):
        frontal_obstacle(np.zeros((4, 4), np.float32), K, eps_distance=-1.0)


def test_real_render_flags_an_obstacle_before_the_robot_hits_it() -> None:
    from topnav.sim import AGENT_RADIUS_M as SIM_RADIUS
    from topnav.sim import CAMERA_HEIGHT_M as SIM_CAMERA
    from topnav.sim import make_env

    assert (SIM_RADIUS, SIM_CAMERA) == (AGENT_RADIUS_M, CAMERA_HEIGHT_M)  # defaults = the sim
    with make_env("room", seed=0) as env:
        route = next(iter(env.routes.values()))
        x, y, yaw = route.start
        env.add_obstacle(size=(0.4, 0.4, 0.8),
                         pose=(x + 1.6 * np.cos(yaw), y + 1.6 * np.sin(yaw), 0.0))
        obs = env.reset(route.start)
        assert not frontal_obstacle(obs.depth, env.intrinsics)[0]
        for _ in range(8):
            blocked, nearest = frontal_obstacle(obs.depth, env.intrinsics)
            if blocked:
                break
            assert not env.forward_blocked()  # not flagged: the step must be free
            obs = env.step("forward")
            assert not obs.blocked
        assert blocked and nearest < blocking_depth()


@pytest.mark.parametrize("span, away", [((-0.6, -0.21), "right"), ((0.21, 0.6), "left")])
def test_a_corner_grazing_one_side_is_cleared_by_one_turn_away(span: tuple, away: str) -> None:
    depth = scene((0.4, *span, 0, 2))
    assert frontal_obstacle(depth, K)[0]
    assert turn_away(depth, K) == away


def test_no_turn_clears_a_wall_ahead_nor_a_gap_between_two_boxes() -> None:
    assert turn_away(scene((0.4, -5, 5, 0, 3)), K) is None
    # One box grazes the corridor's left edge; turning right swings the other one into it.
    gap = scene((0.4, -0.6, -0.21, 0, 2), (0.4, 0.27, 0.6, 0, 2))
    assert frontal_obstacle(gap, K)[0]
    assert turn_away(gap, K) is None


def test_a_clear_way_asks_for_no_turn() -> None:
    assert turn_away(scene(), K) is None
    assert turn_away(scene((0.4, -0.6, -0.21, 0, 2)), K, theta_step_deg=0.0) is None
