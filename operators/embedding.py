"""embedding: one global embedding per camera frame, on ``perception/embedding``."""

from __future__ import annotations

import sys

from topnav.bus import EMBEDDING_KEY, FRAME_KEY
from topnav.runtime import SetupError, operator_context

# One torch thread: the registration operator shares the cores (2 here) with two threads,
# and more threads spinning against each other stall both (measured: 10x slower with two
# threads in each).
PARAMS = {"model": "efficientnet-lite0", "device": "cpu", "threads": 1}


def main(argv: list[str] | None = None) -> int:
    import torch

    from topnav.embedding import EmbedderUnavailable, make_embedder

    with operator_context("embedding", PARAMS, argv) as ctx:
        if ctx.params["threads"]:
            torch.set_num_threads(ctx.params["threads"])
        try:
            embedder = make_embedder(ctx.params["model"], device=ctx.params["device"])
        except (ValueError, OSError, EmbedderUnavailable) as exc:
            raise SetupError(f"embedding: {exc}") from None
        frames = ctx.inbox(FRAME_KEY, "topnav.RGBD", keep=2)
        ctx.ready()
        for frame in ctx.each(frames):
            seq = frame["seq"]
            vector = embedder.embed(frame["rgb"])[0]
            ctx.publish(EMBEDDING_KEY, "topnav.Embedding", seq=seq, answers=frame,
                        vector=vector, model=embedder.name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
