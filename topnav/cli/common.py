"""Arguments and helpers shared by the task commands."""

from __future__ import annotations

import argparse
import sys
from typing import Any


def say(text: str) -> None:
    """Progress goes to stderr, results to stdout."""
    print(text, file=sys.stderr, flush=True)


def add_scene_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--env", default="apartment", help="scene name (default apartment)")
    parser.add_argument("--seed", type=int, default=0, help="scene variant seed (default 0)")


def add_dataflow_args(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--dataflow", default="dataflow.yaml", help="dataflow file")
    parser.add_argument("--set", action="append", default=[], metavar="OP.KEY=VALUE",
                        help="override an operator parameter (repeatable)")


def load_flow(args: argparse.Namespace) -> Any:
    from topnav.dataflow import load_dataflow

    flow = load_dataflow(args.dataflow)
    return flow.with_overrides(args.set) if args.set else flow


def parse_pose(text: str) -> tuple[float, float, float]:
    """``"x,y,yaw"`` (metres, radians) -> a tuple."""
    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"pose {text!r}: expected x,y,yaw") from None
    return x, y, yaw
