"""`topnav teach`: drive a route through the dataflow and record it to MCAP."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from topnav.cli.common import (
    add_dataflow_args,
    add_progress_args,
    add_robot_arg,
    add_scene_args,
    fail,
    load_flow,
    progress_of,
)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav teach", description=__doc__)
    add_scene_args(parser)
    parser.add_argument("--route", required=True, help="route name (see `topnav sim list`)")
    parser.add_argument("--teleop", action="store_true", help="a human drives (keyboard)")
    parser.add_argument("--out", type=Path, required=True, help="MCAP file to write")
    add_robot_arg(parser)
    add_dataflow_args(parser)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    if args.robot == "ros2" and not args.teleop:
        return fail("topnav teach", "--robot ros2: the scripted expert steers by ground truth, "
                    "which a real robot has none of; expected --teleop, or --robot ros2-sim")
    from topnav.tasks import teach

    result = teach(load_flow(args), args.env, args.route, args.out, seed=args.seed,
                   teleop=args.teleop, progress=progress_of(args), robot=args.robot)
    print(json.dumps(result))
    return 0 if result["blocked"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
