"""`topnav video`: a recorded run as an MP4 (and a small GIF), one frame per step.

Each frame: the camera view beside the active keyframe with the inlier matches (recomputed
with the run's registration backend), a top-down panel (floor plan, map, path, robot) and a
caption (step, action, similarity, events). The recording's dataflow metadata names the
scene and the map; what is missing is left out and listed on stderr.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from topnav.cli.common import add_progress_args, progress_of, warn_left_out


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav video", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("file", type=Path, help="an MCAP recording")
    parser.add_argument("--out", type=Path, default=None,
                        help="MP4 to write (default: the recording's name, .mp4)")
    parser.add_argument("--fps", type=float, default=10.0, help="frames per second (10)")
    parser.add_argument("--gif", action="store_true",
                        help="also write a small GIF beside the MP4")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    add_progress_args(parser)
    args = parser.parse_args(argv)
    from topnav.viewers.video import write_video

    progress = progress_of(args)
    result = write_video(args.file, args.out or args.file.with_suffix(".mp4"), fps=args.fps,
                         gif=args.gif, progress=progress)
    warn_left_out(result)
    print(json.dumps(result) if args.json else
          f"{result['video']}: {result['frames']} frames at {result['fps']:g} fps"
          + (f"; {result['gif']}" if "gif" in result else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
