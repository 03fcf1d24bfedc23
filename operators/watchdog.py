"""watchdog: frontal obstacle test on each depth frame, on ``watchdog/obstacle``."""

from __future__ import annotations

import sys

from topnav.params import EPS_DISTANCE_M
from topnav.transport.bus import FRAME_KEY, OBSTACLE_KEY
from topnav.transport.runtime import operator_context

PARAMS = {"eps_distance": EPS_DISTANCE_M}


def main(argv: list[str] | None = None) -> int:
    from topnav.navigation.obstacle import frontal_obstacle, turn_away

    with operator_context("watchdog", PARAMS, argv) as ctx:
        frames = ctx.inbox(FRAME_KEY, "topnav.RGBD", keep=2)
        ctx.ready()
        for frame in ctx.each(frames):
            seq = frame["seq"]
            eps = ctx.params["eps_distance"]
            blocked, nearest = frontal_obstacle(frame["depth"], frame["K"], eps_distance=eps)
            away = turn_away(frame["depth"], frame["K"], eps_distance=eps) if blocked else None
            ctx.publish(OBSTACLE_KEY, "topnav.Obstacle", seq=seq, answers=frame,
                        blocked=blocked, nearest_m=nearest, turn_away=away)
    return 0


if __name__ == "__main__":
    sys.exit(main())
