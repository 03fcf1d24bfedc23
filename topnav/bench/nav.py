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
steers; ``--max-path`` bounds the planned length so the suite fits in an hour here).

``--suite variants``: unseen scene variants. Per seed of ``--seeds`` and scene of
``--scenes``: every route of the scene's map is taught on that seed's variant and mapped
with `map build`'s defaults only (eps_select 0.90, eps_visual chosen from the memories;
none of the scenes' tuned thresholds), then ``--tasks`` tasks, seeded by (seed, scene, task)
and alternating: cross-route (a start at one route's start or keyframe, a goal keyframe on
another route) and kidnapped (drawn as the random suite's). Their goals are drawn on the
ground truth's joins of the keyframes (each route in teach order, and from a keyframe to one
of another route within 0.75 m and 45 deg that the unicycle reaches from it by A3's
geometric criteria or by turning in place, as a map's edges: the robot drives forward only),
not on the map's edges, so that the tasks do not depend on the map under test. Prints the
success rate per scene and overall and the thresholds each map chose.

``--suite scan --scan DIR``: the variants suite's tasks in a scanned room (topnav.sim.scan):
its routes, drawn through its free space, taught and mapped with `map build`'s defaults.

Success: finished within 0.25 m of the goal keyframe's position. Every suite writes a PNG,
a recording and a JSON row per task into ``--out``, and ``--resume`` keeps the rows of the
same tasks already there. Teach recordings are kept per scene variant and maps per kind of
thresholds (``--thresholds chosen``: the paper and random suites on maps built as the
variants suite builds them), so a stopped run goes on where it was.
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
    OneLineArgumentParser,
    add_dataflow_args,
    add_progress_args,
    add_video_args,
    load_flow,
    progress_of,
    scene_of,
    write_run_video,
)
from topnav.progress import Progress

PAPER_TABLE = {  # the paper's Table 2: goal distance (m), trajectory (m), recovery
    1: (0.09, 45.1, "none"), 2: (0.07, 33.3, "none"), 3: (0.02, 1.0, "none"),
    4: (0.01, 4.3, "none"), 5: (0.01, 5.7, "obstacle"), 6: (0.21, 11.1, "low_similarity"),
    7: (0.15, 50.4, "none"), 8: (0.28, 39.5, "low_similarity"),
}
KIDNAP_RADIUS_M = 0.5
# Ground truth's joins for the variants suite's goals: keyframes of two routes this close
# see nearly the same view, so a map that joins nothing there is the map's failure.
JOIN_NEAR_M = 0.75
JOIN_TURN_RAD = math.radians(45.0)
# A registered edge between memories that puts its keyframe further than this from where the
# ground truth has it joins two places that only look alike.
LOOK_ALIKE_M = 1.0
VARIANT_SEEDS = (1, 2, 3)
TASKS_PER_VARIANT = 10
CROSS_ROUTE, KIDNAPPED = "cross-route", "kidnapped"

# Options that only some suites take: dest -> those suites.
SUITE_OPTIONS = {
    "only": ("paper", "random", "variants", "scan"), "seed": ("paper", "random"),
    "thresholds": ("paper", "random"), "tasks": ("random", "variants", "scan"),
    "task_seed": ("random",), "max_path": ("random", "variants", "scan"),
    "seeds": ("variants",), "scenes": ("variants",), "scan": ("scan",),
}


def summary_of(rows: list[dict[str, Any]]) -> dict[str, Any]:
    dists = [r["goal_distance_m"] for r in rows if r["goal_distance_m"] is not None]
    return {"finished": sum(r["finished"] for r in rows), "count": len(rows),
            "mean_goal_distance_m": round(float(np.mean(dists)), 4) if dists else None,
            "median_goal_distance_m": round(float(np.median(dists)), 4) if dists else None,
            "max_goal_distance_m": round(float(np.max(dists)), 4) if dists else None,
            "total_trajectory_m": round(sum(r["trajectory_m"] for r in rows), 2)}


def success_rate(rows: list[dict[str, Any]]) -> float:
    return round(sum(r["success"] for r in rows) / max(1, len(rows)), 3)


def success_by(rows: list[dict[str, Any]], key: str) -> dict[str, dict[str, Any]]:
    """Successes, count and rate of the rows grouped by ``row[key]`` (first-seen order)."""
    groups: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(str(r[key]), []).append(r)
    return {name: {"success": sum(r["success"] for r in group), "count": len(group),
                   "success_rate": success_rate(group)} for name, group in groups.items()}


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


def variant_tag(seed: int, thresholds: str) -> str:
    """The file-name tag of a run's tasks: none for seed 0 with tuned thresholds (the names
    of earlier runs), else ``-seedS`` and/or ``-chosen``."""
    from topnav.scenarios import CHOSEN

    return (f"-seed{seed}" if seed else "") + ("-chosen" if thresholds == CHOSEN else "")


def outcome(row: dict[str, Any]) -> str:
    return (f"{'success' if row['success'] else 'failure'} "
            f"({'finished' if row['finished'] else 'not finished'})")


def run_suite_task(flow: Any, task: Any, spec: Any, seed: int, out: Path, stem: str,
                   row_file: Path, identity: dict[str, Any], progress: Progress,
                   resume: bool = False, video: bool = False, robot: str = "sim",
                   teach_robot: str = "sim", **options: Any) -> dict[str, Any]:
    """One task of a suite (:func:`topnav.scenarios.run_task` on ``spec``, files
    ``out/STEM.*``, ``options`` passed on), its row written to ``row_file``. With ``resume``,
    the row already there when it is of the same task (every item of ``identity`` equal, and
    the flow's feature backend; the row holds them)."""
    from topnav.files import atomic_write_bytes
    from topnav.scenarios import run_task
    from topnav.tasks import registration_backend

    identity = {**identity, "feature_backend": registration_backend(flow)}
    if resume and row_file.is_file():
        try:
            kept = json.loads(row_file.read_text())
        except (OSError, ValueError):
            kept = {}
        if all(kept.get(key) == value for key, value in identity.items()):
            progress(f"  -> {outcome(kept)} (kept from {row_file})")
            return kept
    t0 = time.monotonic()
    row = run_task(flow, task, out, seed=seed, progress=progress, spec=spec, stem=stem,
                   robot=robot, teach_robot=teach_robot, **options)
    row.pop("detail")
    row.update(identity)
    if video:
        row["video"] = write_run_video(Path(row["recording"]), progress)
    row["wall_s"] = round(time.monotonic() - t0, 1)
    atomic_write_bytes(row_file, json.dumps(row).encode())
    progress(f"  -> {outcome(row)}: goal distance {row['goal_distance_m']} m, "
             f"{row['trajectory_m']} m driven, recovery {row['recovery']}"
             f"{', ' + row['reason'] if row['reason'] else ''} ({row['wall_s']} s)")
    return row


def paper_suite(flow: Any, out: Path, seed: int, only: list[int] | None, thresholds: str,
                progress: Progress, resume: bool = False,
                video: bool = False, robot: str = "sim",
                teach_robot: str = "sim") -> dict[str, Any]:
    from topnav.files import atomic_write_bytes
    from topnav.scenarios import PAPER_TASKS, SCENE_MAPS, with_thresholds

    tag = (variant_tag(seed, thresholds) + ("" if robot == "sim" else f"-{robot}")
           + ("" if teach_robot == "sim" else "-taught-ros2"))
    tasks = [t for t in PAPER_TASKS if not only or t.number in only]
    with progress.bar("bench nav paper", total=len(tasks), unit="task", leave=True) as bar:
        for k, task in enumerate(tasks, start=1):
            progress(f"bench nav paper [{k}/{len(tasks)}] task {task.number}: {task.scene}, "
                     f"{task.what}")
            run_suite_task(flow, task, with_thresholds(SCENE_MAPS[task.scene], thresholds),
                           seed, out, f"task{task.number}-{task.scene}{tag}",
                           out / f"task{task.number}{tag}.json",
                           {"task": task.number, "env": task.scene, "seed": seed,
                            "thresholds": thresholds, "robot": robot,
                            "teach_robot": teach_robot}, progress, resume, video, robot,
                           teach_robot)
            bar.update()
    # The table holds every task of the suite whose row is in ``out``: those just run and,
    # with --only, the others' rows from earlier runs into the same folder.
    rows = [json.loads((out / f"task{t.number}{tag}.json").read_text()) for t in PAPER_TASKS
            if (out / f"task{t.number}{tag}.json").is_file()]
    table = out / f"table{tag}.md"
    atomic_write_bytes(table, markdown_table(rows).encode())
    return {"seed": seed, "thresholds": thresholds, "tasks": rows, "summary": summary_of(rows),
            "table": str(table)}


def random_start(scene: str, seed: int, near: np.ndarray, rng: np.random.Generator,
                 radius_m: float = KIDNAP_RADIUS_M) -> tuple[float, float, float]:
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


def kidnapped_draw(graph: Any, poses_gt: np.ndarray, scene: str, seed: int,
                   rng: np.random.Generator, max_path: int
                   ) -> tuple[tuple[float, float, float], dict[str, Any]]:
    """A kidnapped start: a random node of ``graph``, a start near its keyframe
    (:func:`random_start`) and a goal node 2 to ``max_path`` edges of ``graph`` away.
    Returns the start and the task's identity (near_node, start, goal, planned_edges)."""
    import networkx as nx

    for _ in range(100):
        node = int(rng.integers(len(poses_gt)))
        lengths = nx.single_source_shortest_path_length(graph, node, cutoff=max_path)
        goals = sorted(n for n, d in lengths.items() if d >= 2)
        if goals:
            break
    goal = int(rng.choice(goals))
    start = random_start(scene, seed, poses_gt[node], rng)
    return start, {"near_node": node, "start": [round(v, 3) for v in start], "goal": goal,
                   "planned_edges": int(lengths[goal])}


def memory_of_nodes(topo: Any) -> np.ndarray:
    """The memory (route) index of every node of ``topo``."""
    from topnav.mapping.joins import node_memories

    return node_memories(topo.memories, len(topo))


def ground_truth_joins(topo: Any, near_m: float = JOIN_NEAR_M,
                       max_turn_rad: float = JOIN_TURN_RAD) -> Any:
    """The map an ideal build would make of ``topo``'s keyframes, from their ground-truth
    poses: each memory's keyframes in teach order, and ``i -> j`` between keyframes of two
    memories within ``near_m`` and ``max_turn_rad`` of each other where the unicycle gets
    from i to j (:func:`topnav.mapping.topomap.unicycle_move`, A3's default thresholds)."""
    import networkx as nx

    from topnav.mapping.topomap import unicycle_move

    poses = np.asarray(topo.keyframes.poses_gt, np.float64)
    memory = memory_of_nodes(topo)
    G = nx.DiGraph()
    G.add_nodes_from(range(len(poses)))
    for span in topo.memories:
        nx.add_path(G, range(span["first_node"], span["last_node"] + 1))
    apart = np.linalg.norm(poses[:, None, :2] - poses[None, :, :2], axis=-1)
    turn = np.abs(np.angle(np.exp(1j * (poses[:, None, 2] - poses[None, :, 2]))))
    close = (apart <= near_m) & (turn <= max_turn_rad) & (memory[:, None] != memory[None, :])
    for i, j in zip(*np.nonzero(close), strict=True):
        ahead, beside = offset_seen_from(poses, i, j)
        yaw = math.remainder(poses[j, 2] - poses[i, 2], math.tau)
        if unicycle_move(ahead, abs(beside), yaw) is not None:
            G.add_edge(int(i), int(j))
    return G


def offset_seen_from(poses: np.ndarray, i: int, j: int) -> tuple[float, float]:
    """Where ground-truth pose ``j`` (x, y, yaw rows) lies seen from pose ``i``: metres
    ahead and to the left."""
    dx, dy = poses[j, :2] - poses[i, :2]
    c, s = math.cos(poses[i, 2]), math.sin(poses[i, 2])
    return float(c * dx + s * dy), float(c * dy - s * dx)


def look_alike_edges(topo: Any, off_m: float = LOOK_ALIKE_M) -> dict[str, int]:
    """How many of ``topo``'s registered edges between memories there are (``between``) and
    how many of them (``look_alikes``) put keyframe j more than ``off_m`` from where its
    ground-truth pose lies, seen from keyframe i (the edge's ``lateral`` is a distance, so
    either side counts)."""
    from topnav.mapping.topomap import REGISTERED_KINDS

    poses = np.asarray(topo.keyframes.poses_gt, np.float64)
    memory = memory_of_nodes(topo)
    between = look_alikes = 0
    for i, j, e in topo.graph.edges(data=True):
        if memory[i] == memory[j] or e.get("kind") not in REGISTERED_KINDS:
            continue
        ahead, beside = offset_seen_from(poses, i, j)
        off = math.hypot(ahead - e["ahead"], abs(beside) - e["lateral"])
        between += 1
        look_alikes += off > off_m
    return {"between": between, "look_alikes": look_alikes}


def cross_route_draw(topo: Any, routes: tuple[str, ...], joins: Any,
                     rng: np.random.Generator
                     ) -> tuple[tuple[float, float, float], dict[str, Any]]:
    """A start on one route (half the time its teach start, its first keyframe; else any of
    its keyframes), at that keyframe's pose, and a goal keyframe of another route that
    ``joins`` reach from there in 2 edges or more. Returns the start and the task's
    identity."""
    import networkx as nx

    from topnav.scenarios import keyframe_of

    memory = memory_of_nodes(topo)
    goals_from = {}
    for node in range(len(topo)):
        lengths = nx.single_source_shortest_path_length(joins, node)
        goals = sorted(n for n, d in lengths.items() if d >= 2 and memory[n] != memory[node])
        if goals:
            goals_from[node] = goals
    if not goals_from:
        raise ValueError(f"no keyframe of the routes {', '.join(routes)} reaches another "
                         "route's (ground truth)")
    firsts = [s["first_node"] for s in topo.memories if s["first_node"] in goals_from]
    at_route_start = bool(firsts) and rng.uniform() < 0.5
    node = int(rng.choice(firsts if at_route_start else sorted(goals_from)))
    goal = int(rng.choice(goals_from[node]))
    start = tuple(float(v) for v in topo.keyframes.poses_gt[node])
    start_route, start_keyframe = keyframe_of(topo, routes, node)
    goal_route, goal_keyframe = keyframe_of(topo, routes, goal)
    return start, {"start_route": start_route, "start_keyframe": start_keyframe,
                   "start_node": node, "start": [round(v, 3) for v in start], "goal": goal,
                   "goal_route": goal_route, "goal_keyframe": goal_keyframe}


def random_suite(flow: Any, out: Path, seed: int, count: int, task_seed: int,
                 max_path: int, thresholds: str, progress: Progress, resume: bool = False,
                 video: bool = False, only: list[int] | None = None) -> dict[str, Any]:
    """``count`` kidnapped tasks drawn over the scenes in turn (one generator, ``task_seed``);
    with ``only``, those task numbers alone are run, every task still drawn so that each is
    the one a full run draws."""
    from topnav.mapping.topomap import TopologicalMap
    from topnav.scenarios import (
        SCENE_MAPS,
        Task,
        keyframe_of,
        scene_folder,
        teach_scene,
        with_thresholds,
    )

    tag = variant_tag(seed, thresholds)
    rng = np.random.default_rng(task_seed)
    scenes = list(SCENE_MAPS)
    rows = []
    bar = progress.bar("bench nav random", total=count, unit="task", leave=True)
    for k in range(count):
        bar.update(k - bar.n)
        scene = scenes[k % len(scenes)]
        spec = with_thresholds(SCENE_MAPS[scene], thresholds)
        summary = teach_scene(flow, spec, scene_folder(out, scene, seed), seed=seed,
                              progress=progress)
        topo = TopologicalMap.load(summary["map"])
        start, drawn = kidnapped_draw(topo.graph, topo.keyframes.poses_gt, scene, seed, rng,
                                      max_path)
        progress(f"bench nav random [{k + 1}/{count}] {scene}: near node {drawn['near_node']}, "
                 f"start ({start[0]:.2f}, {start[1]:.2f}, {math.degrees(start[2]):.0f} deg), "
                 f"goal node {drawn['goal']} ({drawn['planned_edges']} edges away)")
        if only and k not in only:
            continue
        task = Task(k, scene, f"kidnapped near node {drawn['near_node']}", start,
                    keyframe_of(topo, spec.routes, drawn["goal"]))
        identity = {"task": k, "env": scene, "seed": seed, "thresholds": thresholds, **drawn}
        rows.append(run_suite_task(flow, task, spec, seed, out, f"random-{k}-{scene}{tag}",
                                   out / f"random-{k}-{scene}{tag}.json", identity, progress,
                                   resume, video))
    bar.update(count - bar.n)
    bar.close()
    steps_per_m = [r["auto_steps"] / r["trajectory_m"] for r in rows if r["trajectory_m"] > 0]
    summary = summary_of(rows)
    summary["steps_per_m"] = round(float(np.median(steps_per_m)), 2) if steps_per_m else None
    return {"seed": seed, "thresholds": thresholds, "success_rate": success_rate(rows),
            "per_scene": success_by(rows, "env"), "tasks": rows, "summary": summary}


def variants_suite(flow: Any, out: Path, seeds: tuple[int, ...], scenes: tuple[str, ...],
                   count: int, max_path: int, progress: Progress, resume: bool = False,
                   video: bool = False, only: list[int] | None = None) -> dict[str, Any]:
    """``count`` tasks per seed and scene (with ``only``, those task numbers of each)."""
    from topnav.scenarios import CHOSEN, SCENE_MAPS, with_thresholds

    maps = [(seed, with_thresholds(SCENE_MAPS[scene], CHOSEN)) for seed in seeds
            for scene in scenes]
    report = drawn_tasks(flow, out, "variants", maps, count, max_path, progress, resume,
                         video, only)
    return {"suite": "variants", "seeds": list(seeds), "scenes": list(scenes), **report}


def scan_suite(flow: Any, out: Path, scan: str, count: int, max_path: int,
               progress: Progress, resume: bool = False, video: bool = False,
               only: list[int] | None = None) -> dict[str, Any]:
    """``count`` tasks in the scanned room ``scan`` (a folder), drawn as the variants
    suite's on the routes the scan draws (:func:`topnav.scenarios.scan_map`)."""
    from topnav.scenarios import scan_map

    report = drawn_tasks(flow, out, "scan", [(0, scan_map(scan))], count, max_path, progress,
                         resume, video, only)
    return {"suite": "scan", "scan": scan, **report}


def drawn_tasks(flow: Any, out: Path, suite: str, maps: list[tuple[int, Any]], count: int,
                max_path: int, progress: Progress, resume: bool = False, video: bool = False,
                only: list[int] | None = None) -> dict[str, Any]:
    """``count`` tasks on each (seed, SceneMap) of ``maps``, taught and mapped with `map
    build`'s defaults, drawn on the ground truth's joins (the module text); files
    ``SUITE-K-SCENE-...`` in ``out``."""
    from topnav.mapping.topomap import TopologicalMap
    from topnav.scenarios import CHOSEN, scene_folder, teach_scene
    from topnav.sim import scene_name

    numbers = [k for k in range(count) if not only or k in only]
    total = len(maps) * len(numbers)
    summaries, rows = [], []
    bar = progress.bar(f"bench nav {suite}", total=total, unit="task", leave=True)
    for seed, spec in maps:
        tag = variant_tag(seed, CHOSEN)
        scene = scene_name(spec.scene)
        progress(f"bench nav {suite}: seed {seed}, {scene}: teach {len(spec.routes)} routes, "
                 "map them with map build's defaults")
        summary = teach_scene(flow, spec, scene_folder(out, scene, seed), seed=seed,
                              progress=progress)
        summaries.append({"seed": seed, "env": scene, "map": summary["map"],
                          "nodes": summary["nodes"], "edges": summary["edges"],
                          "eps_select": spec.eps_select,
                          "eps_visual": summary["thresholds"]["eps_visual"],
                          "eps_visual_choice": summary["eps_visual_choice"],
                          "joined": summary["shape"]["joined"],
                          "keyframes_reached": summary["shape"]["keyframes_reached"]})
        topo = TopologicalMap.load(summary["map"])
        summaries[-1]["edges_between_memories"] = look_alike_edges(topo)
        joins = ground_truth_joins(topo)
        for k in numbers:
            task, drawn = draw_task(topo, spec, joins, seed, k, max_path)
            progress(f"bench nav {suite} [{len(rows) + 1}/{total}] seed {seed}, {scene}, "
                     f"task {k}, {task.what}")
            identity = {"task": k, "env": scene, "seed": seed, "thresholds": CHOSEN, **drawn}
            stem = f"{suite}-{k}-{scene}{tag}"
            rows.append(run_suite_task(flow, task, spec, seed, out, stem,
                                       out / f"{stem}.json", identity, progress, resume,
                                       video))
            bar.update()
    bar.close()
    return {"success_rate": success_rate(rows), "per_scene": success_by(rows, "env"),
            "per_kind": success_by(rows, "kind"), "maps": summaries, "tasks": rows,
            "summary": summary_of(rows)}


def draw_task(topo: Any, spec: Any, joins: Any, seed: int, k: int, max_path: int
              ) -> tuple[Any, dict[str, Any]]:
    """Task ``k`` of a drawn suite on the map ``topo`` of ``spec`` (scene variant ``seed``):
    even ones cross-route, odd ones kidnapped, drawn on the ground truth's ``joins`` (the
    module text); the task and what was drawn (its ``kind`` among them)."""
    from topnav.scenarios import Task, keyframe_of
    from topnav.sim import scene_name
    from topnav.sim.textures import rng_for

    rng = rng_for(seed, scene_name(spec.scene), "bench nav variants", k)
    if k % 2 == 0:
        start, drawn = cross_route_draw(topo, spec.routes, joins, rng)
        what = (f"cross-route: from keyframe {drawn['start_keyframe']} of "
                f"{drawn['start_route']} to keyframe {drawn['goal_keyframe']} of "
                f"{drawn['goal_route']}")
    else:
        start, drawn = kidnapped_draw(joins, topo.keyframes.poses_gt, spec.scene, seed, rng,
                                      max_path)
        what = (f"kidnapped: within {KIDNAP_RADIUS_M} m of node {drawn['near_node']}, goal "
                f"node {drawn['goal']} ({drawn['planned_edges']} edges away)")
    task = Task(k, spec.scene, what, start, keyframe_of(topo, spec.routes, drawn["goal"]))
    return task, {"kind": CROSS_ROUTE if k % 2 == 0 else KIDNAPPED, **drawn}


def format_variants(report: dict[str, Any]) -> str:
    """The variants suite's report as text: the maps' thresholds, a row per task, the
    success rates."""
    from topnav.cli.map import choice_lines

    lines = ["maps (map build's defaults)"]
    for m in report["maps"]:
        lines.append(f"  seed {m['seed']} {m['env']:<10} {m['nodes']} nodes, {m['edges']} "
                     f"edges, eps_select {m['eps_select']:g}, eps_visual {m['eps_visual']:g}"
                     f"{'' if m['joined'] else ', routes NOT joined'}")
        lines += [f"    {text}" for text in choice_lines(m["eps_visual_choice"])
                  if not text.startswith("precision")]  # how it was chosen, and joined
        between = m["edges_between_memories"]
        lines.append(f"    edges between memories {between['between']}, of which "
                     f"{between['look_alikes']} look-alikes (over {LOOK_ALIKE_M:g} m from the "
                     "ground truth)")
    lines += ["tasks", f"  {'seed':<5}{'env':<11}{'task':<5}{'kind':<12}{'start':<24}"
                       f"{'goal':<6}{'result':<9}{'goal dist. (m)':<16}{'traj. (m)':<11}"
                       f"{'recoveries':<12}reason"]
    for r in report["tasks"]:
        start = ", ".join(f"{v:.2f}" for v in r["start"])
        lines.append(f"  {r['seed']:<5}{r['env']:<11}{r['task']:<5}{r['kind']:<12}"
                     f"{start:<24}{r['goal']:<6}{'success' if r['success'] else 'failure':<9}"
                     f"{r['goal_distance_m']!s:<16}{r['trajectory_m']!s:<11}"
                     f"{r['recoveries']!s:<12}{r['reason'] or '-'}")
    rates = [f"{name} {s['success']}/{s['count']} ({s['success_rate']:g})"
             for name, s in report["per_scene"].items()]
    overall = sum(s["success"] for s in report["per_scene"].values())
    lines.append(f"success: {', '.join(rates)}; overall {overall}/{len(report['tasks'])} "
                 f"({report['success_rate']:g})")
    return "\n".join(lines)


def parse_task_numbers(text: str) -> list[int]:
    """``--only``: ``"3,5"`` -> [3, 5], distinct task numbers >= 0 (which exist depends on
    the suite: :func:`parse_args` checks them)."""
    try:
        numbers = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        numbers = []
    if not numbers or min(numbers) < 0 or len(set(numbers)) != len(numbers):
        raise argparse.ArgumentTypeError(f"{text!r}: expected distinct task numbers like 3,5")
    return numbers


def parse_seeds(text: str) -> tuple[int, ...]:
    """``--seeds``: ``"1,2,3"`` -> (1, 2, 3), distinct scene variant seeds >= 0."""
    try:
        seeds = tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        seeds = ()
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"{text!r}: expected distinct scene variant seeds "
                                         ">= 0 like 1,2,3")
    return seeds


def parse_scenes(text: str) -> tuple[str, ...]:
    """``--scenes``: ``"room,house"`` -> ("room", "house"), each a scene of SCENE_MAPS."""
    from topnav.scenarios import SCENE_MAPS

    scenes = tuple(t.strip() for t in text.split(",") if t.strip())
    if not scenes or any(s not in SCENE_MAPS for s in scenes) or len(set(scenes)) != len(scenes):
        raise argparse.ArgumentTypeError(f"{text!r}: expected distinct scenes of "
                                         f"{', '.join(SCENE_MAPS)}, comma-separated")
    return scenes


def parse_args(argv: list[str]) -> argparse.Namespace:
    """The command line, checked: a mistake is one line naming the argument, exit 2."""
    from topnav.scenarios import PAPER_TASKS, SCENE_MAPS, THRESHOLD_KINDS, TUNED

    parser = OneLineArgumentParser(prog="topnav bench nav", description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--suite", choices=("paper", "random", "variants", "scan"),
                        default="paper")
    parser.add_argument("--scan", metavar="DIR", default=None,
                        help="scan suite: the scanned room's folder (a textured OBJ and the "
                             "scanning camera's poses)")
    parser.add_argument("--only", type=parse_task_numbers, default=None,
                        help="paper suite: comma-separated task numbers (1-8); random suite: "
                             "those of its tasks (0 to --tasks - 1), each drawn as in a full "
                             "run; variants suite: those of each seed and scene")
    parser.add_argument("--tasks", type=int, default=None,
                        help="random suite: how many tasks (default 40); variants suite: how "
                             f"many per seed and scene (default {TASKS_PER_VARIANT}); scan "
                             f"suite: how many (default {TASKS_PER_VARIANT})")
    parser.add_argument("--task-seed", type=int, default=None,
                        help="random suite: task seed (default 0)")
    parser.add_argument("--max-path", type=int, default=None,
                        help="random, variants and scan suites: most edges between a kidnapped "
                             "start's node and its goal (default 30)")
    parser.add_argument("--resume", action="store_true",
                        help="keep the rows of tasks already run into --out (the same task: "
                             "scene, seed, thresholds, start and goal)")
    parser.add_argument("--seed", type=int, default=None,
                        help="paper and random suites: scene variant seed (default 0)")
    parser.add_argument("--seeds", type=parse_seeds, default=None,
                        help="variants suite: comma-separated scene variant seeds (default "
                             f"{','.join(map(str, VARIANT_SEEDS))})")
    parser.add_argument("--scenes", type=parse_scenes, default=None,
                        help=f"variants suite: comma-separated scenes (default all: "
                             f"{','.join(SCENE_MAPS)})")
    parser.add_argument("--thresholds", choices=THRESHOLD_KINDS, default=None,
                        help="paper and random suites: the maps' thresholds, tuned per scene "
                             "(topnav/scenarios.py; the default) or chosen as `map build` "
                             "does without them (cached apart)")
    parser.add_argument("--out", type=Path, default=Path("out/bench-nav"),
                        help="folder for recordings, memories, maps and plots (reused)")
    parser.add_argument("--ros2", action="store_true", help=(
        "paper suite: navigate through ROS 2, the ros2_bridge operator driving the ROS 2 sim "
        "robot (continuous motion, odometry noise); bash scripts/setup-ros2.sh first"))
    parser.add_argument("--teach-ros2", action="store_true", help=(
        "paper suite: teach the scenes through ROS 2 too (the scripted expert driving the "
        "ROS 2 sim robot), their maps kept apart in SCENE-ros2"))
    parser.add_argument("--json", action="store_true")
    add_video_args(parser)
    add_dataflow_args(parser, private=True)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    for dest, suites in SUITE_OPTIONS.items():
        if getattr(args, dest) is not None and args.suite not in suites:
            parser.error(f"--{dest.replace('_', '-')}: an option of --suite "
                         f"{' and '.join(suites)} only, not {args.suite}")
    for dest, least in (("tasks", 1), ("max_path", 2)):
        value = getattr(args, dest)
        if value is not None and value < least:
            parser.error(f"--{dest.replace('_', '-')} {value}: expected at least {least}")
    if args.seed is not None and args.seed < 0:
        parser.error(f"--seed {args.seed}: expected a scene variant seed >= 0")
    if args.suite == "scan":
        if args.scan is None:
            parser.error("--suite scan: expected --scan DIR, the scanned room's folder")
        try:
            args.scan = scene_of(argparse.Namespace(scan=args.scan))
        except ValueError as exc:
            parser.error(str(exc))
    for flag in ("ros2", "teach_ros2"):
        if getattr(args, flag) and args.suite != "paper":
            parser.error(f"--{flag.replace('_', '-')}: an option of --suite paper only, not "
                         f"{args.suite}")
    defaults = {"seed": 0, "thresholds": TUNED, "task_seed": 0, "max_path": 30,
                "seeds": VARIANT_SEEDS, "scenes": tuple(SCENE_MAPS),
                "tasks": 40 if args.suite == "random" else TASKS_PER_VARIANT}
    for dest, value in defaults.items():
        if getattr(args, dest) is None:
            setattr(args, dest, value)
    known = ([t.number for t in PAPER_TASKS] if args.suite == "paper"
             else list(range(args.tasks)))
    if args.only is not None and any(n not in known for n in args.only):
        parser.error(f"--only {','.join(map(str, args.only))}: expected task numbers of "
                     f"{known[0]}..{known[-1]} for --suite {args.suite}")
    return args


def main(argv: list[str]) -> int:
    args = parse_args(argv)
    flow = load_flow(args, private=True)
    args.out.mkdir(parents=True, exist_ok=True)
    progress = progress_of(args)
    if args.suite == "paper":
        report = paper_suite(flow, args.out, args.seed, args.only, args.thresholds, progress,
                             args.resume, args.video, "ros2-sim" if args.ros2 else "sim",
                             "ros2-sim" if args.teach_ros2 else "sim")
    elif args.suite == "random":
        report = random_suite(flow, args.out, args.seed, args.tasks, args.task_seed,
                              args.max_path, args.thresholds, progress, args.resume,
                              args.video, args.only)
    elif args.suite == "scan":
        report = scan_suite(flow, args.out, args.scan, args.tasks, args.max_path, progress,
                            args.resume, args.video, args.only)
    else:
        report = variants_suite(flow, args.out, args.seeds, args.scenes, args.tasks,
                                args.max_path, progress, args.resume, args.video, args.only)
    report = with_machine(report)
    if args.json:
        print(json.dumps(report))
    else:
        print(format_variants(report) if args.suite in ("variants", "scan")
              else json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
