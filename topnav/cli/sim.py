"""`topnav sim`: list the scenes and their routes, draw a scene.

    topnav sim list [--json] [--env NAME | --scan DIR] [--seed S]
    topnav sim show (--env NAME | --scan DIR) [--seed S] [--day N] --out DIR [--per-route N]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from topnav.cli.common import OneLineArgumentParser, add_scene_args, fail, scene_of
from topnav.progress import Progress
from topnav.viewers.plots import plot_day, plot_floor_plan, plot_route_views


def _list(args: argparse.Namespace, scene: str | None) -> int:
    from topnav.sim import SCENES, build_scene

    scenes = {}
    for ref in [scene] if scene else SCENES:
        spec = build_scene(ref, args.seed)
        scenes[spec.name] = {"routes": {r.name: r.to_json() for r in spec.routes.values()}}
    if args.json:
        print(json.dumps({"scenes": scenes}))
        return 0
    for name, scene in scenes.items():
        print(name)
        for route, r in scene["routes"].items():
            x, y, yaw = r["start"]
            print(f"  {route:<16} {r['length_m']:6.2f} m  {len(r['waypoints']):3d} waypoints  "
                  f"start ({x:.2f}, {y:.2f}, {math.degrees(yaw):.0f} deg)")
    return 0


def _show(args: argparse.Namespace, scene: str) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from topnav.sim import make_env

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    days = [0] if args.day == 0 else [0, args.day]
    envs = [make_env(scene, args.seed, day=d) for d in days]
    try:
        if args.day:
            plot_day(envs[0].spec, envs[1].spec, envs[1].day, out / "topdown.png")
        else:
            plot_floor_plan(envs[0].spec, out / "topdown.png")
        plot_route_views(envs, out / "views.png", args.per_route, Progress())
    finally:
        for env in envs:
            env.close()
    print(json.dumps({"topdown": str(out / "topdown.png"), "views": str(out / "views.png"),
                      "day": envs[-1].day.describe()}))
    return 0


def main(argv: list[str]) -> int:
    parser = OneLineArgumentParser(prog="topnav sim", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True, parser_class=OneLineArgumentParser)
    ls = sub.add_parser("list", help="the scenes with their routes (default: the built-in "
                        "ones)")
    ls.add_argument("--json", action="store_true", help="print one JSON object")
    add_scene_args(ls, default=None)
    show = sub.add_parser("show", help="draw a scene: DIR/topdown.png and DIR/views.png "
                          "(with --day N: that day's beside day 0's)")
    add_scene_args(show, default=None, required=True, day=True)
    show.add_argument("--out", required=True, help="output folder")
    show.add_argument("--per-route", type=int, default=6, help="views per route (default 6)")
    args = parser.parse_args(argv)
    try:
        scene = scene_of(args)
    except ValueError as exc:
        return fail(f"topnav sim {args.cmd}", str(exc))
    if args.cmd == "list":
        return _list(args, scene)
    if args.per_route < 1:
        parser.error("--per-route must be >= 1")
    return _show(args, scene)
