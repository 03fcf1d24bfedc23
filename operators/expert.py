"""expert: the scripted stand-in for a human, on the simulator's side of the graph.

Two jobs, by parameter:

- ``route`` (teaching): reads each frame's ground-truth pose and drives the route's
  waypoints on ``cmd/action`` (topnav.sim.expert_action), then ``finish`` at its end;
- ``memory`` (path retracing, paper 4.1.3): for each keyframe the planner asks frame
  ``seq`` to be registered against, publishes the ground-truth label on ``expert/label``
  (topnav.sim.retrace_action: the frame's pose against the keyframe's), which the planner
  executes and records, as it does a human's keys from teleop.

Ground truth never leaves this operator except as a label, so the planner needs no
simulator.
"""

from __future__ import annotations

import logging
import sys

from topnav.transport.bus import COMMAND_KEY, FRAME_KEY, KEYFRAME_KEY, LABEL_KEY
from topnav.transport.runtime import OperatorContext, SetupError, operator_context

log = logging.getLogger("topnav.expert")

PARAMS = {"scene": "apartment", "seed": 0, "route": "", "memory": "", "max_steps": 5000,
          "frame_timeout_s": 5.0}


def drive(ctx: OperatorContext) -> None:
    """Teaching: follow the route's waypoints from the frames' ground-truth poses."""
    from topnav.sim import expert_action, make_env

    p = ctx.params
    env = make_env(p["scene"], seed=p["seed"])
    routes = env.routes
    env.close()
    if p["route"] not in routes:
        raise SetupError(f"expert: route {p['route']!r} not in scene {p['scene']!r}; "
                         f"one of {sorted(routes)}")
    waypoints = routes[p["route"]].waypoints
    frames = ctx.inbox(FRAME_KEY, "topnav.RGBD", keep=2)
    ctx.ready()
    index = steps = 0
    for frame in ctx.each(frames):
        seq = frame["seq"]
        if frame["pose_gt"] is None:
            ctx.complain("pose", f"frame {seq} has no ground-truth pose: nothing to drive by")
            continue
        steps += 1  # its own count: a frame's seq is the camera's word, not a step count
        if index >= len(waypoints) or steps > p["max_steps"]:
            action = "finish"
        else:
            action, index = expert_action(frame["pose_gt"], waypoints, index)
        ctx.publish(COMMAND_KEY, "topnav.Command", seq=seq, action=action, source="expert")
        if action == "finish":
            break


def label(ctx: OperatorContext) -> None:
    """Retracing: the ground-truth label of each frame against the keyframe it is asked for."""
    from topnav.mapping.memory import VisualMemory
    from topnav.sim import retrace_action

    p = ctx.params
    memory = VisualMemory.load(p["memory"])
    if memory.poses_gt is None:
        raise SetupError(f"expert: memory {p['memory']} has no ground-truth poses (poses_gt): "
                         "it was not taught in the simulator")
    frames = ctx.inbox(FRAME_KEY, "topnav.RGBD", keep=8)
    requests = ctx.inbox(KEYFRAME_KEY, "topnav.Keyframe", keep=8)
    ctx.ready()
    for req in ctx.each(requests):
        if req["candidates"]:
            continue  # a localization: nothing to label
        seq, kid = req["seq"], req["keyframe"]
        if kid >= len(memory):
            ctx.complain("keyframe", f"frame {seq}: keyframe {kid} is not in memory "
                                     f"{p['memory']} (0..{len(memory) - 1})")
            continue
        frame = frames.wait_for(seq, timeout=p["frame_timeout_s"], stop=ctx.stop)
        if frame is None or frame.get("pose_gt") is None:
            ctx.complain("frame", f"frame {seq}: no frame with a ground-truth pose within "
                                  f"{p['frame_timeout_s']:g} s")
            continue
        ctx.publish(LABEL_KEY, "topnav.Label", seq=seq, source="expert",
                    action=retrace_action(frame["pose_gt"], memory.poses_gt[kid]))


def main(argv: list[str] | None = None) -> int:
    with operator_context("expert", PARAMS, argv) as ctx:
        if bool(ctx.params["route"]) == bool(ctx.params["memory"]):
            raise SetupError("expert: give exactly one of the parameters 'route' (teaching) "
                             "and 'memory' (path retracing)")
        (drive if ctx.params["route"] else label)(ctx)
    return 0


if __name__ == "__main__":
    sys.exit(main())
