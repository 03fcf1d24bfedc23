"""`topnav sim`: list the scenes and their routes, draw a scene.

    topnav sim list [--json] [--env NAME | --scan DIR] [--seed S]
    topnav sim show (--env NAME | --scan DIR) [--seed S] --out DIR [--per-route N]
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from topnav.cli.common import OneLineArgumentParser, add_scene_args, fail, scene_of
from topnav.progress import QUIET, Progress
from topnav.viewers.plots import plot_floor_plan, save_figure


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


def draw_views(env, path: Path, per_route: int, progress: Progress = QUIET) -> None:
    """Mosaic: one row per route, ``per_route`` colour views each followed by its depth."""
    import matplotlib.pyplot as plt

    from topnav.sim import drive_route

    routes = list(env.routes.values())
    fig, axes = plt.subplots(len(routes), 2 * per_route,
                             figsize=(2 * per_route * 1.3, len(routes) * 1.45), squeeze=False)
    far = max(env.spec.bounds[2] - env.spec.bounds[0], env.spec.bounds[3] - env.spec.bounds[1])
    for row, route in zip(axes, routes, strict=True):
        progress(f"driving {env.name}/{route.name}")
        steps = drive_route(env, route)
        picks = np.linspace(0, len(steps) - 1, per_route).round().astype(int)
        for k, i in enumerate(picks):
            obs = steps[i].obs
            row[2 * k].imshow(obs.rgb)
            row[2 * k + 1].imshow(np.where(obs.depth > 0, obs.depth, np.nan), cmap="turbo",
                                  vmin=0, vmax=min(far, 12.0))
            row[2 * k].set_title(f"{route.name} #{i}" if k == 0 else f"#{i}", fontsize=6)
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(f"{env.name} (seed {env.seed}): colour and depth (0-12 m) along each route",
                 fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def _show(args: argparse.Namespace, scene: str) -> int:
    import matplotlib

    matplotlib.use("Agg")
    from topnav.sim import make_env

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with make_env(scene, args.seed) as env:
        plot_floor_plan(env.spec, out / "topdown.png")
        draw_views(env, out / "views.png", args.per_route, Progress())
    print(json.dumps({"topdown": str(out / "topdown.png"), "views": str(out / "views.png")}))
    return 0


def main(argv: list[str]) -> int:
    parser = OneLineArgumentParser(prog="topnav sim", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="cmd", required=True, parser_class=OneLineArgumentParser)
    ls = sub.add_parser("list", help="the scenes with their routes (default: the built-in "
                        "ones)")
    ls.add_argument("--json", action="store_true", help="print one JSON object")
    add_scene_args(ls, default=None)
    show = sub.add_parser("show", help="draw a scene: DIR/topdown.png and DIR/views.png")
    add_scene_args(show, default=None, required=True)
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
