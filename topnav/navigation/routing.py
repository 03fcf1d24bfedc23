"""Routing on the topological map: Dijkstra and edge removal (paper sections 4.3.2 and 4.3.3).

The map is an unweighted directed graph, so the shortest path is the one with the fewest
nodes; Dijkstra runs with every edge costing 1, except an edge carrying a ``cost``
attribute (one put back by :func:`restore_edge`: it failed once, beyond the paper). The
recovery mechanism disconnects the edge that failed (:func:`remove_edge`) and replans from
the current node (:func:`replan`); the new path is the sequence of keyframes the robot
follows next (the paper's regenerated visual memory). :func:`unreachable_reason` says in one
line why no path joins two nodes.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from typing import Any

import networkx as nx
import numpy as np


class NoPathError(ValueError):
    """No path joins the two nodes (or one of them is not in the map)."""


def graph_from_edges(nodes: int, edges: np.ndarray,
                     memories: np.ndarray | None = None,
                     costs: np.ndarray | None = None) -> nx.DiGraph:
    """The directed graph on nodes ``0..nodes-1`` with ``edges`` (an (E, 2) array of node
    ids, in the map's order: Dijkstra breaks ties by it); ValueError names a bad edge.
    ``memories`` (optional, an (M, 2) array of each traversal's first and last node) become
    the graph's ``memories``, as a map's graph holds them; ``costs`` (optional, one per edge)
    Dijkstra's weights where they are not 1 (a closed edge: topnav.mapping.closures)."""
    edges = np.asarray(edges).reshape(-1, 2)
    bad = [(int(u), int(v)) for u, v in edges if not (0 <= u < nodes and 0 <= v < nodes
                                                      and u != v)]
    if bad:
        raise ValueError(f"edge {bad[0][0]} -> {bad[0][1]}: expected two different node ids "
                         f"in 0..{nodes - 1} ({len(bad)} such edges)")
    G = nx.DiGraph()
    G.add_nodes_from(range(nodes))
    G.add_edges_from((int(u), int(v)) for u, v in edges)
    if costs is not None:
        costs = np.asarray(costs, float).reshape(-1)
        if len(costs) != len(edges) or not np.all(np.isfinite(costs)) or np.any(costs < 1):
            raise ValueError(f"edge costs: expected {len(edges)} finite costs >= 1, got "
                             f"{len(costs)}")
        for (u, v), cost in zip(edges, costs, strict=True):
            if cost != 1.0:
                G.edges[int(u), int(v)]["cost"] = float(cost)
    if memories is not None:
        spans = np.asarray(memories).reshape(-1, 2)
        if any(not 0 <= a <= b < nodes for a, b in spans):
            raise ValueError(f"memories {spans.tolist()}: expected first <= last node ids in "
                             f"0..{nodes - 1}")
        G.graph["memories"] = [{"first_node": int(a), "last_node": int(b)} for a, b in spans]
    return G


def _cost(_u: Hashable, _v: Hashable, data: dict) -> float:
    return data.get("cost", 1)


def shortest_path(G: nx.DiGraph, start: Hashable, goal: Hashable) -> list:
    """Fewest-edges path ``[start, ..., goal]`` by Dijkstra, each edge costing 1 (4.3.2) or
    its ``cost`` where it has one (:func:`restore_edge`)."""
    for name, node in (("start", start), ("goal", goal)):
        if node not in G:
            raise NoPathError(f"{name} node {node!r} is not in the map ({G.number_of_nodes()} "
                              "nodes)")
    try:
        return list(nx.dijkstra_path(G, start, goal, weight=_cost))
    except nx.NetworkXNoPath:
        raise NoPathError(f"no path from node {start!r} to node {goal!r}") from None


def remove_edge(G: nx.DiGraph, u: Hashable, v: Hashable) -> bool:
    """Disconnect ``u -> v`` in place (4.3.3 "Topological Map Update"); False if it was absent."""
    if not G.has_edge(u, v):
        return False
    G.remove_edge(u, v)
    return True


def restore_edge(G: nx.DiGraph, u: Hashable, v: Hashable, attrs: Mapping[str, Any],
                 cost: float) -> None:
    """Put ``u -> v`` back with its attributes ``attrs`` and ``cost`` (Dijkstra's weight)."""
    G.add_edge(u, v, **{**attrs, "cost": cost})


def replan(G: nx.DiGraph, current: Hashable, goal: Hashable) -> list | None:
    """Shortest path from ``current`` to ``goal``, or None when the goal is unreachable."""
    try:
        return shortest_path(G, current, goal)
    except NoPathError:
        return None


def _memory_of(spans: Sequence[Mapping[str, Any]], node: Hashable) -> int | None:
    return next((m for m, s in enumerate(spans)
                 if int(s["first_node"]) <= node <= int(s["last_node"])), None)


def _span_text(spans: Sequence[Mapping[str, Any]], m: int) -> str:
    return f"memory {m} (nodes {spans[m]['first_node']}-{spans[m]['last_node']})"


def _memory_reaches(G: nx.DiGraph, spans: Sequence[Mapping[str, Any]], here: int,
                    there: int) -> bool:
    """Whether some node of memory ``here`` has a path into memory ``there``."""
    first, last = int(spans[there]["first_node"]), int(spans[there]["last_node"])
    seen: set = set()
    for node in range(int(spans[here]["first_node"]), int(spans[here]["last_node"]) + 1):
        if node not in seen:
            seen |= nx.descendants(G, node) | {node}
    return any(first <= n <= last for n in seen)


def memories_joined(G: nx.DiGraph, start: Hashable, goal: Hashable) -> bool | None:
    """Whether some node of the memory (traversal) of ``start`` has a path into the goal's
    memory; None where the graph has no ``memories`` or either node lies in none."""
    spans = G.graph.get("memories") or []
    here, there = _memory_of(spans, start), _memory_of(spans, goal)
    if here is None or there is None:
        return None
    return here == there or _memory_reaches(G, spans, here, there)


def reached_from_other_memories(G: nx.DiGraph, node: Hashable) -> bool | None:
    """Whether some node of another memory than ``node``'s has a path into ``node``'s
    memory; None where the graph has no ``memories`` or the node lies in none."""
    spans = G.graph.get("memories") or []
    there = _memory_of(spans, node)
    if there is None:
        return None
    return any(_memory_reaches(G, spans, here, there) for here in range(len(spans))
               if here != there)


def unreachable_reason(G: nx.DiGraph, start: Hashable, goal: Hashable) -> str:
    """Why no path leads from ``start`` to ``goal``, in one line naming where each lies.

    With the graph's ``memories`` (each traversal's ``first_node`` .. ``last_node``, as a map
    or :func:`graph_from_edges` holds them): the memories of the two and, when no node of
    the memory of ``start`` has a path into the goal's, that the memories are not joined.
    Else how many nodes ``start`` leads to, and the size of the goal's strongly connected
    component.
    """
    head = f"goal node {goal} cannot be reached from node {start}"
    reached = nx.descendants(G, start) | {start}
    spans = G.graph.get("memories") or []
    here, there = _memory_of(spans, start), _memory_of(spans, goal)
    if memories_joined(G, start, goal) is False:
        return (f"{head}: no path leads from {_span_text(spans, here)} to "
                f"{_span_text(spans, there)}, the goal's; the map's memories are not joined")
    goal_part = next(len(c) for c in nx.strongly_connected_components(G) if goal in c)
    where = (f" (both in memory {here}, nodes {spans[here]['first_node']}-"
             f"{spans[here]['last_node']})" if here is not None and here == there else "")
    return (f"{head}{where}: node {start} leads to {_count(len(reached) - 1, 'other node')}, "
            f"none in the goal's strongly connected component ({_count(goal_part, 'node')})")


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"
