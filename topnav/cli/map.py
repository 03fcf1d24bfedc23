"""`topnav map build|info|show`: the topological map (paper section 4.2, Algorithm A3)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from topnav.cli.common import add_progress_args, add_scene_args, fail, progress_of, scene_of
from topnav.params import (
    EPS_LATERAL,
    EPS_SELECT,
    EPS_VISUAL_RANGE,
    EPS_VISUAL_TARGET_PRECISION,
    EPS_Z_M,
)
from topnav.perception.backends import AUTO, BACKENDS, DEFAULT_BACKEND


def format_info(info: dict[str, Any]) -> str:
    kinds = ", ".join(f"{n} {k}" for k, n in info["edge_kinds"].items())
    lines = [f"nodes       {info['nodes']}", f"edges       {info['edges']} ({kinds})",
             f"backend     {info['backend']}", f"embedder    {info['embedder']}",
             "thresholds  " + ", ".join(f"{k} {v}" for k, v in info["thresholds"].items()),
             *choice_lines(info.get("eps_visual_choice")), "memories"]
    lines += [f"  nodes {m['first_node']:>4}-{m['last_node']:<4} {m['source']}"
              for m in info["memories"]]
    shape = info["shape"]
    largest = shape["component_sizes"][0] if shape["component_sizes"] else 0
    pieces = shape["weak_components"]
    lines.append(f"components  {shape['components']} strongly connected (largest {largest} "
                 f"node{'' if largest == 1 else 's'}); {pieces} piece"
                 f"{'' if pieces == 1 else 's'} in all")
    lines += memory_link_lines(shape)
    views = info.get("views")
    if views is not None:
        per_place = ", ".join(f"{n} with {k}" for k, n in views["views_per_place"].items() if n)
        lines.append(f"views       {views['views']} ({views['learned']} learned, from "
                     f"{views['runs_learned_from']} runs); places: {per_place}; "
                     f"{views['bytes'] / 2**20:.1f} MiB of images")
        closed = views.get("closed_edges") or []
        if closed:
            lines.append("closed      " + ", ".join(f"{u} -> {v} ({runs} run"
                                                  f"{'' if runs == 1 else 's'})"
                                                  for u, v, runs in closed))
    return "\n".join(lines)


def memory_link_lines(shape: dict[str, Any]) -> list[str]:
    """A line per ordered pair of memories that a path links: its edges, and how many of
    the second's keyframes the first reaches."""
    edges = {(e["from"], e["to"]): e["edges"] for e in shape["edges_between_memories"]}
    lines = []
    for r in shape["keyframes_reached"]:
        n = edges.get((r["from"], r["to"]), 0)
        lines.append(f"  memory {r['from']} -> memory {r['to']}: {n} edge{'' if n == 1 else 's'}"
                     f", reaching {r['reached']} of its {r['of']} keyframes")
    for u in shape.get("unreached_keyframes", []):
        spans = ", ".join(f"{a}-{b}" if a != b else f"{a}" for a, b in u["spans"])
        lines.append(f"  memory {u['memory']}: {u['count']} of its {u['of']} keyframes reached "
                     f"from no other memory (nodes {spans})")
    return lines


def choice_lines(choice: dict[str, Any] | None) -> list[str]:
    """How ``eps_visual`` was chosen from the memories, in two lines (none: it was given)."""
    if not choice:
        return []
    found = (f"precision {choice['precision']:g} (target {choice['target']:g})"
             if choice["precision"] is not None else f"target {choice['target']:g}")
    lines = [f"eps_visual  {choice['eps_visual']:g} chosen from the memories, {choice['how']}: "
             f"{found}; {choice['judged']} of {choice['candidates']} candidate pairs judged, "
             f"{choice['passed']} registered ok"]
    shown = [f"{c['threshold']:.2f} " + ("-" if c["precision"] is None
                                          else f"{c['precision']:.2f}")
             for c in choice["curve"][::2]]
    lines.append("precision   " + ", ".join(shown))
    between = choice.get("between_memories")
    if between and between["pairs_registered"]:
        lines.append(f"between     memories {'joined' if between['joined'] else 'not joined'} "
                     f"at eps_visual {between['eps_visual']:g} "
                     f"{join_counts(between, 'more pairs between memories')}")
    joins = choice.get("keyframe_joins")
    if joins and joins["pairs_registered"]:
        lines.append(f"keyframes   {joins['unreached_before']} keyframes reached from no other "
                     f"memory, {joins['unreached_after']} after joining them "
                     f"{join_counts(joins, 'pairs')}")
    return lines


def join_counts(step: dict[str, Any], pairs: str) -> str:
    """What one join step registered and added, in parentheses."""
    return (f"({step['pairs_registered']} {pairs} registered, {step['edges_added']} edges "
            f"added{rejected_text(step)})")


def rejected_text(between: dict[str, Any]) -> str:
    """The join's look-alikes (edges its neighbours contradicted), for its line; maps built
    before that check have none to tell."""
    if "edges_rejected" not in between:
        return ""
    return (f", {between['edges_rejected']} removed that their neighbours' "
            f"{between['checks_registered']} registrations contradicted")


def not_joined(info: dict[str, Any]) -> str | None:
    """Which memories of the map cannot reach which, in a few words; None when all can."""
    pairs = info["shape"]["unreachable_memories"]
    if not pairs:
        return None
    shown = ", ".join(f"from memory {a} to {b}" for a, b in pairs[:6])
    return (f"no path {shown}{', ...' if len(pairs) > 6 else ''} (teach a route that links "
            "them, or lower --eps-visual)")


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav map", description=__doc__)
    sub = parser.add_subparsers(dest="action", required=True)
    build = sub.add_parser("build", help="build a map from teach recordings or memories")
    build.add_argument("sources", type=Path, nargs="+",
                       help="teach recordings (.mcap) and/or visual memory folders")
    build.add_argument("--out", type=Path, required=True, help="map folder to write")
    build.add_argument("--eps-select", type=float, default=EPS_SELECT,
                       help=f"keyframe selection of recordings (A2; default {EPS_SELECT})")
    build.add_argument("--eps-visual", type=float, default=None, help=(
        "cosine similarity an edge needs (default: chosen from the memories, the lowest at "
        f"which {EPS_VISUAL_TARGET_PRECISION:g} of the sampled pairs above it register, within "
        f"{EPS_VISUAL_RANGE[0]:g}-{EPS_VISUAL_RANGE[1]:g}; map info says how)"))
    build.add_argument("--eps-z", type=float, default=EPS_Z_M,
                       help=f"how far ahead an edge's end must lie, m (default {EPS_Z_M})")
    build.add_argument("--eps-lateral", type=float, default=EPS_LATERAL,
                       help=f"largest lateral / ahead ratio (default {EPS_LATERAL})")
    build.add_argument("--backend", default=DEFAULT_BACKEND, choices=(AUTO, *BACKENDS))
    build.add_argument("--json", action="store_true")
    add_progress_args(build)
    info = sub.add_parser("info", help="what a map holds")
    info.add_argument("map", type=Path)
    info.add_argument("--json", action="store_true")
    show = sub.add_parser("show", help="draw a map over its scene's floor plan (PNG)")
    show.add_argument("map", type=Path)
    add_scene_args(show, default=None, required=True)
    show.add_argument("--out", type=Path, required=True, help="PNG file to write")
    args = parser.parse_args(argv)
    from topnav.mapping.memory import MemoryFileError
    from topnav.mapping.topomap import MapFileError, TopologicalMap
    from topnav.tasks import TaskError, build_map
    from topnav.transport.recording import RecordingError

    command = f"topnav map {args.action}"
    try:
        if args.action == "build":
            for src in args.sources:
                if not src.exists():
                    return fail(command, f"{src}: no such recording or memory folder")
            result = build_map(args.sources, args.out, eps_select=args.eps_select,
                               eps_visual=args.eps_visual, eps_z=args.eps_z,
                               eps_lateral=args.eps_lateral, backend=args.backend,
                               progress=progress_of(args))
            print(json.dumps(result) if args.json else
                  format_info(result) + f"\nwritten     {result['map']} in {result['wall_s']} s")
            warning = not_joined(result)
            if warning:
                print(f"{command}: the memories are not joined: {warning}", file=sys.stderr)
            return 0
        topo = TopologicalMap.load(args.map)
        if args.action == "info":
            summary = topo.summary()
            print(json.dumps(summary) if args.json else format_info(summary))
            warning = not_joined(summary)
            if warning and not args.json:
                print(f"joined      no: {warning}")
            elif not args.json:
                print("joined      yes: every memory reaches every other")
            return 0
        from topnav.viewers.plots import plot_topological_map

        try:
            scene = scene_of(args)
        except ValueError as exc:
            return fail(command, str(exc))
        plot_topological_map(scene, args.seed, topo.graph, args.out)
        print(f"wrote {args.out}", file=sys.stderr)
        return 0
    except (MapFileError, MemoryFileError, RecordingError, TaskError) as exc:
        return fail(command, str(exc))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
