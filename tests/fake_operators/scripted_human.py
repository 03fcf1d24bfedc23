"""Test-only stand-in for the human at the teleop keyboard in `topnav retrace --teleop`.

It looks at each frame (its ground-truth pose: what a human sees of the room) and at the
keyframe the planner registers it against, and sends the key a careful human would
(topnav.sim.retrace_action), after ``first`` (a key pressed at the very start, to show that
the recorded label is the human's). Commands go out as the teleop operator sends them.
"""

from __future__ import annotations

import sys

from topnav.transport.runtime import operator_context

PARAMS = {"memory": "", "first": "left"}
REQUIRED = ("memory",)


def main(argv: list[str] | None = None) -> int:
    from topnav.mapping.memory import VisualMemory
    from topnav.sim import retrace_action

    with operator_context("teleop", PARAMS, argv) as ctx:
        memory = VisualMemory.load(ctx.params["memory"])
        frames = ctx.inbox("camera/rgbd", "topnav.RGBD", keep=8)
        asks = ctx.inbox("planner/keyframe", "topnav.Keyframe", keep=8)
        ctx.ready()
        seq = 0
        while not ctx.stop.is_set():
            frame = frames.wait_for(seq, 1.0, ctx.stop)
            ask = asks.wait_for(seq, 1.0, ctx.stop) if frame is not None else None
            if ask is None:
                continue
            keyframe = ask["keyframe"]
            action = ctx.params["first"] if seq == 0 else retrace_action(
                frame["pose_gt"], memory.poses_gt[keyframe])
            if action == "update" and keyframe == len(memory) - 1:
                action = "finish"  # the human presses f at the last keyframe
            ctx.publish("cmd/action", "topnav.Command", seq=seq, action=action, source="teleop")
            if action == "finish":
                return 0
            seq += 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
