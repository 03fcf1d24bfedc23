"""watchdog: frontal obstacle test on each depth frame, on ``watchdog/obstacle``."""

from __future__ import annotations

import sys

from topnav.params import EPS_DISTANCE_M
from topnav.transport.bus import FRAME_KEY, OBSTACLE_KEY
from topnav.transport.runtime import operator_context

PARAMS = {"eps_distance": EPS_DISTANCE_M}


def main(argv: list[str] | None = None) -> int:
    from topnav.navigation.obstacle import Corridor

    with operator_context("watchdog", PARAMS, argv) as ctx:
        frames = ctx.inbox(FRAME_KEY, "topnav.RGBD", keep=2)
        corridor = Corridor(ctx.params["eps_distance"])
        ctx.ready()
        for frame in ctx.each(frames):
            seq = frame["seq"]
            x, z = corridor.points(frame["depth"], frame["K"])  # once for both tests
            blocked, nearest = corridor.frontal(x, z)
            away = corridor.turn_away(x, z) if blocked else None
            ctx.publish(OBSTACLE_KEY, "topnav.Obstacle", seq=seq, answers=frame,
                        blocked=blocked, nearest_m=nearest, turn_away=away)
    return 0


if __name__ == "__main__":
    sys.exit(main())
