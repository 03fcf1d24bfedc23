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
    scene_of,
)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav teach", description=__doc__)
    add_scene_args(parser, day=True)
    parser.add_argument("--route", help="route name (see `topnav sim list`); with --twist: "
                        "where the ros2-sim robot starts; a real robot (--robot ros2) needs "
                        "none")
    drive = parser.add_mutually_exclusive_group()
    drive.add_argument("--teleop", action="store_true", help="a human drives (keyboard)")
    drive.add_argument("--twist", action="store_true",
                       help="a person drives a ROS 2 base with a Twist teleop of their own "
                            "(on the bridge's cmd_vel_topic); a frame at each 0.25 m or 10 deg "
                            "of odometry; ends after --for seconds or on Ctrl-C")
    parser.add_argument("--for", dest="for_s", type=float, default=600.0, metavar="S",
                        help="with --twist: how long the drive is recorded (600 s)")
    parser.add_argument("--out", type=Path, required=True, help="MCAP file to write")
    add_robot_arg(parser)
    add_dataflow_args(parser)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    if args.robot == "ros2" and not (args.teleop or args.twist):
        return fail("topnav teach", "--robot ros2: the scripted expert steers by ground truth, "
                    "which a real robot has none of; expected --teleop, --twist, or --robot "
                    "ros2-sim")
    if args.twist and args.robot == "sim":
        return fail("topnav teach", "--twist: a Twist teleop drives a ROS 2 base; expected "
                    "--robot ros2 or ros2-sim")
    # A person driving a real base goes where they like: no route to follow.
    if args.route is None and not (args.robot == "ros2" and (args.twist or args.teleop)):
        return fail("topnav teach", "--route: expected a route name (see `topnav sim list`)")
    if not args.for_s > 0:
        return fail("topnav teach", f"--for {args.for_s:g}: expected seconds > 0")
    from topnav.sim import build_scene
    from topnav.tasks import teach

    try:
        scene = scene_of(args)
    except ValueError as exc:
        return fail("topnav teach", str(exc))
    if args.route and args.robot != "ros2":
        routes = build_scene(scene, args.seed).routes
        if args.route not in routes:
            return fail("topnav teach", f"--route {args.route!r}: expected one of "
                        f"{', '.join(routes)}")
    result = teach(load_flow(args), scene, args.route or "", args.out, seed=args.seed,
                   teleop=args.teleop, progress=progress_of(args), robot=args.robot,
                   twist=args.twist, day=args.day,
                   **({"timeout_s": args.for_s} if args.twist else {}))
    print(json.dumps(result))
    return 0 if result["blocked"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
