"""Pictures of topological maps and navigation runs (topnav.viewers.plots)."""

from __future__ import annotations

import math
from pathlib import Path

import networkx as nx
import numpy as np
import pytest

from topnav.viewers.plots import draw_topological_map, plot_navigation, plot_topological_map

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def two_memory_map() -> nx.DiGraph:
    """Two traversals of 10 keyframes across the 5 x 4 m room, linked in both directions."""
    G = nx.DiGraph(memories=[
        {"source": "runs/teach-room-left.mcap", "first_node": 0, "last_node": 9},
        {"source": "runs/teach-room-right-south.mcap", "first_node": 10, "last_node": 19},
    ])
    for k in range(10):
        # Memory 0 runs west to east along y = 1.2, memory 1 back east to west along y = 2.2.
        G.add_node(k, memory=0, keyframe=k, pose_gt=[0.5 + 0.4 * k, 1.2, 0.0])
        G.add_node(10 + k, memory=1, keyframe=k, pose_gt=[4.1 - 0.4 * k, 2.2, math.pi])
    for base in (0, 10):
        for k in range(9):
            G.add_edge(base + k, base + k + 1, similarity=0.9, ahead=0.4, lateral=0.0, yaw=0.0,
                       rmse=0.01)
    for u, v in ((2, 17), (5, 14), (13, 6), (18, 1)):
        G.add_edge(u, v, similarity=0.6, ahead=1.0, lateral=0.1, yaw=math.pi, rmse=0.05)
    return G


def check_png(path: Path) -> np.ndarray:
    import matplotlib.image as mpimg

    assert path.read_bytes()[:8] == PNG_MAGIC
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    assert img.shape[0] > 200 and img.shape[1] > 400
    assert len(np.unique(img.reshape(-1, img.shape[2]), axis=0)) > 1
    return img


def test_plot_topological_map(tmp_path: Path) -> None:
    out = tmp_path / "map.png"
    plot_topological_map("room", 0, two_memory_map(), out)
    check_png(out)


def test_map_without_poses_is_skipped(tmp_path: Path) -> None:
    import matplotlib.pyplot as plt

    G = two_memory_map()
    del G.nodes[3]["pose_gt"]
    fig, ax = plt.subplots()
    draw_topological_map(ax, G)
    draw_topological_map(ax, nx.DiGraph())
    plt.close(fig)
    plot_topological_map("room", 0, G, tmp_path / "map.png", title="node 3 unplaced")
    check_png(tmp_path / "map.png")


def test_plot_navigation_every_key(tmp_path: Path) -> None:
    G = two_memory_map()
    traj = [[0.5 + 0.05 * i, 1.2 + 0.01 * i, 0.05] for i in range(40)]
    result = {
        "trajectory": traj,
        "path_initial": [0, 1, 2, 3, 4, 5, 6, 7, 8, 9],
        "path_final": [0, 1, 2, 17, 18, 19],
        "removed_edges": [[3, 4]],
        "recoveries": [
            {"step": 20, "cause": "obstacle", "edge": [3, 4]},
            {"step": 25, "cause": "low_similarity", "edge": None},
            {"step": 30, "cause": "relocalized", "edge": None},
            {"step": 99, "cause": "registration_failed", "edge": [2, 17]},
            {"step": 35, "cause": "something new", "edge": None},
        ],
        "goal": 19,
        "finished": True,
        "goal_distance_m": 0.12,
    }
    out = tmp_path / "nav.png"
    plot_navigation("room", 0, G, result, out, obstacles=[[2.0, 1.2], [3.0, 1.6, 0.3]],
                    changes=[[2.5, 3.0], [4.0, 0.6, 0.6]])
    check_png(out)


@pytest.mark.parametrize("result", [{}, {"goal": 5}, {"trajectory": [], "recoveries": 3},
                                    {"trajectory": [[1.0, 1.0, 0.0]], "path_final": [7],
                                     "removed_edges": [[1, 99]], "recoveries": [{"step": 0}]}])
def test_plot_navigation_sparse_result(tmp_path: Path, result: dict) -> None:
    out = tmp_path / "nav.png"
    plot_navigation("room", 0, two_memory_map(), result, out)
    check_png(out)
