"""Edges closed across runs: a way an obstacle blocked stays dearer until a run finds it clear.

A navigation run removes an edge from its own copy of the map when an obstacle or a bump
keeps it from the next keyframe (A5's recovery). That is forgotten when the run ends; a map
that learns (``navigate --learn``) keeps it as a *closure* on the map's edge: ``closed``
``{"runs": how many runs found it blocked, "last_run": the last}``. Planning on such a map
gives a closed edge Dijkstra's cost ``1 + CLOSED_COST_PER_RUN * runs`` (an open edge costs 1):
the robot takes another way where one is not much longer, and the closed one where it is
the only way. A closure ends when a later run drives along the edge (the way was clear), or
when ``CLOSURE_EXPIRY_RUNS`` runs have gone by since one last found it blocked.
"""

from __future__ import annotations

from collections.abc import Iterable

import networkx as nx

CLOSED_COST_PER_RUN = 10.0
CLOSURE_EXPIRY_RUNS = 10


def update_closures(G: nx.DiGraph, blocked: Iterable[tuple[int, int]],
                    driven: Iterable[tuple[int, int]], run: int) -> dict[str, list[list[int]]]:
    """Mark the edges a run found ``blocked``, reopen those it ``driven`` along and those
    whose closure expired, in place; what changed (edge lists)."""
    closed, reopened, expired = [], [], []
    blocked = {(int(u), int(v)) for u, v in blocked if G.has_edge(u, v)}
    for u, v in sorted(blocked):
        before = G.edges[u, v].get("closed", {"runs": 0})
        G.edges[u, v]["closed"] = {"runs": int(before["runs"]) + 1, "last_run": int(run)}
        closed.append([u, v])
    for u, v in sorted({(int(u), int(v)) for u, v in driven} - blocked):
        if G.has_edge(u, v) and G.edges[u, v].pop("closed", None) is not None:
            reopened.append([u, v])
    for u, v, data in G.edges(data=True):
        closure = data.get("closed")
        if closure is not None and run - int(closure["last_run"]) >= CLOSURE_EXPIRY_RUNS:
            expired.append([u, v])
    for u, v in expired:
        del G.edges[u, v]["closed"]
    return {"closed": closed, "reopened": reopened, "expired": expired}


def edge_costs(G: nx.DiGraph) -> list[float]:
    """Dijkstra's cost of each edge of ``G`` in its edge order: 1, or a closure's."""
    return [1.0 + CLOSED_COST_PER_RUN * int(d["closed"]["runs"]) if "closed" in d else 1.0
            for _, _, d in G.edges(data=True)]


def closed_edges(G: nx.DiGraph) -> list[list[int]]:
    """The edges closed now, as ``[u, v, runs]``."""
    return [[int(u), int(v), int(d["closed"]["runs"])] for u, v, d in G.edges(data=True)
            if "closed" in d]
