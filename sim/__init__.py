"""The pybullet world: scenes, unicycle RGB-D agent, scripted expert.

    from topnav.sim import make_env, drive_route
    env = make_env("room", seed=0)
    steps = drive_route(env, env.routes["left"])
"""

from topnav.sim.expert import REACH_M, Step, drive_route, expert_action, plan_route, retrace_action
from topnav.sim.scenes import SCENES, Part, Route, SceneSpec, build_scene
from topnav.sim.world import (
    AGENT_RADIUS_M,
    CAMERA_HEIGHT_M,
    Env,
    Observation,
    camera_pose_world,
    intrinsics,
    make_env,
    move,
    wrap_angle,
)

__all__ = [
    "AGENT_RADIUS_M",
    "CAMERA_HEIGHT_M",
    "REACH_M",
    "SCENES",
    "Env",
    "Observation",
    "Part",
    "Route",
    "SceneSpec",
    "Step",
    "build_scene",
    "camera_pose_world",
    "drive_route",
    "expert_action",
    "intrinsics",
    "make_env",
    "move",
    "plan_route",
    "retrace_action",
    "wrap_angle",
]
