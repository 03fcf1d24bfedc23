"""`topnav bench loop`: per-stage latency of the operator graph during a repeat task.

Teaches a route, builds its memory, repeats it through the real operator
processes with the given registration backend, then reads the repeat's MCAP
recording: every message carries its ``stamp_ns`` (set by the publishing
process), and log times are when the recorder received it. Per frame ``seq``:

- embedding, registration, watchdog: their output stamp minus the frame's stamp
  (so each includes the frame's transport to that operator);
- policy: its output stamp minus the registration's stamp;
- planner: the command's stamp minus the latest of its inputs' stamps;
- transport: recorder receive time minus publish stamp, over all messages;
- step period: between consecutive frames' stamps.

All processes share this machine's clock. Prints median and p90 in ms.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from topnav.bus import (
    COMMAND_KEY,
    EMBEDDING_KEY,
    FRAME_KEY,
    OBSTACLE_KEY,
    POLICY_KEY,
    REGISTRATION_KEY,
)
from topnav.cli.common import (
    add_dataflow_args,
    add_progress_args,
    add_scene_args,
    load_flow,
    progress_of,
)
from topnav.features import DEFAULT_BACKEND
from topnav.params import EPS_SELECT

STAGES = {
    FRAME_KEY: "frame",
    EMBEDDING_KEY: "embedding",
    REGISTRATION_KEY: "registration",
    POLICY_KEY: "policy",
    OBSTACLE_KEY: "watchdog",
    COMMAND_KEY: "command",
}


def stage_latencies(recording: str | Path) -> dict[str, Any]:
    """Per-stage latency statistics (ms) from a repeat recording."""
    import msgpack

    from topnav.recording import iter_messages

    stamps: dict[str, dict[int, int]] = defaultdict(dict)
    transport = []
    for topic, payload, log_ns in iter_messages(str(recording)):
        stage = next((s for k, s in STAGES.items() if topic.endswith(k)), None)
        if stage is None:
            continue
        msg = msgpack.unpackb(payload)
        transport.append(log_ns - msg["stamp_ns"])
        stamps[stage].setdefault(msg["seq"], msg["stamp_ns"])  # the first, not heartbeats
    frame, out = stamps["frame"], defaultdict(list)
    for seq, t in frame.items():
        for stage in ("embedding", "registration", "watchdog"):
            if seq in stamps[stage]:
                out[stage].append(stamps[stage][seq] - t)
        if seq in stamps["policy"] and seq in stamps["registration"]:
            out["policy"].append(stamps["policy"][seq] - stamps["registration"][seq])
        inputs = [stamps[s].get(seq) for s in ("embedding", "registration", "policy",
                                               "watchdog")]
        if seq in stamps["command"] and None not in inputs:
            out["planner"].append(stamps["command"][seq] - max(inputs))
    seqs = sorted(frame)
    out["step_period"] = [frame[b] - frame[a] for a, b in zip(seqs, seqs[1:], strict=False)
                          if b == a + 1]
    out["transport"] = transport

    def stats(values: list[int]) -> dict[str, float]:
        ms = np.asarray(values, float) / 1e6
        return {"median_ms": round(float(np.median(ms)), 3),
                "p90_ms": round(float(np.percentile(ms, 90)), 3), "n": int(len(ms))}

    return {name: stats(v) for name, v in out.items() if v}


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav bench loop", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_scene_args(parser)
    parser.set_defaults(env="room")
    parser.add_argument("--route", default="left")
    parser.add_argument("--backend", default=DEFAULT_BACKEND,
                        help="registration backend (sift, orb, akaze, brisk, disk+lightglue)")
    parser.add_argument("--eps-select", type=float, default=EPS_SELECT)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--keep", type=Path, default=None, help="keep the runs in this folder")
    add_dataflow_args(parser, private=True)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    from topnav.tasks import teach_and_repeat

    flow = load_flow(args, private=True).with_params(registration={"backend": args.backend})
    with tempfile.TemporaryDirectory(prefix="topnav-bench-loop-") as tmp:
        work = args.keep or Path(tmp)
        result = teach_and_repeat(flow, args.env, args.route, work, seed=args.seed,
                                  eps_select=args.eps_select, plot=False,
                                  progress=progress_of(args))["repeat"]
        latencies = stage_latencies(result["recording"])
    report = {"scene": args.env, "route": args.route, "backend": args.backend,
              "finished": result["finished"], "steps": result["steps"],
              "goal_distance_m": result["goal_distance_m"], "stages": latencies}
    print(json.dumps(report) if args.json else json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
