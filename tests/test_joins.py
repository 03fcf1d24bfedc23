"""Joining a map's memories below A3's threshold (topnav.mapping.joins): by lowering it between
memories, and keyframe by keyframe where another memory does not reach."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest
from conftest import seen

from topnav.mapping.joins import (
    Registrations,
    join_keyframes,
    join_memories,
    neighbours_agree,
)
from topnav.mapping.topomap import (
    add_teach_edges,
    build_topological_map,
    similarity_matrix,
    unicycle_move,
)
from topnav.perception.registration import RelativePose

# Two parallel routes 0.3 m apart, six keyframes each 0.5 m apart along +x: memory 0 (nodes
# 0-5) at y = 0, memory 1 (6-11) at y = 0.3. Views register within 1.6 m; those of the
# other route register one step lower in cosine than the route's own (see join_world).
TWO_ROUTES = [(0.5 * k, 0.0, 0.0) for k in range(6)] + [(0.5 * k, 0.3, 0.0) for k in range(6)]
JOIN_MEMORY = [0] * 6 + [1] * 6


def join_world(fakes: dict[tuple[int, int], tuple[float, float, float]]):
    """Embeddings (5 deg a keyframe along a route, the routes apart by a memory's own
    component: between them 0.92 at the same place, 0.906 1 m apart) and a registration of
    TWO_ROUTES, where ``fakes`` maps a look-alike pair (i, j) to where it puts keyframe j;
    every call is logged."""
    k = np.array([n % 6 for n in range(12)], dtype=float)
    a = np.radians(5.0 * k)
    side = np.zeros((12, 2))
    side[np.arange(12), JOIN_MEMORY] = 1.0
    emb = np.hstack([math.sqrt(0.92) * np.stack([np.cos(a), np.sin(a)], axis=1),
                     math.sqrt(0.08) * side])
    calls: list[tuple[int, int]] = []

    def pose(i: int, j: int) -> RelativePose:
        calls.append((i, j))
        if (i, j) in fakes:
            return seen(fakes[i, j], TWO_ROUTES[i])
        if abs(TWO_ROUTES[j][0] - TWO_ROUTES[i][0]) <= 1.6:
            return seen(TWO_ROUTES[j], TWO_ROUTES[i])
        return RelativePose.failed(2, 0, "too few matches")

    return emb, pose, calls


def joined_world(pose, emb: np.ndarray, symmetric: bool = False) -> nx.DiGraph:
    spans = [{"first_node": 0, "last_node": 5}, {"first_node": 6, "last_node": 11}]
    G = build_topological_map(emb, pose, eps_visual=0.97, symmetric=symmetric)
    G.graph["memories"] = spans
    add_teach_edges(G, spans, emb)
    assert not any(JOIN_MEMORY[u] != JOIN_MEMORY[v] for u, v in G.edges)
    return G


@pytest.mark.parametrize("symmetric", [False, True])
def test_memories_not_joined_are_joined_by_lowering_the_threshold_between_them_only(
        symmetric: bool) -> None:
    # Node 0 -> 5 (2.5 m, within memory 0, cosine 0.914) registers as 1 m ahead: a route's
    # own look-alike, which the join must neither register nor add.
    emb, pose, calls = join_world({(0, 5): (1.0, 0.0, 0.0)})
    G = joined_world(pose, emb, symmetric)
    calls.clear()
    ticks: list[tuple[int, int]] = []
    joining = join_memories(G, emb, pose, floor=0.80, bin_width=0.01, symmetric=symmetric,
                            progress=lambda done, total: ticks.append((done, total)))
    sims = similarity_matrix(emb)
    banded = [(i, j) for i, j in calls if JOIN_MEMORY[i] != JOIN_MEMORY[j]]
    # Joined at 0.90 by the pairs 1 m apart (0.906); the 0.5 m ones (0.917) are too lateral.
    assert joining["eps_visual"] == 0.9 and joining["joined"]
    assert joining["edges_added"] == 8 and joining["edges_rejected"] == 0
    assert joining["pairs_registered"] + joining["checks_registered"] == len(calls)
    assert {(u, v) for u, v in G.edges if JOIN_MEMORY[u] != JOIN_MEMORY[v]} == {
        (0, 8), (1, 9), (2, 10), (3, 11), (6, 2), (7, 3), (8, 4), (9, 5)}
    assert not G.has_edge(0, 5) and (0, 5) not in calls  # a route's threshold stays its own
    assert all(0.90 < sims[i, j] <= 0.97 for i, j in banded)  # it stopped once joined
    # The neighbours' checks register consecutive keyframes of a route, nothing else.
    assert all(abs(i - j) == 1 for i, j in calls if JOIN_MEMORY[i] == JOIN_MEMORY[j])
    assert len(set(calls)) == len(calls)  # each registration once
    assert ticks[-1] == (joining["pairs_registered"], joining["pairs_registered"])
    # A joined map is left as it is.
    calls.clear()
    again = join_memories(G, emb, pose, floor=0.80, bin_width=0.01, symmetric=symmetric)
    assert again == {"eps_visual": 0.97, "joined": True, "pairs_registered": 0,
                     "edges_added": 0, "edges_rejected": 0, "checks_registered": 0}
    assert not calls


@pytest.mark.parametrize("symmetric", [False, True])
def test_a_join_edge_its_neighbours_contradict_is_a_look_alike_and_is_removed(
        symmetric: bool) -> None:
    # Node 2 (x 1.0) registers node 9 (x 1.5, beside it) as if it stood at x 3.0: 2 m
    # ahead, an edge by A3's test. Its neighbours register where they stand, 1.5 m from
    # where the edge puts them.
    emb, pose, _ = join_world({(2, 9): (3.0, 0.3, 0.0)})
    G = joined_world(pose, emb, symmetric)
    joining = join_memories(G, emb, pose, floor=0.80, bin_width=0.01, symmetric=symmetric)
    assert not G.has_edge(2, 9)
    assert joining["edges_rejected"] == 1 and joining["edges_added"] == 8
    assert joining["joined"] and joining["eps_visual"] == 0.9
    memory = np.array(JOIN_MEMORY)
    assert not neighbours_agree(2, 9, pose, memory)
    assert neighbours_agree(1, 9, pose, memory) and neighbours_agree(9, 5, pose, memory)


def test_an_edge_needs_the_agreement_of_two_pairs_of_neighbours() -> None:
    # Node 0 -> 8 at a route's first keyframe has two neighbour pairs, (1, 9) and (1, 7).
    emb, pose, _ = join_world({})
    memory = np.array(JOIN_MEMORY)
    assert neighbours_agree(0, 8, pose, memory)

    def without_1_7(i: int, j: int) -> RelativePose:
        return RelativePose.failed(2, 0, "too few matches") if (i, j) == (1, 7) else pose(i, j)

    assert not neighbours_agree(0, 8, without_1_7, memory)  # one agrees: not enough
    assert neighbours_agree(0, 8, without_1_7, memory, agreement=1)
    _, off, _ = join_world({(1, 9): (1.5, 0.45, 0.0)})  # (1, 9) registered 0.15 m off
    assert neighbours_agree(0, 8, off, memory)
    assert not neighbours_agree(0, 8, off, memory, tol_m=0.1)


def drivable_world() -> nx.DiGraph:
    """What the unicycle can drive in TWO_ROUTES: each route in order, and ``i -> j`` between
    the routes where j registers from i (within 1.6 m) and A3's test (or a turn in place)
    passes on the true offset."""
    ideal = nx.DiGraph()
    nx.add_path(ideal, range(6))
    nx.add_path(ideal, range(6, 12))
    for i in range(12):
        for j in range(12):
            if JOIN_MEMORY[i] == JOIN_MEMORY[j]:
                continue
            (xi, yi, _), (xj, yj, _) = TWO_ROUTES[i], TWO_ROUTES[j]
            if abs(xj - xi) <= 1.6 and unicycle_move(xj - xi, abs(yj - yi), 0.0) is not None:
                ideal.add_edge(i, j)
    return ideal


def linked(G: nx.DiGraph, a: int, b: int) -> tuple[set[int], set[int]]:
    """Memory b's keyframes that a path from memory a reaches, and those from which one
    reaches memory a."""
    nodes_a = [n for n in range(12) if JOIN_MEMORY[n] == a]
    reached = set().union(*(nx.descendants(G, n) for n in nodes_a))
    reaching = set().union(*(nx.ancestors(G, n) for n in nodes_a))
    return ({n for n in reached if JOIN_MEMORY[n] == b},
            {n for n in reaching if JOIN_MEMORY[n] == b})


@pytest.mark.parametrize("symmetric", [False, True])
def test_every_keyframe_is_joined_to_the_other_route_wherever_the_unicycle_can_drive(
        symmetric: bool) -> None:
    # A3 at 0.97 leaves the routes apart, and the memories' floor is that threshold too: only
    # the keyframe joins can join them.
    emb, pose, calls = join_world({})
    G = joined_world(pose, emb, symmetric)
    assert join_memories(G, emb, pose, floor=0.97, bin_width=0.01,
                         symmetric=symmetric)["pairs_registered"] == 0
    calls.clear()
    ticks: list[tuple[int, int]] = []
    # The keyframes of the other route most alike by embedding stand beside each one (0.3 m
    # off, too lateral for A3); the drivable ones, a metre back, are its 4th and 5th.
    joins = join_keyframes(G, emb, pose, shortlist=5, symmetric=symmetric,
                           progress=lambda done, total: ticks.append((done, total)))
    ideal = drivable_world()
    for a, b in ((0, 1), (1, 0)):  # b's keyframes reached from a, and reaching a: all can be
        assert linked(G, a, b) == linked(ideal, a, b), (a, b)
    between = {(u, v) for u, v in G.edges if JOIN_MEMORY[u] != JOIN_MEMORY[v]}
    assert between and between <= set(ideal.edges)
    assert all(G.edges[e]["join"] == "keyframes" for e in between)
    assert joins["edges_added"] == len(between) and joins["edges_rejected"] == 0
    # Memory 1's first two keyframes stand beside or behind all of memory 0's; so do
    # memory 0's.
    assert joins["unreached_before"] == 12 and joins["unreached_after"] == 4
    assert joins["pairs_registered"] + joins["checks_registered"] == len(calls)
    assert len(set(calls)) == len(calls)
    assert ticks[-1] == (2, 2)  # the two ordered pairs of memories
    # A map joined everywhere it can be registers nothing more.
    calls.clear()
    again = join_keyframes(G, emb, pose, shortlist=5, symmetric=symmetric)
    assert again["edges_added"] == 0 and again["unreached_after"] == 4
    assert all(JOIN_MEMORY[i] != JOIN_MEMORY[j] or abs(i - j) == 1 for i, j in calls)


def test_a_keyframe_join_its_neighbours_contradict_is_not_added() -> None:
    # Node 0 registers node 8 (x 1.0, beside-ahead) as if it stood at x 3.0; its neighbours
    # register where they stand.
    emb, pose, _ = join_world({(0, 8): (3.0, 0.3, 0.0)})
    G = joined_world(pose, emb, symmetric=False)
    joins = join_keyframes(G, emb, pose, shortlist=5)
    assert not G.has_edge(0, 8)
    assert joins["edges_rejected"] >= 1
    assert nx.has_path(G, 0, 9)  # memory 1 is still reached, through a true edge


def test_no_keyframe_is_joined_where_no_view_of_the_other_route_is_alike() -> None:
    # The other route's views all lie below the floor: nothing is registered.
    emb, pose, calls = join_world({})
    G = joined_world(pose, emb)
    calls.clear()
    joins = join_keyframes(G, emb, pose, floor=0.95)
    assert joins["pairs_registered"] == 0 and joins["edges_added"] == 0 and not calls


def test_registrations_register_each_pair_once() -> None:
    calls: list[tuple[int, int]] = []

    def pose(i: int, j: int) -> RelativePose:
        calls.append((i, j))
        return seen(TWO_ROUTES[j], TWO_ROUTES[i])

    once = Registrations(pose, symmetric=True)
    forward, back = once(0, 1), once(1, 0)
    assert calls == [(0, 1)] and once.calls == 1
    assert np.allclose(back.t, forward.inverse().t) and once.registered(1, 0)
    directed = Registrations(pose)
    directed(0, 1), directed(1, 0), directed(0, 1)
    assert calls[1:] == [(0, 1), (1, 0)] and not directed.registered(2, 3)
    assert math.isclose(similarity_matrix(np.eye(2))[0, 1], 0.0)


def test_three_real_routes_through_a_room_are_joined_where_the_ground_truth_says(
        tmp_path) -> None:
    # The room's seed-1 variant, three routes that cross near the bed, real renders and
    # registrations, map build's defaults.
    from conftest import free_endpoint, project_flow

    from topnav.bench.maps import missing_links
    from topnav.bench.nav import ground_truth_joins, look_alike_edges, memory_of_nodes
    from topnav.mapping.topomap import TopologicalMap
    from topnav.scenarios import SceneMap, teach_scene

    spec = SceneMap("room", ("right-south", "right-bed", "right-corner"), 0.9, None)
    summary = teach_scene(project_flow({"zenoh.endpoint": free_endpoint()}), spec, tmp_path,
                          seed=1)
    topo = TopologicalMap.load(summary["map"])
    G, memory = topo.graph, memory_of_nodes(topo)
    joins = G.graph["eps_visual_choice"]["keyframe_joins"]
    truth = ground_truth_joins(topo)
    alone = G.copy()
    alone.remove_edges_from([(u, v) for u, v, d in G.edges(data=True)
                             if d.get("join") == "keyframes"])
    assert joins["edges_added"] > 0 and joins["unreached_after"] < joins["unreached_before"]
    # The joins link keyframes the ground truth links and the rest of the map does not ...
    assert missing_links(G, truth, memory) < missing_links(alone, truth, memory)
    # ... and put no keyframe over a metre from where it is.
    assert look_alike_edges(topo)["look_alikes"] == 0
    shape = summary["shape"]["unreached_keyframes"]
    assert sum(m["count"] for m in shape) == joins["unreached_after"]

