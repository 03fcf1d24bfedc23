"""`topnav import tum DIR --out REC.mcap` / `topnav import 7scenes DIR --out REC.mcap` /
`topnav import bag BAG --out REC.mcap`: real RGB-D data as a topnav recording.

tum: a TUM RGB-D folder. Colour and depth are paired by nearest timestamp within --max-dt; the
ground truth, when the folder has groundtruth.txt, is interpolated at each colour frame and
kept as the frame's ground-truth pose (for scoring and drawing only). The intrinsics are
--intrinsics, else --camera, else the benchmark camera the folder's name says
(freiburg1/2/3), else the ROS default; depth PNG units are 1/--depth-factor metres.

7scenes: a Microsoft 7-Scenes sequence folder (frame-NNNNNN.color.png or .color.jpg,
.depth.png in millimetres, .pose.txt camera-to-world). --frames keeps ranges of frame numbers,
--every every N-th of them. The intrinsics are --intrinsics, else the folder's
camera-intrinsics.txt, else 585,585,320,240. Depth is taken as registered to the colour camera
unless --depth-intrinsics gives the depth camera's, then it is mapped into the colour camera
(the two taken as sharing one pose: 7-Scenes gives no extrinsics). The pose files are kept as
each frame's ground truth.

bag: a ROS 2 bag (a folder, or one .mcap or .db3 file), read without ROS. Colour (--rgb:
Image rgb8/bgr8/mono8 or CompressedImage) and depth (--depth: Image 16UC1 millimetres or 32FC1
metres, registered to the colour camera) are paired by header stamp within --max-dt; K comes
from --camera-info, whose distortion is recorded, not undone. Depth of a camera of its own is
registered to the colour camera with --depth-camera-info (its K and size; the extrinsics from
the bag's /tf_static, else the identity, said in the summary). With --odom, a frame is kept
only once the robot moved --every-m metres or turned --every-deg degrees since the last kept
one; odometry is not ground truth and is not recorded as such.

The recording is written whole or not at all. `topnav memory build`, `map build`,
`export --foxglove`, `video` and `play` read it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from topnav.cli.common import add_progress_args, fail, progress_of
from topnav.datasets.tum import CAMERAS, DEPTH_FACTOR, MAX_DT_S
from topnav.params import D_STEP_M, THETA_STEP_DEG


def _add_output_args(parser: argparse.ArgumentParser, pairing: str | None) -> None:
    """``--out``, ``--robot``, ``--quiet``; and ``--max-dt`` for a format ``pairing`` images
    (None: one whose colour and depth come paired)."""
    parser.add_argument("--out", type=Path, required=True, help="the MCAP recording to write")
    if pairing is not None:
        parser.add_argument("--max-dt", type=float, default=MAX_DT_S, metavar="S",
                            help=f"most seconds between paired colour and depth {pairing} "
                                 f"(default {MAX_DT_S})")
    parser.add_argument("--robot", default="robot", help="the robot name of the recorded keys")
    add_progress_args(parser)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="topnav import", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="format", required=True)
    tum = sub.add_parser("tum", help="a folder in the TUM RGB-D format")
    tum.add_argument("folder", type=Path, help="the folder holding rgb.txt and depth.txt")
    camera = tum.add_mutually_exclusive_group()
    camera.add_argument("--intrinsics", metavar="FX,FY,CX,CY",
                        help="the colour camera's pinhole intrinsics in pixels")
    camera.add_argument("--camera", choices=list(CAMERAS),
                        help="a known camera's intrinsics (default: from the folder's name)")
    tum.add_argument("--depth-factor", type=float, default=DEPTH_FACTOR,
                     help=f"depth PNG units per metre (default {DEPTH_FACTOR:g})")
    tum.add_argument("--every", type=int, default=1, metavar="N",
                     help="keep every N-th associated frame (default 1)")
    _add_output_args(tum, "by timestamp")
    scenes = sub.add_parser("7scenes", help="a Microsoft 7-Scenes sequence folder")
    scenes.add_argument("folder", type=Path,
                        help="the folder holding frame-NNNNNN.color/.depth/.pose files")
    scenes.add_argument("--frames", metavar="A-B,C-D",
                        help="keep the frames numbered within these inclusive ranges "
                             "(default all)")
    scenes.add_argument("--every", type=int, default=1, metavar="N",
                        help="keep every N-th of the selected frames (default 1)")
    scenes.add_argument("--intrinsics", metavar="FX,FY,CX,CY",
                        help="the colour camera's pinhole intrinsics in pixels (default: the "
                             "folder's camera-intrinsics.txt, else 585,585,320,240)")
    scenes.add_argument("--depth-intrinsics", metavar="FX,FY,CX,CY",
                        help="the depth camera's: register depth to the colour camera "
                             "(default: depth taken as registered already)")
    _add_output_args(scenes, None)
    bag = sub.add_parser("bag", help="a ROS 2 bag (MCAP or sqlite3)")
    bag.add_argument("bag", type=Path,
                     help="the bag: its folder (metadata.yaml), or one .mcap or .db3 file")
    bag.add_argument("--rgb", required=True, metavar="TOPIC",
                     help="the colour topic: sensor_msgs/msg/Image or CompressedImage")
    bag.add_argument("--depth", required=True, metavar="TOPIC",
                     help="the depth topic (sensor_msgs/msg/Image, 16UC1 or 32FC1), registered "
                          "to the colour camera unless --depth-camera-info is given")
    bag.add_argument("--camera-info", required=True, metavar="TOPIC",
                     help="the colour camera's sensor_msgs/msg/CameraInfo topic")
    bag.add_argument("--depth-camera-info", metavar="TOPIC",
                     help="the depth camera's CameraInfo, when --depth is not registered to "
                          "the colour camera: depth is registered to it (extrinsics from "
                          "/tf_static)")
    bag.add_argument("--odom", metavar="TOPIC",
                     help="a nav_msgs/msg/Odometry topic: keep a frame per step of motion")
    bag.add_argument("--every-m", type=float, metavar="M",
                     help=f"with --odom: a frame once moved M metres (default {D_STEP_M})")
    bag.add_argument("--every-deg", type=float, metavar="D",
                     help=f"with --odom: a frame once turned D degrees (default "
                          f"{THETA_STEP_DEG:g})")
    _add_output_args(bag, "by header stamp")
    return parser


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    command = f"topnav import {args.format}"
    if hasattr(args, "max_dt") and not args.max_dt > 0:  # 7scenes pairs nothing by time
        return fail(command, f"--max-dt {args.max_dt}: expected seconds > 0")
    if args.out.suffix != ".mcap":
        return fail(command, f"--out {args.out}: expected an .mcap file name")
    importer = {"tum": _import_tum, "7scenes": _import_7scenes, "bag": _import_bag}
    result = importer[args.format](args)
    if isinstance(result, str):
        return fail(command, result)
    print(json.dumps(result))
    return 0


def _import_tum(args: argparse.Namespace) -> dict[str, Any] | str:
    """The import's summary, or what is wrong with the arguments."""
    if args.every < 1:
        return f"--every {args.every}: expected a frame count >= 1"
    if not args.depth_factor > 0:
        return f"--depth-factor {args.depth_factor}: expected units per metre > 0"
    from topnav.datasets.tum import import_tum, parse_intrinsics

    try:
        K = None if args.intrinsics is None else parse_intrinsics(args.intrinsics)
    except ValueError as exc:
        return str(exc)
    return import_tum(args.folder, args.out, K=K, camera=args.camera,
                      depth_factor=args.depth_factor, every=args.every, max_dt=args.max_dt,
                      robot=args.robot, progress=progress_of(args))


def _import_7scenes(args: argparse.Namespace) -> dict[str, Any] | str:
    """The import's summary, or what is wrong with the arguments."""
    if args.every < 1:
        return f"--every {args.every}: expected a frame count >= 1"
    from topnav.datasets.sevenscenes import (
        import_7scenes,
        parse_depth_intrinsics,
        parse_frames,
    )
    from topnav.datasets.tum import parse_intrinsics

    try:
        frames = None if args.frames is None else parse_frames(args.frames)
        K = None if args.intrinsics is None else parse_intrinsics(args.intrinsics)
        K_depth = (None if args.depth_intrinsics is None
                   else parse_depth_intrinsics(args.depth_intrinsics))
    except ValueError as exc:
        return str(exc)
    return import_7scenes(args.folder, args.out, K=K, K_depth=K_depth, frames=frames,
                          every=args.every, robot=args.robot, progress=progress_of(args))


def _import_bag(args: argparse.Namespace) -> dict[str, Any] | str:
    """The import's summary, or what is wrong with the arguments."""
    for option, value in (("--every-m", args.every_m), ("--every-deg", args.every_deg)):
        if value is not None and args.odom is None:
            return f"{option} {value}: steps are measured by odometry; give --odom TOPIC"
        if value is not None and not value > 0:
            return f"{option} {value}: expected a step > 0"
    from topnav.datasets.bag import import_bag

    return import_bag(args.bag, args.out, rgb=args.rgb, depth=args.depth,
                      camera_info=args.camera_info, odom=args.odom,
                      every_m=D_STEP_M if args.every_m is None else args.every_m,
                      every_deg=THETA_STEP_DEG if args.every_deg is None else args.every_deg,
                      max_dt=args.max_dt, robot=args.robot, progress=progress_of(args),
                      depth_camera_info=args.depth_camera_info)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
