"""Recorder operator: every sample under the prefix, payload unchanged, into one MCAP file.

    python -m topnav.operators.recorder --endpoint tcp/127.0.0.1:7447 \\
        --prefix topnav/robot --out recordings/run.mcap

``--out PATH`` is short for ``--set out=PATH``; ``out`` may hold ``time.strftime``
fields (the default names the file by its start time). The file is written as
``PATH.part`` and renamed to ``PATH`` when SIGINT/SIGTERM finalises it; a killed
recorder leaves ``PATH.part`` readable up to its last chunk (topnav/recording.py). Zenoh's
callback only queues a sample; a writer thread compresses and writes
(topnav.recording.QueuedRecorder), and what a full queue drops is counted into the file.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time

from topnav.recording import (
    DEFAULT_CHUNK_BYTES,
    DEFAULT_FLUSH_S,
    McapRecorder,
    QueuedRecorder,
)
from topnav.runtime import operator_context

log = logging.getLogger("topnav.operators.recorder")

PARAMS: dict = {
    "out": "recordings/topnav-%Y%m%d-%H%M%S.mcap",
    "chunk_bytes": DEFAULT_CHUNK_BYTES,
    "flush_s": DEFAULT_FLUSH_S,
    "compression": "zstd",
    "max_samples": 4096,  # queued for the writer thread; beyond it samples are dropped, counted
    "dataflow": {},  # the run's operators and parameters (the launcher sets it): metadata
}


def _split_out(argv: list[str]) -> list[str]:
    """Turn ``--out PATH`` into ``--set out=PATH`` for the shared operator parser."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--out")
    known, rest = pre.parse_known_args(argv)
    return rest if known.out is None else [*rest, "--set", f"out={known.out}"]


def main(argv: list[str] | None = None) -> int:
    argv = _split_out(list(sys.argv[1:] if argv is None else argv))
    with operator_context("recorder", PARAMS, argv) as ctx:
        path = time.strftime(ctx.params["out"])
        recorder = McapRecorder(
            path, chunk_bytes=ctx.params["chunk_bytes"], flush_s=ctx.params["flush_s"],
            compression=ctx.params["compression"],
            metadata={"prefix": ctx.prefix, **({"dataflow": json.dumps(ctx.params["dataflow"])}
                                               if ctx.params["dataflow"] else {})},
        )
        if recorder.kept_segment is not None:
            log.warning("a killed recorder left %s: kept as %s", recorder.part_path,
                        recorder.kept_segment)
        queued = QueuedRecorder(recorder, ctx.params["max_samples"])
        try:
            sub = ctx.session.declare_subscriber(
                f"{ctx.prefix}/**",
                lambda sample: queued.put(str(sample.key_expr), sample.payload.to_bytes()),
            )
            ctx.ready()  # others (the camera's wait_for) start once this is announced
            print(f"recorder: recording {ctx.prefix}/** to {recorder.part_path} "
                  f"(renamed to {path} when stopped)", flush=True)
            ctx.stop.wait()
            sub.undeclare()
        finally:
            queued.close()
        dropped = sum(queued.dropped.values())
        print(f"recorder: {recorder.message_count} messages on {len(recorder.counts)} "
              f"channels written to {path}" + (f"; {dropped} dropped (queue full)"
                                               if dropped else ""), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
