"""The operator table: what each operator subscribes to, publishes, queries and serves."""

from __future__ import annotations

from dataclasses import dataclass

from topnav.transport.bus import (
    COMMAND_KEY,
    EMBEDDING_KEY,
    EVENT_KEY,
    FRAME_KEY,
    GOAL_KEY,
    KEYFRAME_KEY,
    LABEL_KEY,
    LOCALIZATION_KEY,
    MAP_KEYS,
    OBSTACLE_KEY,
    POLICY_KEY,
    REGISTRATION_KEY,
)

OPERATOR_PACKAGE = "topnav.operators"



@dataclass(frozen=True)
class OperatorSpec:
    """What one operator subscribes to, publishes, queries and serves (keys under the prefix)."""

    inputs: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    queries: tuple[str, ...] = ()
    serves: tuple[str, ...] = ()
    # Inputs only some modes read (a retrace's labels): a file may have no publisher of them.
    optional_inputs: tuple[str, ...] = ()
    terminal: bool = False  # reads keys from the launcher's terminal
    summary: str = ""


# The one publish/subscribe table of the system (docs/architecture.md, "Key expressions").
OPERATORS: dict[str, OperatorSpec] = {
    "camera": OperatorSpec(
        inputs=(COMMAND_KEY,), outputs=(FRAME_KEY,),
        summary="pybullet scene and agent: renders RGB-D frames, executes commands"),
    "embedding": OperatorSpec(
        inputs=(FRAME_KEY,), outputs=(EMBEDDING_KEY,),
        summary="global CNN embedding of each frame"),
    "registration": OperatorSpec(
        inputs=(FRAME_KEY, KEYFRAME_KEY),
        outputs=(REGISTRATION_KEY, LOCALIZATION_KEY),
        queries=(MAP_KEYS,),
        summary="relative pose of each frame to the active keyframe (or to candidates)"),
    "policy": OperatorSpec(
        inputs=(REGISTRATION_KEY,), outputs=(POLICY_KEY,),
        summary="the MLP navigator"),
    "watchdog": OperatorSpec(
        inputs=(FRAME_KEY,), outputs=(OBSTACLE_KEY,),
        summary="frontal obstacle test on depth"),
    "planner": OperatorSpec(
        inputs=(FRAME_KEY, EMBEDDING_KEY, REGISTRATION_KEY,
                LOCALIZATION_KEY, POLICY_KEY, OBSTACLE_KEY,
                COMMAND_KEY, LABEL_KEY,  # a retrace's labels (human, expert)
                GOAL_KEY),  # goals served (a ROS 2 robot's, through the bridge)
        outputs=(COMMAND_KEY, EVENT_KEY, KEYFRAME_KEY),
        queries=(MAP_KEYS,), optional_inputs=(LABEL_KEY, GOAL_KEY),
        summary="decides: localization, Dijkstra, the A5 navigator, relocalization"),
    "map": OperatorSpec(
        serves=(MAP_KEYS,),
        summary="serves a map's (or memory's) graph, embeddings and keyframe images"),
    "expert": OperatorSpec(
        inputs=(FRAME_KEY, KEYFRAME_KEY), outputs=(COMMAND_KEY, LABEL_KEY),
        summary="scripted driver (teaching) or labeller (retracing) from the ground truth"),
    "recorder": OperatorSpec(inputs=("**",), summary="writes every sample to MCAP"),
    "recorded_camera": OperatorSpec(
        inputs=(COMMAND_KEY,), outputs=(FRAME_KEY,),
        summary="a recording's camera frames, lock-step, in the camera's place (topnav replay)"),
    "ros2_bridge": OperatorSpec(
        inputs=(COMMAND_KEY, EVENT_KEY, REGISTRATION_KEY), outputs=(FRAME_KEY, GOAL_KEY),
        summary="a ROS 2 robot in the camera's place: its camera topics in, cmd_vel out"),
    "teleop": OperatorSpec(outputs=(COMMAND_KEY,), terminal=True,
                           summary="keyboard driving in a terminal"),
}
