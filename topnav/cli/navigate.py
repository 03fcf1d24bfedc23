"""`topnav navigate`: localize on a topological map and drive to a goal node (A4 + A5)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from topnav.cli.common import (
    add_camera_change_args,
    add_dataflow_args,
    add_progress_args,
    add_robot_arg,
    add_scene_args,
    add_scene_edit_args,
    add_video_args,
    fail,
    load_flow,
    parse_pose,
    progress_of,
    scene_of,
    with_camera_change,
    write_run_video,
)


def format_result(result: dict) -> str:
    state = "finished" if result["finished"] else f"stopped ({result['reason']})"
    dist = result["goal_distance_m"]
    lines = [f"outcome        {state}",
             f"goal           node {result['goal']}"
             + ("" if dist is None else f", {dist:.3f} m from its keyframe"),
             f"steps          {result['steps']}, {result['trajectory_m']:.2f} m driven",
             f"initial node   {result['initial_node']}",
             f"initial path   {len(result['path_initial'])} nodes",
             f"final path     {len(result['path_final'])} nodes",
             f"recoveries     {len(result['recoveries'])}"]
    lines += [f"  step {r['step']:>4}  {r['cause'].replace('_', ' ')}"
              + (f", edge {r['edge'][0]} -> {r['edge'][1]} removed" if r["edge"] else "")
              for r in result["recoveries"]]
    learned = result.get("learned")
    if learned is not None:
        lines.append("learned        " + (
            f"nothing: {learned['reason']}" if learned["run"] is None else
            f"run {learned['run']}: {learned['added']} views added, {learned['dropped']} "
            f"dropped, {learned['learned_views']} learned in all "
            f"({learned['candidates']} candidate frames); edges closed "
            f"{len(learned['closed'])}, reopened {len(learned['reopened'])}, expired "
            f"{len(learned['expired'])}"))
    lines += [f"recording      {result['recording']}", f"plot           {result['png']}"]
    if "video" in result:
        lines.append(f"video          {result['video']}")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav navigate", description=__doc__)
    add_scene_args(parser, day=True)
    parser.add_argument("--map", type=Path, required=True, help="topological map folder")
    parser.add_argument("--start", type=parse_pose, default=None,
                        help="x,y,yaw (m, rad) of a simulated robot (required but with "
                             "--robot ros2)")
    parser.add_argument("--goal", type=int, required=True, help="goal node id")
    parser.add_argument("--model", default=None, help="navigator model (default: dataflow's)")
    parser.add_argument("--max-steps", type=int, default=3000)
    parser.add_argument("--learn", action="store_true", help=(
        "after a run that finishes, keep the frames where a place was recognised only "
        "weakly as new views of it, and write the map (its graph.json last)"))
    parser.add_argument("--recording", type=Path, default=None,
                        help="MCAP file (default recordings/navigate-ENV-TIME.mcap)")
    parser.add_argument("--png", type=Path, default=None,
                        help="top-down plot (default: beside the recording)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    add_robot_arg(parser)
    add_scene_edit_args(parser)
    add_camera_change_args(parser)
    add_video_args(parser)
    add_dataflow_args(parser)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    from topnav.mapping.topomap import MapFileError, TopologicalMap
    from topnav.sim import scene_name
    from topnav.tasks import TaskError, navigate
    from topnav.viewers.plots import plot_navigation

    command = "topnav navigate"
    progress = progress_of(args)
    try:
        scene = scene_of(args)
    except ValueError as exc:
        return fail(command, str(exc))
    if args.start is None and args.robot != "ros2":
        return fail(command, f"--start: required with --robot {args.robot}")
    if args.robot == "ros2" and (args.obstacle or args.change):
        return fail(command, "--obstacle / --change: a real robot's world is its own; "
                             "expected them with --robot sim or ros2-sim only")
    try:
        topo = TopologicalMap.load(args.map)
        recording = args.recording or Path(
            f"recordings/navigate-{scene_name(scene)}-{time.strftime('%Y%m%d-%H%M%S')}.mcap")
        flow = with_camera_change(load_flow(args), args)
        result = navigate(flow, scene, args.map, args.goal, args.start, seed=args.seed,
                          recording=recording, model=args.model, max_steps=args.max_steps,
                          progress=progress,
                          edits={"obstacles": args.obstacle, "changes": args.change},
                          robot=args.robot, day=args.day, learn=args.learn)
    except (MapFileError, TaskError) as exc:
        return fail(command, str(exc))
    # The goal or the camera, not the run, is wrong (stopped before moving): nothing to plot.
    if result["unreachable"] or result["camera_change"]:
        del result["trajectory"]
        if args.json:
            print(json.dumps(result))
        return fail(command, result["reason"])
    png = args.png or recording.with_suffix(".png")
    plot_navigation(scene, args.seed, topo.graph, result, png, obstacles=args.obstacle,
                    changes=args.change, day=args.day)
    result["png"] = str(png)
    if args.video:
        result["video"] = write_run_video(recording, progress)
    del result["trajectory"]
    print(json.dumps(result) if args.json else format_result(result))
    return 0 if result["finished"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
