"""`topnav bench NAME`: benchmarks that print JSON. Each lives in topnav/bench/NAME.py.

``--save`` (or ``--save=DIR``) keeps the run's JSON as a result file (``topnav.bench.results``,
default folder ``benchmarks/results/``); ``topnav bench report`` renders the benchmarks page
from those files.
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path
from typing import Any

BENCHES: dict[str, str] = {
    "demo": "the README's demo, timed: outcome, goal distance and wall time",
    "sim": "render time and SIFT texture richness per scene",
    "features": "the paper's Table 1 information-theoretic study",
    "registration": "relative-pose accuracy and speed per backend and mode",
    "embedding": "embedding speed and recall@1 per scene",
    "loop": "per-stage latency of the operator graph during a repeat task",
    "repeat": "teach-and-repeat goal distance over routes of every scene",
    "nav": "topological navigation: the paper's Table 2, kidnapped starts, unseen variants",
    "lifelong": "a map taught once over days of a changing place: static and learning maps",
    "maps": "map build per scene, with and without the keyframe joins: time, joins, look-alikes",
    "localize": "localization (A4) time and agreement, top-k candidates vs every keyframe",
    "faults": "a navigation task per fault (an operator killed, perception paused) mid-task",
    "transport": "one RGB-D frame on the wire per codec and link (loopback, veth, shaped)",
    "recorder": "whether the recorder keeps every sample of a 30 Hz camera (and across a kill)",
    "real": "registration, memory and localization on a real TUM RGB-D sequence vs ground truth",
    "relocalize": "a second pass localized against a memory of the first, vs ground truth",
    "tests": "the README's test command from a fresh clone, timed",
}
REPORT_HELP = "render docs/benchmarks.md from the kept results (benchmarks/results/)"


def bench_module(name: str) -> Any:
    # By name: the bench modules import topnav.cli.common, so a static import here would
    # make a cycle between the two packages.
    return importlib.import_module(f"topnav.bench.{name}")


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: topnav bench NAME [--json] [--save[=DIR]] [OPTIONS]\n"
              "       topnav bench report [--results DIR] [--out FILE] [--check]\n\n"
              "benchmarks:")
        for name, text in BENCHES.items():
            print(f"  {name:<13} {text}")
        print(f"  {'report':<13} {REPORT_HELP}")
        return 0
    name, rest = argv[0], argv[1:]
    if name == "report":
        return int(bench_module("report").main(rest))
    if name not in BENCHES:
        print(f"topnav bench: unknown benchmark {name!r}; one of {', '.join(BENCHES)}, report",
              file=sys.stderr)
        return 2
    saves = [a for a in rest if a == "--save" or a.startswith("--save=")]
    if not saves:
        return int(bench_module(name).main(rest) or 0)
    results = bench_module("results")
    folder = saves[-1].split("=", 1)[1] if "=" in saves[-1] else str(results.RESULTS_DIR)
    if not folder:
        print("topnav bench: --save=DIR: expected a folder name", file=sys.stderr)
        return 2
    return results.run_and_save(name, [a for a in rest if a not in saves], Path(folder))
