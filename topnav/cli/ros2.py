"""`topnav ros2`: topnav on a ROS 2 robot (needs `bash scripts/setup-ros2.sh`).

  topnav ros2 sim --env room [--start x,y,yaw] [--odom-noise 0.01] [--obstacle X,Y]
      the pybullet world as a ROS 2 robot: camera topics, CameraInfo, odometry, cmd_vel
  topnav ros2 navigate --map maps/NAME [--recording REC.mcap]
      the navigation graph with the bridge in the camera's place, serving goals: each
      std_msgs/UInt32 on /topnav/goal navigates to that node; /topnav/cancel ends it
  topnav ros2 bridge [--dataflow FILE] [--set ros2_bridge.KEY=VALUE]
      the bridge operator alone, on the dataflow's hub

Both run in .venv-ros2 (re-executed there from the base environment) with Fast DDS kept
on this machine's loopback (topnav/ros2/fastdds_loopback.xml; ROS_DOMAIN_ID as set).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from topnav.cli.common import (
    add_dataflow_args,
    add_progress_args,
    add_scene_args,
    add_scene_edit_args,
    fail,
    load_flow,
    parse_pose,
    progress_of,
    scene_of,
)

USAGE = "usage: topnav ros2 {sim,navigate,bridge} [options]  (topnav ros2 sim --help)"


def _sim(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav ros2 sim", description=(
        "The pybullet world as a ROS 2 robot: publishes the camera topics, CameraInfo and "
        "odometry (with noise), takes Twist on cmd_vel; ground truth on its own topic."))
    add_scene_args(parser, default="room")
    parser.add_argument("--start", type=parse_pose, default=None,
                        help="x,y,yaw (m, rad; default the first route's start)")
    parser.add_argument("--odom-noise", type=float, default=0.01, metavar="F",
                        help="odometry scale error, a fraction of the distance (default 0.01)")
    parser.add_argument("--odom-turn-noise-deg", type=float, default=0.5, metavar="DEG",
                        help="odometry error per 10 deg turned (default 0.5)")
    parser.add_argument("--depth-encoding", default="32FC1", choices=("32FC1", "16UC1"))
    parser.add_argument("--stamped", action="store_true", help="take TwistStamped on cmd_vel")
    parser.add_argument("--camera-hz", type=float, default=10.0)
    add_scene_edit_args(parser)
    args = parser.parse_args(argv)
    command = "topnav ros2 sim"
    try:
        scene = scene_of(args)
    except ValueError as exc:
        return fail(command, str(exc))
    from topnav.ros2.environment import RosUnavailable, run_under_ros

    try:
        run_under_ros()
    except RosUnavailable as exc:
        return fail(command, str(exc))
    from topnav.ros2.sim_robot import SimRobotConfig, run

    try:
        cfg = SimRobotConfig(env=scene, seed=args.seed, start=args.start,
                             obstacles=[list(b) for b in args.obstacle],
                             changes=[list(b) for b in args.change],
                             odom_noise=args.odom_noise,
                             odom_turn_noise_deg=args.odom_turn_noise_deg,
                             depth_encoding=args.depth_encoding, stamped=args.stamped,
                             camera_hz=args.camera_hz)
    except ValueError as exc:
        return fail(command, str(exc))
    return run(cfg)


def _navigate(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav ros2 navigate", description=(
        "Serve goals on a map: the navigation operators with the ROS 2 bridge in the "
        "camera's place; each /topnav/goal (std_msgs/UInt32) navigates to that node, "
        "/topnav/cancel ends it. Runs until Ctrl-C."))
    parser.add_argument("--map", type=Path, required=True, help="topological map folder")
    parser.add_argument("--recording", type=Path, default=None,
                        help="MCAP file to record the bus to (default: none)")
    add_dataflow_args(parser)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    from topnav.mapping.topomap import MapFileError, TopologicalMap
    from topnav.tasks import serve_goals

    command = "topnav ros2 navigate"
    try:
        TopologicalMap.load(args.map)
    except MapFileError as exc:
        return fail(command, str(exc))
    progress = progress_of(args)
    try:
        serve_goals(load_flow(args), args.map, recording=args.recording, progress=progress)
    except KeyboardInterrupt:  # how a server is stopped: every operator is stopped first
        progress(f"{command}: stopped")
    return 0


def _bridge(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav ros2 bridge", description=(
        "The ros2_bridge operator of a dataflow, alone: a ROS 2 robot in the camera's place."))
    add_dataflow_args(parser)
    args = parser.parse_args(argv)
    flow = load_flow(args)
    if "ros2_bridge" not in flow.operators:
        return fail("topnav ros2 bridge", f"{args.dataflow}: no operator ros2_bridge")
    cmd = flow.command("ros2_bridge")
    os.execv(cmd[0], cmd)
    return 0  # not reached: execv replaces this process


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(f"{USAGE}\n\n{__doc__}")
        return 0
    sub = {"sim": _sim, "navigate": _navigate, "bridge": _bridge}.get(argv[0])
    if sub is None:
        print(f"topnav ros2: unknown command {argv[0]!r}; {USAGE}", file=sys.stderr)
        return 2
    return sub(argv[1:])
