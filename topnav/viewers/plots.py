"""Pictures people would rather see than read: floor plans, runs (matplotlib, Agg)."""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import numpy as np  # noqa: E402

from topnav.files import atomic_write_bytes  # noqa: E402
from topnav.progress import QUIET, Progress  # noqa: E402


def save_figure(fig: Any, path: str | Path, dpi: int = 110) -> None:
    """Save ``fig`` as PNG without ever leaving a half-written file at ``path``."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())


def _polygon(ax: Any, x: float, y: float, sx: float, sy: float, yaw: float,
             **style: Any) -> None:
    """An sx x sy rectangle centred at (x, y), turned by yaw."""
    from matplotlib.patches import Polygon

    c, s, hx, hy = math.cos(yaw), math.sin(yaw), sx / 2, sy / 2
    corners = [(x + c * dx - s * dy, y + s * dx + c * dy)
               for dx, dy in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))]
    ax.add_patch(Polygon(corners, closed=True, **style))


def _rect(ax: Any, part: Any, **style: Any) -> None:
    cx, cy, hx, hy, yaw = part.footprint()
    _polygon(ax, cx, cy, 2 * hx, 2 * hy, yaw, **style)


def _figure(spec: Any) -> tuple[Any, Any]:
    import matplotlib.pyplot as plt

    x0, y0, x1, y1 = spec.bounds
    width = 10.0
    return plt.subplots(figsize=(width, max(3.0, width * (y1 - y0) / (x1 - x0))))


def _draw_occupancy(ax: Any, occ: Any) -> None:
    """A scan's floor plan grid: free space light, the rest (surfaces at the robot's height,
    floor the scan never saw) dark."""
    rows, cols = occ.free.shape
    x0, y0 = occ.origin[0] - occ.cell_m / 2, occ.origin[1] - occ.cell_m / 2
    ax.imshow(np.where(occ.free, 0.96, 0.3), cmap="gray", vmin=0, vmax=1, origin="lower",
              extent=(x0, x0 + cols * occ.cell_m, y0, y0 + rows * occ.cell_m),
              interpolation="nearest", zorder=0)


def draw_floor_plan(ax: Any, spec: Any) -> None:
    """Walls, furniture and floors of a scene (topnav.sim SceneSpec) on ``ax``; a scan's free
    space grid."""
    if spec.occupancy is not None:
        _draw_occupancy(ax, spec.occupancy)
    for part in spec.parts:
        if part.role == "floor":
            _rect(ax, part, facecolor="0.96", edgecolor="0.85", lw=0.5)
    for part in spec.parts:
        if part.role == "wall":
            _rect(ax, part, facecolor="0.15", edgecolor="0.15")
        elif part.role == "box":
            style = ({"facecolor": "tan", "edgecolor": "saddlebrown"} if part.solid
                     else {"facecolor": "none", "edgecolor": "0.6", "ls": "--"})
            _rect(ax, part, lw=0.8, **style)
    x0, y0, x1, y1 = spec.bounds
    ax.set_xlim(x0 - 0.5, x1 + 0.5)
    ax.set_ylim(y0 - 0.5, y1 + 0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def draw_scene_edits(ax: Any, obstacles: Sequence[Sequence[float]],
                     changes: Sequence[Sequence[float]], spec: Any = None) -> None:
    """Obstacles (red squares) and changes (magenta panels) given as [x, y] / [x, y, size].

    Sizes default as in topnav.sim.apply_scene_edits. A change is drawn at yaw 0 unless
    ``spec`` (the scene's SceneSpec) is given: then along its nearest wall, as placed.
    """
    from topnav.sim.world import (
        CHANGE_DEPTH_M,
        CHANGE_SIZE_M,
        OBSTACLE_SIZE_M,
        change_yaw,
    )

    for k, (x, y, *size) in enumerate(obstacles):
        side = size[0] if size else OBSTACLE_SIZE_M
        _polygon(ax, x, y, side, side, 0.0, facecolor="tab:red", edgecolor="darkred", lw=0.8,
                 label="obstacle" if k == 0 else None, zorder=3)
    for k, (x, y, *size) in enumerate(changes):
        yaw = change_yaw(spec, x, y) if spec is not None else 0.0
        _polygon(ax, x, y, size[0] if size else CHANGE_SIZE_M, CHANGE_DEPTH_M, yaw,
                 facecolor="magenta", edgecolor="purple", lw=0.8,
                 label="scene change" if k == 0 else None, zorder=3)


def plot_floor_plan(spec: Any, path: str | Path) -> None:
    """Floor plan: walls, furniture, routes with their start poses as arrows."""
    import matplotlib.pyplot as plt

    fig, ax = _figure(spec)
    draw_floor_plan(ax, spec)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, route in enumerate(spec.routes.values()):
        col = colours[k % len(colours)]
        pts = np.array([route.start[:2], *route.waypoints])
        ax.plot(pts[:, 0], pts[:, 1], "-o", color=col, ms=2.5, lw=1.5,
                label=f"{route.name} ({route.length_m:.1f} m)")
        x, y, yaw = route.start
        ax.annotate("", xy=(x + 0.6 * math.cos(yaw), y + 0.6 * math.sin(yaw)), xytext=(x, y),
                    arrowprops={"arrowstyle": "-|>", "color": col, "lw": 2})
        ax.plot(*pts[-1], "x", color=col, ms=9, mew=2)
    ax.set_title(f"{spec.name} (seed {spec.seed}): arrows = start poses, x = goals")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    save_figure(fig, path)
    plt.close(fig)


def plot_route_views(envs: list, path: str | Path, per_route: int,
                     progress: Progress = QUIET) -> None:
    """Mosaic: per route, one row per env (a scene on its days), ``per_route`` colour views
    each followed by its depth."""
    import matplotlib.pyplot as plt

    from topnav.sim import drive_route

    first = envs[0]
    routes = list(first.routes)
    rows = [(route, env) for route in routes for env in envs]
    fig, axes = plt.subplots(len(rows), 2 * per_route,
                             figsize=(2 * per_route * 1.3, len(rows) * 1.45), squeeze=False)
    x0, y0, x1, y1 = first.spec.bounds
    far = max(x1 - x0, y1 - y0)
    for row, (name, env) in zip(axes, rows, strict=True):
        progress(f"driving {env.name}/{name}" + (f" on day {env.day.number}"
                                                  if len(envs) > 1 else ""))
        steps = drive_route(env, env.routes[name])
        picks = np.linspace(0, len(steps) - 1, per_route).round().astype(int)
        for k, i in enumerate(picks):
            obs = steps[i].obs
            row[2 * k].imshow(obs.rgb)
            row[2 * k + 1].imshow(np.where(obs.depth > 0, obs.depth, np.nan), cmap="turbo",
                                  vmin=0, vmax=min(far, 12.0))
            label = f"{name} #{i}" if k == 0 else f"#{i}"
            if k == 0 and len(envs) > 1:
                label += f", day {env.day.number}"
            row[2 * k].set_title(label, fontsize=6)
        for ax in row:
            ax.set_xticks([])
            ax.set_yticks([])
    days = " and ".join(f"day {env.day.number}" for env in envs) if len(envs) > 1 else ""
    fig.suptitle(f"{first.name} (seed {first.seed}{', ' + days if days else ''}): colour and "
                 "depth (0-12 m) along each route", fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def plot_day(teach: Any, today: Any, day: Any, path: str | Path) -> None:
    """A scene on a day (topnav.sim.days) over its teach day: pieces moved (the teach day's
    place dotted), objects added, pieces taken away, posters put up; the routes."""
    import matplotlib.pyplot as plt

    fig, ax = _figure(today)
    draw_floor_plan(ax, today)
    home = {q.name: q for q in teach.parts}
    now = {q.name: q for q in today.parts}
    styles = (
        ("moved: the teach day's place", day.moved, home, {"facecolor": "none",
                                                           "edgecolor": "tab:orange",
                                                           "ls": ":", "lw": 1.2}),
        ("moved", day.moved, now, {"facecolor": "tab:orange", "edgecolor": "darkorange"}),
        ("added", day.added, now, {"facecolor": "tab:blue", "edgecolor": "navy"}),
        ("taken away", day.removed, home, {"facecolor": "none", "edgecolor": "tab:red",
                                           "ls": "--", "lw": 1.2}),
        ("poster", day.posters, now, {"facecolor": "magenta", "edgecolor": "purple",
                                      "lw": 2.0}),
    )
    for label, names, parts, style in styles:
        for k, name in enumerate(sorted(names)):
            _rect(ax, parts[name], label=label if k == 0 else None, zorder=3, **style)
    for route in today.routes.values():
        pts = np.array([route.start[:2], *route.waypoints])
        ax.plot(pts[:, 0], pts[:, 1], "-", color="0.4", lw=1.0, zorder=2)
    ax.set_title(day.describe(), fontsize=8)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    save_figure(fig, path)
    plt.close(fig)


def draw_keyframes(ax: Any, poses: Any, ms: float = 4.0) -> None:
    """A visual memory's keyframes (ground-truth poses, x y yaw per row) as dots."""
    ax.plot(poses[:, 0], poses[:, 1], "o", color="tab:orange", ms=ms,
            label="keyframes (taught)")


def plot_run(scene: str, seed: int, memory: str | Path, trajectory: Any, path: str | Path,
             title: str = "", day: int = 0) -> None:
    """A repeat run on the floor plan of ``day``: the taught keyframes, the driven trajectory,
    the goal."""
    import matplotlib.pyplot as plt

    from topnav.mapping.memory import VisualMemory
    from topnav.sim import build_scene

    spec = build_scene(scene, seed, day)
    mem = VisualMemory.load(memory)
    fig, ax = _figure(spec)
    draw_floor_plan(ax, spec)
    keys = np.asarray(mem.poses_gt)
    draw_keyframes(ax, keys)
    traj = np.asarray(trajectory, float).reshape(-1, 3)
    if len(traj):
        ax.plot(traj[:, 0], traj[:, 1], "-", color="tab:blue", lw=1.5, label="repeat trajectory")
        x, y, yaw = traj[0]
        ax.annotate("", xy=(x + 0.6 * math.cos(yaw), y + 0.6 * math.sin(yaw)), xytext=(x, y),
                    arrowprops={"arrowstyle": "-|>", "color": "tab:blue", "lw": 2})
        ax.plot(traj[-1, 0], traj[-1, 1], "s", color="tab:blue", ms=7, label="final pose")
    ax.plot(keys[-1, 0], keys[-1, 1], "x", color="tab:red", ms=10, mew=2.5, label="goal keyframe")
    ax.set_title(title or f"{scene} (seed {seed}): repeat of {Path(memory).name}")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    save_figure(fig, path)
    plt.close(fig)


def plot_goal_distances(rows: Sequence[dict[str, Any]], path: str | Path,
                        target_m: float | None = None) -> None:
    """One bar per repeat: its goal distance (hatched when the repeat did not finish)."""
    import matplotlib.pyplot as plt

    names = [f"{r['scene']}\n{r['route']}" for r in rows]
    values = [r["goal_distance_m"] for r in rows]
    fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(rows)), 3.6))
    bars = ax.bar(names, values, color=["tab:blue" if r["finished"] else "tab:gray"
                                        for r in rows])
    for bar, r in zip(bars, rows, strict=True):
        if not r["finished"]:
            bar.set_hatch("//")
        ax.annotate(f"{r['goal_distance_m']:.3f}", (bar.get_x() + bar.get_width() / 2,
                                                    bar.get_height()),
                    ha="center", va="bottom", fontsize=8)
    if target_m is not None:
        ax.axhline(target_m, color="tab:red", ls="--", lw=1, label=f"target {target_m} m")
        ax.legend(fontsize=8)
    ax.set_ylabel("goal distance (m)")
    ax.set_title("teach and repeat: distance from the last keyframe (grey: not finished)")
    ax.tick_params(axis="x", labelsize=8)
    save_figure(fig, path)
    plt.close(fig)


# Recovery markers by cause (navigator events); other causes get the grey dot.
_RECOVERY_STYLE = {
    "obstacle": ("X", "tab:red"),
    "low_similarity": ("v", "tab:purple"),
    "relocalized": ("D", "tab:cyan"),
    "registration_failed": ("P", "tab:brown"),
}


def _node_poses(G: Any) -> dict[Any, tuple[float, float, float]]:
    """(x, y, yaw) of the nodes that have a pose_gt; the others cannot be placed."""
    poses = {}
    for n, d in G.nodes(data=True):
        pose = d.get("pose_gt")
        if pose is not None and len(pose) >= 3:
            poses[n] = (float(pose[0]), float(pose[1]), float(pose[2]))
    return poses


def _memory_count(G: Any) -> int:
    return len(G.graph.get("memories") or {d.get("memory") for _, d in G.nodes(data=True)})


def _legend(ax: Any) -> None:
    # An empty map leaves nothing to label, and matplotlib warns on an empty legend.
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)


def draw_topological_map(ax: Any, G: Any, node_size: float = 14.0, alpha: float = 1.0) -> None:
    """A topological map (networkx DiGraph, nodes with memory and pose_gt) on ``ax``.

    Nodes are dots coloured per memory with a tick along their heading; edges within a
    memory are thin lines in a light shade of its colour, edges between memories black
    dashed lines. ``alpha`` < 1 draws the whole map faintly. Nodes without pose_gt are left
    out, and so are their edges. Edge direction is not shown.
    """
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection
    from matplotlib.colors import to_rgba

    poses = _node_poses(G)
    if not poses:
        return
    cmap = plt.get_cmap("tab10")
    memory = {n: int(G.nodes[n].get("memory", 0)) for n in poses}
    within: list[Any] = []
    within_colours: list[Any] = []
    between: list[Any] = []
    for u, v in G.edges():
        if u in poses and v in poses:
            segment = (poses[u][:2], poses[v][:2])
            if memory[u] == memory[v]:
                within.append(segment)
                within_colours.append(to_rgba(cmap(memory[u] % 10), 0.45 * alpha))
            else:
                between.append(segment)
    # One collection per kind: thousands of edges stay one artist each.
    if within:
        ax.add_collection(LineCollection(within, colors=within_colours, linewidths=0.5,
                                         zorder=3, label=f"edges within a memory ({len(within)})"))
    if between:
        # Black, not a memory colour: tab10 has its own greens.
        ax.add_collection(LineCollection(between, colors=[to_rgba("black", 0.7 * alpha)],
                                         linewidths=0.7, linestyles="--", zorder=3,
                                         label=f"edges between memories ({len(between)})"))
    xy = np.array([p[:2] for p in poses.values()])
    # Ticks scale with the map so they stay visible in the castle and short in the room.
    tick = max(0.12, 0.015 * float(np.ptp(xy, axis=0).max()))
    sources = G.graph.get("memories") or []
    for k in sorted(set(memory.values())):
        nodes = [n for n in poses if memory[n] == k]
        colour = to_rgba(cmap(k % 10), alpha)
        pts = np.array([poses[n] for n in nodes])
        ends = pts[:, :2] + tick * np.column_stack([np.cos(pts[:, 2]), np.sin(pts[:, 2])])
        ax.add_collection(LineCollection(np.stack([pts[:, :2], ends], axis=1), colors=[colour],
                                         linewidths=0.8, zorder=4))
        source = sources[k].get("source", "") if 0 <= k < len(sources) else ""
        ax.scatter(pts[:, 0], pts[:, 1], s=node_size, color=colour, edgecolors="none", zorder=4,
                   label=f"memory {k}: {Path(source).name}" if source else f"memory {k}")


def plot_topological_map(scene: str, seed: int, G: Any, path: str | Path,
                         title: str = "") -> None:
    """A topological map over the floor plan of ``scene`` (built with ``seed``), saved as PNG."""
    import matplotlib.pyplot as plt

    from topnav.sim import build_scene

    spec = build_scene(scene, seed)
    fig, ax = _figure(spec)
    draw_floor_plan(ax, spec)
    draw_topological_map(ax, G)
    m = _memory_count(G)
    ax.set_title(title or f"{scene} (seed {seed}): {G.number_of_nodes()} nodes, "
                          f"{G.number_of_edges()} edges, {m} memor{'y' if m == 1 else 'ies'}")
    _legend(ax)
    save_figure(fig, path)
    plt.close(fig)


def plot_navigation(scene: str, seed: int, G: Any, result: dict[str, Any], path: str | Path,
                    obstacles: Sequence[Sequence[float]] = (),
                    changes: Sequence[Sequence[float]] = (), title: str = "",
                    day: int = 0) -> None:
    """One navigation run on the floor plan of ``day`` over the faint map ``G``, saved as PNG.

    ``result`` may hold trajectory ([x, y, yaw] per step), path_initial and path_final (node
    ids), removed_edges ([u, v]), recoveries (dicts with step, cause, edge, or just a count),
    goal (node id), finished and goal_distance_m; whatever is missing is not drawn.
    """
    import matplotlib.pyplot as plt
    from matplotlib import patheffects
    from matplotlib.collections import LineCollection

    from topnav.sim import build_scene

    spec = build_scene(scene, seed, day)
    fig, ax = _figure(spec)
    draw_floor_plan(ax, spec)
    draw_topological_map(ax, G, node_size=8.0, alpha=0.3)
    draw_scene_edits(ax, obstacles, changes, spec)
    poses = _node_poses(G)
    for key, style in (("path_initial", {"ls": "--", "color": "0.35", "lw": 1.5,
                                         "label": "initial planned path"}),
                       ("path_final", {"ls": "-", "color": "tab:orange", "lw": 3.5,
                                       "alpha": 0.8, "label": "final path"})):
        nodes = [n for n in result.get(key) or [] if n in poses]
        if nodes:
            pts = np.array([poses[n][:2] for n in nodes])
            ax.plot(pts[:, 0], pts[:, 1], zorder=6, **style)
    removed = [(poses[u][:2], poses[v][:2]) for u, v in result.get("removed_edges") or []
               if u in poses and v in poses]
    if removed:
        # A white halo: removed edges usually run right through a (red) obstacle.
        halo = [patheffects.withStroke(linewidth=4.5, foreground="white")]
        ax.add_collection(LineCollection(removed, colors="tab:red", linewidths=2.0, zorder=7,
                                         path_effects=halo,
                                         label=f"removed edges ({len(removed)})"))
        mid = np.array(removed).mean(axis=1)
        ax.plot(mid[:, 0], mid[:, 1], "x", color="tab:red", ms=9, mew=2.5, zorder=7,
                path_effects=halo)
    traj = np.asarray(result.get("trajectory") or [], float).reshape(-1, 3)
    if len(traj):
        ax.plot(traj[:, 0], traj[:, 1], "-", color="tab:blue", lw=1.5, zorder=8,
                label="driven trajectory")
        x, y, yaw = traj[0]
        ax.annotate("", xy=(x + 0.6 * math.cos(yaw), y + 0.6 * math.sin(yaw)), xytext=(x, y),
                    arrowprops={"arrowstyle": "-|>", "color": "tab:blue", "lw": 2}, zorder=8)
        ax.plot(traj[-1, 0], traj[-1, 1], "s", color="tab:blue", ms=7, zorder=8,
                label="final pose")
    recoveries = result.get("recoveries") or []
    if isinstance(recoveries, list) and len(traj):
        by_cause: dict[str, list[Any]] = {}
        for rec in recoveries:
            step = min(max(int(rec.get("step", 0)), 0), len(traj) - 1)
            by_cause.setdefault(str(rec.get("cause", "?")), []).append(traj[step, :2])
        for cause, pts in sorted(by_cause.items()):
            marker, colour = _RECOVERY_STYLE.get(cause, ("o", "0.3"))
            pts_a = np.array(pts)
            ax.plot(pts_a[:, 0], pts_a[:, 1], marker, color=colour, mec="black", mew=0.6, ms=9,
                    ls="none", zorder=9, label=f"recovery: {cause} ({len(pts)})")
    goal = result.get("goal")
    if goal in poses:
        ax.plot(*poses[goal][:2], "*", color="tab:red", mec="darkred", ms=16, zorder=10,
                label=f"goal node {goal}")
    ax.set_title(title or _navigation_title(scene, result, traj, poses.get(goal)))
    _legend(ax)
    save_figure(fig, path)
    plt.close(fig)


def _navigation_title(scene: str, result: dict[str, Any], traj: Any,
                      goal_pose: tuple[float, float, float] | None) -> str:
    goal = result.get("goal")
    parts = [f"{scene}: navigation" + (f" to node {goal}" if goal is not None else "")]
    if "finished" in result:
        parts.append("finished" if result["finished"] else "stopped")
    distance = result.get("goal_distance_m")
    if distance is None and goal_pose is not None and len(traj):
        # Ground truth from the drawn poses when the run did not report it.
        distance = math.hypot(traj[-1, 0] - goal_pose[0], traj[-1, 1] - goal_pose[1])
    if distance is not None:
        parts.append(f"goal distance {distance:.2f} m")
    recoveries = result.get("recoveries")
    if recoveries is not None:
        count = recoveries if isinstance(recoveries, int) else len(recoveries)
        parts.append(f"{count} recover{'y' if count == 1 else 'ies'}")
    return ", ".join(parts)
