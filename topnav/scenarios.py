"""The navigation scenarios of the demo and of `topnav bench nav`: which routes each scene's
map is taught from, with which thresholds, and the tasks run on it (the paper's Table 2).

A scene's map is taught once per output folder and reused: every route is driven by the
scripted expert and recorded, becomes a visual memory (A2) and then a node range of the map
(A3). A task starts at a pose, navigates to a node given as (route, keyframe index), with
obstacles and scene changes placed after mapping, and is scored against the goal
keyframe's ground-truth pose.

Thresholds: the paper's values are for ResNet50 embeddings; ours are EfficientNet-Lite0's,
whose cosine similarities are compressed towards 1 (castle: keyframes of two traversals
within 0.5 m and 15 deg of each other score 0.88-0.94, views 5 m apart still 0.82 on median),
so ``eps_visual`` is set per scene from those measurements (see the README's table). With
``thresholds="chosen"`` (:func:`with_thresholds`) a map is built with `map build`'s defaults
instead: ``EPS_SELECT`` and ``eps_visual`` chosen from the memories
(:mod:`topnav.mapping.thresholds`), as on a user's unseen building.

Caching: a scene's teach recordings live in one folder per scene variant
(:func:`scene_folder`), and its maps beside them, one per kind of thresholds; a map built
with other thresholds or routes than asked for is built again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from topnav.params import (
    EPS_LATERAL,
    EPS_SELECT,
    EPS_Z_M,
    MAX_KEYFRAME_GAP,
    NEAR_MIN_TURN_DEG,
)
from topnav.progress import QUIET, Progress
from topnav.transport.dataflow import Dataflow

# A task succeeds when it finished this close to its goal keyframe's position.
SUCCESS_M = 0.25

# Which thresholds a scene's map is built with: SCENE_MAPS's, tuned per scene, or those
# `map build` chooses without them.
TUNED, CHOSEN = "tuned", "chosen"
THRESHOLD_KINDS = (TUNED, CHOSEN)


@dataclass(frozen=True)
class SceneMap:
    """How one scene's map is taught: routes in teach order and the thresholds."""

    scene: str
    routes: tuple[str, ...]
    eps_select: float
    eps_visual: float | None  # None: chosen from the memories by the map build
    eps_z: float = EPS_Z_M
    eps_lateral: float = EPS_LATERAL


@dataclass(frozen=True)
class Task:
    """One navigation task; ``goal`` is (route, keyframe index in its memory; -1 = last)."""

    number: int
    scene: str
    what: str
    start: tuple[str, int] | tuple[float, float, float]  # a route's start, or a pose
    goal: tuple[str, int]
    obstacles: tuple[tuple[float, ...], ...] = ()
    changes: tuple[tuple[float, ...], ...] = ()
    expect: str = "none"  # the recovery the task is built to show
    repeat: bool = False  # the paper's path retracing (tasks 1, 2): one memory, no map
    extra: dict[str, Any] = field(default_factory=dict)


SCENE_MAPS: dict[str, SceneMap] = {
    "apartment": SceneMap("apartment", ("right", "left"), 0.90, 0.92),
    "room": SceneMap("room", ("left", "right-south", "right-bed", "right-top", "right-corner"),
                     0.94, 0.82),
    "castle": SceneMap("castle", ("loop", "door-to-door", "gallery"), 0.93, 0.92),
    "house": SceneMap("house", ("family-dining", "bedroom-entry"), 0.90, 0.92),
}

PAPER_TASKS: tuple[Task, ...] = (
    Task(1, "apartment", "path retracing (right)", ("right", 0), ("right", -1), repeat=True),
    Task(2, "apartment", "path retracing (left)", ("left", 0), ("left", -1), repeat=True),
    Task(3, "room", "short range", ("right-top", 0), ("right-top", -1)),
    Task(4, "room", "medium range", ("right-bed", 0), ("right-bed", -1)),
    Task(5, "room", "long range, obstacle on the planned path", ("right-south", 0),
         ("right-south", -1), obstacles=((3.75, 0.9, 0.3),), expect="obstacle"),
    Task(6, "castle", "corridor door to the west door across two teach routes (they share "
         "the gallery), a scene change in the gallery", ("gallery", 0), ("door-to-door", -1),
         changes=((26.9, 11.0, 1.5),), expect="low_similarity"),
    Task(7, "castle", "extended loop", ("loop", 0), ("loop", -1)),
    Task(8, "house", "across the main corridor on both teach routes, a scene change in the "
         "living room",
         ("family-dining", 0), ("bedroom-entry", -1), changes=((19.25, 9.2, 1.5),),
         expect="low_similarity"),
)

DEMO_MAP = SceneMap("room", ("right-south", "right-bed"), 0.94, 0.82)
DEMO_TASK = Task(0, "room", "across both routes, an obstacle on the first one",
                 ("right-south", 0), ("right-south", -1), obstacles=((3.75, 0.9, 0.3),),
                 expect="obstacle")


def scan_map(scan: str) -> SceneMap:
    """The map of a scanned room (a folder, topnav.sim.scan): every route it draws, in its
    order, mapped with `map build`'s defaults (a scan has no tuned thresholds)."""
    from topnav.sim import build_scene

    return SceneMap(scan, tuple(build_scene(scan).routes), EPS_SELECT, None)


def with_thresholds(spec: SceneMap, thresholds: str) -> SceneMap:
    """``spec`` as tuned (unchanged), or with `map build`'s defaults (``CHOSEN``)."""
    if thresholds not in THRESHOLD_KINDS:
        raise ValueError(f"thresholds {thresholds!r}: expected one of {THRESHOLD_KINDS}")
    return spec if thresholds == TUNED else replace(spec, eps_select=EPS_SELECT,
                                                     eps_visual=None)


def thresholds_of(spec: SceneMap) -> str:
    """``CHOSEN`` where ``spec`` leaves eps_visual to the map build, else ``TUNED``."""
    return CHOSEN if spec.eps_visual is None else TUNED


def scene_folder(out: Path, name: str, seed: int = 0) -> Path:
    """Where :func:`teach_scene` keeps the teach recordings of ``name`` on scene variant
    ``seed`` (seed 0 keeps the plain name that earlier runs used)."""
    return out / (name if seed == 0 else f"{name}-seed{seed}")


def teach_scene(flow: Dataflow, spec: SceneMap, out: Path, seed: int = 0,
                progress: Progress = QUIET, robot: str = "sim") -> dict[str, Any]:
    """Teach every route of ``spec`` and build its memories and map under ``out`` (reusing
    what a previous call left there); returns the map's summary plus teach frames and the
    teach recordings, in ``spec``'s route order.
    ``robot``: what the scripted expert drives (:data:`topnav.tasks.ROBOTS`)."""
    from topnav.mapping.topomap import MapFileError, TopologicalMap
    from topnav.sim import scene_name
    from topnav.tasks import build_map, registration_backend, teach

    out.mkdir(parents=True, exist_ok=True)
    recordings, frames = [], 0
    name = scene_name(spec.scene)
    for route in spec.routes:
        rec = out / f"teach-{name}-{route}.mcap"
        if not rec.exists():
            progress(f"teach {name}/{route}: the scripted expert drives, the recorder "
                     "records")
            frames += teach(flow, spec.scene, route, rec, seed=seed, progress=progress,
                            robot=robot)["frames"]
        else:
            from topnav.transport.recording import recorded_frames

            frames += sum(1 for _ in recorded_frames(rec))
        recordings.append(rec)
    map_dir = out / f"map-{name}{'' if spec.eps_visual is not None else '-chosen'}"
    backend = registration_backend(flow)
    try:
        topo = TopologicalMap.load(map_dir)
        summary = topo.summary()
        summary["map"] = str(map_dir)
        wanted = {"eps_visual": spec.eps_visual, "eps_z": spec.eps_z,
                  "eps_lateral": spec.eps_lateral}
        # A map whose eps_visual was chosen from its memories, and then joined below it
        # (topnav.mapping.joins), is what a spec without one asks; one built before the
        # keyframe joins is built again.
        choice = summary["eps_visual_choice"]
        as_joined = bool(choice) and "keyframe_joins" in choice
        built = {**summary["thresholds"], **({"eps_visual": None} if as_joined else {})}
        if (built != wanted or len(summary["memories"]) != len(spec.routes)
                or topo.graph.graph.get("feature_backend") != backend
                or topo.graph.graph.get("eps_select") != spec.eps_select
                or topo.graph.graph.get("max_gap") != MAX_KEYFRAME_GAP
                or topo.graph.graph.get("near_min_turn_deg") != NEAR_MIN_TURN_DEG):
            raise MapFileError(f"{map_dir} was built with other thresholds, routes or "
                               "feature backend")
    except MapFileError:
        summary = build_map(recordings, map_dir, eps_select=spec.eps_select,
                            eps_visual=spec.eps_visual, eps_z=spec.eps_z,
                            eps_lateral=spec.eps_lateral, backend=backend, progress=progress)
    summary["teach_frames"] = frames
    summary["recordings"] = [str(rec) for rec in recordings]
    return summary


def node_of(topo: Any, routes: tuple[str, ...], where: tuple[str, int]) -> int:
    """The map node of (route, keyframe index in its memory; negative from the end)."""
    route, index = where
    span = topo.memories[routes.index(route)]
    first, last = span["first_node"], span["last_node"]
    node = (last + 1 + index) if index < 0 else first + index
    if not first <= node <= last:
        raise ValueError(f"{route}: keyframe {index} is not in its memory of "
                         f"{last - first + 1} keyframes")
    return node


def keyframe_of(topo: Any, routes: tuple[str, ...], node: int) -> tuple[str, int]:
    """(route, keyframe index in its memory) of a map node: :func:`node_of`'s inverse."""
    for route, span in zip(routes, topo.memories, strict=True):
        if span["first_node"] <= node <= span["last_node"]:
            return route, node - span["first_node"]
    raise ValueError(f"node {node} is in none of the memories of {', '.join(routes)}")


def start_pose(topo: Any, routes: tuple[str, ...], task: Task, seed: int
               ) -> tuple[float, float, float]:
    """The task's start: a pose, or the start of a route's teaching."""
    if len(task.start) == 3:
        return tuple(float(v) for v in task.start)  # type: ignore[return-value]
    from topnav.sim import build_scene

    return tuple(build_scene(task.scene, seed).routes[str(task.start[0])].start)


def run_task(flow: Dataflow, task: Task, out: Path, seed: int = 0,
             progress: Progress = QUIET, spec: SceneMap | None = None,
             stem: str | None = None, robot: str = "sim", teach_robot: str = "sim",
             day: int = 0, map_dir: Path | None = None, learn: bool = False
             ) -> dict[str, Any]:
    """Teach the map (once) on scene variant ``seed``, then run ``task`` through the
    operator graph; returns the row of the paper's Table 2, the success and the navigation's
    details, and writes ``out/STEM.mcap`` and ``out/STEM.png``.

    ``spec``: the map (default: the demo's for the demo task, else the scene's SCENE_MAPS
    entry); ``stem`` default ``taskN-SCENE``; ``robot``, ``teach_robot``: what navigates and
    what is taught (:data:`topnav.tasks.ROBOTS`; a scene taught through ROS 2 is kept apart,
    in ``SCENE-ros2``). ``day``: the world's day (topnav.sim.days; the teaching is always
    day 0's); ``map_dir``: navigate this copy of the taught map (default: the taught map);
    ``learn``: the map learns from the run (topnav.tasks.learn_from_run).
    """
    from topnav.mapping.topomap import TopologicalMap
    from topnav.sim import scene_name
    from topnav.tasks import navigate, repeat
    from topnav.viewers.plots import plot_navigation, plot_run

    if spec is None:
        spec = DEMO_MAP if task == DEMO_TASK else SCENE_MAPS[task.scene]
    taught = "" if teach_robot == "sim" else "-ros2"
    name = scene_name(task.scene)
    if task.repeat:
        spec = replace(spec, routes=(str(task.start[0]),))
        scene_dir = scene_folder(out, f"{name}-{task.start[0]}{taught}", seed)
    else:
        scene_dir = scene_folder(out, f"{name}{taught}", seed)
    summary = teach_scene(flow, spec, scene_dir, seed=seed, progress=progress,
                          robot=teach_robot)
    map_path = Path(summary["map"]) if map_dir is None else Path(map_dir)
    topo = TopologicalMap.load(map_path)
    goal = node_of(topo, spec.routes, task.goal)
    start = start_pose(topo, spec.routes, task, seed)
    stem = stem or f"task{task.number}-{name}"
    recording, png = out / f"{stem}.mcap", out / f"{stem}.png"
    edits = {"obstacles": [list(o) for o in task.obstacles],
             "changes": [list(c) for c in task.changes]}
    x, y, yaw = start
    progress(f"task {task.number} ({name}, {task.what}): from x {x:.2f} m, y {y:.2f} m, "
             f"heading {math.degrees(yaw):.0f} deg to node {goal}")
    if task.repeat:
        result = repeat(flow, task.scene, map_path, seed=seed, start=start,
                        recording=recording, progress=progress, edits=edits, day=day)
        plot_run(task.scene, seed, map_path, result.pop("trajectory"), png, day=day)
        recovery, recoveries = "none", result["recoveries"]
        reason = result["detail"].get("reason", "")
    else:
        result = navigate(flow, task.scene, map_path, goal, start, seed=seed,
                          recording=recording, progress=progress, edits=edits, robot=robot,
                          day=day, learn=learn)
        plot_navigation(task.scene, seed, topo.graph, result, png,
                        obstacles=edits["obstacles"], changes=edits["changes"],
                        title=f"task {task.number}: {name}, {task.what}", day=day)
        result.pop("trajectory")
        causes = [r["cause"] for r in result["recoveries"]]
        recovery = next((c for c in ("obstacle", "low_similarity") if c in causes),
                        causes[0] if causes else "none")
        recoveries, reason = len(causes), result["reason"]
        result["low_similarity_recoveries"] = causes.count("low_similarity")
    success = bool(result["finished"] and result["goal_distance_m"] is not None
                   and result["goal_distance_m"] <= SUCCESS_M)
    return {"task": task.number, "env": name, "what": task.what, "seed": seed,
            "thresholds": thresholds_of(spec), "eps_select": spec.eps_select,
            "eps_visual": None if task.repeat else summary["thresholds"]["eps_visual"],
            "eps_nav": result["eps_nav"], "manual_steps": summary["teach_frames"],
            "keyframes": summary["nodes"], "start": [round(float(v), 3) for v in start],
            "goal": goal, "auto_steps": result["steps"], "recovery": recovery,
            "recoveries": recoveries, "expected_recovery": task.expect,
            "goal_distance_m": result["goal_distance_m"], "trajectory_m": result["trajectory_m"],
            "finished": result["finished"], "success": success, "reason": reason,
            "png": str(png), "recording": str(recording),
            # How the places looked when reached, and what the map learned (navigation)
            **{k: result[k] for k in ("similarity_median", "inliers_median",
                                      "learned_views_used", "learned",
                                      "low_similarity_recoveries") if k in result},
            "detail": result}
