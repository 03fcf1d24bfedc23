"""The pybullet world: scenes, unicycle RGB-D agent, scripted expert.

    from topnav.sim import make_env, drive_route
    env = make_env("room", seed=0)
    steps = drive_route(env, env.routes["left"])   # Step("reset", obs) ... Step("finish", obs)

Scenes (scenes.py) are plain data built from a seed: seed 0 is canonical, other seeds
move furniture by a few centimetres and draw other textures; floor plans and routes
never change. A scanned room (scan.py) is a scene too, named by its folder: a textured
mesh, gravity-aligned, its free space as the collision world (catalog.py: every scene by
its reference). Motion is kinematic and exact; collisions are 2D (agent disc against
footprints). Rendering (world.py) is pybullet DIRECT with TinyRenderer; EGL only with
``renderer="egl"`` (meshes then go through OBJ files; its textures are filtered and its
lighting differs, so EGL images are not byte-identical to TinyRenderer's).
Textures (textures.py) are procedural and cached as PNG under $TOPNAV_CACHE (default
the temp dir). Ground truth: T_key_obs = inv(camera_pose_world(key)) @
camera_pose_world(obs). Scene edits for a navigation run (apply_scene_edits): obstacles
(solid boxes on the path) and changes (solid, boldly textured panels beside it that
change the view). Rendered vertices sit 0.1 mm off their nominal place (see
world._RENDER_SHIFT): far below a pixel, it keeps TinyRenderer from dropping triangles.
"""

from topnav.sim.catalog import build_scene, make_env, scene_name
from topnav.sim.expert import (
    Step,
    drive_route,
    expert_action,
    keyframe_reached,
    plan_route,
    retrace_action,
)
from topnav.sim.scan import ScanError, load_scan
from topnav.sim.scenes import SCENES, Part, Route, SceneSpec
from topnav.sim.world import (
    AGENT_RADIUS_M,
    CAMERA_HEIGHT_M,
    CHANGE_DEPTH_M,
    CHANGE_HEIGHT_M,
    CHANGE_SIZE_M,
    OBSTACLE_HEIGHT_M,
    OBSTACLE_SIZE_M,
    Env,
    Observation,
    apply_scene_edits,
    camera_pose_world,
    change_yaw,
    intrinsics,
    move,
    wrap_angle,
)

__all__ = [
    "AGENT_RADIUS_M",
    "CAMERA_HEIGHT_M",
    "CHANGE_DEPTH_M",
    "CHANGE_HEIGHT_M",
    "CHANGE_SIZE_M",
    "OBSTACLE_HEIGHT_M",
    "OBSTACLE_SIZE_M",
    "SCENES",
    "Env",
    "Observation",
    "Part",
    "Route",
    "ScanError",
    "SceneSpec",
    "Step",
    "apply_scene_edits",
    "build_scene",
    "camera_pose_world",
    "change_yaw",
    "drive_route",
    "expert_action",
    "intrinsics",
    "keyframe_reached",
    "load_scan",
    "make_env",
    "move",
    "plan_route",
    "retrace_action",
    "scene_name",
    "wrap_angle",
]
