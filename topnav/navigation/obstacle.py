"""Frontal obstacle test on the depth image (paper section 4.3.3, "Obstacle Detection").

The paper flags an obstacle when "any point within a predefined threshold distance
eps_distance is found directly ahead". Our agent is a disc of radius ``agent_radius_m`` with
the camera at its centre and moves in steps of ``d_step`` (0.25 m), so the test answers the
question the planner needs: *would the next forward step bring the robot's front within
eps_distance of something?*

- "Directly ahead" is the corridor the disc sweeps when it drives straight: camera-frame points
  with ``|X| <= agent_radius_m + lateral_margin_m`` whose height above the floor
  (``camera_height_m - Y``, OpenCV y points down) lies in ``[floor_margin_m, max_height_m]``
  (the floor itself and anything the robot passes under do not block).
- The robot's front is taken as flat at ``agent_radius_m`` ahead of the camera (conservative
  for a disc). After a step of ``lookahead_m`` its clearance to a point at depth Z is
  ``Z - agent_radius_m - lookahead_m``; the frame is blocked when at least ``min_points`` corridor
  points have a clearance below ``eps_distance``, i.e. ``Z < agent_radius_m + lookahead_m +
  eps_distance`` (0.55 m with the defaults). ``lookahead_m=0`` gives the paper's literal test
  measured from the robot's front.
- Invalid depth (0, negative, NaN) is ignored.

Where a frame is blocked, :func:`turn_away` says which one-step turn (``THETA_STEP_DEG``)
would leave the same points out of the corridor, judged from the turned heading: an obstacle
that grazes the corridor's edge (a corner beside the path) is passed after such a turn,
which the navigator takes before it gives up on the edge (its rule 1).

Blind zone: with a 90 degree vertical field of view the camera sees a point of height ``h`` only
from depth ``(camera_height_m - h) / 0.996`` on (``cy / fy``), so with the sim's camera at 1.0 m
an obstacle lower than ~0.45 m is out of sight before it comes within the blocking depth, and
nothing beside the disc's front edge is visible below ~0.25 m depth. Such obstacles are left to
the robot's own refusal of a colliding move (the sim's ``blocked``, which the navigator treats
as a bump).

``agent_radius_m`` and ``camera_height_m`` default to the sim's agent (topnav.sim
AGENT_RADIUS_M, CAMERA_HEIGHT_M); a different robot passes its own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from topnav.params import D_STEP_M, EPS_DISTANCE_M, THETA_STEP_DEG

AGENT_RADIUS_M = 0.2
CAMERA_HEIGHT_M = 1.0
LATERAL_MARGIN_M = 0.05
FLOOR_MARGIN_M = 0.05
MAX_HEIGHT_M = 2.0
MIN_POINTS = 3
# Reported as nearest_m when the corridor holds no valid point (messages need a finite value).
MAX_RANGE_M = 50.0


def blocking_depth(eps_distance: float = EPS_DISTANCE_M, agent_radius_m: float = AGENT_RADIUS_M,
                   lookahead_m: float = D_STEP_M) -> float:
    """Depth (m, camera frame) below which a corridor point blocks the next forward step."""
    return agent_radius_m + lookahead_m + eps_distance


@dataclass(frozen=True)
class Corridor:
    """What the frontal test keeps clear: the robot's disc, its camera and the margins (see the
    module text); checked on construction."""

    eps_distance: float = EPS_DISTANCE_M
    agent_radius_m: float = AGENT_RADIUS_M
    lateral_margin_m: float = LATERAL_MARGIN_M
    lookahead_m: float = D_STEP_M
    camera_height_m: float = CAMERA_HEIGHT_M
    floor_margin_m: float = FLOOR_MARGIN_M
    max_height_m: float = MAX_HEIGHT_M
    min_points: int = MIN_POINTS

    def __post_init__(self) -> None:
        for name in ("eps_distance", "agent_radius_m", "lateral_margin_m", "lookahead_m"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"{name} must be a finite distance >= 0, got {value}")
        if not self.floor_margin_m < self.max_height_m:
            raise ValueError(f"floor_margin_m ({self.floor_margin_m}) must be below "
                             f"max_height_m ({self.max_height_m})")
        if self.min_points < 1:
            raise ValueError(f"min_points must be >= 1, got {self.min_points}")

    @property
    def half_width_m(self) -> float:
        return self.agent_radius_m + self.lateral_margin_m

    @property
    def blocking_depth_m(self) -> float:
        return blocking_depth(self.eps_distance, self.agent_radius_m, self.lookahead_m)

    def points(self, depth: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The frame's valid points that can block (between the floor margin and the robot's
        height) as lateral X and depth Z (m, camera frame: x right, z forward)."""
        depth = np.asarray(depth)
        if depth.ndim != 2 or depth.size == 0 or depth.dtype.kind != "f":
            raise ValueError(f"depth must be a non-empty (H, W) float map in metres, got "
                             f"{depth.dtype} {depth.shape}")
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise ValueError(f"K must be a finite (3, 3) intrinsics matrix with fx, fy > 0, "
                             f"got {K!r}")
        h, w = depth.shape
        z = depth.astype(np.float64)
        with np.errstate(invalid="ignore"):
            valid = np.isfinite(z) & (z > 0)
        x_ratio = np.broadcast_to((np.arange(w) - K[0, 2]) / K[0, 0], (h, w))[valid]
        y_ratio = np.broadcast_to(((np.arange(h) - K[1, 2]) / K[1, 1])[:, None], (h, w))[valid]
        z = z[valid]
        height = self.camera_height_m - z * y_ratio
        solid = (height >= self.floor_margin_m) & (height <= self.max_height_m)
        return (z * x_ratio)[solid], z[solid]

    def frontal(self, x: np.ndarray, z: np.ndarray) -> tuple[bool, float]:
        """:func:`frontal_obstacle` on a frame's :meth:`points`."""
        ahead = z[np.abs(x) <= self.half_width_m]
        if ahead.size == 0:
            return False, MAX_RANGE_M
        blocked = int(np.count_nonzero(ahead < self.blocking_depth_m)) >= self.min_points
        return bool(blocked), float(min(ahead.min(), MAX_RANGE_M))

    def turn_away(self, x: np.ndarray, z: np.ndarray,
                  theta_step_deg: float = THETA_STEP_DEG) -> str | None:
        """:func:`turn_away` on a frame's :meth:`points`."""
        theta = math.radians(theta_step_deg)
        clear = []
        for turn, sign in (("left", -1.0), ("right", 1.0)):
            # The points in the frame of the turned camera (x right, z forward).
            x_turned = x * math.cos(theta) - sign * z * math.sin(theta)
            z_turned = sign * x * math.sin(theta) + z * math.cos(theta)
            hits = ((np.abs(x_turned) <= self.half_width_m) & (z_turned > 0)
                    & (z_turned < self.blocking_depth_m))
            if int(np.count_nonzero(hits)) < self.min_points:
                clear.append(turn)
        if len(clear) < 2:
            return clear[0] if clear else None
        blocking = (np.abs(x) <= self.half_width_m) & (z < self.blocking_depth_m)
        if not blocking.any():
            return None  # nothing to turn away from
        # Away from the side of the nearest blocking point (OpenCV x: right > 0).
        return "right" if x[blocking][np.argmin(z[blocking])] < 0 else "left"


def frontal_obstacle(
    depth: np.ndarray,
    K: np.ndarray,
    eps_distance: float = EPS_DISTANCE_M,
    **corridor: Any,
) -> tuple[bool, float]:
    """(blocked, nearest_m): is a forward step unsafe, and the nearest corridor depth in metres.

    ``depth`` (H, W) metres, 0/NaN invalid; ``K`` (3, 3) intrinsics; ``corridor``: the other
    fields of :class:`Corridor` (the robot's size, its camera's height, the margins).
    ``nearest_m`` is the smallest depth Z of a valid corridor point, or :data:`MAX_RANGE_M`
    when there is none.
    """
    c = Corridor(eps_distance, **corridor)
    return c.frontal(*c.points(depth, K))


def turn_away(
    depth: np.ndarray,
    K: np.ndarray,
    eps_distance: float = EPS_DISTANCE_M,
    theta_step_deg: float = THETA_STEP_DEG,
    **corridor: Any,
) -> str | None:
    """The one-step turn (``"left"`` / ``"right"``) after which this frame's points leave the
    corridor clear (:func:`frontal_obstacle`'s test on them, seen from the turned heading), or
    None when neither does. Where both do, the turn away from the side of the nearest blocking
    point. An obstacle that only grazes the corridor (a corner beside the path) is passed
    with one such turn; one straight ahead is not.
    """
    c = Corridor(eps_distance, **corridor)
    return c.turn_away(*c.points(depth, K), theta_step_deg)
