"""The operator table: what each operator subscribes to, publishes, queries and serves."""

from __future__ import annotations

from dataclasses import dataclass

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
        inputs=("cmd/action",), outputs=("camera/rgbd",),
        summary="pybullet scene and agent: renders RGB-D frames, executes commands"),
    "embedding": OperatorSpec(
        inputs=("camera/rgbd",), outputs=("perception/embedding",),
        summary="global CNN embedding of each frame"),
    "registration": OperatorSpec(
        inputs=("camera/rgbd", "planner/keyframe"),
        outputs=("perception/registration", "perception/localization"),
        queries=("map/**",),
        summary="relative pose of each frame to the active keyframe (or to candidates)"),
    "policy": OperatorSpec(
        inputs=("perception/registration",), outputs=("policy/action",),
        summary="the MLP navigator"),
    "watchdog": OperatorSpec(
        inputs=("camera/rgbd",), outputs=("watchdog/obstacle",),
        summary="frontal obstacle test on depth"),
    "planner": OperatorSpec(
        inputs=("camera/rgbd", "perception/embedding", "perception/registration",
                "perception/localization", "policy/action", "watchdog/obstacle",
                "cmd/action", "expert/label"),  # a retrace's labels (human, expert)
        outputs=("cmd/action", "planner/event", "planner/keyframe"),
        queries=("map/**",), optional_inputs=("expert/label",),
        summary="decides: localization, Dijkstra, the A5 navigator, relocalization"),
    "map": OperatorSpec(
        serves=("map/**",),
        summary="serves a map's (or memory's) graph, embeddings and keyframe images"),
    "expert": OperatorSpec(
        inputs=("camera/rgbd", "planner/keyframe"), outputs=("cmd/action", "expert/label"),
        summary="scripted driver (teaching) or labeller (retracing) from the ground truth"),
    "recorder": OperatorSpec(inputs=("**",), summary="writes every sample to MCAP"),
    "recorded_camera": OperatorSpec(
        inputs=("cmd/action",), outputs=("camera/rgbd",),
        summary="a recording's camera frames, lock-step, in the camera's place (topnav replay)"),
    "teleop": OperatorSpec(outputs=("cmd/action",), terminal=True,
                           summary="keyboard driving in a terminal"),
}
