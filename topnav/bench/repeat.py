"""`topnav bench repeat`: teach-and-repeat accuracy over routes (the paper's tasks 1 and 2).

For each SCENE/ROUTE: the scripted expert teaches the route, its visual memory is built
(A2), and the shipped navigator repeats it from the route's start through the real operator
graph. Prints one row per route (finished, goal distance from the last keyframe, steps,
metres driven against metres taught) and writes, under --out, every run's recordings, a
top-down PNG per run and goal_distances.png.

The default routes are those of the README's table; the target is issue 4's 0.10 m.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from topnav.bench import with_machine
from topnav.cli.common import (
    OneLineArgumentParser,
    add_dataflow_args,
    add_progress_args,
    add_video_args,
    load_flow,
    progress_of,
    write_run_video,
)
from topnav.params import EPS_SELECT

ROUTES = ("apartment/left", "apartment/right", "room/left", "castle/gallery",
          "castle/north-corridor", "house/family-dining", "house/bedroom-entry")
TARGET_M = 0.10


def parse_routes(text: str) -> list[tuple[str, str]]:
    """``"apartment/left,room/left"`` -> [("apartment", "left"), ("room", "left")], checked
    against the scenes' routes."""
    from topnav.sim import SCENES, build_scene

    out = []
    for item in filter(None, (t.strip() for t in text.split(","))):
        scene, sep, route = item.partition("/")
        if not sep or scene not in SCENES:
            raise argparse.ArgumentTypeError(
                f"route {item!r}: expected SCENE/ROUTE with SCENE one of {list(SCENES)}")
        routes = sorted(build_scene(scene, 0).routes)
        if route not in routes:
            raise argparse.ArgumentTypeError(
                f"route {item!r}: scene {scene!r} has routes {routes}")
        out.append((scene, route))
    if not out:
        raise argparse.ArgumentTypeError("no routes given")
    return out


def main(argv: list[str]) -> int:
    parser = OneLineArgumentParser(prog="topnav bench repeat", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--routes", type=parse_routes, default=",".join(ROUTES),
                        help="comma-separated SCENE/ROUTE (default: the README's table)")
    parser.add_argument("--seed", type=int, default=0, help="scene variant seed (default 0)")
    parser.add_argument("--eps-select", type=float, default=None,
                        help="A2's threshold for every route (default: each scene's own, "
                             "topnav/scenarios.py, as the demo and the suites use; "
                             f"{EPS_SELECT} is the paper's)")
    parser.add_argument("--out", type=Path, default=Path("out/bench-repeat"),
                        help="folder for recordings, memories and plots")
    parser.add_argument("--json", action="store_true")
    add_video_args(parser)
    add_dataflow_args(parser, private=True)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    from topnav.scenarios import SCENE_MAPS
    from topnav.tasks import teach_and_repeat
    from topnav.viewers.plots import plot_goal_distances

    flow = load_flow(args, private=True)
    progress = progress_of(args)
    rows = []
    bar = progress.bar("bench repeat", total=len(args.routes), unit="route", leave=True)
    for k, (scene, route) in enumerate(args.routes, start=1):
        progress(f"bench repeat [{k}/{len(args.routes)}] {scene}/{route}")
        t0 = time.monotonic()
        eps_select = args.eps_select or SCENE_MAPS[scene].eps_select
        stages = teach_and_repeat(flow, scene, route, args.out, seed=args.seed,
                                  eps_select=eps_select, progress=progress)
        result = stages["repeat"]
        if args.video:
            result["video"] = write_run_video(Path(result["recording"]), progress)
        rows.append({"scene": scene, "route": route, "finished": result["finished"],
                     "goal_distance_m": result["goal_distance_m"], "steps": result["steps"],
                     "trajectory_m": result["trajectory_m"],
                     "taught_m": stages["teach"]["trajectory_m"],
                     "keyframes": stages["memory"]["keyframes"], "eps_select": eps_select,
                     "end": result["end"], "png": result["png"],
                     **({"video": result["video"]} if args.video else {}),
                     "wall_s": round(time.monotonic() - t0, 1)})
        progress(f"  -> finished {result['finished']}, goal distance "
                 f"{result['goal_distance_m']} m")
        bar.update()
    bar.close()
    png = args.out / "goal_distances.png"
    plot_goal_distances(rows, png, target_m=TARGET_M)
    report = {"routes": rows, "finished": sum(r["finished"] for r in rows),
              "within_target": sum(r["finished"] and r["goal_distance_m"] <= TARGET_M
                                   for r in rows),
              "target_m": TARGET_M, "count": len(rows), "png": str(png)}
    report = with_machine(report)
    print(json.dumps(report) if args.json else json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
