"""`topnav bench lifelong`: a map taught once, over days of a changing place.

The scene's routes are taught on day 0 and mapped with `map build`'s defaults (as the
variants suite maps them). Then on each day 1..``--days`` (topnav.sim.days) the same
``--tasks`` tasks, drawn as the variants suite's (cross-route and kidnapped, on the ground
truth's joins), run twice in that day's world: on the day-0 map as it was (**static**), and
on a copy of it that learned from every finished run before (**lifelong**,
``navigate --learn``: topnav.mapping.views). Where every day so far left the static map at
full success with no low-similarity recovery, the days go on, to ``--extend-to`` (30),
until the static map first fails or recovers.

Per day and map: success, goal distance (median), low-similarity recoveries (summed), the
similarity and inliers at the places reached (medians of the tasks' medians); for the
lifelong map also the views it added and holds. A PNG beside the JSON: success and the
median similarity per day for both maps, and the lifelong map's views. Rows are kept per
(day, map, task) in ``--out``; ``--resume`` keeps those of the same tasks (the lifelong
map's views on disk are those its kept rows learned: a run is learned from only once it
has finished, after its row is computed).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from typing import Any

import numpy as np

from topnav.bench import with_machine
from topnav.cli.common import (
    OneLineArgumentParser,
    add_dataflow_args,
    add_progress_args,
    fail,
    load_flow,
    progress_of,
)
from topnav.progress import Progress

PROG = "topnav bench lifelong"
MAPS = ("static", "lifelong")
DAYS = 10
EXTEND_TO = 30
TASKS = 6


def day_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """One map's figures for one day's rows."""

    def median(key: str) -> float | None:
        values = [r[key] for r in rows if r.get(key) is not None]
        return round(float(np.median(values)), 4) if values else None

    learned = [r.get("learned") or {} for r in rows]
    return {
        "tasks": len(rows), "success": sum(bool(r["success"]) for r in rows),
        "success_rate": round(sum(bool(r["success"]) for r in rows) / len(rows), 4)
        if rows else None,
        "goal_distance_median_m": median("goal_distance_m"),
        "low_similarity_recoveries": sum(r.get("low_similarity_recoveries", 0) for r in rows),
        "similarity_median": median("similarity_median"),
        "inliers_median": median("inliers_median"),
        "learned_views_used": sum(int(r.get("learned_views_used") or 0) for r in rows),
        "views_added": sum(int(x.get("added") or 0) for x in learned),
        "learned_views": next((int(x["learned_views"]) for x in reversed(learned)
                               if x.get("learned_views") is not None), None),
    }


def flawless(day: dict[str, Any]) -> bool:
    """Whether the static map needed nothing of learning that day."""
    static = day["static"]
    return static["success"] == static["tasks"] and static["low_similarity_recoveries"] == 0


def lifelong(flow: Any, out: Path, scene: str, seed: int, days: int, extend_to: int,
             tasks: int, max_path: int, progress: Progress, resume: bool = False
             ) -> dict[str, Any]:
    """The benchmark as a JSON-ready dict (see the module text)."""
    from topnav.bench.nav import draw_task, ground_truth_joins, run_suite_task
    from topnav.mapping.topomap import TopologicalMap
    from topnav.scenarios import CHOSEN, SCENE_MAPS, scene_folder, teach_scene, with_thresholds

    spec = with_thresholds(SCENE_MAPS[scene], CHOSEN)
    progress(f"{PROG}: {scene} (seed {seed}): teach {len(spec.routes)} routes on day 0, map "
             "them with map build's defaults")
    summary = teach_scene(flow, spec, scene_folder(out, scene, seed), seed=seed,
                          progress=progress)
    static_map = Path(summary["map"])
    learning_map = static_map.with_name(static_map.name + "-lifelong")
    if not (resume and learning_map.is_dir()):
        shutil.rmtree(learning_map, ignore_errors=True)
        shutil.copytree(static_map, learning_map)
    topo = TopologicalMap.load(static_map)
    joins = ground_truth_joins(topo)
    drawn = [draw_task(topo, spec, joins, seed, k, max_path) for k in range(tasks)]
    per_day: list[dict[str, Any]] = []
    rows: list[dict[str, Any]] = []
    last = days
    day = 0
    while day < last:
        day += 1
        today: dict[str, Any] = {"day": day}
        for kind in MAPS:
            kept = []
            for task, identity in drawn:
                stem = f"lifelong-{scene}-seed{seed}-day{day}-{kind}-{task.number}"
                progress(f"{PROG}: day {day}, {kind} map, task {task.number}: {task.what}")
                row = run_suite_task(
                    flow, task, spec, seed, out, stem, out / f"{stem}.json",
                    {"task": task.number, "env": scene, "seed": seed, "thresholds": CHOSEN,
                     "day": day, "map_kind": kind, **identity}, progress, resume,
                    day=day, map_dir=static_map if kind == "static" else learning_map,
                    learn=kind == "lifelong")
                kept.append(row)
            today[kind] = day_summary(kept)
            rows += kept
        per_day.append(today)
        if day == last and last < extend_to and all(flawless(d) for d in per_day):
            last += 1  # realistic days left the static map untouched so far: go on
    views = TopologicalMap.load(learning_map).views_summary()
    teach_views = len(topo)
    failing = next((d["day"] for d in per_day if not flawless(d)), None)
    return {"scene": scene, "seed": seed, "days": len(per_day), "tasks_per_day": tasks,
            "map": {"nodes": summary["nodes"], "edges": summary["edges"],
                    "eps_visual": summary["thresholds"]["eps_visual"]},
            "per_day": per_day, "static_first_imperfect_day": failing,
            "lifelong_views": views,
            "lifelong_views_ratio": round((teach_views + views["learned"]) / teach_views, 3),
            "tasks": [{k: r.get(k) for k in ("day", "map_kind", "task", "kind", "success",
                                              "goal_distance_m", "similarity_median",
                                              "inliers_median", "reason")} for r in rows]}


def plot(report: dict[str, Any], path: Path) -> None:
    """Success and median similarity per day for both maps, and the lifelong map's views."""
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    from topnav.viewers.plots import save_figure

    days = [d["day"] for d in report["per_day"]]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for kind, style in zip(MAPS, ("o--", "s-"), strict=True):
        axes[0].plot(days, [d[kind]["success_rate"] for d in report["per_day"]], style,
                     label=f"{kind} map")
        axes[1].plot(days, [d[kind]["similarity_median"] for d in report["per_day"]], style,
                     label=f"{kind} map")
    axes[0].set_ylim(-0.05, 1.05)
    axes[0].set_title("success per day")
    axes[1].set_title("similarity at the places reached (median)")
    axes[2].plot(days, [d["lifelong"]["learned_views"] or 0 for d in report["per_day"]],
                 "s-", color="tab:orange")
    axes[2].set_title("the lifelong map's learned views")
    for ax in axes:
        ax.set_xlabel("day")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.suptitle(f"{report['scene']} (seed {report['seed']}): {report['tasks_per_day']} tasks "
                 "a day, the day-0 map as it was and one that learns", fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def first_and_last_views(scene: str, seed: int, day: int, path: Path,
                         progress: Progress) -> None:
    """Views along every route on day 0 and on ``day``, one row under the other."""
    from topnav.sim import make_env
    from topnav.viewers.plots import plot_route_views

    envs = [make_env(scene, seed, day=d) for d in (0, day)]
    try:
        plot_route_views(envs, path, 4, progress)
    finally:
        for env in envs:
            env.close()


def describe(report: dict[str, Any]) -> str:
    """A line per day: both maps' success, recoveries and similarity."""
    lines = [f"{report['scene']} (seed {report['seed']}), {report['tasks_per_day']} tasks a "
             f"day; map of {report['map']['nodes']} nodes"]
    for d in report["per_day"]:
        s, life = d["static"], d["lifelong"]
        lines.append(
            f"  day {d['day']:>2}: static {s['success']}/{s['tasks']}, "
            f"{s['low_similarity_recoveries']} low-similarity recoveries, similarity "
            f"{s['similarity_median']}; lifelong {life['success']}/{life['tasks']}, "
            f"{life['low_similarity_recoveries']} recoveries, similarity "
            f"{life['similarity_median']}, {life['views_added']} views added "
            f"({life['learned_views']} learned)")
    lines.append(f"lifelong map: {report['lifelong_views_ratio']}x the teach map's views")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    from topnav.scenarios import SCENE_MAPS
    from topnav.tasks import TaskError

    parser = OneLineArgumentParser(prog=PROG, description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", choices=tuple(SCENE_MAPS), default="house")
    parser.add_argument("--seed", type=int, default=0, help="scene variant seed (default 0)")
    parser.add_argument("--days", type=int, default=DAYS, help=f"days (default {DAYS})")
    parser.add_argument("--extend-to", type=int, default=EXTEND_TO, help=(
        "while the static map is flawless on every day, go on to this day (default "
        f"{EXTEND_TO}; --days to turn it off)"))
    parser.add_argument("--tasks", type=int, default=TASKS, help=f"tasks a day (default {TASKS})")
    parser.add_argument("--max-path", type=int, default=30,
                        help="most edges between a kidnapped start's node and its goal")
    parser.add_argument("--out", type=Path, default=Path("out/bench-lifelong"))
    parser.add_argument("--resume", action="store_true",
                        help="keep the rows of the same tasks already in --out")
    parser.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    add_dataflow_args(parser, private=True)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    for dest, least in (("seed", 0), ("days", 1), ("tasks", 1), ("max_path", 2)):
        if getattr(args, dest) < least:
            parser.error(f"--{dest.replace('_', '-')} {getattr(args, dest)}: expected at "
                         f"least {least}")
    if args.extend_to < args.days:
        args.extend_to = args.days
    flow = load_flow(args, private=True)
    args.out.mkdir(parents=True, exist_ok=True)
    try:
        report = lifelong(flow, args.out, args.scene, args.seed, args.days, args.extend_to,
                          args.tasks, args.max_path, progress_of(args), args.resume)
    except TaskError as exc:
        return fail(PROG, str(exc))
    png = args.out / f"lifelong-{args.scene}-seed{args.seed}.png"
    plot(report, png)
    views = args.out / f"lifelong-{args.scene}-seed{args.seed}-views.png"
    first_and_last_views(args.scene, args.seed, report["days"], views, progress_of(args))
    report = with_machine({**report, "png": str(png), "views_png": str(views)})
    print(json.dumps(report) if args.json else describe(report))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
