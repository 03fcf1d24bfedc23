"""Topological map generation (paper section 4.2, Algorithm A3) and its storage.

Nodes are keyframes (ids 0..N-1, in the order of ``embeddings``); a directed edge ``i -> j``
means "from keyframe i the robot can drive to keyframe j". For every ordered pair ``i != j``:

1. visual criterion (4.2.1): cosine similarity ``s_ij > eps_visual``; only pairs passing it are
   registered (the expensive step);
2. ``relative_pose_fn(i, j)`` returns the pose of keyframe ``j`` seen from keyframe ``i``: the
   registration with keyframe i as the *observed* frame and keyframe j as the *keyframe*, i.e.
   ``T_j_i`` in the ``T_key_obs`` convention of topnav.perception.geometry. Its ``ahead`` is how
   far j lies in front of i and ``lateral`` the rest of the offset. With ``symmetric=True``
   each unordered pair is registered once and ``T_i_j`` is the inverse of ``T_j_i`` (half the
   registrations; A3 literally registers both orders);
3. geometric criteria (4.2.2): the registration is ok, ``ahead > eps_z`` (backward constraint)
   and ``lateral / ahead < eps_lateral`` (lateral constraint).

Beyond the paper, a pair that passes the visual criterion and registers ok with keyframe j
within one step (``D_STEP_M``) of keyframe i, not behind it and turned at least
``NEAR_MIN_TURN_DEG`` gets a ``kind: "near"`` edge (:func:`unicycle_move`): the backward
constraint rejects it, yet the unicycle reaches j by turning in place (and at most one
step). Without it, two routes that cross at an angle share no edge where they cross: each
one's keyframes there stand beside the other's, never ahead.

Edges carry ``kind`` and ``similarity``; A3's (``kind: "visual"``) and the near ones also
``ahead``, ``lateral``, ``yaw`` (rad) and ``rmse``. Beyond the paper, :func:`add_teach_edges`
joins each traversal's consecutive keyframes (``kind: "teach"``): the teacher drove from one
to the next, which proves the unicycle can, even where A3's test cannot see it (a keyframe
taken while turning in place lies 0 m ahead, below ``eps_z``; one a single 0.25 m step on is
also below it), so that a map always holds every taught route.

A :class:`TopologicalMap` is the graph plus its keyframes (a :class:`VisualMemory` whose
keyframe i is node i: colour, depth, embeddings, cached features, ground-truth poses where
the sim knows them), so a map directory is self-contained: the keyframe files of a visual
memory (``memory.npz`` + ``memory.json``, so a map also loads as one long memory) and
``graph.json`` (thresholds, provenance, nodes with their metadata, edges with their
attributes). ``graph.json`` records the keyframes' ``save_id``, so a torn or mismatched pair
is an error on load. Every file is written atomically; nothing is pickled.
"""

from __future__ import annotations

import json
import math
import shutil
import uuid
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

from topnav.files import PathLike, atomic_write_bytes
from topnav.mapping.closures import closed_edges
from topnav.mapping.memory import MemoryFileError, VisualMemory
from topnav.mapping.views import Views
from topnav.params import (
    D_STEP_M,
    EPS_LATERAL,
    EPS_VISUAL,
    EPS_Z_M,
    NEAR_MIN_TURN_DEG,
)

MAP_FORMAT = "topnav.topomap.v2"
GRAPH_FILE = "graph.json"
VIEWS_PREFIX = "views-"  # the learned views' folder: views-<id>, named by graph.json
THRESHOLDS = ("eps_visual", "eps_z", "eps_lateral")
EDGE_KEYS: tuple[str, ...] = ("similarity", "ahead", "lateral", "yaw", "rmse")
EDGE_KINDS = ("visual", "near", "teach")
REGISTERED_KINDS = ("visual", "near")  # edges that carry their registration (EDGE_KEYS)


class MapFileError(ValueError):
    """A topological map directory that is missing, malformed or inconsistent; names the file."""


def similarity_matrix(embeddings: np.ndarray) -> np.ndarray:
    """Cosine similarity of every pair of rows (N, N) (paper eq. 2)."""
    e = np.asarray(embeddings, dtype=np.float64)
    if e.ndim != 2 or e.shape[0] < 1 or e.shape[1] < 1:
        raise ValueError(f"embeddings must have shape (N, D), got {e.shape}")
    if not np.all(np.isfinite(e)):
        raise ValueError("embeddings contain NaN or infinite values")
    norms = np.linalg.norm(e, axis=1)
    if np.any(norms == 0):
        raise ValueError(f"embedding rows {np.flatnonzero(norms == 0).tolist()} are all zero")
    u = e / norms[:, None]
    return np.clip(u @ u.T, -1.0, 1.0)


def unicycle_move(ahead: float, lateral: float, yaw: float, eps_z: float = EPS_Z_M,
                  eps_lateral: float = EPS_LATERAL, reach_m: float = D_STEP_M,
                  min_turn_rad: float = math.radians(NEAR_MIN_TURN_DEG)) -> str | None:
    """How the robot gets from keyframe i to keyframe j lying ``ahead`` m in front of it,
    ``lateral`` m beside and turned ``yaw`` rad: ``"visual"`` by driving on (A3's geometric
    criteria, 4.2.2: ``ahead > eps_z``, ``lateral / ahead < eps_lateral``), ``"near"`` by
    turning in place (within ``reach_m``, not behind, turned at least ``min_turn_rad``;
    beyond the paper), else None."""
    if ahead > eps_z and lateral / ahead < eps_lateral:
        return "visual"
    if ahead >= 0.0 and math.hypot(ahead, lateral) <= reach_m and abs(yaw) >= min_turn_rad:
        return "near"
    return None


def edge_kind(pose: Any, similarity: float, eps_visual: float = EPS_VISUAL,
              eps_z: float = EPS_Z_M, eps_lateral: float = EPS_LATERAL) -> str | None:
    """The edge one ordered pair gets, if any: the visual criterion (A3 line 8), the
    registration ok, then :func:`unicycle_move` on the registered pose (lines 13, 14)."""
    if not similarity > eps_visual or pose is None or not pose.ok:
        return None
    return unicycle_move(float(pose.ahead), float(pose.lateral), float(pose.yaw), eps_z,
                         eps_lateral)


def build_topological_map(
    embeddings: np.ndarray,
    relative_pose_fn: Callable[[int, int], Any],
    eps_visual: float = EPS_VISUAL,
    eps_z: float = EPS_Z_M,
    eps_lateral: float = EPS_LATERAL,
    progress: Callable[[int, int], None] | None = None,
    nodes: Sequence[Mapping[str, Any]] | None = None,
    symmetric: bool = False,
    joined: Collection[tuple[int, int]] = (),
) -> nx.DiGraph:
    """Algorithm A3: a DiGraph over the keyframes (see the module text for the criteria).

    ``nodes`` (optional) gives each keyframe's JSON-able metadata (memory name, index in its
    memory, ground-truth pose...). ``progress(done, total)`` is called after each registration;
    ``total`` is the number of registrations: the pairs passing the visual criterion (the
    unordered ones with ``symmetric``), less ``joined``: pairs that a teach edge joins anyway
    (:func:`teach_pairs`, joined by :func:`add_teach_edges`), registered in neither
    direction. With dense keyframes they are most of the pairs that pass (castle, eps_select
    0.93: about 60%), and a map's edges are unweighted, so registering them adds nothing.
    """
    sims = similarity_matrix(embeddings)
    n = sims.shape[0]
    if nodes is not None and len(nodes) != n:
        raise ValueError(f"nodes has {len(nodes)} entries for {n} embeddings")
    G = nx.DiGraph(eps_visual=float(eps_visual), eps_z=float(eps_z),
                   eps_lateral=float(eps_lateral))
    for i in range(n):
        G.add_node(i, **(dict(nodes[i]) if nodes is not None else {}))
    passing = sims > eps_visual
    np.fill_diagonal(passing, False)
    wanted = passing.copy()
    for u, v in joined:
        wanted[u, v] = wanted[v, u] = False
    pairs = ordered_pairs(wanted, symmetric)
    registered_ok = register_pairs(G, pairs, sims, relative_pose_fn, eps_visual, eps_z,
                                   eps_lateral, symmetric, progress)
    G.graph["pairs_visual"] = int(passing.sum())
    G.graph["pairs_registered"] = len(pairs)
    G.graph["pairs_registered_ok"] = registered_ok
    G.graph["near_min_turn_deg"] = NEAR_MIN_TURN_DEG
    return G


def ordered_pairs(wanted: np.ndarray, symmetric: bool) -> list[tuple[int, int]]:
    """The pairs to register: every ordered one, or each unordered one once (``symmetric``:
    the cosine matrix is symmetric, and so is one registration with its inverse)."""
    mask = np.triu(wanted) if symmetric else wanted
    return [(int(i), int(j)) for i, j in zip(*np.nonzero(mask), strict=True)]


def register_pairs(G: nx.DiGraph, pairs: Sequence[tuple[int, int]], sims: np.ndarray,
                   relative_pose_fn: Callable[[int, int], Any], eps_visual: float,
                   eps_z: float = EPS_Z_M, eps_lateral: float = EPS_LATERAL,
                   symmetric: bool = False,
                   progress: Callable[[int, int], None] | None = None) -> int:
    """Register ``pairs`` and add A3's edge (:func:`edge_kind`) where one passes; returns how
    many ordered registrations were ok (both orders of a symmetric pair count)."""
    registered_ok = 0

    def consider(i: int, j: int, pose: Any) -> None:
        kind = edge_kind(pose, sims[i, j], eps_visual, eps_z, eps_lateral)
        if kind is not None:
            add_registered_edge(G, i, j, kind, float(sims[i, j]), pose)

    for done, (i, j) in enumerate(pairs, start=1):
        pose = relative_pose_fn(i, j)
        ok = pose is not None and pose.ok
        registered_ok += bool(ok) * (2 if symmetric else 1)
        consider(i, j, pose)
        if symmetric:
            consider(j, i, pose.inverse() if ok else pose)
        if progress is not None:
            progress(done, len(pairs))
    return registered_ok


def add_registered_edge(G: nx.DiGraph, i: int, j: int, kind: str, similarity: float,
                        pose: Any) -> None:
    """The edge ``i -> j`` of ``kind`` with its registration's attributes (EDGE_KEYS)."""
    G.add_edge(i, j, kind=kind, similarity=similarity, ahead=float(pose.ahead),
               lateral=float(pose.lateral), yaw=float(pose.yaw), rmse=float(pose.rmse))


def teach_pairs(spans: Sequence[Mapping[str, int]]) -> list[tuple[int, int]]:
    """The consecutive keyframes ``(u, u + 1)`` of each traversal (``first_node..last_node``)."""
    return [(u, u + 1) for span in spans
            for u in range(int(span["first_node"]), int(span["last_node"]))]


def add_teach_edges(G: nx.DiGraph, spans: Sequence[Mapping[str, int]],
                    embeddings: np.ndarray) -> int:
    """Join consecutive keyframes of each traversal where A3 did not already; returns how
    many edges were added."""
    sims = similarity_matrix(embeddings)
    added = 0
    for u, v in teach_pairs(spans):
        if not G.has_edge(u, v):
            G.add_edge(u, v, kind="teach", similarity=float(sims[u, v]))
            added += 1
    return added


def map_shape(G: nx.DiGraph, spans: Sequence[Mapping[str, int]]) -> dict[str, Any]:
    """How a map hangs together: its strongly connected components (largest first; a
    one-way route is a chain of single nodes), its weakly connected ones (the pieces), the
    edges from each memory to each other one, how many of the other's keyframes each memory
    reaches (memories can be joined while a route's first keyframes are reached from its own
    route only), per memory the keyframes no other memory reaches (``unreached_keyframes``,
    as spans of node ids) and the nodes that edges from other memories enter
    (``entered_at``), and which ordered pairs of memories have no path from the first to the
    second (``joined``: none). ``spans`` are the memories' ``first_node`` .. ``last_node``."""
    memory = {n: m for m, s in enumerate(spans)
              for n in range(int(s["first_node"]), int(s["last_node"]) + 1)}
    sizes = sorted((len(c) for c in nx.strongly_connected_components(G)), reverse=True)
    between: dict[tuple[int, int], int] = {}
    for u, v in G.edges:
        a, b = memory.get(u), memory.get(v)
        if a is not None and b is not None and a != b:
            between[a, b] = between.get((a, b), 0) + 1
    reached: dict[tuple[int, int], int] = {}
    from_others: set[int] = set()  # keyframes some other memory's keyframes lead to
    for a, s in enumerate(spans):
        seen: set[int] = set()
        for n in range(int(s["first_node"]), int(s["last_node"]) + 1):
            if n not in seen:
                seen |= nx.descendants(G, n) | {n}
        for n in seen:
            if n in memory and memory[n] != a:
                reached[a, memory[n]] = reached.get((a, memory[n]), 0) + 1
                from_others.add(n)
    sizes_of = [int(s["last_node"]) - int(s["first_node"]) + 1 for s in spans]
    pairs = [(a, b) for a in range(len(spans)) for b in range(len(spans)) if a != b]
    unreachable = [[a, b] for a, b in pairs if (a, b) not in reached]
    unreached, entered = [], []
    for b, s in enumerate(spans):
        nodes = range(int(s["first_node"]), int(s["last_node"]) + 1)
        alone = [n for n in nodes if n not in from_others]
        if alone and len(spans) > 1:
            unreached.append({"memory": b, "count": len(alone), "of": sizes_of[b],
                              "spans": node_spans(alone)})
        into = sorted({v for u, v in G.edges if memory.get(v) == b
                       and memory.get(u) is not None and memory[u] != b})
        if into:
            entered.append({"memory": b, "nodes": into})
    return {"components": len(sizes), "component_sizes": sizes[:10],
            "weak_components": nx.number_weakly_connected_components(G) if len(G) else 0,
            "edges_between_memories": [{"from": a, "to": b, "edges": n}
                                       for (a, b), n in sorted(between.items())],
            "keyframes_reached": [{"from": a, "to": b, "reached": reached[a, b],
                                   "of": sizes_of[b]} for a, b in pairs if (a, b) in reached],
            "unreached_keyframes": unreached, "entered_at": entered,
            "unreachable_memories": unreachable, "joined": not unreachable}


def node_spans(nodes: Sequence[int]) -> list[list[int]]:
    """Sorted node ids as runs of consecutive ids: [0, 1, 2, 5] -> [[0, 2], [5, 5]]."""
    out: list[list[int]] = []
    for n in sorted(nodes):
        if out and n == out[-1][1] + 1:
            out[-1][1] = n
        else:
            out.append([n, n])
    return out


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


@dataclass
class TopologicalMap:
    """A4/A5's map: the graph and its keyframes (``keyframes`` keyframe i is node i), and the
    views its runs learned of its places (topnav.mapping.views; None: none yet)."""

    graph: nx.DiGraph
    keyframes: VisualMemory
    learned: VisualMemory | None = None

    def __post_init__(self) -> None:
        ids = list(self.graph.nodes)
        if ids != list(range(len(self.keyframes))):
            raise ValueError(f"map nodes must be 0..{len(self.keyframes) - 1} in order, one per "
                             f"keyframe; got {len(ids)} nodes")
        if self.learned is not None:
            places = self.learned.meta.get("places")
            for key in ("places", "added", "last_matched", "T_place"):
                value = self.learned.meta.get(key)
                if not isinstance(value, list) or len(value) != len(self.learned):
                    raise ValueError(f"learned views: meta {key!r} must list one entry per "
                                     f"view ({len(self.learned)})")
            if not all(type(q) is int and 0 <= q < len(self.keyframes) for q in places):
                raise ValueError("learned views: places must be nodes "
                                 f"0..{len(self.keyframes) - 1}")

    @property
    def views(self) -> Views:
        """Every view of the places: the teach keyframes, then the learned views."""
        if self.learned is None:
            return Views.of_map(self.keyframes.embeddings)
        return Views.of_map(self.keyframes.embeddings, self.learned.meta["places"],
                            self.learned.embeddings)

    def __len__(self) -> int:
        return len(self.keyframes)

    @property
    def memories(self) -> list[dict[str, Any]]:
        """One entry per traversal: ``source``, ``first_node``, ``last_node``."""
        return list(self.graph.graph.get("memories", []))

    def summary(self) -> dict[str, Any]:
        """What `topnav map info` prints."""
        thresholds = {k: self.graph.graph[k] for k in THRESHOLDS if k in self.graph.graph}
        kinds = [d.get("kind") for _, _, d in self.graph.edges(data=True)]
        return {"nodes": self.graph.number_of_nodes(), "edges": self.graph.number_of_edges(),
                "edge_kinds": {k: kinds.count(k) for k in EDGE_KINDS},
                "memories": self.memories, "thresholds": thresholds,
                # how map build chose eps_visual from the memories (None: it was given)
                "eps_visual_choice": self.graph.graph.get("eps_visual_choice"),
                "backend": self.graph.graph.get("feature_backend"),
                "embedder": self.keyframes.meta.get("embedder"),
                "shape": map_shape(self.graph, self.memories),
                "views": self.views_summary()}

    def views_summary(self) -> dict[str, Any]:
        """The views of the places: how many in all and learned, per place (histogram of
        views per place), the runs learned from, the map's size on disk."""
        views = self.views
        per_place = np.bincount(views.place_of, minlength=len(self.keyframes))
        learned = 0 if self.learned is None else len(self.learned)
        return {"views": len(views), "learned": learned,
                "places_with_learned": int(np.sum(per_place > 1)),
                "views_per_place": {str(k): int(np.sum(per_place == k))
                                    for k in range(1, int(per_place.max()) + 1)},
                "runs_learned_from": int(self.graph.graph.get("learning", {}).get("runs", 0)),
                "closed_edges": closed_edges(self.graph),
                "bytes": int(sum(m.rgb.nbytes + m.depth.nbytes for m in
                                 (self.keyframes, self.learned) if m is not None))}

    def save(self, directory: PathLike, keyframes: bool = True) -> Path:
        """Write the keyframes (``keyframes=False``: keep those on disk, which must be this
        map's), the learned views into a folder of their own, then ``graph.json`` naming
        both saves; returns the directory. Until ``graph.json`` is replaced, the files it
        names stay as they were: a crash leaves the last saved map loadable."""
        directory = Path(directory)
        save_id = self.keyframes.save(directory) if keyframes else self.keyframes.save_id
        if save_id is None:
            raise ValueError("TopologicalMap.save(keyframes=False): the keyframes were never "
                             "saved")
        doc = {
            "format": MAP_FORMAT,
            "graph": dict(self.graph.graph),
            "keyframes": {"save_id": save_id, "count": len(self.keyframes)},
            "nodes": [{"id": i, **self.graph.nodes[i]} for i in self.graph.nodes],
            "edges": [{"from": u, "to": v, **d} for u, v, d in self.graph.edges(data=True)],
        }
        if self.learned is not None:
            folder = f"{VIEWS_PREFIX}{uuid.uuid4().hex[:12]}"
            views_id = self.learned.save(directory / folder)
            doc["views"] = {"folder": folder, "save_id": views_id, "count": len(self.learned)}
        text = json.dumps(doc, indent=1, default=_jsonable) + "\n"
        atomic_write_bytes(directory / GRAPH_FILE, text.encode("utf-8"))
        keep = doc.get("views", {}).get("folder")
        for old in directory.glob(f"{VIEWS_PREFIX}*"):
            if old.is_dir() and old.name != keep:
                shutil.rmtree(old, ignore_errors=True)
        return directory

    @classmethod
    def load(cls, directory: PathLike) -> TopologicalMap:
        """Read a map written by :meth:`save`, validating every file."""
        directory = Path(directory)
        gpath = directory / GRAPH_FILE
        try:
            doc = json.loads(gpath.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise MapFileError(f"{gpath}: topological map file not found") from None
        except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise MapFileError(f"{gpath}: not a JSON topological map ({exc})") from None
        if not isinstance(doc, dict) or doc.get("format") != MAP_FORMAT:
            got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
            raise MapFileError(f"{gpath}: format {got!r}, expected {MAP_FORMAT!r}")
        for key, kind in (("graph", dict), ("keyframes", dict), ("nodes", list),
                          ("edges", list)):
            if not isinstance(doc.get(key), kind):
                raise MapFileError(f"{gpath}: {key!r} must be a {kind.__name__}")
        try:
            keyframes = VisualMemory.load(directory)
        except MemoryFileError as exc:
            raise MapFileError(f"{directory}: map keyframes: {exc}") from None
        if keyframes.save_id != doc["keyframes"].get("save_id"):
            raise MapFileError(f"{gpath}: its keyframes come from another save (torn or "
                               "mismatched map)")
        n = len(doc["nodes"])
        if n != len(keyframes):
            raise MapFileError(f"{gpath}: {n} nodes for {len(keyframes)} keyframes")
        G = nx.DiGraph()
        G.graph.update(doc["graph"])
        for position, node in enumerate(doc["nodes"]):
            if not isinstance(node, dict) or type(node.get("id")) is not int or node[
                    "id"] != position:
                raise MapFileError(f"{gpath}: node {position} must be an object with id "
                                   f"{position}")
            G.add_node(position, **{k: v for k, v in node.items() if k != "id"})
        for number, edge in enumerate(doc["edges"]):
            if not isinstance(edge, dict):
                raise MapFileError(f"{gpath}: edge {number} is not an object")
            u, v = edge.get("from"), edge.get("to")
            if not (type(u) is int and type(v) is int and 0 <= u < n and 0 <= v < n
                    and u != v):
                raise MapFileError(f"{gpath}: edge {number} joins {u!r} -> {v!r}, expected two "
                                   f"different node ids in 0..{n - 1}")
            attrs = {k: val for k, val in edge.items() if k not in ("from", "to")}
            closure = attrs.get("closed")
            if closure is not None and not (
                    isinstance(closure, dict) and type(closure.get("runs")) is int
                    and closure["runs"] >= 1 and type(closure.get("last_run")) is int):
                raise MapFileError(f"{gpath}: edge {u} -> {v} closure {closure!r}, expected "
                                   "{runs: int >= 1, last_run: int}")
            if attrs.get("kind") not in EDGE_KINDS:
                raise MapFileError(f"{gpath}: edge {u} -> {v} kind {attrs.get('kind')!r}, "
                                   f"expected one of {EDGE_KINDS}")
            required = EDGE_KEYS if attrs["kind"] in REGISTERED_KINDS else EDGE_KEYS[:1]
            for key in required:
                val = attrs.get(key)
                if (isinstance(val, bool) or not isinstance(val, (int, float))
                        or not math.isfinite(val)):
                    raise MapFileError(f"{gpath}: edge {u} -> {v} attribute {key!r} is "
                                       f"{val!r}, expected a finite number")
            G.add_edge(u, v, **attrs)
        learned = None
        views = doc.get("views")
        if views is not None:
            if not isinstance(views, dict) or not str(views.get("folder", "")).startswith(
                    VIEWS_PREFIX):
                raise MapFileError(f"{gpath}: 'views' must name a {VIEWS_PREFIX}* folder")
            try:
                learned = VisualMemory.load(directory / views["folder"])
            except MemoryFileError as exc:
                raise MapFileError(f"{directory}: learned views: {exc}") from None
            if learned.save_id != views.get("save_id"):
                raise MapFileError(f"{gpath}: its learned views come from another save")
        try:
            return cls(G, keyframes, learned)
        except ValueError as exc:
            raise MapFileError(f"{gpath}: {exc}") from None


def merge_memories(memories: Sequence[VisualMemory], sources: Sequence[str],
                   backend: str | None = None) -> tuple[VisualMemory, list[dict[str, Any]]]:
    """All keyframes of ``memories`` as one memory, memory by memory in teach order.

    Returns it and one ``{"source", "first_node", "last_node"}`` per memory. ``backend``'s
    cached features are carried over where every memory has them. The memories must share
    intrinsics, image size and embedder: edges between them compare their keyframes.
    """
    if not memories or len(memories) != len(sources):
        raise ValueError(f"merge_memories: {len(memories)} memories for {len(sources)} sources")
    first = memories[0]
    for mem, src in zip(memories, sources, strict=True):
        if mem.rgb.shape[1:] != first.rgb.shape[1:] or not np.allclose(mem.K_cam, first.K_cam):
            raise ValueError(f"{src}: image size or intrinsics differ from {sources[0]}")
        if mem.meta.get("embedder") != first.meta.get("embedder"):
            raise ValueError(f"{src}: embedder {mem.meta.get('embedder')!r} differs from "
                             f"{first.meta.get('embedder')!r} of {sources[0]}")
    spans, start = [], 0
    for mem, src in zip(memories, sources, strict=True):
        spans.append({"source": str(src), "first_node": start, "last_node": start + len(mem) - 1})
        start += len(mem)
    gt = all(m.poses_gt is not None for m in memories)
    merged = VisualMemory(
        rgb=np.concatenate([m.rgb for m in memories]),
        depth=np.concatenate([m.depth for m in memories]),
        K_cam=first.K_cam,
        embeddings=np.concatenate([m.embeddings for m in memories]),
        frame_indices=np.concatenate([m.frame_indices for m in memories]),
        poses_gt=np.concatenate([m.poses_gt for m in memories]) if gt else None,
        meta={"embedder": first.meta.get("embedder"), "memories": spans,
              "eps_select": [m.meta.get("eps_select") for m in memories],
              "source_frames": sum(int(m.meta.get("source_frames", len(m))) for m in memories)})
    if backend is not None and all(backend in m.features for m in memories):
        merged.set_keyframe_features(
            backend, [f for m in memories for f in m.keyframe_features(backend)])
    return merged, spans


def load_keyframes(path: PathLike, route: bool = False) -> tuple[VisualMemory, nx.DiGraph | None]:
    """(keyframes, graph) of a map folder, or (memory, None) of a memory folder (or of a map
    folder served as a route: its keyframes files are a memory's)."""
    keyframes, graph, _ = load_served(path, route)
    return keyframes, graph


def load_served(path: PathLike, route: bool = False
                ) -> tuple[VisualMemory, nx.DiGraph | None, VisualMemory | None]:
    """:func:`load_keyframes` and the map's learned views (None: none, or not a map)."""
    if not route and (Path(path) / GRAPH_FILE).is_file():
        topo = TopologicalMap.load(path)
        return topo.keyframes, topo.graph, topo.learned
    return VisualMemory.load(path), None, None
