"""map: serves one topological map (or one visual memory) to the graph over ``map/**``.

``path`` is a map folder (``topnav map build``) or a memory folder (``topnav memory
build``); with ``route`` a map folder's keyframes are served as one route in node order
(the paper's path retracing over a map of one traversal). Two queryables, under the map's
``name`` (default: the folder's name):

- ``map/<name>/graph``: ``topnav.MapGraph``, the nodes' embeddings and the directed edges
  (none for a memory, which is followed in order), a map's traversals (their first and
  last nodes) and the keyframes' camera (K, image size): what the planner decides on;
- ``map/<name>/keyframe/<id>``: ``topnav.KeyframeData``, one view's RGB-D image: what
  registration registers against (it fetches each once). Ids 0..N-1 are the N places' teach
  keyframes, those after them the views the map learned (topnav.mapping.views), whose
  places and embeddings the graph carries.

Ground truth (``poses_gt``) stays on disk: nothing that decides ever sees it.
"""

from __future__ import annotations

import logging
import sys
from typing import Any

import numpy as np

from topnav.mapping.closures import edge_costs
from topnav.mapping.topomap import load_served
from topnav.transport.bus import encode, map_graph_key, map_keyframe_key, map_name
from topnav.transport.runtime import SetupError, operator_context

log = logging.getLogger("topnav.map")

PARAMS = {"path": "", "name": "", "route": False}


def main(argv: list[str] | None = None) -> int:
    with operator_context("map", PARAMS, argv) as ctx:
        p = ctx.params
        if not p["path"]:
            raise SetupError("map: parameter 'path' (a map or memory folder) is not set")
        keyframes, graph, learned = load_served(p["path"], p["route"])
        extra = {} if learned is None else {
            "view_places": np.array(learned.meta["places"], np.int64),
            "view_embeddings": learned.embeddings}
        served_views = len(keyframes) + (0 if learned is None else len(learned))
        name = p["name"] or map_name(p["path"])
        edges = np.array(list(graph.edges) if graph is not None else [], np.int64).reshape(-1, 2)
        costs = edge_costs(graph) if graph is not None else []
        if any(c != 1.0 for c in costs):
            extra["edge_costs"] = np.array(costs, np.float64)
        spans = graph.graph.get("memories") if graph is not None else None
        memories = None if not spans else np.array(
            [[m["first_node"], m["last_node"]] for m in spans], np.int64)
        height, width = keyframes.rgb.shape[1:3]
        graph_payload = encode("topnav.MapGraph", seq=0, name=name,
                               layout="graph" if graph is not None else "route",
                               embeddings=keyframes.embeddings, edges=edges, memories=memories,
                               K=keyframes.K_cam, image_size=np.array([width, height], np.int64),
                               **extra)

        def on_graph(query: Any) -> None:
            query.reply(query.key_expr, graph_payload)

        def on_keyframe(query: Any) -> None:
            kid_text = str(query.key_expr).rsplit("/", 1)[-1]
            if not kid_text.isdigit() or int(kid_text) >= served_views:
                query.reply_err(f"no keyframe {kid_text!r} in map {name!r} "
                                f"(0..{served_views - 1})".encode())
                return
            kid = int(kid_text)
            store, k = ((keyframes, kid) if kid < len(keyframes)
                        else (learned, kid - len(keyframes)))
            extra_pose = {} if store is keyframes else {
                "T_place": np.asarray(learned.meta["T_place"][k], np.float64).reshape(4, 4)}
            query.reply(query.key_expr, encode(
                "topnav.KeyframeData", seq=kid, keyframe=kid, rgb=store.rgb[k],
                depth=store.depth[k], K=keyframes.K_cam, **extra_pose))

        served = [ctx.session.declare_queryable(ctx.key(map_graph_key(name)), on_graph),
                  ctx.session.declare_queryable(ctx.key(map_keyframe_key(name, "*")), on_keyframe)]
        log.info("serving %s %r: %d keyframes, %d edges, %d learned views",
                 "map" if graph is not None else "memory", name, len(keyframes), len(edges),
                 served_views - len(keyframes))
        ctx.ready()
        try:
            ctx.stop.wait()
        finally:
            for queryable in served:
                queryable.undeclare()
    return 0


if __name__ == "__main__":
    sys.exit(main())
