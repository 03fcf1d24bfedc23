"""`topnav bench loop`: the step-time budget of the operator graph during a repeat task.

Teaches a route once, builds its memory, then repeats it through the real operator processes
once per perception configuration (``--backend``, ``--runtime``, ``--precision``,
``--max-keypoints``, ``--depth-confidence``: comma-separated lists, every combination, or
``--config``; see :mod:`topnav.bench.configs`; the default configuration
always runs first and every other is also given as a ratio to it, since absolute times on a
shared machine drift). Each repeat's MCAP recording gives, per frame ``seq``, from the
``stamp_ns`` every message carries (set by the publishing process, one clock: one machine)
and the stage times the camera and registration measure themselves (``stage_ms``):

- render: the camera's sim step and render of the frame;
- transport: the recorder's receive time minus the frame's stamp;
- embedding: its output stamp minus the frame's stamp (so with the frame's transport);
- extraction, matching, fit: the registration operator's own times (the fit is the
  back-projection and RANSAC);
- registration: its output stamp minus the frame's stamp (all of the above, and waiting);
- watchdog: its output stamp minus the frame's stamp;
- policy: its output stamp minus the registration's stamp;
- decision: the planner's command stamp minus the latest of its inputs' stamps;
- step period: between consecutive frames' stamps.

Prints median and p90 in ms per stage and configuration.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from topnav.bench import with_machine
from topnav.bench.configs import Config, add_config_args, configs_from_args
from topnav.cli.common import (
    OneLineArgumentParser,
    add_dataflow_args,
    add_progress_args,
    add_scene_args,
    load_flow,
    progress_of,
)
from topnav.params import EPS_SELECT
from topnav.progress import Progress
from topnav.transport.bus import (
    COMMAND_KEY,
    EMBEDDING_KEY,
    FRAME_KEY,
    OBSTACLE_KEY,
    POLICY_KEY,
    REGISTRATION_KEY,
)
from topnav.transport.dataflow import with_params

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

    from topnav.transport.recording import iter_messages

    stamps: dict[str, dict[int, int]] = defaultdict(dict)
    own: dict[str, dict[int, float]] = defaultdict(dict)  # stage_ms the operators measured
    transport = []
    for topic, payload, log_ns in iter_messages(str(recording)):
        stage = next((s for k, s in STAGES.items() if topic.endswith(k)), None)
        if stage is None:
            continue
        msg = msgpack.unpackb(payload)
        if msg["seq"] in stamps[stage]:
            continue  # the first, not heartbeats
        stamps[stage][msg["seq"]] = msg["stamp_ns"]
        if stage == "frame":
            transport.append(log_ns - msg["stamp_ns"])
        for name, ms in (msg.get("stage_ms") or {}).items():
            own[name][msg["seq"]] = float(ms) * 1e6  # ns, as the stamps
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
            out["decision"].append(stamps["command"][seq] - max(inputs))
    seqs = sorted(frame)
    out["step_period"] = [frame[b] - frame[a] for a, b in zip(seqs, seqs[1:], strict=False)
                          if b == a + 1]
    out["transport"] = transport
    for name, values in own.items():
        out[name] = list(values.values())

    def stats(values: list[float]) -> dict[str, float]:
        ms = np.asarray(values, float) / 1e6
        return {"median_ms": round(float(np.median(ms)), 3),
                "p90_ms": round(float(np.percentile(ms, 90)), 3), "n": int(len(ms))}

    return {name: stats(v) for name, v in out.items() if v}


# The table's rows, in the order a frame meets them.
ROWS = ("render", "transport", "embedding", "extraction", "matching", "fit", "registration",
        "watchdog", "policy", "decision", "step_period")


def measure(flow: Any, configs: list[Config], scene: str, route: str, work: Path, seed: int,
            eps_select: float, progress: Progress) -> list[dict[str, Any]]:
    """Teach ``route`` once, then repeat it once per configuration: one row each, the first
    being the reference the others' ``ratio_to_first`` (median over median) compares with."""
    from topnav.tasks import build_memory, repeat, teach

    name = f"{scene}-{route}"
    taught = teach(flow, scene, route, work / f"teach-{name}.mcap", seed=seed, progress=progress)
    memory = build_memory(Path(taught["recording"]), work / f"memory-{name}",
                          eps_select=eps_select, progress=progress)["memory"]
    rows: list[dict[str, Any]] = []
    for i, config in enumerate(configs):
        progress(f"repeat {name} with {config.label} ({i + 1} of {len(configs)})")
        embedding = {} if config.runtime == "auto" else {"runtime": config.runtime}
        # A configuration's fields are the registration operator's parameters of those names.
        run_flow = with_params(flow, registration=dataclasses.asdict(config), embedding=embedding)
        result = repeat(run_flow, scene, Path(memory), seed=seed,
                        recording=work / f"repeat-{name}-{i}.mcap", progress=progress)
        stages = stage_latencies(result["recording"])
        row = {**config.as_dict(), "finished": result["finished"], "steps": result["steps"],
               "goal_distance_m": result["goal_distance_m"], "stages": stages}
        if rows:
            first = rows[0]["stages"]
            row["ratio_to_first"] = {k: round(v["median_ms"] / first[k]["median_ms"], 3)
                                     for k, v in stages.items()
                                     if k in first and first[k]["median_ms"] > 0}
        rows.append(row)
    return rows


def table(rows: list[dict[str, Any]]) -> str:
    """The rows as a text table: stage by configuration, median (p90) ms."""
    width = max(24, *(len(r["label"]) for r in rows))
    lines = ["stage          " + "".join(f"{r['label']:>{width + 2}s}" for r in rows)]
    for stage in ROWS:
        cells = []
        for r in rows:
            s = r["stages"].get(stage)
            cells.append(f"{s['median_ms']:.1f} ({s['p90_ms']:.1f})" if s else "-")
        lines.append(f"{stage:15s}" + "".join(f"{c:>{width + 2}s}" for c in cells))
    outcomes = [f"{'finished' if r['finished'] else 'not finished'} {r['goal_distance_m']:.2f} m"
                for r in rows]
    lines.append(f"{'outcome':15s}" + "".join(f"{c:>{width + 2}s}" for c in outcomes))
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    parser = OneLineArgumentParser(prog="topnav bench loop", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_scene_args(parser)
    parser.set_defaults(env="room")
    parser.add_argument("--route", default="left")
    add_config_args(parser)
    parser.add_argument("--eps-select", type=float, default=EPS_SELECT)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--keep", type=Path, default=None, help="keep the runs in this folder")
    add_dataflow_args(parser, private=True)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    configs = configs_from_args(parser, args, first=Config())
    flow = load_flow(args, private=True)
    with tempfile.TemporaryDirectory(prefix="topnav-bench-loop-") as tmp:
        work = args.keep or Path(tmp)
        rows = measure(flow, configs, args.env, args.route, work, args.seed, args.eps_select,
                       progress_of(args))
    report = {"scene": args.env, "route": args.route, "configurations": rows}
    print(json.dumps(with_machine(report)) if args.json else
          f"{args.env}/{args.route}, median (p90) ms per stage\n{table(rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
