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
    from topnav.plots import plot_run
    from topnav.tasks import build_memory, repeat, teach

    flow = load_flow(args)
    backend = flow.operators["registration"].params.get("backend", "disk+lightglue")
    name = f"{args.env}-{args.route}"
    t0 = time.monotonic()
    say(f"[1/3] teach {name}: the scripted expert drives, the recorder records")
    taught = teach(flow, args.env, args.route, args.out / f"teach-{name}.mcap", seed=args.seed,
                   progress=say)
    say(f"      {taught}")
    say(f"[2/3] visual memory (A2, eps_select {args.eps_select})")
    memory = build_memory(Path(taught["recording"]), args.out / f"memory-{name}",
                          eps_select=args.eps_select, backends=(backend,), progress=say)
    say(f"      {memory}")
    say("[3/3] repeat: localize, follow the memory with the MLP navigator until finish")
    result = repeat(flow, args.env, Path(memory["memory"]), seed=args.seed,
                    recording=args.out / f"repeat-{name}.mcap", progress=say)
    png = args.out / f"repeat-{name}.png"
    plot_run(args.env, args.seed, memory["memory"], result.pop("trajectory"), png)
    summary = {"scene": args.env, "route": args.route, "teach": taught, "memory": memory,
               "repeat": {**result, "png": str(png)}, "wall_s": round(time.monotonic() - t0, 1)}
    print(json.dumps(summary, indent=2))
    return 0 if result["finished"] else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
