"""`topnav export FILE.mcap --foxglove OUT.mcap`: a recording for the Foxglove app.

OUT holds the Foxglove topics (camera images, depth, calibration, transforms, the map as a
3D scene, plots, the planner's log; topnav.viewers.foxglove_view) and every recorded channel copied
as it was, so nothing is lost. The map is the one the recorded run served (its dataflow
metadata), when that folder is here; ``--map`` names another. OUT is written to OUT.part and
renamed when complete.
"""

from __future__ import annotations

import argparse
import json

from topnav.cli.common import fail


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav export", description=__doc__)
    parser.add_argument("file", help="an MCAP recording")
    parser.add_argument("--foxglove", required=True, metavar="OUT.mcap",
                        help="the MCAP file to write for Foxglove")
    parser.add_argument("--map", default=None, metavar="DIR",
                        help="the map folder to draw (default: the recorded run's)")
    parser.add_argument("--jpeg", action="store_true",
                        help="the colour image as JPEG (CompressedImage) instead of raw")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    args = parser.parse_args(argv)
    if args.foxglove == args.file:
        return fail("topnav export", f"{args.foxglove}: the output would overwrite the input")

    from topnav.viewers.foxglove_view import export

    result = export(args.file, args.foxglove, map_dir=args.map, compressed=args.jpeg)
    if args.json:
        print(json.dumps(result))
    else:
        drawn = f"map {result['map']}" if result["map"] else "no map"
        print(f"topnav export: {result['out']}: {result['messages']} messages copied, "
              f"{result['converted']} converted ({result['undecodable']} undecodable), {drawn}")
    return 0
