"""Recorder operator: every sample under the prefix, payload unchanged, into one MCAP file.

    python -m topnav.operators.recorder --endpoint tcp/127.0.0.1:7447 \\
        --prefix topnav/robot --out recordings/run.mcap

``--out PATH`` is short for ``--set out=PATH``; ``out`` may hold ``time.strftime``
fields (the default names the file by its start time). The file is written as
``PATH.part`` and renamed to ``PATH`` when SIGINT/SIGTERM finalises it; a killed
recorder leaves ``PATH.part`` readable up to its last chunk (topnav/transport/recording.py).
Restarted (by its supervisor), it keeps that part as a segment; every recorder first asks the
publishers for what they still hold of the last ``history_s`` seconds: after a crash, what the
killed one had not written yet and what was published while none ran (minus what the segments hold).
Zenoh's callback only queues a sample; a writer thread compresses and writes
(topnav.transport.recording.QueuedRecorder), and what a full queue drops, or the bus never
delivered, is counted into the file.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Collection
from typing import Any

from topnav.transport.bus import HistorySubscriber
from topnav.transport.recording import (
    DEFAULT_CHUNK_BYTES,
    DEFAULT_FLUSH_S,
    McapRecorder,
    QueuedRecorder,
    recorded_publications,
    segments,
)
from topnav.transport.runtime import operator_context

log = logging.getLogger("topnav.operators.recorder")
# A restarted recorder waits at most this long to reach the publishers before it asks them
# for their history (topnav.transport.bus.HistorySubscriber); a fresh one has no gap to fill.
DISCOVER_S = 3.0

PARAMS: dict = {
    "out": "recordings/topnav-%Y%m%d-%H%M%S.mcap",
    "chunk_bytes": DEFAULT_CHUNK_BYTES,
    "flush_s": DEFAULT_FLUSH_S,
    "compression": "zstd",
    "max_samples": 4096,  # queued for the writer thread; beyond it samples are dropped, counted
    "history_s": 30.0,  # after a crash: how far back to ask the publishers for what they hold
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
        path = time.strftime(ctx.params["out"], time.localtime(ctx.started))
        recorder = McapRecorder(
            path, chunk_bytes=ctx.params["chunk_bytes"], flush_s=ctx.params["flush_s"],
            compression=ctx.params["compression"],
            metadata={"prefix": ctx.prefix, **({"dataflow": json.dumps(ctx.params["dataflow"])}
                                               if ctx.params["dataflow"] else {})},
        )
        def held() -> Collection[tuple[str, int]]:
            if recorder.kept_segment is None:
                return ()
            return recorded_publications(p for p in segments(path) if p != recorder.part_path)

        if recorder.kept_segment is not None:
            log.warning("a killed recorder left %s: kept as %s", recorder.part_path,
                        recorder.kept_segment)
        queued = QueuedRecorder(recorder, ctx.params["max_samples"], held=held)
        try:
            def on_sample(sample: Any) -> None:
                stamp = sample.timestamp
                queued.put(str(sample.key_expr), sample.payload.to_bytes(),
                           None if stamp is None else stamp.get_time_as_ntp64().as_nanos())

            # First what the publishers still hold (a restarted recorder's gap; a recorder
            # joining a live run gets its last history_s seconds), then live samples.
            sub = HistorySubscriber(
                ctx.session, f"{ctx.prefix}/**", on_sample, max_age_s=ctx.params["history_s"],
                on_miss=queued.missed,
                discover_s=0.0 if recorder.kept_segment is None else DISCOVER_S)
            ctx.ready()  # others (the camera's wait_for) start once this is announced
            print(f"recorder: recording {ctx.prefix}/** to {recorder.part_path} "
                  f"(renamed to {path} when stopped)", flush=True)
            ctx.stop.wait()
            sub.undeclare()
        finally:
            queued.close()
        dropped, missed = sum(queued.dropped.values()), sum(queued.missing.values())
        print(f"recorder: {recorder.message_count} messages on {len(recorder.counts)} "
              f"channels written to {path}"
              + (f"; {queued.repeated} already in earlier segments" if queued.repeated else "")
              + (f"; {dropped} dropped (queue full)" if dropped else "")
              + (f"; {missed} never arrived" if missed else ""), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
