"""Relative pose of an RGB-D observation to a keyframe (paper section 3.2, Algorithm A1).

``relative_pose`` matches the observed frame's features (source) with the keyframe's (target),
back-projects the matches with each frame's own K and depth (``key_K``: the keyframe's, when
its camera is not the observation's), and fits ``T_key_obs``
(``p_key = R @ p_obs + t``, see :mod:`topnav.perception.geometry` for the conventions):

- ``mode="paper"``: Algorithm A1 exactly, one Kabsch/SVD fit on every match with valid depth in
  both frames, RMSE over those matches.
- ``mode="robust"`` (default): matches with invalid depth dropped; seeded RANSAC over 3-point
  Kabsch fits, scored by MSAC (truncated squared residuals) with an inlier threshold in metres;
  refit on the inliers (repeated while the inlier set changes); RMSE over the final inliers.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from topnav.perception import geometry
from topnav.perception.backends import DEFAULT_BACKEND, make_backend
from topnav.perception.features import FeatureBackend, Features

MODES: tuple[str, ...] = ("paper", "robust")

DEFAULTS: dict[str, Any] = {
    "min_matches": 8,  # matches with valid depth needed to try a fit (both modes)
    "min_inliers": 8,  # robust mode: inliers needed for ok
    "inlier_threshold_m": 0.05,  # robust mode: |R p_obs + t - p_key| below this is an inlier
    "ransac_iterations": 1000,  # robust mode: most hypotheses drawn
    "ransac_confidence": 0.999,  # robust mode: adaptive stop once this sure of an all-inlier sample
    "refine_iterations": 5,  # robust mode: most refits on the inlier set
    "min_sample_area_m2": 1e-4,  # robust mode: skip near-collinear 3-point samples
}

_BATCH = 128  # RANSAC hypotheses evaluated per vectorised batch


@dataclass
class RelativePose:
    """T_key_obs with its registration error; R = I, t = 0 and rmse = inf when not ok."""

    R: np.ndarray
    t: np.ndarray
    q: np.ndarray
    rmse: float
    matches: int
    inliers: int
    ok: bool
    reason: str = ""

    @property
    def ahead(self) -> float:
        """Forward distance (m) of the keyframe in front of the robot (offset z)."""
        return geometry.ahead_and_lateral(self.R, self.t)[0]

    @property
    def lateral(self) -> float:
        """Off-axis distance (m) of the keyframe from the robot: norm(offset x, offset y)."""
        return geometry.ahead_and_lateral(self.R, self.t)[1]

    @property
    def yaw(self) -> float:
        """Robot heading minus keyframe heading (rad), positive = robot looks further left."""
        return geometry.yaw_from_matrix(self.R)

    def as_vector(self) -> np.ndarray:
        """The navigator's input [x, y, z, q0, q1, q2, q3, rmse] (paper section 5.2.1)."""
        return np.array([*self.t, *self.q, self.rmse], dtype=np.float64)

    def inverse(self) -> RelativePose:
        """T_obs_key: the same fit seen from the other frame (same error and matches)."""
        R = self.R.T
        return RelativePose.from_fit(R, -R @ self.t, self.rmse, self.matches, self.inliers)

    def seen_from(self, T_key_view: np.ndarray | None) -> RelativePose:
        """This pose (T_view_obs, registered against a view) in the frame the view was
        taken from (``T_key_view``, 4 x 4: T_key_obs = T_key_view T_view_obs; None: the view
        is the keyframe itself). A failed fit stays failed."""
        if T_key_view is None or not self.ok:
            return self
        T = np.asarray(T_key_view, np.float64)
        R = T[:3, :3] @ self.R
        return RelativePose(R, T[:3, :3] @ self.t + T[:3, 3], geometry.quat_from_matrix(R),
                            self.rmse, self.matches, self.inliers, self.ok, self.reason)

    @classmethod
    def failed(cls, matches: int, inliers: int, reason: str) -> RelativePose:
        return cls(np.eye(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), math.inf,
                   matches, inliers, False, reason)

    @classmethod
    def from_tq(cls, t: np.ndarray, q: np.ndarray, rmse: float, matches: int = 0,
                inliers: int = 0, ok: bool = True, reason: str = "") -> RelativePose:
        """Rebuild a pose from its translation and quaternion (e.g. a received message)."""
        return cls(geometry.matrix_from_quat(q), np.asarray(t, float), np.asarray(q, float),
                   float(rmse), int(matches), int(inliers), bool(ok), reason)

    @classmethod
    def from_fit(cls, R: np.ndarray, t: np.ndarray, err: float, matches: int,
                 inliers: int) -> RelativePose:
        return cls(R, t, geometry.quat_from_matrix(R), err, matches, inliers, True, "")


def _check_depth(name: str, depth: np.ndarray, features: Features) -> np.ndarray:
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"{name} must be a 2-D (H, W) depth map in metres, got {depth.shape}")
    w, h = features.image_size
    if depth.shape != (h, w):
        raise ValueError(
            f"{name} has shape {depth.shape} but its features come from a {w}x{h} image"
        )
    return depth


def _merge_config(config: dict[str, Any] | None) -> dict[str, Any]:
    unknown = set(config or {}) - set(DEFAULTS)
    if unknown:
        raise ValueError(
            f"unknown registration config keys {sorted(unknown)}; known {sorted(DEFAULTS)}"
        )
    return {**DEFAULTS, **(config or {})}


def ransac_kabsch(
    P_obs: np.ndarray, P_key: np.ndarray, seed: int = 0, config: dict[str, Any] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeded RANSAC over 3-point Kabsch fits, then refits on the inliers.

    Returns (R, t, inlier mask). The mask is empty (all False) when no sample was usable.
    """
    c = _merge_config(config)
    n = len(P_obs)
    thr2 = float(c["inlier_threshold_m"]) ** 2
    rng = np.random.default_rng(seed)
    best_cost, best = math.inf, None
    needed, drawn = int(c["ransac_iterations"]), 0
    log_fail = math.log(1.0 - float(c["ransac_confidence"]))
    while drawn < needed:
        idx = rng.integers(0, n, size=(_BATCH, 3))
        drawn += _BATCH
        distinct = (idx[:, 0] != idx[:, 1]) & (idx[:, 0] != idx[:, 2]) & (idx[:, 1] != idx[:, 2])
        S_obs, S_key = P_obs[idx], P_key[idx]
        area = 0.5 * np.linalg.norm(
            np.cross(S_obs[:, 1] - S_obs[:, 0], S_obs[:, 2] - S_obs[:, 0]), axis=1
        )
        usable = distinct & (area > float(c["min_sample_area_m2"]))
        if not usable.any():
            continue
        R, t = geometry.kabsch_batch(S_obs[usable], S_key[usable])
        r2 = np.sum((np.einsum("bij,nj->bni", R, P_obs) + t[:, None] - P_key) ** 2, axis=2)
        cost = np.minimum(r2, thr2).sum(axis=1)  # MSAC: inliers count by residual, outliers by thr
        k = int(np.argmin(cost))
        if cost[k] < best_cost:
            best_cost, best = float(cost[k]), (R[k], t[k])
            w = float(np.mean(r2[k] < thr2))
            # Adaptive stop: enough draws to have hit an all-inlier sample with the confidence.
            if w >= 1.0:
                needed = min(needed, drawn)
            elif w > 0.0:
                needed = min(needed, int(math.ceil(log_fail / math.log(1.0 - w**3))))
    if best is None:
        return np.eye(3), np.zeros(3), np.zeros(n, dtype=bool)
    R, t = best
    inliers = geometry.residuals(R, t, P_obs, P_key) ** 2 < thr2
    for _ in range(int(c["refine_iterations"])):
        if inliers.sum() < 3:
            break
        R, t = geometry.kabsch(P_obs[inliers], P_key[inliers])
        refit = geometry.residuals(R, t, P_obs, P_key) ** 2 < thr2
        if np.array_equal(refit, inliers):
            break
        inliers = refit
    return R, t, inliers


def relative_pose(
    obs: Features,
    obs_depth: np.ndarray,
    key: Features,
    key_depth: np.ndarray,
    K: np.ndarray,
    backend: FeatureBackend,
    mode: str = "robust",
    seed: int = 0,
    config: dict[str, Any] | None = None,
    key_K: np.ndarray | None = None,
) -> RelativePose:
    """T_key_obs of the observed frame (source) relative to the keyframe (target)."""
    return relative_pose_and_inliers(obs, obs_depth, key, key_depth, K, backend, mode, seed,
                                     config, key_K=key_K)[0]


def relative_pose_and_inliers(
    obs: Features,
    obs_depth: np.ndarray,
    key: Features,
    key_depth: np.ndarray,
    K: np.ndarray,
    backend: FeatureBackend,
    mode: str = "robust",
    seed: int = 0,
    config: dict[str, Any] | None = None,
    timings: dict[str, float] | None = None,
    key_K: np.ndarray | None = None,
) -> tuple[RelativePose, np.ndarray, np.ndarray]:
    """:func:`relative_pose` and the pixels of the matches the fit kept: ``(pose, uv_obs
    (n, 2), uv_key (n, 2))``; none when the registration failed (``paper`` mode keeps every
    match with valid depth). ``timings``, when given, gets the seconds spent in
    ``matching`` and in the ``fit`` (back-projection, Kabsch or RANSAC), for the stage
    budget. ``K`` is the observation's intrinsics, ``key_K`` the keyframe's (None: ``K``)."""
    if mode not in MODES:
        raise ValueError(f"registration mode must be one of {MODES}, got {mode!r}")
    c = _merge_config(config)
    obs_depth = _check_depth("obs_depth", obs_depth, obs)
    key_depth = _check_depth("key_depth", key_depth, key)

    start = time.perf_counter()
    m = backend.match(obs, key)
    matched = time.perf_counter()
    try:
        return _fit(m, obs, obs_depth, key, key_depth, K, K if key_K is None else key_K, mode,
                    seed, c)
    finally:
        if timings is not None:
            timings["matching"] = matched - start
            timings["fit"] = time.perf_counter() - matched


def _fit(m: Any, obs: Features, obs_depth: np.ndarray, key: Features, key_depth: np.ndarray,
         K: np.ndarray, key_K: np.ndarray, mode: str, seed: int, c: dict[str, Any]
         ) -> tuple[RelativePose, np.ndarray, np.ndarray]:
    uv_obs, uv_key = m.points(obs, key)
    P_obs, valid_obs = geometry.backproject(uv_obs, obs_depth, K)
    P_key, valid_key = geometry.backproject(uv_key, key_depth, key_K)
    valid = valid_obs & valid_key
    P_obs, P_key = P_obs[valid], P_key[valid]
    uv_obs, uv_key = uv_obs[valid], uv_key[valid]
    none = np.zeros((0, 2))
    n = len(P_obs)
    need = max(3, int(c["min_matches"]))
    if n < need:
        return RelativePose.failed(
            len(m), 0, f"too few matches: {n} with valid depth of {len(m)} matched, need {need}"
        ), none, none
    if mode == "paper":
        R, t = geometry.kabsch(P_obs, P_key)
        return (RelativePose.from_fit(R, t, geometry.rmse(R, t, P_obs, P_key), len(m), n),
                uv_obs, uv_key)

    R, t, inliers = ransac_kabsch(P_obs, P_key, seed=seed, config=c)
    count = int(inliers.sum())
    need = max(3, int(c["min_inliers"]))
    if count < need:
        return RelativePose.failed(
            len(m), count,
            f"too few inliers: {count} of {n} matches within {c['inlier_threshold_m']} m, "
            f"need {need}",
        ), none, none
    err = geometry.rmse(R, t, P_obs[inliers], P_key[inliers])
    return (RelativePose.from_fit(R, t, err, len(m), count), uv_obs[inliers],
            uv_key[inliers])


def spread_matches(uv_obs: np.ndarray, uv_key: np.ndarray, most: int) -> np.ndarray:
    """At most ``most`` of the matches, evenly spread over them (not the first ones: they
    cluster by detector order), as float32 rows (u, v in the frame, u, v in the keyframe)."""
    pick = np.linspace(0, len(uv_obs) - 1, min(len(uv_obs), most)).astype(int)
    return np.hstack([uv_obs[pick], uv_key[pick]]).astype(np.float32)


class Registrar:
    """A feature backend, a mode and a config: registers observations against keyframes.

    Keyframe features come from :meth:`features` once and are reused by the caller.
    """

    def __init__(
        self,
        backend: str | FeatureBackend = DEFAULT_BACKEND,
        mode: str = "robust",
        config: dict[str, Any] | None = None,
        backend_config: dict[str, Any] | None = None,
        seed: int = 0,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"registration mode must be one of {MODES}, got {mode!r}")
        self.config = _merge_config(config)
        if isinstance(backend, str):
            backend = make_backend(backend, backend_config)
        self.backend = backend
        self.mode = mode
        self.seed = seed

    def features(self, rgb: np.ndarray) -> Features:
        """Features of one RGB image (uint8 H x W x 3)."""
        return self.backend.extract(rgb)

    def register_features(self, obs_features: Features, obs_depth: np.ndarray,
                          key_features: Features, key_depth: np.ndarray, K: np.ndarray,
                          timings: dict[str, float] | None = None,
                          key_K: np.ndarray | None = None) -> RelativePose:
        """T_key_obs from already extracted observation features (``timings``, ``key_K``: see
        :func:`relative_pose_and_inliers`)."""
        return relative_pose_and_inliers(obs_features, obs_depth, key_features, key_depth, K,
                                         self.backend, mode=self.mode, seed=self.seed,
                                         config=self.config, timings=timings, key_K=key_K)[0]

    def register(self, obs_rgb: np.ndarray | Features, obs_depth: np.ndarray,
                 key_features: Features, key_depth: np.ndarray, K: np.ndarray,
                 timings: dict[str, float] | None = None,
                 key_K: np.ndarray | None = None) -> RelativePose:
        """T_key_obs of an observed RGB-D frame relative to a keyframe's cached features.

        obs_rgb is the observed image, or its features when they were already extracted (one
        observation registered against several keyframes, as in localization). ``K`` is the
        observation's intrinsics, ``key_K`` the keyframe's (None: the same camera).
        """
        obs = obs_rgb if isinstance(obs_rgb, Features) else self.features(obs_rgb)
        return self.register_features(obs, obs_depth, key_features, key_depth, K, timings,
                                      key_K)

    def register_with_inliers(self, obs_features: Features, obs_depth: np.ndarray,
                              key_features: Features, key_depth: np.ndarray, K: np.ndarray,
                              key_K: np.ndarray | None = None,
                              timings: dict[str, float] | None = None,
                              ) -> tuple[RelativePose, np.ndarray, np.ndarray]:
        """:meth:`register_features` and the pixels of the inlier matches (to draw them)."""
        return relative_pose_and_inliers(obs_features, obs_depth, key_features, key_depth, K,
                                         self.backend, mode=self.mode, seed=self.seed,
                                         config=self.config, timings=timings, key_K=key_K)
