"""Topological map generation (A3), storage, and Dijkstra planning with edge removal (4.2, 4.3)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import networkx as nx
import numpy as np
import pytest
from conftest import seen

from topnav.mapping.memory import JSON_NAME, NPZ_NAME, VisualMemory
from topnav.mapping.topomap import (
    GRAPH_FILE,
    MapFileError,
    TopologicalMap,
    add_teach_edges,
    build_topological_map,
    merge_memories,
    similarity_matrix,
)
from topnav.navigation.routing import (
    NoPathError,
    graph_from_edges,
    remove_edge,
    replan,
    restore_edge,
    shortest_path,
    unreachable_reason,
)
from topnav.perception.registration import RelativePose

# A corridor along +x (nodes 0-4, 0.5 m apart), node 5 off to the side, node 6 in another room.
POSES = [(0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (1.0, 0.0, 0.0), (1.5, 0.0, 0.0), (2.0, 0.0, 0.0),
         (1.0, 0.3, 0.0), (9.0, 9.0, 0.0)]
ANGLES_DEG = [0.0, 8.0, 16.0, 24.0, 32.0, 16.0, None]  # embedding direction: 8 deg per 0.5 m
CORRIDOR_EDGES = {(0, 1), (1, 2), (2, 3), (3, 4),  # one step ahead
                  (0, 2), (1, 3), (2, 4),  # two steps: still similar and ahead
                  (0, 5), (5, 4)}  # lateral / ahead = 0.3 < 0.5
NUMERIC = ("similarity", "ahead", "lateral", "yaw", "rmse")


def embeddings() -> np.ndarray:
    rows = []
    for a in ANGLES_DEG:
        rows.append([0.0, 0.0, 1.0] if a is None else
                    [math.cos(math.radians(a)), math.sin(math.radians(a)), 0.0])
    return 3.0 * np.array(rows)  # not unit norm: cosine similarity must normalise


class Registrations:
    """relative_pose_fn from ground truth, counting the pairs it is asked for."""

    def __init__(self, fail: set[tuple[int, int]] = frozenset(), poses=POSES) -> None:
        self.calls: list[tuple[int, int]] = []
        self.fail = fail
        self.poses = poses

    def __call__(self, i: int, j: int) -> RelativePose:
        self.calls.append((i, j))
        if (i, j) in self.fail:
            return RelativePose.failed(2, 0, "too few matches")
        return seen(self.poses[j], self.poses[i])  # keyframe j seen from keyframe i


def node_info() -> list[dict]:
    return [{"memory": "corridor", "index": i, "pose_gt": np.array(p)}
            for i, p in enumerate(POSES)]


@pytest.fixture()
def graph() -> nx.DiGraph:
    return build_topological_map(embeddings(), Registrations(), eps_visual=0.94, eps_z=0.3,
                                 eps_lateral=0.5, nodes=node_info())


def memory(n: int = 7, seed: int = 0, embedder: str = "toy", first_frame: int = 0,
           K_scale: float = 1.0, size: int = 8) -> VisualMemory:
    """A tiny memory: ``n`` keyframes of ``size`` x ``size`` images."""
    rng = np.random.default_rng(seed)
    emb = embeddings() if n == 7 else rng.normal(size=(n, 3))
    poses = np.array(POSES, float) if n == 7 else rng.normal(size=(n, 3))
    K = np.array([[4.0 * K_scale, 0.0, 4.0], [0.0, 4.0 * K_scale, 4.0], [0.0, 0.0, 1.0]])
    return VisualMemory(
        rgb=rng.integers(0, 256, size=(n, size, size, 3), dtype=np.uint8),
        depth=rng.uniform(0.5, 3.0, size=(n, size, size)).astype(np.float32),
        K_cam=K, embeddings=emb, frame_indices=np.arange(first_frame, first_frame + n) * 3,
        poses_gt=poses, meta={"embedder": embedder, "eps_select": 0.9})


@pytest.fixture()
def topo(graph: nx.DiGraph) -> TopologicalMap:
    return TopologicalMap(graph, memory())


def test_similarity_matrix() -> None:
    s = similarity_matrix(embeddings())
    assert s.shape == (7, 7) and np.allclose(np.diag(s), 1.0)
    assert s[0, 1] == pytest.approx(math.cos(math.radians(8.0)))
    assert s[0, 6] == pytest.approx(0.0)
    with pytest.raises(ValueError, match="zero"):
        similarity_matrix(np.zeros((2, 3)))


def test_edges_follow_the_criteria(graph: nx.DiGraph) -> None:
    assert set(graph.edges) == CORRIDOR_EDGES
    # never backwards (ahead < 0), never too lateral (node 1 -> 5: 0.3 / 0.5 = 0.6)
    assert not graph.has_edge(1, 0) and not graph.has_edge(1, 5)
    e = graph.edges[0, 2]
    assert e["ahead"] == pytest.approx(1.0) and e["lateral"] == pytest.approx(0.0, abs=1e-12)
    assert e["similarity"] == pytest.approx(math.cos(math.radians(16.0)))
    assert graph.edges[0, 5]["lateral"] == pytest.approx(0.3)
    assert graph.nodes[6]["memory"] == "corridor" and graph.nodes[3]["index"] == 3
    assert {d["kind"] for _, _, d in graph.edges(data=True)} == {"visual"}
    assert set(graph.edges[0, 1]) == {"kind", *NUMERIC}
    assert graph.edges[0, 1]["rmse"] == pytest.approx(0.02)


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
    assert [done for done, _ in seen_progress] == list(range(1, len(want) + 1))
    assert G.graph["pairs_visual"] == len(want)


def test_pairs_a_teach_edge_joins_are_not_registered() -> None:
    reg = Registrations()
    joined = [(0, 1), (1, 2)]
    G = build_topological_map(embeddings(), reg, eps_visual=0.94, symmetric=True,
                              joined=joined)
    s = similarity_matrix(embeddings())
    want = {(i, j) for i in range(7) for j in range(i + 1, 7) if s[i, j] > 0.94} - set(joined)
    assert {(0, 1), (1, 2)} <= {(i, j) for i in range(7) for j in range(i + 1, 7)
                                if s[i, j] > 0.94}  # they would pass the visual test
    assert set(reg.calls) == want and G.graph["pairs_registered"] == len(want)
    assert G.graph["pairs_visual"] == 2 * (len(want) + len(joined))  # both directions pass
    assert not G.has_edge(0, 1) and not G.has_edge(1, 0)
    add_teach_edges(G, [{"first_node": 0, "last_node": 2}], embeddings())
    assert G.edges[0, 1]["kind"] == G.edges[1, 2]["kind"] == "teach"


def test_failed_registration_makes_no_edge() -> None:
    G = build_topological_map(embeddings(), Registrations(fail={(0, 1)}), eps_visual=0.94)
    assert not G.has_edge(0, 1) and G.has_edge(0, 2)
    assert G.graph["pairs_registered_ok"] == G.graph["pairs_visual"] - 1


def test_thresholds_matter() -> None:
    strict = build_topological_map(embeddings(), Registrations(), eps_visual=0.98)
    assert set(strict.edges) == {(0, 1), (1, 2), (2, 3), (3, 4)}
    far = build_topological_map(embeddings(), Registrations(), eps_visual=0.94, eps_z=0.6)
    assert set(far.edges) == {(0, 2), (1, 3), (2, 4), (0, 5), (5, 4)}


def test_nodes_must_match_embeddings() -> None:
    with pytest.raises(ValueError, match="nodes has 6 entries for 7"):
        build_topological_map(embeddings(), Registrations(), nodes=node_info()[:6])


# --------------------------------------------------------------------------- symmetric


def test_inverse_is_the_other_registration() -> None:
    reg = Registrations()
    for i, j in [(0, 1), (0, 5), (5, 4), (3, 1)]:
        forward, backward = reg(i, j).inverse(), reg(j, i)
        assert np.allclose(forward.R, backward.R) and np.allclose(forward.t, backward.t)
        assert forward.ahead == pytest.approx(backward.ahead)
        assert forward.yaw == pytest.approx(backward.yaw)
        assert (forward.ok, forward.rmse, forward.matches, forward.inliers) == (True, 0.02, 100,
                                                                                80)


def test_symmetric_registers_each_pair_once_with_the_same_edges(graph: nx.DiGraph) -> None:
    reg = Registrations()
    progress = []
    G = build_topological_map(embeddings(), reg, eps_visual=0.94, eps_z=0.3, eps_lateral=0.5,
                              nodes=node_info(), symmetric=True,
                              progress=lambda done, total: progress.append((done, total)))
    s = similarity_matrix(embeddings())
    want = {(i, j) for i in range(7) for j in range(i + 1, 7) if s[i, j] > 0.94}
    assert len(reg.calls) == len(want) and set(reg.calls) == want  # once per unordered pair
    assert progress[-1] == (len(want), len(want))
    assert set(G.edges) == set(graph.edges) == CORRIDOR_EDGES
    for u, v in graph.edges:
        assert G.edges[u, v]["kind"] == "visual"
        for key in NUMERIC:
            assert G.edges[u, v][key] == pytest.approx(graph.edges[u, v][key], abs=1e-9), key
    assert G.graph["pairs_visual"] == graph.graph["pairs_visual"] == 2 * len(want)
    assert G.graph["pairs_registered_ok"] == graph.graph["pairs_registered_ok"]
    assert G.nodes[3]["index"] == 3 and G.nodes[6]["memory"] == "corridor"


def test_symmetric_turned_keyframes_match_the_ordered_build() -> None:
    # Keyframes facing each other (edges both ways, yaw pi) and turned ones (yaw +-30 deg),
    # none within a step of another (no near edge).
    poses = [(0.0, 0.0, 0.0), (1.05, 0.0, math.pi), (0.8, 0.15, math.radians(30.0)),
             (1.6, -0.1, math.radians(-30.0)), (0.4, 0.0, 0.0)]
    emb = np.ones((5, 3))  # all similar: every pair is registered
    ordered = build_topological_map(emb, Registrations(poses=poses), eps_visual=0.5)
    reg = Registrations(poses=poses)
    sym = build_topological_map(emb, reg, eps_visual=0.5, symmetric=True)
    assert len(reg.calls) == 10 and all(i < j for i, j in reg.calls)
    assert set(sym.edges) == set(ordered.edges) == {(0, 1), (0, 2), (0, 3), (0, 4), (1, 0),
                                                    (1, 4), (4, 1), (4, 2), (4, 3)}
    assert abs(sym.edges[1, 0]["yaw"]) == pytest.approx(math.pi)
    assert any(abs(d["yaw"]) == pytest.approx(math.radians(30.0))
               for _, _, d in sym.edges(data=True))
    for u, v, attrs in ordered.edges(data=True):
        for key in NUMERIC:
            assert sym.edges[u, v][key] == pytest.approx(attrs[key], abs=1e-9), (u, v, key)


def test_keyframes_within_a_step_and_not_behind_get_near_edges() -> None:
    # Two routes crossing at right angles: route A along +x (0, 1), route B along +y (2, 3),
    # keyframe 2 0.1 m ahead of keyframe 0, keyframe 0 0.05 m ahead of keyframe 2. A3's
    # backward test rejects both directions (< eps_z); each is in reach by turning in place.
    poses = [(0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (0.1, -0.05, math.pi / 2), (0.1, 0.45, math.pi / 2),
             (-0.2, 0.0, 0.0), (0.0, 0.3, 0.0)]
    emb = np.ones((6, 3))
    G = build_topological_map(emb, Registrations(poses=poses), eps_visual=0.5)
    near = {(u, v) for u, v, d in G.edges(data=True) if d["kind"] == "near"}
    assert {(0, 2), (2, 0)} <= near
    assert G.edges[0, 2]["ahead"] == pytest.approx(0.1)
    assert TopologicalMap(G, memory(6)).summary()["edge_kinds"]["near"] == len(near)
    assert abs(G.edges[2, 0]["yaw"]) == pytest.approx(math.pi / 2)  # a quarter turn
    # 0.2 m behind (0 -> 4) or 0.3 m beside (0 -> 5): beyond turning in place; 0.2 m ahead
    # with no turn (4 -> 0): what a look-alike registered onto itself gives, so no edge
    assert not G.has_edge(0, 4) and not G.has_edge(0, 5) and not G.has_edge(4, 0)
    failed = build_topological_map(emb, Registrations(poses=poses, fail={(0, 2)}),
                                   eps_visual=0.5)
    assert not failed.has_edge(0, 2) and failed.edges[2, 0]["kind"] == "near"
    similar_only = build_topological_map(np.eye(6) + 0.01, Registrations(poses=poses),
                                         eps_visual=0.5)
    assert similar_only.number_of_edges() == 0  # the visual criterion first, as for A3


def test_symmetric_failed_registration_removes_both_directions() -> None:
    G = build_topological_map(embeddings(), Registrations(fail={(0, 1)}), eps_visual=0.94,
                              symmetric=True)
    assert not G.has_edge(0, 1) and not G.has_edge(1, 0) and G.has_edge(0, 2)
    assert G.graph["pairs_registered_ok"] == G.graph["pairs_visual"] - 2


# --------------------------------------------------------------------------- teach edges


def test_teach_edges_join_consecutive_keyframes_within_spans() -> None:
    G = nx.DiGraph()
    G.add_nodes_from(range(7))
    G.add_edge(0, 1, kind="visual", similarity=0.5, ahead=0.5, lateral=0.0, yaw=0.0, rmse=0.1)
    spans = [{"first_node": 0, "last_node": 2}, {"first_node": 3, "last_node": 6}]
    assert add_teach_edges(G, spans, embeddings()) == 4
    assert set(G.edges) == {(0, 1), (1, 2), (3, 4), (4, 5), (5, 6)}  # never 2 -> 3
    assert G.edges[0, 1] == {"kind": "visual", "similarity": 0.5, "ahead": 0.5,
                             "lateral": 0.0, "yaw": 0.0, "rmse": 0.1}  # kept as it was
    s = similarity_matrix(embeddings())
    for u in (1, 3, 4, 5):
        assert G.edges[u, u + 1] == {"kind": "teach", "similarity": pytest.approx(s[u, u + 1])}
    assert add_teach_edges(G, spans, embeddings()) == 0  # nothing left to add
    assert G.number_of_edges() == 5


def test_teach_edges_skip_what_a3_found(graph: nx.DiGraph) -> None:
    spans = [{"first_node": 0, "last_node": 4}, {"first_node": 5, "last_node": 6}]
    before = {e: dict(graph.edges[e]) for e in graph.edges}
    assert add_teach_edges(graph, spans, embeddings()) == 1
    assert set(graph.edges) == CORRIDOR_EDGES | {(5, 6)}
    assert graph.edges[5, 6]["kind"] == "teach" and not graph.has_edge(4, 5)
    assert all(graph.edges[e] == attrs for e, attrs in before.items())


# --------------------------------------------------------------------------- storage


def test_save_load_round_trip(topo: TopologicalMap, tmp_path: Path) -> None:
    graph = topo.graph
    graph.graph["memories"] = [{"source": "corridor", "first_node": 0, "last_node": 6}]
    add_teach_edges(graph, topo.memories, embeddings())  # 4 -> 5, 5 -> 6: teach edges
    out = topo.save(tmp_path / "map")
    assert out == tmp_path / "map"
    assert sorted(p.name for p in out.iterdir()) == sorted([GRAPH_FILE, NPZ_NAME, JSON_NAME])
    assert topo.keyframes.save_id is not None
    doc = json.loads((out / GRAPH_FILE).read_text())
    assert doc["keyframes"] == {"save_id": topo.keyframes.save_id, "count": 7}
    loaded = TopologicalMap.load(out)
    G = loaded.graph
    assert len(loaded) == 7 and list(G.nodes) == list(graph.nodes)
    assert set(G.edges) == set(graph.edges) == CORRIDOR_EDGES | {(4, 5), (5, 6)}
    for u, v, attrs in graph.edges(data=True):
        assert set(G.edges[u, v]) == set(attrs)
        assert G.edges[u, v]["kind"] == attrs["kind"]
        for key in NUMERIC:
            if key in attrs:
                assert G.edges[u, v][key] == pytest.approx(attrs[key])
    assert G.edges[5, 6]["kind"] == "teach" and set(G.edges[5, 6]) == {"kind", "similarity"}
    assert G.nodes[2]["pose_gt"] == [1.0, 0.0, 0.0]
    assert G.graph["eps_visual"] == 0.94 and G.graph["eps_z"] == 0.3
    assert loaded.memories == graph.graph["memories"]
    kf = loaded.keyframes
    assert kf.save_id == topo.keyframes.save_id
    assert np.array_equal(kf.embeddings, topo.keyframes.embeddings)
    assert np.array_equal(kf.rgb, topo.keyframes.rgb)
    assert np.array_equal(kf.poses_gt, np.array(POSES))
    assert kf.meta["embedder"] == "toy"
    # the map also loads as one long memory
    assert np.array_equal(VisualMemory.load(out).depth, topo.keyframes.depth)


def test_map_needs_one_node_per_keyframe(graph: nx.DiGraph) -> None:
    with pytest.raises(ValueError, match="one per keyframe"):
        TopologicalMap(graph, memory(n=6))
    G = nx.DiGraph()
    G.add_nodes_from([1, 0, 2, 3, 4, 5, 6])
    with pytest.raises(ValueError, match="in order"):
        TopologicalMap(G, memory())


def test_summary(topo: TopologicalMap) -> None:
    topo.graph.graph["memories"] = [{"source": "m", "first_node": 0, "last_node": 6}]
    s = topo.summary()
    assert {"nodes", "edges", "memories", "thresholds"} <= set(s)
    assert s["nodes"] == 7 and s["edges"] == len(CORRIDOR_EDGES)
    assert s["memories"] == [{"source": "m", "first_node": 0, "last_node": 6}]
    assert s["thresholds"] == {"eps_visual": 0.94, "eps_z": 0.3, "eps_lateral": 0.5}
    assert s["embedder"] == "toy"
    json.dumps(s)  # what `topnav map info` prints


def _edit(directory: Path, fn) -> None:
    path = directory / GRAPH_FILE
    doc = json.loads(path.read_text())
    fn(doc)
    path.write_text(json.dumps(doc))


def _teach_edge(doc: dict, **attrs) -> None:
    doc["edges"].append({"from": 5, "to": 6, "kind": "teach", **attrs})


@pytest.mark.parametrize("edit, words", [
    (lambda d: d.update(format="other"), "format"),
    (lambda d: d.update(format="topnav.topomap.v1"), "format"),
    (lambda d: d.update(edges={}), "'edges' must be a list"),
    (lambda d: d["edges"].append({"from": 0, "to": 99, "kind": "visual", "similarity": 1,
                                  "ahead": 1, "lateral": 0, "yaw": 0, "rmse": 0}), "edge"),
    (lambda d: d["edges"].append({"from": 3, "to": 3, "kind": "teach", "similarity": 1}),
     "two different node ids"),
    (lambda d: d["edges"][0].update(ahead="far"), "ahead"),
    (lambda d: d["edges"][0].update(rmse=math.inf), "'rmse' is inf"),
    (lambda d: d["edges"][0].update(yaw=math.nan), "'yaw' is nan"),
    (lambda d: d["edges"][0].pop("lateral"), "'lateral' is None"),
    (lambda d: d["edges"][0].update(kind="magic"), "kind 'magic'"),
    (lambda d: d["edges"][0].pop("kind"), "kind None"),
    (lambda d: _teach_edge(d), "'similarity' is None"),
    (lambda d: _teach_edge(d, similarity="high"), "'similarity'"),
    (lambda d: d["nodes"].pop(), "nodes"),
    (lambda d: d["nodes"][1].update(id=5), "node 1"),
])
def test_bad_map_files(topo: TopologicalMap, tmp_path: Path, edit, words: str) -> None:
    out = topo.save(tmp_path / "map")
    TopologicalMap.load(out)  # fine before the edit
    _edit(out, edit)
    with pytest.raises(MapFileError, match=words):
        TopologicalMap.load(out)


def test_a_teach_edge_needs_only_similarity(topo: TopologicalMap, tmp_path: Path) -> None:
    out = topo.save(tmp_path / "map")
    _edit(out, lambda d: _teach_edge(d, similarity=0.9))
    G = TopologicalMap.load(out).graph
    assert G.edges[5, 6] == {"kind": "teach", "similarity": 0.9}
    assert G.number_of_edges() == len(CORRIDOR_EDGES) + 1


def test_boolean_edge_attribute_is_not_a_number(topo: TopologicalMap, tmp_path: Path) -> None:
    out = topo.save(tmp_path / "map")
    _edit(out, lambda d: d["edges"][0].update(similarity=True))
    with pytest.raises(MapFileError, match="similarity"):
        TopologicalMap.load(out)


def test_mismatched_or_missing_files(topo: TopologicalMap, tmp_path: Path) -> None:
    with pytest.raises(MapFileError, match="not found"):
        TopologicalMap.load(tmp_path / "none")
    out = topo.save(tmp_path / "map")
    memory(seed=1).save(out)  # keyframes re-saved after graph.json
    with pytest.raises(MapFileError, match="another save"):
        TopologicalMap.load(out)
    topo.save(out)  # a whole save again: consistent
    assert len(TopologicalMap.load(out)) == 7
    (out / NPZ_NAME).unlink()
    with pytest.raises(MapFileError, match="map keyframes"):
        TopologicalMap.load(out)
    (out / GRAPH_FILE).write_text("{not json")
    with pytest.raises(MapFileError, match="JSON"):
        TopologicalMap.load(out)


# --------------------------------------------------------------------------- merge


def test_merge_memories_concatenates_with_spans() -> None:
    a, b = memory(n=3, seed=1), memory(n=4, seed=2, first_frame=10)
    merged, spans = merge_memories([a, b], ["teach_a", "teach_b"])
    assert spans == [{"source": "teach_a", "first_node": 0, "last_node": 2},
                     {"source": "teach_b", "first_node": 3, "last_node": 6}]
    assert len(merged) == 7
    for name in ("rgb", "depth", "embeddings", "frame_indices", "poses_gt"):
        want = np.concatenate([getattr(a, name), getattr(b, name)])
        assert np.array_equal(getattr(merged, name), want), name
    assert np.array_equal(merged.K_cam, a.K_cam)
    assert merged.meta == {"embedder": "toy", "memories": spans, "eps_select": [0.9, 0.9],
                           "source_frames": 7}
    assert merged.features == {}
    assert merge_memories([a, b], ["a", "b"], backend="orb")[0].features == {}  # not cached
    b.poses_gt = None
    assert merge_memories([a, b], ["a", "b"])[0].poses_gt is None  # only where all know it
    G = nx.DiGraph()
    G.add_nodes_from(range(7))
    assert add_teach_edges(G, spans, merged.embeddings) == 5
    assert not G.has_edge(2, 3)


def test_merge_memories_refuses_incompatible_memories() -> None:
    a = memory(n=3)
    with pytest.raises(ValueError, match="intrinsics"):
        merge_memories([a, memory(n=2, K_scale=2.0)], ["a", "b"])
    with pytest.raises(ValueError, match="image size"):
        merge_memories([a, memory(n=2, size=6)], ["a", "b"])
    with pytest.raises(ValueError, match="embedder 'other'"):
        merge_memories([a, memory(n=2, embedder="other")], ["a", "b"])
    with pytest.raises(ValueError, match="2 memories for 1 sources"):
        merge_memories([a, a], ["a"])
    with pytest.raises(ValueError, match="0 memories"):
        merge_memories([], [])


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


def test_map_shape_reports_components_links_and_memories_that_cannot_reach_each_other():
    from topnav.mapping.topomap import map_shape

    spans = [{"first_node": 0, "last_node": 2}, {"first_node": 3, "last_node": 5},
             {"first_node": 6, "last_node": 7}]
    G = nx.DiGraph()
    G.add_nodes_from(range(8))
    G.add_edges_from([(0, 1), (1, 2), (3, 4), (4, 5), (6, 7)])  # three routes, one way each
    G.add_edges_from([(2, 3), (1, 4), (5, 0)])  # memories 0 and 1 joined both ways; 2 alone
    shape = map_shape(G, spans)
    assert shape["components"] == 3 and shape["component_sizes"] == [6, 1, 1]
    assert shape["weak_components"] == 2
    assert shape["edges_between_memories"] == [{"from": 0, "to": 1, "edges": 2},
                                               {"from": 1, "to": 0, "edges": 1}]
    assert shape["unreachable_memories"] == [[0, 2], [1, 2], [2, 0], [2, 1]]
    assert not shape["joined"]
    # each of memories 0 and 1 enters the other early enough to reach all of it
    assert shape["keyframes_reached"] == [{"from": 0, "to": 1, "reached": 3, "of": 3},
                                          {"from": 1, "to": 0, "reached": 3, "of": 3}]
    G.add_edges_from([(7, 0), (2, 6)])
    joined = map_shape(G, spans)
    assert joined["joined"] and joined["unreachable_memories"] == []
    assert joined["components"] == 1


def test_memories_can_be_joined_while_a_routes_first_keyframes_are_reached_from_it_only():
    from topnav.mapping.topomap import map_shape

    spans = [{"first_node": 0, "last_node": 3}, {"first_node": 4, "last_node": 7}]
    G = nx.DiGraph()
    G.add_nodes_from(range(8))
    G.add_edges_from([(0, 1), (1, 2), (2, 3), (4, 5), (5, 6), (6, 7)])
    G.add_edges_from([(1, 6), (7, 2)])  # each route enters the other at its third keyframe
    shape = map_shape(G, spans)
    assert shape["joined"]
    assert shape["keyframes_reached"] == [{"from": 0, "to": 1, "reached": 2, "of": 4},
                                          {"from": 1, "to": 0, "reached": 2, "of": 4}]
    # Per keyframe: each route's first two are reached from no other memory, and where the
    # other route comes in.
    assert shape["unreached_keyframes"] == [{"memory": 0, "count": 2, "of": 4,
                                             "spans": [[0, 1]]},
                                            {"memory": 1, "count": 2, "of": 4,
                                             "spans": [[4, 5]]}]
    assert shape["entered_at"] == [{"memory": 0, "nodes": [2]}, {"memory": 1, "nodes": [6]}]
    G.add_edge(3, 4)  # the end of route 0 leads to the start of route 1
    assert map_shape(G, spans)["unreached_keyframes"] == [
        {"memory": 0, "count": 2, "of": 4, "spans": [[0, 1]]}]


def test_node_spans_are_runs_of_consecutive_ids():
    from topnav.mapping.topomap import node_spans

    assert node_spans([5, 0, 1, 2, 9, 8]) == [[0, 2], [5, 5], [8, 9]]
    assert node_spans([]) == []


def test_an_unreachable_goal_is_named_with_the_memories_or_the_components() -> None:
    G = graph_from_edges(8, np.array([[0, 1], [1, 2], [3, 4], [4, 5], [6, 7], [2, 3]]),
                         memories=np.array([[0, 2], [3, 5], [6, 7]]))
    assert G.graph["memories"][1] == {"first_node": 3, "last_node": 5}
    assert unreachable_reason(G, 6, 4) == (
        "goal node 4 cannot be reached from node 6: no path leads from memory 2 (nodes 6-7) "
        "to memory 1 (nodes 3-5), the goal's; the map's memories are not joined")
    # Memory 1 reaches memory 0 nowhere, memory 0 reaches memory 1: joined one way only.
    assert "memories are not joined" in unreachable_reason(G, 4, 0)
    assert unreachable_reason(G, 4, 3) == (
        "goal node 3 cannot be reached from node 4 (both in memory 1, nodes 3-5): node 4 "
        "leads to 1 other node, none in the goal's strongly connected component (1 node)")
    G.graph.pop("memories")
    assert unreachable_reason(G, 6, 4).endswith(
        "node 6 leads to 1 other node, none in the goal's strongly connected component "
        "(1 node)")
    with pytest.raises(ValueError, match="memories"):
        graph_from_edges(3, np.array([[0, 1]]), memories=np.array([[0, 5]]))


def test_a_restored_edge_costs_more_and_is_avoided_where_another_way_is_as_short(
        graph: nx.DiGraph) -> None:
    G = graph.copy()
    attrs = dict(G.edges[0, 2])
    remove_edge(G, 0, 2)
    restore_edge(G, 0, 2, attrs, cost=3.0)
    assert G.edges[0, 2]["cost"] == 3.0 and G.edges[0, 2]["kind"] == attrs["kind"]
    assert shortest_path(G, 0, 4) == [0, 5, 4]  # cost 2 beats 0 -> 2 -> 4 at 4
    remove_edge(G, 0, 5)
    assert shortest_path(G, 0, 4)[:2] != [0, 2]  # 0 -> 1 -> ... -> 4 costs 3, less than 4


