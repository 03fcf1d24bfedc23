"""`topnav bench demo`: the README's demo, timed.

Runs the demo's task (``topnav demo``: teach the room's two routes, build their map, navigate
across both with a box on the first) ``--runs`` times on a private endpoint, each into a
fresh folder, and reports per run the outcome, the goal distance, the steps, the recoveries
and the wall time, split into teaching and mapping and navigating.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from topnav.bench import with_machine
from topnav.cli.common import (
    OneLineArgumentParser,
    add_dataflow_args,
    add_progress_args,
    load_flow,
    progress_of,
)


def run_demo(flow: Any, out: Path, seed: int, progress: Any) -> dict[str, Any]:
    from topnav.scenarios import DEMO_TASK, run_task
    from topnav.tasks import registration_backend

    t0 = time.monotonic()
    row = run_task(flow, DEMO_TASK, out, seed=seed, progress=progress)
    detail = row.pop("detail")
    return {"finished": row["finished"], "goal_distance_m": row["goal_distance_m"],
            "steps": row["auto_steps"], "trajectory_m": row["trajectory_m"],
            "keyframes": row["keyframes"], "taught_frames": row["manual_steps"],
            "recoveries": [r["cause"] for r in detail["recoveries"]],
            "feature_backend": registration_backend(flow),
            "wall_s": round(time.monotonic() - t0, 1)}


def main(argv: list[str]) -> int:
    parser = OneLineArgumentParser(prog="topnav bench demo", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=1, help="how many times (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="scene variant seed (default 0)")
    parser.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    add_dataflow_args(parser, private=True)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error(f"--runs {args.runs}: expected at least 1")
    progress = progress_of(args)
    runs = []
    for k in range(args.runs):
        progress(f"bench demo: run {k + 1} of {args.runs}")
        with tempfile.TemporaryDirectory(prefix="topnav-bench-demo-") as tmp:
            runs.append(run_demo(load_flow(args, private=True), Path(tmp), args.seed, progress))
    walls = [r["wall_s"] for r in runs]
    report = with_machine({"seed": args.seed, "runs": runs,
                           "finished": sum(r["finished"] for r in runs),
                           "wall_s_median": round(float(np.median(walls)), 1)})
    print(json.dumps(report) if args.json else
          "\n".join(f"run {k}: {'finished' if r['finished'] else 'not finished'}, "
                    f"{r['goal_distance_m']} m from the goal, {r['steps']} steps, "
                    f"{r['wall_s']} s" for k, r in enumerate(runs, 1)))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
