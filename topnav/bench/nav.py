"""`topnav bench nav`: topological navigation suites through the real operator graph.

``--suite paper``: the eight tasks of the paper's Table 2 (topnav.scenarios.PAPER_TASKS):
each scene's routes are taught by the scripted expert, mapped with the scene's thresholds,
and every task runs from its start to its goal node with its obstacles and scene changes.
Prints one row per task and a summary, writes a PNG and a JSON row per task and
``table.md`` beside the paper's numbers (with ``--only``, the table also takes the other
tasks' rows left in ``--out`` by earlier runs).

``--suite random``: kidnapped starts. Per task (scenes in turn): a random map node, a start
within 0.5 m of its keyframe (collision-free) with a uniformly random heading, and a random
goal node the directed map can reach from that node (ground truth picks the task, never
steers; ``--max-path`` bounds the planned length so the suite fits in an hour here). Success:
finished within 0.25 m of the goal keyframe's position.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from topnav.bench import with_machine
from topnav.cli.common import (
    add_dataflow_args,
    add_progress_args,
    add_video_args,
    load_flow,
    progress_of,
    write_run_video,
)
from topnav.progress import Progress
from topnav.transport.dataflow import with_params

SUCCESS_M = 0.25
PAPER_TABLE = {  # the paper's Table 2: goal distance (m), trajectory (m), recovery
    1: (0.09, 45.1, "none"), 2: (0.07, 33.3, "none"), 3: (0.02, 1.0, "none"),
    4: (0.01, 4.3, "none"), 5: (0.01, 5.7, "obstacle"), 6: (0.21, 11.1, "low_similarity"),
    7: (0.15, 50.4, "none"), 8: (0.28, 39.5, "low_similarity"),
}


def summary_of(rows: list[dict[str, Any]]) -> dict[str, Any]:
    dists = [r["goal_distance_m"] for r in rows if r["goal_distance_m"] is not None]
    return {"finished": sum(r["finished"] for r in rows), "count": len(rows),
            "mean_goal_distance_m": round(float(np.mean(dists)), 4) if dists else None,
            "median_goal_distance_m": round(float(np.median(dists)), 4) if dists else None,
            "max_goal_distance_m": round(float(np.max(dists)), 4) if dists else None,
            "total_trajectory_m": round(sum(r["trajectory_m"] for r in rows), 2)}


def markdown_table(rows: list[dict[str, Any]]) -> str:
    head = ("| task | env | eps_select | eps_visual | eps_nav | manual steps | keyframes | "
            "auto steps | recovery | goal dist. (m) | traj. (m) | finished | paper: goal dist. "
            "/ traj. / recovery |")
    lines = [head, "|" + " --- |" * 13]
    for r in rows:
        paper = PAPER_TABLE.get(r["task"])
        lines.append(
            f"| {r['task']} | {r['env']} | {r['eps_select']} | {r['eps_visual'] or 'n/a'} | "
            f"{r['eps_nav']} | {r['manual_steps']} | {r['keyframes']} | {r['auto_steps']} | "
            f"{r['recovery']} | {r['goal_distance_m']} | {r['trajectory_m']} | "
            f"{'yes' if r['finished'] else 'no'} | "
            + (f"{paper[0]} / {paper[1]} / {paper[2]} |" if paper else "- |"))
    return "\n".join(lines) + "\n"


def paper_suite(flow: Any, out: Path, seed: int, only: list[int] | None,
                progress: Progress, video: bool = False) -> dict[str, Any]:
    from topnav.files import atomic_write_bytes
    from topnav.scenarios import PAPER_TASKS, run_task

    tasks = [t for t in PAPER_TASKS if not only or t.number in only]
    with progress.bar("bench nav paper", total=len(tasks), unit="task", leave=True) as bar:
        for k, task in enumerate(tasks, start=1):
            progress(f"bench nav paper [{k}/{len(tasks)}] task {task.number}: {task.scene}, "
                     f"{task.what}")
            t0 = time.monotonic()
            row = run_task(flow, task, out, seed=seed, progress=progress)
            if video:
                row["video"] = write_run_video(Path(row["recording"]), progress)
            row["wall_s"] = round(time.monotonic() - t0, 1)
            row.pop("detail")
            atomic_write_bytes(out / f"task{task.number}.json", json.dumps(row).encode())
            progress(f"  -> {'finished' if row['finished'] else 'NOT finished'}, goal distance "
                     f"{row['goal_distance_m']} m, {row['trajectory_m']} m driven, recovery "
                     f"{row['recovery']} ({row['wall_s']} s)")
            bar.update()
    # The table holds every task of the suite whose row is in ``out``: those just run and,
    # with --only, the others' rows from earlier runs into the same folder.
    rows = [json.loads((out / f"task{t.number}.json").read_text()) for t in PAPER_TASKS
            if (out / f"task{t.number}.json").is_file()]
    table = out / "table.md"
    atomic_write_bytes(table, markdown_table(rows).encode())
    return {"tasks": rows, "summary": summary_of(rows), "table": str(table)}


def random_start(scene: str, seed: int, near: np.ndarray, rng: np.random.Generator,
                 radius_m: float = 0.5) -> tuple[float, float, float]:
    """A collision-free pose within ``radius_m`` of ``near`` (x, y) with a random heading."""
    from topnav.sim import make_env

    env = make_env(scene, seed)
    try:
        for _ in range(200):
            r, a = radius_m * math.sqrt(rng.uniform()), rng.uniform(0, 2 * math.pi)
            x, y = near[0] + r * math.cos(a), near[1] + r * math.sin(a)
            if not env.collides(x, y):
                return float(x), float(y), float(rng.uniform(-math.pi, math.pi))
    finally:
        env.close()
    return float(near[0]), float(near[1]), float(rng.uniform(-math.pi, math.pi))


def random_suite(flow: Any, out: Path, seed: int, count: int, task_seed: int,
                 max_path: int, progress: Progress, resume: bool = False,
                 video: bool = False) -> dict[str, Any]:
    import networkx as nx

    from topnav.files import atomic_write_bytes
    from topnav.mapping.topomap import TopologicalMap
    from topnav.scenarios import SCENE_MAPS, teach_scene
    from topnav.tasks import navigate

    rng = np.random.default_rng(task_seed)
    scenes = list(SCENE_MAPS)
    rows = []
    bar = progress.bar("bench nav random", total=count, unit="task", leave=True)
    for k in range(count):
        bar.update(k - bar.n)
        scene = scenes[k % len(scenes)]
        spec = SCENE_MAPS[scene]
        summary = teach_scene(flow, spec, out / scene, seed=seed, progress=progress)
        topo = TopologicalMap.load(summary["map"])
        G = topo.graph
        for _ in range(100):
            node = int(rng.integers(len(topo)))
            lengths = nx.single_source_shortest_path_length(G, node, cutoff=max_path)
            goals = sorted(n for n, d in lengths.items() if d >= 2)
            if goals:
                break
        goal = int(rng.choice(goals))
        start = random_start(scene, seed, topo.keyframes.poses_gt[node], rng)
        progress(f"bench nav random [{k + 1}/{count}] {scene}: near node {node}, start "
                 f"({start[0]:.2f}, {start[1]:.2f}, {math.degrees(start[2]):.0f} deg), goal "
                 f"node {goal} ({lengths[goal]} edges away)")
        row_file = out / f"random-{k}-{scene}.json"
        task = {"task": k, "env": scene, "near_node": node,
                "start": [round(v, 3) for v in start], "goal": goal,
                "planned_edges": int(lengths[goal])}
        if resume and row_file.is_file():
            row = json.loads(row_file.read_text())
            if all(row.get(key) == value for key, value in task.items()):
                rows.append(row)
                progress(f"  -> {'success' if row['success'] else 'failure'} (kept from "
                         f"{row_file})")
                continue
        t0 = time.monotonic()
        recording = out / f"random-{k}-{scene}.mcap"
        result = navigate(with_params(flow, planner={"eps_nav": spec.eps_nav}), scene,
                          Path(summary["map"]), goal, start, seed=seed,
                          recording=recording, progress=progress)
        result.pop("trajectory")
        ok = bool(result["finished"] and result["goal_distance_m"] is not None
                  and result["goal_distance_m"] <= SUCCESS_M)
        row = {**task, "success": ok, "finished": result["finished"],
               "goal_distance_m": result["goal_distance_m"],
               "trajectory_m": result["trajectory_m"], "steps": result["steps"],
               "recoveries": len(result["recoveries"]), "reason": result["reason"],
               "wall_s": round(time.monotonic() - t0, 1)}
        if video:
            row["video"] = write_run_video(recording, progress)
        atomic_write_bytes(row_file, json.dumps(row).encode())
        rows.append(row)
        progress(f"  -> {'success' if ok else 'failure'}: goal distance "
                 f"{result['goal_distance_m']} m, {result['reason'] or 'finished'}")
    bar.update(count - bar.n)
    bar.close()
    steps_per_m = [r["steps"] / r["trajectory_m"] for r in rows if r["trajectory_m"] > 0]
    summary = summary_of(rows)
    summary["steps_per_m"] = round(float(np.median(steps_per_m)), 2) if steps_per_m else None
    return {"success_rate": round(sum(r["success"] for r in rows) / max(1, len(rows)), 3),
            "tasks": rows, "summary": summary}


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav bench nav", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suite", choices=("paper", "random"), default="paper")
    parser.add_argument("--only", default="", help="paper suite: comma-separated task numbers")
    parser.add_argument("--tasks", type=int, default=40, help="random suite: how many tasks")
    parser.add_argument("--task-seed", type=int, default=0, help="random suite: task seed")
    parser.add_argument("--max-path", type=int, default=30,
                        help="random suite: most edges between the start's node and the goal")
    parser.add_argument("--resume", action="store_true",
                        help="random suite: keep the rows of tasks already run into --out "
                             "(the same task: scene, start and goal)")
    parser.add_argument("--seed", type=int, default=0, help="scene variant seed (default 0)")
    parser.add_argument("--out", type=Path, default=Path("out/bench-nav"),
                        help="folder for recordings, memories, maps and plots (reused)")
    parser.add_argument("--json", action="store_true")
    add_video_args(parser)
    add_dataflow_args(parser, private=True)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    try:
        only = [int(t) for t in args.only.split(",") if t.strip()]
    except ValueError:
        print(f"topnav bench nav: --only {args.only!r}: expected task numbers like 3,5",
              file=sys.stderr)
        return 2
    flow = load_flow(args, private=True)
    args.out.mkdir(parents=True, exist_ok=True)
    if args.suite == "paper":
        report = paper_suite(flow, args.out, args.seed, only, progress_of(args), args.video)
    else:
        report = random_suite(flow, args.out, args.seed, args.tasks, args.task_seed,
                              args.max_path, progress_of(args), args.resume, args.video)
    report = with_machine(report)
    print(json.dumps(report) if args.json else json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
