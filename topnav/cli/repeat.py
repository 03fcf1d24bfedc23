"""`topnav repeat`: follow a visual memory autonomously and score the run."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from topnav.cli.common import (
    add_dataflow_args,
    add_progress_args,
    add_scene_args,
    add_video_args,
    fail,
    load_flow,
    parse_pose,
    progress_of,
    scene_of,
    write_run_video,
)


def format_result(result: dict) -> str:
    state = ("finished" if result["finished"] else
             f"stopped ({result['detail'].get('reason', result['end'])})")
    lines = [f"outcome        {state}",
             f"goal           {result['goal_distance_m']:.3f} m from the last keyframe",
             f"steps          {result['steps']}, {result['trajectory_m']:.2f} m driven",
             f"recoveries     {result['recoveries']}",
             f"recording      {result['recording']}", f"plot           {result['png']}"]
    if "video" in result:
        lines.append(f"video          {result['video']}")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav repeat", description=__doc__)
    add_scene_args(parser, day=True)
    parser.add_argument("--memory", type=Path, required=True)
    parser.add_argument("--start", type=parse_pose, default=None,
                        help="x,y,yaw (default: the first keyframe's pose)")
    parser.add_argument("--model", default=None, help="navigator model (default: dataflow's)")
    parser.add_argument("--recording", type=Path, default=None,
                        help="MCAP file (default recordings/repeat-ENV-TIME.mcap)")
    parser.add_argument("--png", type=Path, default=None,
                        help="top-down trajectory plot (default: beside the recording)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    add_video_args(parser)
    add_dataflow_args(parser)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    from topnav.sim import scene_name
    from topnav.tasks import repeat
    from topnav.viewers.plots import plot_run

    try:
        scene = scene_of(args)
    except ValueError as exc:
        return fail("topnav repeat", str(exc))
    recording = args.recording or Path(
        f"recordings/repeat-{scene_name(scene)}-{time.strftime('%Y%m%d-%H%M%S')}.mcap")
    progress = progress_of(args)
    result = repeat(load_flow(args), scene, args.memory, seed=args.seed, day=args.day,
                    start=args.start,
                    recording=recording, model=args.model, progress=progress)
    png = args.png or recording.with_suffix(".png")
    plot_run(scene, args.seed, args.memory, result["trajectory"], png, day=args.day)
    result["png"] = str(png)
    if args.video:
        result["video"] = write_run_video(recording, progress)
    del result["trajectory"]
    print(json.dumps(result) if args.json else format_result(result))
    return 0 if result["finished"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
