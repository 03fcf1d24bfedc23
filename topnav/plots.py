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


def save_figure(fig: Any, path: str | Path, dpi: int = 110) -> None:
    """Save ``fig`` as PNG without ever leaving a half-written file at ``path``."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())


def _rect(ax: Any, part: Any, **style: Any) -> None:
    from matplotlib.patches import Polygon

    cx, cy, hx, hy, yaw = part.footprint()
    c, s = math.cos(yaw), math.sin(yaw)
    corners = [(cx + c * dx - s * dy, cy + s * dx + c * dy)
               for dx, dy in ((-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy))]
    ax.add_patch(Polygon(corners, closed=True, **style))


def _figure(spec: Any) -> tuple[Any, Any]:
    import matplotlib.pyplot as plt

    x0, y0, x1, y1 = spec.bounds
    width = 10.0
    return plt.subplots(figsize=(width, max(3.0, width * (y1 - y0) / (x1 - x0))))


def draw_floor_plan(ax: Any, spec: Any) -> None:
    """Walls, furniture and floors of a scene (topnav.sim SceneSpec) on ``ax``."""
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


def plot_run(scene: str, seed: int, memory: str | Path, trajectory: Any, path: str | Path,
             title: str = "") -> None:
    """A repeat run on the floor plan: the taught keyframes, the driven trajectory, the goal."""
    import matplotlib.pyplot as plt

    from topnav.memory import VisualMemory
    from topnav.sim import build_scene

    spec = build_scene(scene, seed)
    mem = VisualMemory.load(memory)
    fig, ax = _figure(spec)
    draw_floor_plan(ax, spec)
    keys = np.asarray(mem.poses_gt)
    ax.plot(keys[:, 0], keys[:, 1], "o", color="tab:orange", ms=4, label="keyframes (taught)")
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
