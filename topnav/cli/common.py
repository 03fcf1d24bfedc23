"""Arguments and helpers shared by the task commands."""

from __future__ import annotations

import argparse
import math
import sys
import threading
import uuid
from typing import Any, NoReturn

from topnav.progress import Progress
from topnav.transport.dataflow import with_overrides, with_params


class OneLineArgumentParser(argparse.ArgumentParser):
    """An argument parser whose every mistake is one line naming the argument (no usage
    block), exit status 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: {message}\n")


def add_progress_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--quiet", action="store_true",
                        help="no progress on stderr (bars are drawn on a terminal only)")


def progress_of(args: argparse.Namespace) -> Progress:
    """The command's progress on stderr (results go to stdout); ``--quiet`` silences it."""
    return Progress(quiet=args.quiet)


def add_scene_args(parser: argparse.ArgumentParser, default: str | None = "apartment",
                   required: bool = False, day: bool = False) -> None:
    """``--env NAME`` or ``--scan DIR``, ``--seed``, and with ``day`` ``--day``; read them
    with :func:`scene_of`."""
    where = parser.add_mutually_exclusive_group(required=required)
    where.add_argument("--env", default=default, help="scene name" + (
        f" (default {default})" if default else ""))
    where.add_argument("--scan", metavar="DIR", default=None,
                       help="a scanned room as the scene: a folder with a textured OBJ and the "
                            "scanning camera's poses (docs/real-data.md); named after the folder")
    parser.add_argument("--seed", type=int, default=0, help="scene variant seed (default 0)")
    if day:
        parser.add_argument("--day", type=int, default=0, metavar="N", help=(
            "the world on day N: its light, camera, furniture and posters as they changed "
            "since the teach day, day 0 (default; docs/days.md)"))


def scene_of(args: argparse.Namespace) -> str | None:
    """The scene ``--env`` or ``--scan`` names: a built-in scene's name or a scan folder's
    absolute path (None where neither is given and there is no default). A bad one raises
    ValueError naming the argument and what was expected."""
    from topnav.sim import SCENES, ScanError, load_scan

    if getattr(args, "scan", None):
        try:
            return str(load_scan(args.scan).source)
        except ScanError as exc:
            raise ValueError(str(exc)) from None
    env = getattr(args, "env", None)
    if env is not None and env not in SCENES:
        raise ValueError(f"--env {env!r}: expected one of {', '.join(SCENES)} (or --scan "
                         "DIR for a scanned room)")
    if getattr(args, "seed", None) is not None and args.seed < 0:
        raise ValueError(f"--seed {args.seed}: expected a scene variant seed >= 0")
    if getattr(args, "day", 0) < 0:
        raise ValueError(f"--day {args.day}: expected a day >= 0 (0: the teach day)")
    return env


def add_dataflow_args(parser: argparse.ArgumentParser, private: bool = False) -> None:
    """``--dataflow``, ``--set``, ``--endpoint``; ``private``: see :func:`load_flow`."""
    parser.add_argument("--dataflow", default="dataflow.yaml", help="dataflow file")
    parser.add_argument("--set", action="append", default=[], metavar="OP.KEY=VALUE",
                        help="override an operator parameter (repeatable)")
    parser.add_argument("--endpoint", default=None, metavar="ENDPOINT", help=(
        "the hub's Zenoh endpoint (default: a free loopback port and a robot name of its "
        "own, so that a run beside it is not disturbed)" if private else
        "the hub's Zenoh endpoint (default: the dataflow file's, tcp/127.0.0.1:7447): a "
        "second run on this host needs its own"))


def load_flow(args: argparse.Namespace, private: bool = False) -> Any:
    """The dataflow file with ``--set`` and ``--endpoint`` applied. ``private`` (benches,
    replays): without ``--endpoint`` a free loopback port, and a robot name of its own, so
    that nothing is shared with a user's run on this host."""
    from topnav.transport.bus import free_loopback_endpoint
    from topnav.transport.dataflow import load_dataflow

    endpoint = args.endpoint or (free_loopback_endpoint() if private else None)
    robot = [f"robot=private-{uuid.uuid4().hex[:8]}"] if private and not any(
        s.startswith("robot=") for s in args.set) else []
    overrides = [*robot, *args.set, *([f"zenoh.endpoint={endpoint}"] if endpoint else [])]
    flow = load_dataflow(args.dataflow)
    return with_overrides(flow, overrides) if overrides else flow


def add_camera_change_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--allow-camera-change", action="store_true",
        help="go on when the camera is not the map's (another image size, or K off by more "
             "than 5%%; registration uses each side's own K); without it such a run stops at "
             "start")


def with_camera_change(flow: Any, args: argparse.Namespace) -> Any:
    """``flow`` with ``--allow-camera-change`` as the planner's ``allow_camera_change``."""
    if not args.allow_camera_change:
        return flow
    return with_params(flow, planner={"allow_camera_change": True})


def parse_pose(text: str) -> tuple[float, float, float]:
    """``"x,y,yaw"`` (metres, radians) -> a tuple."""
    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"pose {text!r}: expected x,y,yaw") from None
    return x, y, yaw


def add_video_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--video", action="store_true",
                        help="also write a video of each run beside its recording (.mp4)")


def write_run_video(recording: Any, progress: Progress) -> str:
    """``--video``: the MP4 of a recorded run, beside it; what it left out goes to stderr."""
    from topnav.viewers.video import write_video

    result = write_video(recording, recording.with_suffix(".mp4"), progress=progress)
    warn_left_out(result)
    return result["video"]


def warn_left_out(video: dict[str, Any]) -> None:
    """One stderr line per part of a video that :func:`topnav.viewers.video.write_video`
    left out."""
    for what in video["left_out"]:
        print(f"topnav video: left out {what}", file=sys.stderr)


def stop_on_signals() -> threading.Event:
    """An event that SIGINT and SIGTERM set: how a command that runs until stopped ends
    cleanly (its sessions closed, its files finished)."""
    from topnav.transport.runtime import set_on_signals

    return set_on_signals(threading.Event())


def fail(command: str, message: str) -> int:
    """A user's mistake: one line on stderr naming what is wrong; exit status 2."""
    print(f"{command}: {message}", file=sys.stderr)
    return 2


def parse_box(text: str) -> list[float]:
    """``"x,y"`` or ``"x,y,size"`` (metres) -> ``[x, y]`` / ``[x, y, size]`` for scene edits."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values) or (
            len(values) == 3 and values[2] <= 0):
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected x,y or x,y,size in metres (size > 0)")
    return values


def add_robot_arg(parser: argparse.ArgumentParser) -> None:
    """``--robot``: what a run drives (topnav.tasks.ROBOTS)."""
    parser.add_argument("--robot", default="sim", choices=("sim", "ros2", "ros2-sim"), help=(
        "sim: the pybullet camera (default); ros2: a ROS 2 robot already running, through "
        "the ros2_bridge operator (bash scripts/setup-ros2.sh first); ros2-sim: the ROS 2 "
        "sim robot (topnav ros2 sim), started for this run"))


def add_scene_edit_args(parser: argparse.ArgumentParser) -> None:
    """``--obstacle`` and ``--change`` (repeatable): scene edits for the navigation runs."""
    parser.add_argument(
        "--obstacle", action="append", default=[], type=parse_box, metavar="X,Y[,SIZE]",
        help="place a solid box (SIZE x SIZE x 0.8 m, default SIZE 0.4) for the navigation "
             "runs only; the mapping runs never see it (repeatable)")
    parser.add_argument(
        "--change", action="append", default=[], type=parse_box, metavar="X,Y[,SIZE]",
        help="place a scene change, a boldly textured solid panel SIZE m wide (default 1.0) "
             "beside the path, for the navigation runs only; the mapping runs never see it "
             "(repeatable)")
