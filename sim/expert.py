"""The scripted expert that stands in for the human driver, and the retrace labeller.

Both are pure functions of poses: turn until the target lies within half a turn
step of the heading, then drive forward.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from topnav.params import D_STEP_M, THETA_STEP_RAD
from topnav.sim.scenes import Route
from topnav.sim.world import Env, Observation, move, wrap_angle

WAYPOINT_REACHED_M = D_STEP_M / 2  # 0.125 m: a waypoint counts as reached this close
ALIGNED_RAD = THETA_STEP_RAD / 2  # 5 deg: facing the target closely enough to go forward


@dataclass
class Step:
    """One step of a drive: the action taken and the observation after it."""

    action: str
    obs: Observation


def _turn_or_forward(x: float, y: float, yaw: float, tx: float, ty: float) -> str:
    err = wrap_angle(math.atan2(ty - y, tx - x) - yaw)
    if err > ALIGNED_RAD:
        return "left"
    if err < -ALIGNED_RAD:
        return "right"
    return "forward"


def expert_action(pose: Sequence[float] | np.ndarray,
                  waypoints: Sequence[Sequence[float]], index: int) -> tuple[str, int]:
    """Next action towards ``waypoints[index]`` and the (possibly advanced) index.

    A waypoint is reached within WAYPOINT_REACHED_M, or when it is less than a step
    away and behind the agent (a forward step overshot it sideways). After the last
    waypoint the action is "finish".
    """
    x, y, yaw = (float(v) for v in np.asarray(pose, float).reshape(3))
    while index < len(waypoints):
        tx, ty = (float(v) for v in waypoints[index])
        dist = math.hypot(tx - x, ty - y)
        behind = abs(wrap_angle(math.atan2(ty - y, tx - x) - yaw)) > math.pi / 2
        if dist <= WAYPOINT_REACHED_M or (dist < D_STEP_M and behind):
            index += 1
            continue
        return _turn_or_forward(x, y, yaw, tx, ty), index
    return "finish", index


def keyframe_reached(pose: Sequence[float] | np.ndarray,
                     key_pose: Sequence[float] | np.ndarray) -> bool:
    """The keyframe's place is reached: within WAYPOINT_REACHED_M of its (x, y), or less than a
    step away and past it along the keyframe's own heading (a forward step went by it)."""
    x, y, _ = (float(v) for v in np.asarray(pose, float).reshape(3))
    kx, ky, kyaw = (float(v) for v in np.asarray(key_pose, float).reshape(3))
    dist = math.hypot(kx - x, ky - y)
    past = (x - kx) * math.cos(kyaw) + (y - ky) * math.sin(kyaw) >= 0.0
    return dist <= WAYPOINT_REACHED_M or (dist < D_STEP_M and past)


def retrace_action(pose: Sequence[float] | np.ndarray,
                   key_pose: Sequence[float] | np.ndarray) -> str:
    """Ground-truth label for path retracing (paper 4.1.3).

    Once the keyframe's place is reached (:func:`keyframe_reached`): turn until the heading is
    within 5 deg of the keyframe's, then "update" (its view is reached, not only its place:
    keyframes taken while the teacher turned in place share one position). Before: turn
    towards the keyframe's position until within 5 deg of it, else "forward".
    """
    x, y, yaw = (float(v) for v in np.asarray(pose, float).reshape(3))
    kx, ky, kyaw = (float(v) for v in np.asarray(key_pose, float).reshape(3))
    if keyframe_reached(pose, key_pose):
        err = wrap_angle(kyaw - yaw)
        if err > ALIGNED_RAD:
            return "left"
        if err < -ALIGNED_RAD:
            return "right"
        return "update"
    return _turn_or_forward(x, y, yaw, kx, ky)


def drive_route(env: Env, route: Route, max_steps: int = 5000) -> list[Step]:
    """Drive ``route`` with the expert from its start; returns every step.

    The first step has action "reset" (the start frame), the last "finish". A blocked
    forward step or more than ``max_steps`` steps raise RuntimeError.
    """
    steps = [Step("reset", env.reset(route.start))]
    index = 0
    for _ in range(max_steps):
        action, index = expert_action(env.pose, route.waypoints, index)
        obs = env.step(action)
        steps.append(Step(action, obs))
        if obs.blocked:
            raise RuntimeError(f"route {route.name!r} of {env.name!r}: forward blocked at "
                               f"pose {np.round(obs.pose, 3).tolist()}")
        if action == "finish":
            return steps
    raise RuntimeError(f"route {route.name!r} of {env.name!r}: not finished after "
                       f"{max_steps} steps")


def expert_drive(start: Sequence[float], waypoints: Sequence[Sequence[float]],
                 blocked: Callable[[np.ndarray], bool], what: str, max_steps: int = 5000
                 ) -> list[tuple[str, np.ndarray]]:
    """The expert's (action, pose after it) from ``start`` through ``waypoints`` without
    rendering, the first ("reset", start); raises RuntimeError naming ``what`` where
    ``blocked(pose)`` says a forward from that pose would collide, or after ``max_steps``."""
    pose = np.array(start, float)
    out: list[tuple[str, np.ndarray]] = [("reset", pose.copy())]
    index = 0
    for _ in range(max_steps):
        action, index = expert_action(pose, waypoints, index)
        if action == "forward" and blocked(pose):
            raise RuntimeError(f"{what}: forward blocked at pose {np.round(pose, 3).tolist()}")
        pose = move(pose, action)
        out.append((action, pose.copy()))
        if action == "finish":
            return out
    raise RuntimeError(f"{what}: not finished after {max_steps} steps")


def plan_route(env: Env, route: Route, max_steps: int = 5000) -> list[tuple[str, np.ndarray]]:
    """The expert's (action, pose after it) along ``route`` without rendering (2D only).

    Same decisions as :func:`drive_route`; raises RuntimeError where a forward step would
    collide.
    """
    return expert_drive(route.start, route.waypoints, env.forward_blocked,
                        f"route {route.name!r} of {env.name!r}", max_steps)
