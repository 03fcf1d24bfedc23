"""`topnav demo`: teach two routes of the room, build their topological map, and navigate
across both with an obstacle on the first that forces a recovery.

Every stage runs the operator graph over Zenoh on loopback and is recorded to MCAP; the
result, the recordings and a top-down plot of the run are printed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from topnav.cli.common import (
    add_dataflow_args,
    add_progress_args,
    add_video_args,
    load_flow,
    progress_of,
    write_run_video,
)
from topnav.perception.backends import DEFAULT_BACKEND


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav demo", description=__doc__)
    parser.add_argument("--seed", type=int, default=0, help="scene variant seed (default 0)")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    parser.add_argument("--backend", default=DEFAULT_BACKEND,
                        help=f"registration backend (default {DEFAULT_BACKEND}: the learned one "
                             "this CPU runs fastest; with sift or xfeat the robot no longer "
                             "gets past the obstacle)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    add_video_args(parser)
    add_dataflow_args(parser)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    args.set = [f"registration.backend={args.backend}", *args.set]
    from topnav.scenarios import DEMO_MAP, DEMO_TASK, run_task

    t0 = time.monotonic()
    progress = progress_of(args)
    progress(f"demo: {DEMO_MAP.scene}, routes {' and '.join(DEMO_MAP.routes)}; then navigate "
        f"{DEMO_TASK.what}")
    row = run_task(load_flow(args), DEMO_TASK, args.out, seed=args.seed, progress=progress)
    detail = row.pop("detail")
    if args.video:
        row["video"] = write_run_video(Path(row["recording"]), progress)
    row["wall_s"] = round(time.monotonic() - t0, 1)
    if args.json:
        print(json.dumps({**row, "detail": detail}))
    else:
        causes = ", ".join(f"{r['cause'].replace('_', ' ')} at step {r['step']}"
                           + (f" (edge {r['edge'][0]} -> {r['edge'][1]} removed)"
                              if r["edge"] else "") for r in detail["recoveries"]) or "none"
        print("\n".join([
            f"outcome       {'finished' if row['finished'] else 'stopped: ' + detail['reason']}",
            f"goal          node {detail['goal']}, {row['goal_distance_m']} m from its keyframe",
            f"driven        {row['auto_steps']} steps, {row['trajectory_m']} m",
            f"map           {row['keyframes']} nodes from {row['manual_steps']} taught frames",
            f"path          {len(detail['path_initial'])} nodes planned, "
            f"{len(detail['path_final'])} in the final plan",
            f"recoveries    {causes}",
            f"recording     {row['recording']}",
            f"plot          {row['png']}",
            *([f"video         {row['video']}"] if "video" in row else []),
            f"time          {row['wall_s']} s",
        ]))
    return 0 if row["finished"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
