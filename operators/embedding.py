"""embedding: one global embedding per camera frame, on ``perception/embedding``."""

from __future__ import annotations

import sys

from topnav.perception import embedding
from topnav.transport.bus import EMBEDDING_KEY, FRAME_KEY
from topnav.transport.runtime import SetupError, operator_context

# One thread: the registration operator shares the cores (2 here) with two threads, and more
# threads spinning against each other stall both (measured: 10x slower with two threads in
# each). runtime and precision: topnav.perception.inference.
PARAMS = {"model": "efficientnet-lite0", "device": "cpu", "threads": 1,
          "runtime": embedding.RUNTIME, "precision": embedding.PRECISION}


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
