"""`topnav demo`: teach a route, build its visual memory, repeat it autonomously.

Every stage runs the operator graph over Zenoh on loopback and is recorded to
MCAP; the result, the recordings and a top-down plot of the run are printed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from topnav.cli.common import add_dataflow_args, add_scene_args, load_flow, say
from topnav.params import EPS_SELECT


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav demo", description=__doc__)
    add_scene_args(parser)
    parser.add_argument("--route", default="left", help="route to teach (default left)")
    parser.add_argument("--eps-select", type=float, default=EPS_SELECT)
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    add_dataflow_args(parser)
    args = parser.parse_args(argv)
    from topnav.tasks import teach_and_repeat

    t0 = time.monotonic()
    stages = teach_and_repeat(load_flow(args), args.env, args.route, args.out, seed=args.seed,
                              eps_select=args.eps_select, progress=say)
    result = stages["repeat"]
    summary = {"scene": args.env, "route": args.route, **stages,
               "wall_s": round(time.monotonic() - t0, 1)}
    print(json.dumps(summary, indent=2))
    return 0 if result["finished"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
