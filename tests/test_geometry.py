"""Pinhole back-projection, Kabsch (paper A1), quaternions, yaw and the ahead/lateral convention."""

from __future__ import annotations

import math

import numpy as np
import pytest

from topnav.params import HFOV_DEG, IMAGE_SIZE
from topnav.perception import geometry as g


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    return g.matrix_from_quat(q)


def camera_in_world(x: float, y: float, yaw: float) -> np.ndarray:
    """4x4 T_world_cam of the sim's camera: world z up, camera looks along the robot's heading."""
    forward = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    down = np.array([0.0, 0.0, -1.0])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([right, down, forward])
    T[:3, 3] = [x, y, 0.5]
    return T


def test_intrinsics_from_fov() -> None:
    K = g.intrinsics_from_fov(IMAGE_SIZE, IMAGE_SIZE, HFOV_DEG)
    assert K.dtype == np.float64
    np.testing.assert_allclose(K, [[128, 0, 127.5], [0, 128, 127.5], [0, 0, 1]], atol=1e-12)
    with pytest.raises(ValueError, match="hfov_deg"):
        g.intrinsics_from_fov(256, 256, 180.0)


def test_backproject_matches_pinhole_and_flags_invalid() -> None:
    K = g.intrinsics_from_fov(256, 256, 90.0)
    depth = np.full((256, 256), 2.0, dtype=np.float32)
    depth[10, 20] = 0.0
    depth[11, 20] = np.nan
    uv = np.array([[127.5, 127.5], [255.0, 127.5], [20.2, 9.8], [20.0, 11.0], [-1.0, 5.0],
                   [3.0, 256.0], [0.4, 0.4]])
    P, valid = g.backproject(uv, depth, K)
    np.testing.assert_array_equal(valid, [True, True, False, False, False, False, True])
    np.testing.assert_allclose(P[0], [0.0, 0.0, 2.0])
    np.testing.assert_allclose(P[1], [2.0 * 127.5 / 128, 0.0, 2.0])
    np.testing.assert_allclose(P[6], [2.0 * (0.4 - 127.5) / 128, 2.0 * (0.4 - 127.5) / 128, 2.0])
    assert np.all(np.isnan(P[~valid]))
    # Reprojecting a valid point gives its pixel back.
    proj = K @ P[1]
    np.testing.assert_allclose(proj[:2] / proj[2], uv[1])
    with pytest.raises(ValueError, match="uv"):
        g.backproject(np.zeros((3, 3)), depth, K)
    with pytest.raises(ValueError, match="depth"):
        g.backproject(uv, depth[None], K)


def test_kabsch_exact_on_noise_free_points() -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        R_true = random_rotation(rng)
        t_true = rng.normal(size=3)
        P_obs = rng.uniform(-2, 2, size=(50, 3)) + [0, 0, 3]
        P_key = P_obs @ R_true.T + t_true
        R, t = g.kabsch(P_obs, P_key)
        np.testing.assert_allclose(R, R_true, atol=1e-9)
        np.testing.assert_allclose(t, t_true, atol=1e-9)
        assert g.rmse(R, t, P_obs, P_key) < 1e-9


def test_kabsch_reflection_fix() -> None:
    """Coplanar points leave the sign of V's last column free: without the fix, V U^T can be a
    reflection. Find such a case and check the fix still returns the exact rotation."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        R_true = random_rotation(rng)
        t_true = rng.normal(size=3)
        P_obs = np.column_stack([rng.uniform(-1, 1, (30, 2)), np.full(30, 2.0)])  # plane z = 2
        P_key = P_obs @ R_true.T + t_true
        H = (P_obs - P_obs.mean(0)).T @ (P_key - P_key.mean(0))
        U, _, Vt = np.linalg.svd(H)
        if np.linalg.det(Vt.T @ U.T) < 0:
            break
    else:
        pytest.fail("no planar case needed the reflection fix")
    R, t = g.kabsch(P_obs, P_key)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(R, R_true, atol=1e-9)
    np.testing.assert_allclose(t, t_true, atol=1e-9)


def test_kabsch_batch_agrees_with_kabsch() -> None:
    rng = np.random.default_rng(3)
    A = rng.normal(size=(16, 3, 3))
    B = rng.normal(size=(16, 3, 3))
    R, t = g.kabsch_batch(A, B)
    for i in range(16):
        Ri, ti = g.kabsch(A[i], B[i])
        np.testing.assert_allclose(R[i], Ri, atol=1e-9)
        np.testing.assert_allclose(t[i], ti, atol=1e-9)


def test_kabsch_and_rmse_reject_bad_input() -> None:
    with pytest.raises(ValueError, match="at least 3"):
        g.kabsch(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="shape"):
        g.kabsch(np.zeros((5, 3)), np.zeros((4, 3)))
    bad = np.ones((4, 3))
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        g.kabsch(bad, np.ones((4, 3)))


def test_rmse_value() -> None:
    P = np.array([[0.0, 0, 1], [1, 0, 1], [0, 1, 1], [1, 1, 1]])
    Q = P + [[0.3, 0, 0], [0, 0.4, 0], [0, 0, 0], [0, 0, 0]]
    assert g.rmse(np.eye(3), np.zeros(3), P, Q) == pytest.approx(math.sqrt((0.09 + 0.16) / 4))


def test_quaternion_hamilton_w_first_and_round_trip() -> None:
    a = 0.7
    Rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    np.testing.assert_allclose(g.quat_from_matrix(Rx), [math.cos(a / 2), math.sin(a / 2), 0, 0])
    Rz90 = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    s = math.sqrt(0.5)
    np.testing.assert_allclose(g.quat_from_matrix(Rz90), [s, 0, 0, s], atol=1e-12)
    np.testing.assert_allclose(g.matrix_from_quat([s, 0, 0, s]), Rz90, atol=1e-12)
    # Hamilton product of rotations equals the matrix product.
    rng = np.random.default_rng(5)
    cases = [random_rotation(rng) for _ in range(50)]
    cases += [np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1]), np.eye(3)]
    for R in cases:
        q = g.quat_from_matrix(R)
        assert q[0] >= 0
        assert np.linalg.norm(q) == pytest.approx(1.0)
        np.testing.assert_allclose(g.matrix_from_quat(q), R, atol=1e-12)
        np.testing.assert_allclose(g.matrix_from_quat(-q), R, atol=1e-12)
    with pytest.raises(ValueError, match="rotation"):
        g.quat_from_matrix(np.diag([1.0, 1, -1]))
    with pytest.raises(ValueError, match="quaternion"):
        g.matrix_from_quat(np.zeros(4))


def test_yaw_sign_positive_is_left_turn() -> None:
    # A rotation of +a about the OpenCV y axis (down) turns the camera right: yaw -a.
    assert g.yaw_from_matrix(g.rotation_y(0.3)) == pytest.approx(-0.3)
    assert g.yaw_from_matrix(g.rotation_y(-0.3)) == pytest.approx(0.3)
    # With sim poses: T_key_obs of an observation turned CCW (left) from the keyframe has yaw > 0
    # equal to the world yaw difference.
    for yaw_key, yaw_obs in [(0.0, 0.4), (1.0, 0.2), (3.0, -3.0), (-2.0, -1.5)]:
        T = np.linalg.inv(camera_in_world(1, 2, yaw_key)) @ camera_in_world(1.3, 2.1, yaw_obs)
        diff = math.remainder(yaw_obs - yaw_key, 2 * math.pi)
        assert g.yaw_from_matrix(T[:3, :3]) == pytest.approx(diff)
    assert g.rotation_angle_deg(g.rotation_y(math.radians(25))) == pytest.approx(25)


def test_keyframe_offset_ahead_and_lateral() -> None:
    # Robot at the origin looking along +x; keyframe 1 m ahead and 0.5 m to the left (+y).
    T_w_obs = camera_in_world(0, 0, 0.0)
    T_w_key = camera_in_world(1.0, 0.5, 0.3)
    T = np.linalg.inv(T_w_key) @ T_w_obs
    R, t = T[:3, :3], T[:3, 3]
    offset = g.keyframe_offset(R, t)
    np.testing.assert_allclose(offset, [-0.5, 0.0, 1.0], atol=1e-12)  # left is -x in the camera
    ahead, lateral = g.ahead_and_lateral(R, t)
    assert ahead == pytest.approx(1.0)
    assert lateral == pytest.approx(0.5)
    # A keyframe behind the robot is negative ahead.
    T = np.linalg.inv(camera_in_world(-0.8, 0, 0.0)) @ T_w_obs
    assert g.ahead_and_lateral(T[:3, :3], T[:3, 3])[0] == pytest.approx(-0.8)
