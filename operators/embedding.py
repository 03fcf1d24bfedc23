"""embedding: one global embedding per camera frame, on ``perception/embedding``.

A frame whose registration the planner asked for is embedded once that registration is out
(``after_registration``): navigation's similarity check takes the previous frame's
embedding (the planner's ``similarity_lag_frames``), so nobody waits for this one, and on a
shared CPU it then runs beside the camera's render instead of slowing the registration. A
frame nobody asked a registration for (localization, teaching) is embedded at once.
"""

from __future__ import annotations

import sys

from topnav import embedding
from topnav.bus import EMBEDDING_KEY, FRAME_KEY, KEYFRAME_KEY, REGISTRATION_KEY
from topnav.runtime import RegistrationFirst, SetupError, operator_context

# One thread: the registration operator shares the cores (2 here) with two threads, and more
# threads spinning against each other stall both (measured: 10x slower with two threads in
# each). runtime and precision: topnav.inference. after_registration_timeout_s: the most a
# frame waits for its registration (a stalled one must not stall the embeddings).
PARAMS = {"model": "efficientnet-lite0", "device": "cpu", "threads": 1,
          "runtime": embedding.RUNTIME, "precision": embedding.PRECISION,
          "after_registration": True, "after_registration_timeout_s": 1.0}


def main(argv: list[str] | None = None) -> int:
    import torch

    with operator_context("embedding", PARAMS, argv) as ctx:
        p = ctx.params
        if p["threads"]:
            torch.set_num_threads(p["threads"])
        try:
            embedder = embedding.make_embedder(p["model"], device=p["device"],
                                               runtime=p["runtime"], precision=p["precision"],
                                               threads=p["threads"] or None)
        except (ValueError, OSError, RuntimeError) as exc:
            raise SetupError(f"embedding: {exc}") from None
        turn = RegistrationFirst()
        if p["after_registration"]:
            ctx.inbox(KEYFRAME_KEY, "topnav.Keyframe", on_message=turn.asked)
            ctx.inbox(REGISTRATION_KEY, "topnav.Registration", on_message=turn.answered)
        frames = ctx.inbox(FRAME_KEY, "topnav.RGBD", keep=2)
        ctx.ready()
        for frame in ctx.each(frames):
            seq = frame["seq"]
            turn.wait(seq, p["after_registration_timeout_s"], ctx.stop)
            vector = embedder.embed(frame["rgb"])[0]
            ctx.publish(EMBEDDING_KEY, "topnav.Embedding", seq=seq, answers=frame,
                        vector=vector, model=embedder.name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
