"""recorded_camera: a recording's camera frames, served lock-step in the camera's place.

Publishes the recorded ``camera/rgbd`` frames in ``seq`` order: the first at start (re-sent
every ``heartbeat_s`` until it is answered), each next one once a ``cmd/action`` answers
the last, whatever the command says: the frames are what the camera saw in the recorded run,
so ``topnav replay`` can put today's operators in front of them. After the last frame it
publishes nothing more.
"""

from __future__ import annotations

import logging
import queue
import sys

from topnav.transport.bus import COMMAND_KEY, FRAME_KEY
from topnav.transport.runtime import operator_context, wait_alive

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
        commands: queue.Queue = queue.Queue()
        ctx.inbox(COMMAND_KEY, "topnav.Command", on_message=commands.put)
        ctx.ready()
        missing = wait_alive(ctx.session, ctx.prefix, list(p["wait_for"]), p["wait_timeout_s"])
        if missing:
            log.warning("starting without %s (not up within %.0f s)", missing, p["wait_timeout_s"])
        log.info("%d frames of %s", len(frames), p["recording"])
        index = 0

        def publish() -> None:
            ctx.publish(FRAME_KEY, "topnav.RGBD", **frames[index])

        publish()
        while not ctx.stop.is_set():
            try:
                cmd = commands.get(timeout=p["heartbeat_s"])
            except queue.Empty:
                if index == 0:
                    publish()
                continue
            if cmd["seq"] != frames[index]["seq"]:
                continue
            index += 1
            if index == len(frames):
                log.info("the recording's last frame (seq %d) was answered", cmd["seq"])
                ctx.stop.wait()
                break
            publish()
    return 0


if __name__ == "__main__":
    sys.exit(main())
