"""`topnav bench maps`: `map build` per scene, with the keyframe joins and without them.

For each scene's routes (``SCENE_MAPS``, seed ``--seed``; taught once into ``--out`` and
reused), builds the map with `map build`'s defaults twice in one run, once without the
keyframe joins (:func:`topnav.mapping.joins.join_keyframes`) and once with them, and
reports per build the wall time, the registrations, the keyframes no other memory reaches,
the (memory, keyframe) links the ground truth has and the map lacks, and the look-alike
edges; per scene the ratio of the two wall times.

    topnav bench maps --json [--scenes castle,room] [--seed S] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

from topnav.bench import with_machine
from topnav.bench.nav import parse_scenes
from topnav.cli.common import (
    OneLineArgumentParser,
    add_dataflow_args,
    add_progress_args,
    load_flow,
    progress_of,
)
from topnav.mapping.joins import linked_nodes


def missing_links(G: nx.DiGraph, truth: nx.DiGraph, memory: np.ndarray) -> int:
    """How many (memory a, keyframe of memory b) links ``truth`` (the ground truth's joins)
    has and ``G`` lacks: b's keyframes that a path from a reaches, and those from which one
    reaches a (``memory[n]``: node n's memory)."""

    def links(graph: nx.DiGraph, a: int) -> tuple[set[int], set[int]]:
        nodes = np.flatnonzero(memory == a)
        reached, reaching = (linked_nodes(graph, nodes, descendants=way) for way in (True, False))
        return ({n for n in reached if memory[n] != a}, {n for n in reaching if memory[n] != a})

    missing = 0
    for a in range(int(memory.max()) + 1):
        mine, true = links(G, a), links(truth, a)
        missing += len(true[0] - mine[0]) + len(true[1] - mine[1])
    return missing


def build(recordings: list[Path], out: Path, joins: bool, progress: Any) -> dict[str, Any]:
    from topnav.bench.nav import ground_truth_joins, look_alike_edges, memory_of_nodes
    from topnav.mapping.topomap import TopologicalMap
    from topnav.tasks import build_map

    t0 = time.monotonic()
    summary = build_map(recordings, out, eps_visual=None, progress=progress,
                        keyframe_joins=joins)
    wall = time.monotonic() - t0
    topo = TopologicalMap.load(out)
    choice = topo.graph.graph["eps_visual_choice"]
    unreached = summary["shape"]["unreached_keyframes"]
    return {"wall_s": round(wall, 1), "nodes": summary["nodes"], "edges": summary["edges"],
            "memories": len(topo.memories), "eps_visual": summary["thresholds"]["eps_visual"],
            "unreached_keyframes": sum(m["count"] for m in unreached),
            "missing_links": missing_links(topo.graph, ground_truth_joins(topo),
                                           memory_of_nodes(topo)),
            "look_alikes": look_alike_edges(topo)["look_alikes"],
            "keyframe_joins": choice.get("keyframe_joins")}


def main(argv: list[str]) -> int:
    from topnav.scenarios import CHOSEN, SCENE_MAPS, scene_folder, teach_scene, with_thresholds

    parser = OneLineArgumentParser(prog="topnav bench maps", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenes", type=parse_scenes, default=tuple(SCENE_MAPS),
                        help=f"comma-separated scenes (default {','.join(SCENE_MAPS)})")
    parser.add_argument("--seed", type=int, default=0, help="scene variant seed (default 0)")
    parser.add_argument("--out", default="out/bench-maps",
                        help="where the teach recordings and maps go (default out/bench-maps)")
    parser.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    add_dataflow_args(parser, private=True)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    progress = progress_of(args)
    flow = load_flow(args, private=True)
    rows = []
    for scene in args.scenes:
        spec = with_thresholds(SCENE_MAPS[scene], CHOSEN)
        folder = scene_folder(Path(args.out), scene, args.seed)
        taught = teach_scene(flow, spec, folder, seed=args.seed, progress=progress)
        recordings = [Path(rec) for rec in taught["recordings"]]
        row: dict[str, Any] = {"scene": scene}
        for joins in (False, True):
            progress(f"bench maps: {scene}, map build {'with' if joins else 'without'} the "
                     "keyframe joins")
            row["with" if joins else "without"] = build(
                recordings, folder / f"bench-map-{'joins' if joins else 'none'}", joins,
                progress)
        row["time_ratio"] = round(row["with"]["wall_s"] / row["without"]["wall_s"], 3)
        rows.append(row)
    totals = {key: round(sum(r[key]["wall_s"] for r in rows), 1)
              for key in ("without", "with")}
    report = with_machine({"seed": args.seed, "scenes": rows, "wall_s": totals,
                           "time_ratio": round(totals["with"] / totals["without"], 3)})
    if args.json:
        print(json.dumps(report))
    else:
        for r in rows:
            a, b = r["without"], r["with"]
            print(f"{r['scene']:<10} {a['memories']} memories: {a['wall_s']} s -> {b['wall_s']} s "
                  f"({r['time_ratio']:g}x); unreached keyframes {a['unreached_keyframes']} -> "
                  f"{b['unreached_keyframes']}; links missing {a['missing_links']} -> "
                  f"{b['missing_links']}; look-alikes {a['look_alikes']} -> {b['look_alikes']}")
        print(f"all        {totals['without']} s -> {totals['with']} s "
              f"({report['time_ratio']:g}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
