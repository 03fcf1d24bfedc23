"""expert: the scripted stand-in for a human driver during teaching.

Reads each frame's ground-truth pose and sends the next action that follows the
route's waypoints (topnav.sim.expert_action), then ``finish`` at the route's end.
"""

from __future__ import annotations

import sys

from topnav.runtime import operator_context

PARAMS = {"scene": "apartment", "seed": 0, "route": "", "max_steps": 5000}


def main(argv: list[str] | None = None) -> int:
    from topnav.sim import expert_action, make_env

    with operator_context("expert", PARAMS, argv) as ctx:
        p = ctx.params
        env = make_env(p["scene"], seed=p["seed"])
        routes = env.routes
        env.close()
        if p["route"] not in routes:
            raise SystemExit(f"expert: route {p['route']!r} not in scene {p['scene']!r}; "
                             f"one of {sorted(routes)}")
        waypoints = routes[p["route"]].waypoints
        frames = ctx.inbox("camera/rgbd", "topnav.RGBD", keep=2)
        ctx.ready()
        index = 0
        for frame in ctx.each(frames):
            seq = frame["seq"]
            if index >= len(waypoints) or seq >= p["max_steps"]:
                action = "finish"
            else:
                action, index = expert_action(frame["pose_gt"], waypoints, index)
            ctx.publish("cmd/action", "topnav.Command", seq=seq, action=action, source="expert")
            if action == "finish":
                break
    return 0


if __name__ == "__main__":
    sys.exit(main())
