"""Beyond the paper: joining the memories of a map where A3's one threshold leaves them apart.

A3 keeps one cosine threshold for every pair. Two routes taught through one place share only
the views they see alike there, and a threshold high enough to keep out a route's own
look-alikes (a corridor's repeated views) can leave them with no edge between them, or with
edges that enter a route only after its first keyframes. Two steps go further, between
memories only (within a memory the map keeps its threshold):

- :func:`join_memories`, while some memory cannot reach another: lowers the threshold for
  the pairs between memories, one band at a time, down to a floor;
- :func:`join_keyframes`, keyframe by keyframe: for each ordered pair of memories (a, b),
  the keyframes of b that no path from a reaches (a span at the start of b's route: its
  teach edges carry every later keyframe) and those from which no path reaches a (a span at
  its end, a dead end for a robot placed there) get the ``shortlist`` keyframes of a most
  alike by embedding, whatever their cosine above ``floor``, registered and kept where
  :func:`~topnav.mapping.topomap.unicycle_move` allows (driving on, or turning in place).

Below the map's threshold look-alikes pass too, so every such edge must agree with its
neighbours (:func:`neighbours_agree`). Their edges carry ``join``: ``"memories"`` or
``"keyframes"``, the step that added them. :class:`Registrations` registers each pair once for
the whole build: the map's own pairs, the bands', the shortlists' and the checks'.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import networkx as nx
import numpy as np

from topnav.mapping.topomap import (
    add_registered_edge,
    map_shape,
    ordered_pairs,
    register_pairs,
    similarity_matrix,
    unicycle_move,
)
from topnav.params import (
    EPS_LATERAL,
    EPS_Z_M,
    JOIN_AGREE_DEG,
    JOIN_AGREE_M,
    JOIN_AGREEMENT,
    JOIN_FLOOR,
    JOIN_KEYFRAME_AGREE_M,
    JOIN_MARGIN,
    JOIN_SHORTLIST,
)
from topnav.perception.geometry import homogeneous, rotation_angle_deg


class Registrations:
    """``relative_pose_fn`` with every result kept, so that each ordered pair is registered
    once (with ``symmetric``, each unordered pair: ``T_i_j`` is the inverse of ``T_j_i``).
    ``calls`` counts the registrations made."""

    def __init__(self, relative_pose_fn: Callable[[int, int], Any], symmetric: bool = False):
        self.relative_pose_fn = relative_pose_fn
        self.symmetric = symmetric
        self.calls = 0
        self._poses: dict[tuple[int, int], Any] = {}

    def __call__(self, i: int, j: int) -> Any:
        if (i, j) not in self._poses:
            back = self._poses.get((j, i)) if self.symmetric else None
            if back is None:
                self._poses[i, j] = self.relative_pose_fn(i, j)
                self.calls += 1
            else:
                self._poses[i, j] = back.inverse() if back.ok else back
        return self._poses[i, j]

    def registered(self, i: int, j: int) -> bool:
        """Whether ``i -> j`` has been registered (either order, with ``symmetric``)."""
        return (i, j) in self._poses or (self.symmetric and (j, i) in self._poses)


def registrations(relative_pose_fn: Callable[[int, int], Any], symmetric: bool) -> Registrations:
    """``relative_pose_fn`` as :class:`Registrations` (itself when it already is one)."""
    if isinstance(relative_pose_fn, Registrations):
        return relative_pose_fn
    return Registrations(relative_pose_fn, symmetric)


def node_memories(spans: Sequence[Mapping[str, int]], count: int) -> np.ndarray:
    """The memory of each of ``count`` nodes (-1 for a node in no span)."""
    memory = np.full(count, -1)
    for m, span in enumerate(spans):
        memory[int(span["first_node"]):int(span["last_node"]) + 1] = m
    return memory


def join_memories(G: nx.DiGraph, embeddings: np.ndarray,
                  relative_pose_fn: Callable[[int, int], Any], floor: float,
                  bin_width: float, eps_z: float = EPS_Z_M, eps_lateral: float = EPS_LATERAL,
                  symmetric: bool = False,
                  progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Where the map's memories (``G.graph["memories"]``) are not all joined
    (:func:`~topnav.mapping.topomap.map_shape`), lower the visual criterion for the pairs
    *between* two memories only, one ``bin_width`` below the map's ``eps_visual`` at a time
    down to ``floor``, registering the pairs of each band and adding A3's edges that agree
    with their neighbours, until every memory reaches every other. Returns what it did: the
    lowest threshold used (``eps_visual``, the map's own where nothing was needed),
    ``joined``, ``pairs_registered`` (the bands' pairs), ``edges_added``,
    ``edges_rejected`` (by the neighbours) and ``checks_registered`` (the neighbours'
    registrations)."""
    spans = G.graph.get("memories") or []
    sims = similarity_matrix(embeddings)
    memory = node_memories(spans, sims.shape[0])
    between = memory[:, None] != memory[None, :]
    pose = registrations(relative_pose_fn, symmetric)
    calls_before = pose.calls
    threshold = float(G.graph["eps_visual"])
    edges_before, registered, rejected = G.number_of_edges(), 0, 0
    joined = map_shape(G, spans)["joined"]
    while not joined and threshold - bin_width >= floor - 1e-9:
        low = round(threshold - bin_width, 6)
        band = between & (sims > low) & (sims <= threshold)
        pairs = ordered_pairs(band, symmetric)
        before = set(G.edges)
        register_pairs(G, pairs, sims, pose, low, eps_z, eps_lateral, symmetric,
                       None if progress is None else functools.partial(_offset, progress,
                                                                       registered))
        for u, v in sorted(set(G.edges) - before):
            if neighbours_agree(u, v, pose, memory):
                G.edges[u, v]["join"] = "memories"
            else:
                G.remove_edge(u, v)
                rejected += 1
        registered += len(pairs)
        threshold = low
        joined = map_shape(G, spans)["joined"]
    return {"eps_visual": threshold, "joined": joined, "pairs_registered": registered,
            "edges_added": G.number_of_edges() - edges_before, "edges_rejected": rejected,
            "checks_registered": pose.calls - calls_before - registered}


def _offset(progress: Callable[[int, int], None], before: int, done: int, total: int) -> None:
    progress(before + done, before + total)  # one count over join_memories' bands


def join_keyframes(G: nx.DiGraph, embeddings: np.ndarray,
                   relative_pose_fn: Callable[[int, int], Any], floor: float = JOIN_FLOOR,
                   shortlist: int = JOIN_SHORTLIST, margin: float = JOIN_MARGIN,
                   eps_z: float = EPS_Z_M,
                   eps_lateral: float = EPS_LATERAL, symmetric: bool = False,
                   judged_above: float | None = None,
                   progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """For each ordered pair of memories (a, b) (module text): b's keyframes that no path
    from a reaches, from b's first on, and those from which no path reaches a, from b's last
    back, until one of them joins; each is tried against its ``shortlist`` keyframes of a
    by cosine, between ``floor`` and ``judged_above`` (the lowest threshold the map's pairs
    were judged at; None: its ``eps_visual``), whose edge has not been judged. A pair gives
    an edge (in each direction, with ``symmetric``) that the unicycle can drive and whose
    neighbours agree. Registrations made before (the threshold's sample) are reused.
    ``progress(done, total)`` counts the pairs of memories. Returns ``pairs_registered`` (the
    registrations made for the shortlists),
    ``edges_added``, ``edges_rejected`` (by the neighbours), ``checks_registered`` and the
    keyframes no other memory reaches before and after (``unreached_before``,
    ``unreached_after``)."""
    spans = G.graph.get("memories") or []
    sims = similarity_matrix(embeddings)
    memory = node_memories(spans, sims.shape[0])
    pose = registrations(relative_pose_fn, symmetric)
    calls_before = pose.calls
    edges_before, registered, rejected = G.number_of_edges(), 0, 0
    unreached_before = _unreached_count(G, spans)

    # A3 (and join_memories) judged every pair above judged_above; these, the ones below.
    judged: set[tuple[int, int]] = set()
    if judged_above is None:
        judged_above = float(G.graph["eps_visual"])

    def edge(i: int, j: int) -> bool:
        """Add ``i -> j`` if its registration allows it and its neighbours agree."""
        nonlocal rejected
        p = pose(i, j)
        if G.has_edge(i, j) or p is None or not p.ok:
            return False
        kind = unicycle_move(float(p.ahead), float(p.lateral), float(p.yaw), eps_z,
                             eps_lateral)
        if kind is None:
            return False
        if not neighbours_agree(i, j, pose, memory, tol_m=JOIN_KEYFRAME_AGREE_M):
            rejected += 1
            return False
        add_registered_edge(G, i, j, kind, float(sims[i, j]), p)
        G.edges[i, j]["join"] = "keyframes"
        return True

    def join(v: int, others: np.ndarray, into: bool) -> bool:
        """Try ``v``'s shortlist in ``others``: edges into v (``into``) or out of it."""
        nonlocal registered
        ends = [((u, v), (v, u)) if into else ((v, u), (u, v))
                for u in others[np.argsort(-sims[v, others], kind="stable")].tolist()
                if floor < sims[v, u] <= judged_above]
        found = False
        for wanted, other in [e for e in ends if e[0] not in judged][:shortlist]:
            registered += not pose.registered(*wanted)
            found |= edge(*wanted)
            judged.add(wanted)
            if symmetric:  # the other direction is free
                edge(*other)
                judged.add(other)
        return found

    def alike(v: int, others: np.ndarray) -> bool:
        """Whether ``others`` hold a view of v's place about as alike as v's own route's
        keyframes two steps on and back (the views a place has from a metre away)."""
        own = [w for w in (v - 2, v + 2) if 0 <= w < len(memory) and memory[w] == memory[v]]
        near = max((sims[v, w] for w in own), default=floor)
        return bool(sims[v, others].max() >= near - margin)

    pairs = [(a, b) for a in range(len(spans)) for b in range(len(spans)) if a != b]
    for done, (a, b) in enumerate(pairs, start=1):
        nodes_a = np.flatnonzero(memory == a)
        nodes_b = np.flatnonzero(memory == b)
        for into in (True, False):
            # Once per span: an edge a failed try adds (the free direction) leaves from or
            # leads into a keyframe outside it, so it links nothing more, and a join ends it.
            linked = linked_nodes(G, nodes_a, descendants=into)
            for v in (nodes_b if into else nodes_b[::-1]).tolist():
                if v not in linked and alike(v, nodes_a) and join(v, nodes_a, into):
                    break
        if progress is not None:
            progress(done, len(pairs))
    return {"pairs_registered": registered,
            "edges_added": G.number_of_edges() - edges_before, "edges_rejected": rejected,
            "checks_registered": pose.calls - calls_before - registered,
            "unreached_before": unreached_before,
            "unreached_after": _unreached_count(G, spans)}


def linked_nodes(G: nx.DiGraph, nodes: Sequence[int] | np.ndarray,
                 descendants: bool) -> set[int]:
    """The nodes that a path from ``nodes`` reaches (``descendants``), or that reach them."""
    step = nx.descendants if descendants else nx.ancestors
    linked: set[int] = set()
    for n in nodes:
        if int(n) not in linked:
            linked |= step(G, int(n)) | {int(n)}
    return linked


def _unreached_count(G: nx.DiGraph, spans: Sequence[Mapping[str, int]]) -> int:
    return sum(m["count"] for m in map_shape(G, spans)["unreached_keyframes"])


def neighbours_agree(u: int, v: int, relative_pose_fn: Callable[[int, int], Any],
                     memory: np.ndarray, agreement: int = JOIN_AGREEMENT,
                     tol_m: float = JOIN_AGREE_M,
                     tol_deg: float = JOIN_AGREE_DEG) -> bool:
    """Whether edge ``u -> v`` between two memories agrees with its neighbours. For ``u'``
    the next or previous keyframe of u's memory and ``v'`` of v's (``memory[n]``: node n's
    memory), the registration ``u' -> v'`` should match the one composed through the edge,
    ``T_v'_v T_v_u T_u_u'``, within ``tol_m`` and ``tol_deg``; at least ``agreement`` of the
    (up to four) pairs must. A look-alike (a hall's two ends) registers ``u -> v`` with a
    pose that its neighbours' own registrations, made from views that differ more,
    contradict by the metres between the two places."""
    n = len(memory)
    agreed = 0
    candidates = [(u + a, v + b) for a, b in ((1, 1), (-1, -1), (1, -1), (-1, 1))
                  if 0 <= u + a < n and 0 <= v + b < n
                  and memory[u + a] == memory[u] and memory[v + b] == memory[v]]
    for tried, (u2, v2) in enumerate(candidates):
        if agreed + len(candidates) - tried < agreement:
            break  # the pairs left cannot make up the agreement
        chain = [relative_pose_fn(u2, u), relative_pose_fn(u, v), relative_pose_fn(v, v2)]
        if not all(p is not None and p.ok for p in chain):
            continue
        measured = relative_pose_fn(u2, v2)
        if measured is None or not measured.ok:
            continue
        T = np.eye(4)
        for p in chain:  # T_v'_u' = T_v'_v T_v_u T_u_u'
            T = homogeneous(p.R, p.t) @ T
        turn = rotation_angle_deg(measured.R.T @ T[:3, :3])
        agreed += bool(np.linalg.norm(measured.t - T[:3, 3]) <= tol_m and turn <= tol_deg)
        if agreed >= agreement:
            return True
    return False
