"""`topnav replay FILE.mcap`: run a recorded navigation again through today's operators and
list every frame whose decision differs from the recorded one (topnav/replay.py).

    topnav replay recordings/navigate-room.mcap                    # 0 differences
    topnav replay recordings/navigate-room.mcap --set planner.eps_nav=0.9
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from topnav.cli.common import (
    add_dataflow_args,
    add_progress_args,
    fail,
    load_flow,
    progress_of,
)


def describe(decision: dict[str, Any] | None) -> str:
    if decision is None:
        return "no decision"
    parts = [decision["action"]] if "action" in decision else []
    if "keyframe" in decision:
        parts.append(f"keyframe {decision['keyframe']}")
    if "localize" in decision:
        parts.append(f"localize over {len(decision['localize'])} keyframes")
    return ", ".join(parts)


def format_result(result: dict[str, Any], limit: int = 40) -> str:
    diffs = result["differences"]
    lines = [f"recording      {result['recording']} ({result['frames']} frames)",
             f"overrides      {' '.join(result['overrides']) or 'none'}",
             f"decisions      {result['recorded_decisions']} recorded, "
             f"{result['replayed_decisions']} replayed",
             f"replayed end   {result['replayed_end']}",
             f"differences    {len(diffs)}" + (f", the first at frame "
                                               f"{result['first_difference']}" if diffs else "")]
    lines += [f"  frame {d['seq']:>5}  recorded {describe(d['recorded'])}; replayed "
              f"{describe(d['replayed'])}" for d in diffs[:limit]]
    if len(diffs) > limit:
        lines.append(f"  ... {len(diffs) - limit} more (--json lists them all)")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav replay", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("file", type=Path, help="an MCAP recording of a navigation run")
    parser.add_argument("--timeout", type=float, default=3600.0, help="seconds (default 3600)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    add_dataflow_args(parser, private=True)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    from topnav.replay import replay

    if not args.file.is_file():
        return fail("topnav replay", f"{args.file}: no such recording")
    # A bus of its own (a live run on this host sees nothing); the recorded run's
    # parameters first, then the user's --set on top of them.
    sets, args.set = args.set, []
    flow = load_flow(args, private=True)
    result = replay(flow, args.file, overrides=sets, timeout_s=args.timeout,
                    progress=progress_of(args))
    print(json.dumps(result) if args.json else format_result(result))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
