"""`topnav retrace`: label a retraced path for navigator training (paper 4.1.3).

The registration operator computes each step's inputs against the active
keyframe; a ground-truth expert labels the step, or with --teleop a human at
this terminal does (keys: w forward, a left, d right, u update = this keyframe
is reached, f finish; each frame prints where the active keyframe is). Writes
CSV columns x, y, z, q0, q1, q2, q3, rmse, action, memory_index.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from topnav.cli.common import (
    add_dataflow_args,
    add_progress_args,
    add_scene_args,
    fail,
    load_flow,
    parse_pose,
    progress_of,
    scene_of,
)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav retrace", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_scene_args(parser)
    parser.add_argument("--memory", type=Path, required=True)
    parser.add_argument("--start", type=parse_pose, default=None,
                        help="x,y,yaw (default: the first keyframe's pose)")
    parser.add_argument("--out", type=Path, required=True, help="CSV to write")
    parser.add_argument("--explore", type=float, default=0.0,
                        help="chance of executing a turn instead of the expert's label "
                             "(the label is still recorded); seeded by --explore-seed")
    parser.add_argument("--jitter", action="store_true",
                        help="start off the teaching's lattice: a random offset of up to "
                             "half a step along, 8 cm across and 5 deg (seeded by "
                             "--explore-seed)")
    parser.add_argument("--explore-seed", type=int, default=0,
                        help="seed of --explore and --jitter (--seed is the scene's)")
    parser.add_argument("--teleop", action="store_true",
                        help="a human labels each step at the keyboard (teleop operator)")
    add_dataflow_args(parser)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    from topnav.tasks import retrace

    try:
        scene = scene_of(args)
    except ValueError as exc:
        return fail("topnav retrace", str(exc))
    result = retrace(load_flow(args), scene, args.memory, args.out, seed=args.seed,
                     start=args.start, explore=args.explore, explore_seed=args.explore_seed,
                     jitter=args.jitter, teleop=args.teleop,
                     progress=progress_of(args))
    print(json.dumps(result))
    return 0 if result["finished"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
