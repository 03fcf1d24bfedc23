"""Topological map generation (paper section 4.2, Algorithm A3), storage as JSON + npz.

Nodes are keyframes (ids 0..N-1, in the order of ``embeddings``); a directed edge ``i -> j``
means "from keyframe i the robot can drive to keyframe j". For every ordered pair ``i != j``:

1. visual criterion (4.2.1): cosine similarity ``s_ij > eps_visual``; only pairs passing it are
   registered (the expensive step);
2. ``relative_pose_fn(i, j)`` returns the pose of keyframe ``j`` seen from keyframe ``i``: the
   registration with keyframe i as the *observed* frame and keyframe j as the *keyframe*, i.e.
   ``T_j_i`` in the ``T_key_obs`` convention of topnav.geometry. Its ``ahead`` is how far j lies
   in front of i and ``lateral`` the rest of the offset;
3. geometric criteria (4.2.2): the registration is ok, ``ahead > eps_z`` (backward constraint)
   and ``lateral / ahead < eps_lateral`` (lateral constraint).

Edges carry ``similarity``, ``ahead``, ``lateral``, ``yaw`` (rad) and ``rmse``. The embeddings
are kept in ``G.graph["embeddings"]`` (N, D) float32 for the recovery's similarity checks.

On disk a map is a directory with ``graph.json`` (thresholds, nodes with their metadata, edges
with their attributes) and ``embeddings.npz``; both are written atomically (temp file +
``os.replace``, the npz first) and ``graph.json`` records the npz's SHA-256 so that a torn or
mismatched pair is an error on load. Nothing is pickled.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

from topnav.files import PathLike, atomic_write_bytes
from topnav.params import EPS_LATERAL, EPS_VISUAL, EPS_Z_M

MAP_FORMAT = "topnav.topomap.v1"
GRAPH_FILE = "graph.json"
EMBEDDINGS_FILE = "embeddings.npz"
EDGE_KEYS: tuple[str, ...] = ("similarity", "ahead", "lateral", "yaw", "rmse")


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


def edge_criteria(pose: Any, similarity: float, eps_visual: float = EPS_VISUAL,
                  eps_z: float = EPS_Z_M, eps_lateral: float = EPS_LATERAL) -> bool:
    """Visual + geometric criteria of one ordered pair (A3 lines 8, 13, 14)."""
    if not similarity > eps_visual or pose is None or not pose.ok:
        return False
    ahead = float(pose.ahead)
    return ahead > eps_z and float(pose.lateral) / ahead < eps_lateral


def build_topological_map(
    embeddings: np.ndarray,
    relative_pose_fn: Callable[[int, int], Any],
    eps_visual: float = EPS_VISUAL,
    eps_z: float = EPS_Z_M,
    eps_lateral: float = EPS_LATERAL,
    progress: Callable[[int, int], None] | None = None,
    nodes: Sequence[Mapping[str, Any]] | None = None,
) -> nx.DiGraph:
    """Algorithm A3: a DiGraph over the keyframes (see the module text for the criteria).

    ``nodes`` (optional) gives each keyframe's JSON-able metadata (memory name, index in its
    memory, ground-truth pose...). ``progress(done, total)`` is called after each registration;
    ``total`` is the number of pairs passing the visual criterion.
    """
    sims = similarity_matrix(embeddings)
    n = sims.shape[0]
    if nodes is not None and len(nodes) != n:
        raise ValueError(f"nodes has {len(nodes)} entries for {n} embeddings")
    G = nx.DiGraph(eps_visual=float(eps_visual), eps_z=float(eps_z),
                   eps_lateral=float(eps_lateral))
    for i in range(n):
        G.add_node(i, **(dict(nodes[i]) if nodes is not None else {}))
    pairs = [(i, j) for i in range(n) for j in range(n) if i != j and sims[i, j] > eps_visual]
    registered_ok = 0
    for done, (i, j) in enumerate(pairs, start=1):
        pose = relative_pose_fn(i, j)
        registered_ok += bool(pose is not None and pose.ok)
        if edge_criteria(pose, sims[i, j], eps_visual, eps_z, eps_lateral):
            G.add_edge(i, j, similarity=float(sims[i, j]), ahead=float(pose.ahead),
                       lateral=float(pose.lateral), yaw=float(pose.yaw), rmse=float(pose.rmse))
        if progress is not None:
            progress(done, len(pairs))
    G.graph["pairs_visual"] = len(pairs)
    G.graph["pairs_registered_ok"] = registered_ok
    G.graph["embeddings"] = np.asarray(embeddings, dtype=np.float32)
    return G


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def save_topological_map(G: nx.DiGraph, directory: PathLike) -> Path:
    """Write ``graph.json`` + ``embeddings.npz`` into ``directory`` (created); returns it."""
    directory = Path(directory)
    emb = G.graph.get("embeddings")
    if emb is None:
        raise ValueError("G.graph['embeddings'] is missing (build the map with "
                         "build_topological_map)")
    emb = np.asarray(emb, dtype=np.float32)
    ids = list(G.nodes)
    if ids != list(range(len(ids))) or emb.shape[0] != len(ids):
        raise ValueError(f"nodes must be 0..N-1 in order with one embedding each; got "
                         f"{len(ids)} nodes and embeddings {emb.shape}")
    buf = io.BytesIO()
    np.savez(buf, embeddings=emb)
    blob = buf.getvalue()
    doc = {
        "format": MAP_FORMAT,
        "graph": {k: v for k, v in G.graph.items() if k != "embeddings"},
        "embeddings": {"file": EMBEDDINGS_FILE, "shape": list(emb.shape),
                       "sha256": hashlib.sha256(blob).hexdigest()},
        "nodes": [{"id": i, **G.nodes[i]} for i in ids],
        "edges": [{"from": u, "to": v, **d} for u, v, d in G.edges(data=True)],
    }
    text = json.dumps(doc, indent=1, default=_jsonable) + "\n"
    atomic_write_bytes(directory / EMBEDDINGS_FILE, blob)
    atomic_write_bytes(directory / GRAPH_FILE, text.encode("utf-8"))
    return directory


def load_topological_map(directory: PathLike) -> nx.DiGraph:
    """Read a map written by :func:`save_topological_map`, validating both files."""
    directory = Path(directory)
    gpath, epath = directory / GRAPH_FILE, directory / EMBEDDINGS_FILE
    try:
        doc = json.loads(gpath.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise MapFileError(f"{gpath}: topological map file not found") from None
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MapFileError(f"{gpath}: not a JSON topological map ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != MAP_FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise MapFileError(f"{gpath}: format {got!r}, expected {MAP_FORMAT!r}")
    for key, kind in (("graph", dict), ("embeddings", dict), ("nodes", list), ("edges", list)):
        if not isinstance(doc.get(key), kind):
            raise MapFileError(f"{gpath}: {key!r} must be a {kind.__name__}")
    try:
        blob = epath.read_bytes()
    except OSError as exc:
        raise MapFileError(f"{epath}: cannot read embeddings ({exc})") from None
    if hashlib.sha256(blob).hexdigest() != doc["embeddings"].get("sha256"):
        raise MapFileError(f"{epath}: SHA-256 does not match {gpath} (torn or mismatched map)")
    try:
        with np.load(io.BytesIO(blob), allow_pickle=False) as npz:
            emb = npz["embeddings"]
    except (OSError, ValueError, KeyError) as exc:
        raise MapFileError(f"{epath}: no 'embeddings' array ({exc})") from None
    n = len(doc["nodes"])
    if emb.ndim != 2 or emb.shape[0] != n or list(emb.shape) != doc["embeddings"].get("shape"):
        raise MapFileError(f"{epath}: embeddings {emb.shape} do not fit {n} nodes")

    G = nx.DiGraph(**doc["graph"])
    for position, node in enumerate(doc["nodes"]):
        if not isinstance(node, dict) or node.get("id") != position:
            raise MapFileError(f"{gpath}: node {position} must be an object with id {position}")
        G.add_node(position, **{k: v for k, v in node.items() if k != "id"})
    for number, edge in enumerate(doc["edges"]):
        if not isinstance(edge, dict):
            raise MapFileError(f"{gpath}: edge {number} is not an object")
        u, v = edge.get("from"), edge.get("to")
        if not (isinstance(u, int) and isinstance(v, int) and 0 <= u < n and 0 <= v < n
                and u != v):
            raise MapFileError(f"{gpath}: edge {number} joins {u!r} -> {v!r}, expected two "
                               f"different node ids in 0..{n - 1}")
        attrs = {k: val for k, val in edge.items() if k not in ("from", "to")}
        for key in EDGE_KEYS:
            val = attrs.get(key)
            if not isinstance(val, (int, float)) or not math.isfinite(val):
                raise MapFileError(f"{gpath}: edge {u} -> {v} attribute {key!r} is {val!r}, "
                                   "expected a finite number")
        G.add_edge(u, v, **attrs)
    G.graph["embeddings"] = emb.astype(np.float32)
    return G
