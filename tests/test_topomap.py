"""Topological map generation (A3), storage, and Dijkstra planning with edge removal (4.2, 4.3)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
from conftest import cam_world

from topnav import geometry
from topnav.planner import NoPathError, remove_edge, replan, shortest_path
from topnav.registration import RelativePose
from topnav.topomap import (
    EMBEDDINGS_FILE,
    GRAPH_FILE,
    MapFileError,
    build_topological_map,
    load_topological_map,
    save_topological_map,
    similarity_matrix,
)


def seen(key: tuple, obs: tuple) -> RelativePose:
    """T_key_obs: keyframe at world pose ``key`` registered from the observation at ``obs``."""
    T = np.linalg.inv(cam_world(*key)) @ cam_world(*obs)
    R, t = T[:3, :3], T[:3, 3]
    return RelativePose(R, t, geometry.quat_from_matrix(R), 0.02, 100, 80, True, "")


# A corridor along +x (nodes 0-4, 0.5 m apart), node 5 off to the side, node 6 in another room.
POSES = [(0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (1.0, 0.0, 0.0), (1.5, 0.0, 0.0), (2.0, 0.0, 0.0),
         (1.0, 0.3, 0.0), (9.0, 9.0, 0.0)]
ANGLES_DEG = [0.0, 8.0, 16.0, 24.0, 32.0, 16.0, None]  # embedding direction: 8 deg per 0.5 m


def embeddings() -> np.ndarray:
    rows = []
    for a in ANGLES_DEG:
        rows.append([0.0, 0.0, 1.0] if a is None else
                    [math.cos(math.radians(a)), math.sin(math.radians(a)), 0.0])
    return 3.0 * np.array(rows)  # not unit norm: cosine similarity must normalise


class Registrations:
    """relative_pose_fn from ground truth, counting the pairs it is asked for."""

    def __init__(self, fail: set[tuple[int, int]] = frozenset()) -> None:
        self.calls: list[tuple[int, int]] = []
        self.fail = fail

    def __call__(self, i: int, j: int) -> RelativePose:
        self.calls.append((i, j))
        if (i, j) in self.fail:
            return RelativePose.failed(2, 0, "too few matches")
        return seen(POSES[j], POSES[i])  # keyframe j seen from keyframe i


@pytest.fixture()
def graph() -> nx.DiGraph:
    nodes = [{"memory": "corridor", "index": i, "pose_gt": np.array(p)}
             for i, p in enumerate(POSES)]
    return build_topological_map(embeddings(), Registrations(), eps_visual=0.94, eps_z=0.3,
                                 eps_lateral=0.5, nodes=nodes)


def test_similarity_matrix() -> None:
    s = similarity_matrix(embeddings())
    assert s.shape == (7, 7) and np.allclose(np.diag(s), 1.0)
    assert s[0, 1] == pytest.approx(math.cos(math.radians(8.0)))
    assert s[0, 6] == pytest.approx(0.0)
    with pytest.raises(ValueError, match="zero"):
        similarity_matrix(np.zeros((2, 3)))


def test_edges_follow_the_criteria(graph: nx.DiGraph) -> None:
    assert set(graph.edges) == {(0, 1), (1, 2), (2, 3), (3, 4),  # one step ahead
                                (0, 2), (1, 3), (2, 4),  # two steps: still similar and ahead
                                (0, 5), (5, 4)}  # lateral / ahead = 0.3 < 0.5
    # never backwards (ahead < 0), never too lateral (node 1 -> 5: 0.3 / 0.5 = 0.6)
    assert not graph.has_edge(1, 0) and not graph.has_edge(1, 5)
    e = graph.edges[0, 2]
    assert e["ahead"] == pytest.approx(1.0) and e["lateral"] == pytest.approx(0.0, abs=1e-12)
    assert e["similarity"] == pytest.approx(math.cos(math.radians(16.0)))
    assert graph.edges[0, 5]["lateral"] == pytest.approx(0.3)
    assert graph.nodes[6]["memory"] == "corridor" and graph.nodes[3]["index"] == 3
    assert graph.graph["embeddings"].shape == (7, 3)


def test_only_visually_similar_pairs_are_registered() -> None:
    reg = Registrations()
    seen_progress = []
    G = build_topological_map(embeddings(), reg, eps_visual=0.94,
                              progress=lambda done, total: seen_progress.append((done, total)))
    s = similarity_matrix(embeddings())
    want = {(i, j) for i in range(7) for j in range(7) if i != j and s[i, j] > 0.94}
    assert set(reg.calls) == want and len(reg.calls) == len(want)
    assert all(6 not in pair for pair in reg.calls)  # the other room: never registered
    assert seen_progress[-1] == (len(want), len(want))
    assert G.graph["pairs_visual"] == len(want)


def test_failed_registration_makes_no_edge() -> None:
    G = build_topological_map(embeddings(), Registrations(fail={(0, 1)}), eps_visual=0.94)
    assert not G.has_edge(0, 1) and G.has_edge(0, 2)
    assert G.graph["pairs_registered_ok"] == G.graph["pairs_visual"] - 1


def test_thresholds_matter() -> None:
    strict = build_topological_map(embeddings(), Registrations(), eps_visual=0.98)
    assert set(strict.edges) == {(0, 1), (1, 2), (2, 3), (3, 4)}
    far = build_topological_map(embeddings(), Registrations(), eps_visual=0.94, eps_z=0.6)
    assert set(far.edges) == {(0, 2), (1, 3), (2, 4), (0, 5), (5, 4)}


def test_save_load_round_trip(graph: nx.DiGraph, tmp_path: Path) -> None:
    out = save_topological_map(graph, tmp_path / "map")
    assert sorted(p.name for p in out.iterdir()) == [EMBEDDINGS_FILE, GRAPH_FILE]
    G = load_topological_map(out)
    assert list(G.nodes) == list(graph.nodes)
    assert set(G.edges) == set(graph.edges)
    for u, v in graph.edges:
        assert G.edges[u, v] == pytest.approx(graph.edges[u, v])
    assert G.nodes[2]["pose_gt"] == [1.0, 0.0, 0.0]
    assert np.array_equal(G.graph["embeddings"], graph.graph["embeddings"])
    assert G.graph["eps_visual"] == 0.94
    with np.load(out / EMBEDDINGS_FILE, allow_pickle=False) as npz:
        assert npz.files == ["embeddings"]


def _edit(directory: Path, fn) -> None:
    path = directory / GRAPH_FILE
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


@pytest.mark.parametrize("edit, words", [
    (lambda d: d.update(format="other"), "format"),
    (lambda d: d["edges"].append({"from": 0, "to": 99, "similarity": 1, "ahead": 1,
                                  "lateral": 0, "yaw": 0, "rmse": 0}), "edge"),
    (lambda d: d["edges"][0].update(ahead="far"), "ahead"),
    (lambda d: d["nodes"].pop(), "nodes"),
    (lambda d: d["nodes"][1].update(id=5), "node 1"),
])
def test_bad_map_files(graph: nx.DiGraph, tmp_path: Path, edit, words: str) -> None:
    out = save_topological_map(graph, tmp_path / "map")
    _edit(out, edit)
    with pytest.raises(MapFileError, match=words):
        load_topological_map(out)


def test_mismatched_or_missing_files(graph: nx.DiGraph, tmp_path: Path) -> None:
    with pytest.raises(MapFileError, match="not found"):
        load_topological_map(tmp_path / "none")
    out = save_topological_map(graph, tmp_path / "map")
    np.savez(out / EMBEDDINGS_FILE, embeddings=np.zeros((7, 3), np.float32))
    with pytest.raises(MapFileError, match="SHA-256"):
        load_topological_map(out)
    (out / GRAPH_FILE).write_text("{not json")
    with pytest.raises(MapFileError, match="JSON"):
        load_topological_map(out)


# --------------------------------------------------------------------------- planner


def test_shortest_path_has_fewest_edges(graph: nx.DiGraph) -> None:
    path = shortest_path(graph, 0, 4)
    assert len(path) == 3 and path[0] == 0 and path[-1] == 4
    assert shortest_path(graph, 1, 2) == [1, 2]
    assert shortest_path(graph, 3, 3) == [3]


def test_remove_edge_and_replan(graph: nx.DiGraph) -> None:
    G = graph.copy()
    assert remove_edge(G, 0, 2) and not G.has_edge(0, 2)
    assert not remove_edge(G, 0, 2)
    assert replan(G, 0, 4) == [0, 5, 4]
    remove_edge(G, 0, 5)
    path = replan(G, 0, 4)
    assert path in ([0, 1, 2, 4], [0, 1, 3, 4])  # equal length: either is a shortest path
    remove_edge(G, 0, 1)
    assert replan(G, 0, 4) is None
    assert graph.has_edge(0, 2)  # the copy was edited, not the original


def test_no_path_errors(graph: nx.DiGraph) -> None:
    with pytest.raises(NoPathError, match="no path from node 4 to node 0"):
        shortest_path(graph, 4, 0)
    with pytest.raises(NoPathError, match="not in the map"):
        shortest_path(graph, 0, 42)
    assert replan(graph, 0, 42) is None
