"""Routing on the topological map: Dijkstra and edge removal (paper sections 4.3.2 and 4.3.3).

The map is an unweighted directed graph, so the shortest path is the one with the fewest
nodes; Dijkstra runs with every edge costing 1. The recovery mechanism disconnects the edge
that failed (:func:`remove_edge`) and replans from the current node (:func:`replan`); the
new path is the sequence of keyframes the robot follows next (the paper's regenerated visual
memory).
"""

from __future__ import annotations

from collections.abc import Hashable

import networkx as nx
import numpy as np


class NoPathError(ValueError):
    """No path joins the two nodes (or one of them is not in the map)."""


def graph_from_edges(nodes: int, edges: np.ndarray) -> nx.DiGraph:
    """The directed graph on nodes ``0..nodes-1`` with ``edges`` (an (E, 2) array of node
    ids, in the map's order: Dijkstra breaks ties by it); ValueError names a bad edge."""
    edges = np.asarray(edges).reshape(-1, 2)
    bad = [(int(u), int(v)) for u, v in edges if not (0 <= u < nodes and 0 <= v < nodes
                                                      and u != v)]
    if bad:
        raise ValueError(f"edge {bad[0][0]} -> {bad[0][1]}: expected two different node ids "
                         f"in 0..{nodes - 1} ({len(bad)} such edges)")
    G = nx.DiGraph()
    G.add_nodes_from(range(nodes))
    G.add_edges_from((int(u), int(v)) for u, v in edges)
    return G


def _unit(_u: Hashable, _v: Hashable, _data: dict) -> int:
    return 1


def shortest_path(G: nx.DiGraph, start: Hashable, goal: Hashable) -> list:
    """Fewest-edges path ``[start, ..., goal]`` by Dijkstra with unit weights (4.3.2)."""
    for name, node in (("start", start), ("goal", goal)):
        if node not in G:
            raise NoPathError(f"{name} node {node!r} is not in the map ({G.number_of_nodes()} "
                              "nodes)")
    try:
        return list(nx.dijkstra_path(G, start, goal, weight=_unit))
    except nx.NetworkXNoPath:
        raise NoPathError(f"no path from node {start!r} to node {goal!r}") from None


def remove_edge(G: nx.DiGraph, u: Hashable, v: Hashable) -> bool:
    """Disconnect ``u -> v`` in place (4.3.3 "Topological Map Update"); False if it was absent."""
    if not G.has_edge(u, v):
        return False
    G.remove_edge(u, v)
    return True


def replan(G: nx.DiGraph, current: Hashable, goal: Hashable) -> list | None:
    """Shortest path from ``current`` to ``goal``, or None when the goal is unreachable."""
    try:
        return shortest_path(G, current, goal)
    except NoPathError:
        return None
