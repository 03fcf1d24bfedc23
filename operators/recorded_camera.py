"""recorded_camera: a recording's camera frames, served lock-step in the camera's place.

Publishes the recorded ``camera/rgbd`` frames in ``seq`` order: the first at start (re-sent
every ``heartbeat_s`` until it is answered), each next one once a ``cmd/action`` answers
the last, whatever the command says: the frames are what the camera saw in the recorded run,
so ``topnav replay`` can put today's operators in front of them. After the last frame it
publishes nothing more.
"""

from __future__ import annotations

import functools
import logging
import sys

from topnav.transport.bus import FRAME_KEY
from topnav.transport.runtime import LockStep, operator_context, wait_alive

log = logging.getLogger("topnav.recorded_camera")

PARAMS = {
    "recording": "",  # the MCAP file whose camera frames are served
    "heartbeat_s": 0.5,
    "wait_for": [],  # operators that must be up (ready) before the first frame
    "wait_timeout_s": 120.0,
}


def main(argv: list[str] | None = None) -> int:
    from topnav.transport.bus import SCHEMAS
    from topnav.transport.recording import recorded_frames

    with operator_context("recorded_camera", PARAMS, argv) as ctx:
        p = ctx.params
        names = SCHEMAS["topnav.RGBD"].fields
        frames = [{"seq": f["seq"], **{k: f[k] for k in names if f.get(k) is not None}}
                  for f in recorded_frames(p["recording"])]
        if not frames:
            log.error("recording %r holds no camera frames", p["recording"])
            return 2
        lockstep = LockStep(ctx)
        ctx.ready()
        missing = wait_alive(ctx.session, ctx.prefix, list(p["wait_for"]), p["wait_timeout_s"])
        if missing:
            log.warning("starting without %s (not up within %.0f s)", missing, p["wait_timeout_s"])
        log.info("%d frames of %s", len(frames), p["recording"])
        index = 0

        def publish(index: int) -> None:
            # The first frame is re-sent until answered (the run's operators come up);
            # later ones never (a replay's planner answers each at once).
            lockstep.published(frames[index]["seq"],
                               functools.partial(publish, 0) if index == 0 else lambda: None)
            ctx.publish(FRAME_KEY, "topnav.RGBD", **frames[index])

        publish(index)
        for cmd in lockstep.commands(p["heartbeat_s"]):
            index += 1
            if index == len(frames):
                log.info("the recording's last frame (seq %d) was answered", cmd["seq"])
                ctx.stop.wait()
                break
            publish(index)
    return 0


if __name__ == "__main__":
    sys.exit(main())
