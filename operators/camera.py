"""camera: owns the pybullet scene and the agent.

Publishes ``camera/rgbd`` (one frame per executed command, lock-step by ``seq``)
and executes ``cmd/action``. A command answers the frame whose ``seq`` it carries;
any other command is stale and ignored. While no command answers the current
frame, it is re-sent every ``heartbeat_s`` (late subscribers, a restarted planner get it),
for at most ``resend_for_s``: a run whose planner has ended is left silent, and its
recording stops growing. With ``state``, a camera restarted in the same run resumes at its
last frame and pose.
"""

from __future__ import annotations

import functools
import json
import logging
import os
import sys
import time
from pathlib import Path

from topnav.files import atomic_write_bytes
from topnav.params import HFOV_DEG
from topnav.transport.bus import FRAME_KEY, MessageError, check_codecs
from topnav.transport.runtime import LockStep, SetupError, operator_context, wait_alive

log = logging.getLogger("topnav.camera")

PARAMS = {
    "scene": "apartment",
    "seed": 0,
    "day": 0,  # the world's day (topnav.sim.days): its light, camera and furniture; 0: teach day
    "renderer": "tiny",
    "hfov_deg": HFOV_DEG,  # the camera's horizontal field of view (another camera than a map's)
    "start": [],  # [x, y, yaw]; empty: the first route's start
    "route": "",  # start at this route's start pose instead
    "obstacles": [],  # [[x, y] or [x, y, size], ...]: boxes on the path (navigation runs)
    "changes": [],  # [[x, y] or [x, y, size], ...]: bold panels beside it that alter the view
    "heartbeat_s": 0.5,
    "resend_for_s": 60.0,
    # A JSON file where the camera keeps its frame number and pose; a camera restarted in the
    # same run resumes from it (the robot does not jump back to its start when its driver
    # restarts). "": none.
    "state": "",
    "wait_for": [],  # operators that must be up (ready) before the first frame
    # How frames travel: array field -> codec (topnav.transport.bus), e.g. {depth: zstd, rgb: jpeg}
    # for a slow link to a perception host; {}: raw, the fastest on one machine.
    "wire": {},
    "wait_timeout_s": 120.0,
}


def resumed(path: str, run: str) -> tuple[int, tuple[float, ...], str] | None:
    """(seq, pose, action) a camera of this run left in ``path``; None for another run's
    file, an unreadable one, or none."""
    if not path or not run or not os.path.isfile(path):
        return None
    try:
        state = json.loads(Path(path).read_text(encoding="utf-8"))
        if state.get("run") != run:
            return None
        return int(state["seq"]), tuple(float(v) for v in state["pose"]), str(state["action"])
    except (ValueError, KeyError, TypeError) as exc:
        log.warning("%s: not a camera state (%s): starting afresh", path, exc)
        return None


def main(argv: list[str] | None = None) -> int:
    from topnav.sim import apply_scene_edits, make_env

    with operator_context("camera", PARAMS, argv) as ctx:
        p = ctx.params
        try:
            wire = check_codecs("topnav.RGBD", p["wire"])
        except MessageError as exc:
            raise SetupError(f"camera: wire: {exc}") from None
        try:
            env = make_env(p["scene"], seed=p["seed"], renderer=p["renderer"],
                           hfov_deg=p["hfov_deg"], day=p["day"])
        except ValueError as exc:
            raise SetupError(f"camera: {exc}") from None
        apply_scene_edits(env, p["obstacles"], p["changes"])
        if p["obstacles"] or p["changes"]:
            log.info("placed obstacles %s, changes %s", p["obstacles"], p["changes"])
        if p["start"]:
            start = tuple(p["start"])
        elif p["route"]:
            start = env.routes[p["route"]].start
        else:
            start = next(iter(env.routes.values())).start
        lockstep = LockStep(ctx)

        def publish(seq: int, obs, action: str, render_s: float) -> None:
            lockstep.published(seq, functools.partial(publish, seq, obs, action, render_s))
            ctx.publish(FRAME_KEY, "topnav.RGBD", seq=seq, rgb=obs.rgb, depth=obs.depth,
                        K=env.intrinsics, pose_gt=obs.pose, blocked=obs.blocked, action=action,
                        stage_ms={"render": 1000.0 * render_s}, codecs=wire)
            if p["state"] and ctx.run:
                atomic_write_bytes(p["state"], json.dumps({
                    "run": ctx.run, "seq": seq, "pose": [float(v) for v in obs.pose],
                    "action": action}).encode())

        ctx.ready()
        missing = wait_alive(ctx.session, ctx.prefix, list(p["wait_for"]), p["wait_timeout_s"])
        if missing:
            log.warning("starting without %s (not up within %.0f s)", missing, p["wait_timeout_s"])
        seq, pose, last = resumed(p["state"], ctx.run) or (0, start, "reset")
        if seq:
            log.warning("resuming run %s at frame %d, pose %s", ctx.run, seq, pose)
        started = time.perf_counter()
        obs = env.reset(pose)
        render_s = time.perf_counter() - started  # the sim's step and render of this frame
        publish(seq, obs, last, render_s)
        log.info("scene %s seed %d, %s, start %s", p["scene"], p["seed"], env.day.describe(),
                 start)
        try:
            for cmd in lockstep.commands(p["heartbeat_s"], p["resend_for_s"]):
                started = time.perf_counter()
                if cmd["action"] == "reset":
                    obs = env.reset(tuple(cmd["pose"]) if cmd["pose"] is not None else start)
                else:
                    obs = env.step(cmd["action"], cmd["distance_m"])
                render_s = time.perf_counter() - started
                seq, last = seq + 1, cmd["action"]
                publish(seq, obs, last, render_s)
                if obs.blocked:
                    log.warning("frame %d: %s blocked at %s", seq, last, obs.pose.round(3).tolist())
        finally:
            env.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
