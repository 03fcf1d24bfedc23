"""camera: owns the pybullet scene and the agent.

Publishes ``camera/rgbd`` (one frame per executed command, lock-step by ``seq``)
and executes ``cmd/action``. A command answers the frame whose ``seq`` it carries;
any other command is stale and ignored. While no command answers the current
frame, it is re-sent every ``heartbeat_s`` (late subscribers, a restarted planner get it),
for at most ``resend_for_s``: a run whose planner has ended is left silent, and its
recording stops growing.
"""

from __future__ import annotations

import logging
import queue
import sys
import time

from topnav.runtime import operator_context, wait_alive

log = logging.getLogger("topnav.camera")

PARAMS = {
    "scene": "apartment",
    "seed": 0,
    "renderer": "tiny",
    "start": [],  # [x, y, yaw]; empty: the first route's start
    "route": "",  # start at this route's start pose instead
    "obstacles": [],  # [[x, y] or [x, y, size], ...]: boxes on the path (navigation runs)
    "changes": [],  # [[x, y] or [x, y, size], ...]: bold panels beside it that alter the view
    "heartbeat_s": 0.5,
    "resend_for_s": 60.0,
    "wait_for": [],  # operators that must be up (ready) before the first frame
    "wait_timeout_s": 120.0,
}


def main(argv: list[str] | None = None) -> int:
    from topnav.sim import apply_scene_edits, make_env

    with operator_context("camera", PARAMS, argv) as ctx:
        p = ctx.params
        env = make_env(p["scene"], seed=p["seed"], renderer=p["renderer"])
        apply_scene_edits(env, p["obstacles"], p["changes"])
        if p["obstacles"] or p["changes"]:
            log.info("placed obstacles %s, changes %s", p["obstacles"], p["changes"])
        if p["start"]:
            start = tuple(p["start"])
        elif p["route"]:
            start = env.routes[p["route"]].start
        else:
            start = next(iter(env.routes.values())).start
        commands: queue.Queue = queue.Queue()
        ctx.inbox("cmd/action", "topnav.Command", on_message=commands.put)

        def publish(seq: int, obs, action: str) -> None:
            ctx.publish("camera/rgbd", "topnav.RGBD", seq=seq, rgb=obs.rgb, depth=obs.depth,
                        K=env.intrinsics, pose_gt=obs.pose, blocked=obs.blocked, action=action)

        ctx.ready()
        missing = wait_alive(ctx.session, ctx.prefix, list(p["wait_for"]), p["wait_timeout_s"])
        if missing:
            log.warning("starting without %s (not up within %.0f s)", missing, p["wait_timeout_s"])
        seq, obs, last = 0, env.reset(start), "reset"
        publish(seq, obs, last)
        since = time.monotonic()  # when the current frame was first published
        log.info("scene %s seed %d, start %s", p["scene"], p["seed"], start)
        try:
            while not ctx.stop.is_set():
                try:
                    cmd = commands.get(timeout=p["heartbeat_s"])
                except queue.Empty:
                    if time.monotonic() - since < p["resend_for_s"]:
                        publish(seq, obs, last)
                    continue
                if cmd["seq"] != seq:
                    continue
                if cmd["action"] == "reset":
                    obs = env.reset(tuple(cmd["pose"]) if cmd["pose"] is not None else start)
                else:
                    obs = env.step(cmd["action"])
                seq, last = seq + 1, cmd["action"]
                publish(seq, obs, last)
                since = time.monotonic()
                if obs.blocked:
                    log.warning("frame %d: %s blocked at %s", seq, last, obs.pose.round(3).tolist())
        finally:
            env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
