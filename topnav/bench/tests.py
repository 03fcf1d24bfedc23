"""`topnav bench tests`: the README's test command from a fresh clone, timed.

Clones this checkout's HEAD into a temporary folder (``shared/`` beside it linked to this
checkout's ``../shared`` when there is one, as the tests expect), runs ``bash scripts/test.sh``
there, so the set-up of both environments is part of the run, and reports the wall time and
each pytest suite's summary line (the base suite, then the ROS 2 suite). Exits 1 when the
tests fail. It takes as long as a fresh machine's first test run: about ten minutes on 2
cores.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from topnav.bench import with_machine
from topnav.bench.results import code_version
from topnav.cli.common import OneLineArgumentParser, add_progress_args, fail, progress_of

ROOT = Path(__file__).resolve().parents[2]
SUMMARY = re.compile(r"^=*\s*(?P<counts>(\d+ \w+(, )?)+) in (?P<seconds>[\d.]+)s")


def suite_summaries(output: str) -> list[dict[str, Any]]:
    """Each pytest summary line of ``output`` (``720 passed, 2 skipped in 358.12s``) as
    counts and seconds, in order."""
    out = []
    for line in output.splitlines():
        match = SUMMARY.match(line.strip().strip("="))
        if match:
            counts = {word: int(n) for n, word in
                      (part.split(" ", 1) for part in match["counts"].split(", "))}
            out.append({**counts, "seconds": float(match["seconds"])})
    return out


def main(argv: list[str]) -> int:
    parser = OneLineArgumentParser(prog="topnav bench tests", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    parser.add_argument("--timeout", type=float, default=3600, help="seconds (default 3600)")
    add_progress_args(parser)
    args = parser.parse_args(argv)
    progress = progress_of(args)
    commit = code_version()["commit"]
    if commit is None:
        return fail("topnav bench tests", f"{ROOT}: expected a git checkout of topnav")
    with tempfile.TemporaryDirectory(prefix="topnav-bench-tests-") as tmp:
        clone = Path(tmp) / "topnav"
        subprocess.run(["git", "clone", "-q", "--no-hardlinks", str(ROOT), str(clone)],
                       check=True)
        if (ROOT.parent / "shared").is_dir():
            os.symlink(ROOT.parent / "shared", Path(tmp) / "shared")
        progress(f"bench tests: bash scripts/test.sh in a fresh clone of {commit[:7]}")
        t0 = time.monotonic()
        env = {k: v for k, v in os.environ.items() if k not in ("VIRTUAL_ENV", "PYTHONPATH")}
        done = subprocess.run(["bash", "scripts/test.sh"], cwd=clone, text=True, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              timeout=args.timeout, check=False)
        wall = round(time.monotonic() - t0, 1)
    suites = suite_summaries(done.stdout)
    names = ["base", "ros2"][:len(suites)] + [f"suite {k}" for k in range(3, len(suites) + 1)]
    report = with_machine({"tested_commit": commit, "returncode": done.returncode,
                           "wall_s": wall, "suites": [{"suite": n, **s}
                                                      for n, s in zip(names, suites,
                                                                      strict=False)]})
    if done.returncode != 0:
        sys.stderr.write(done.stdout[-4000:])
    print(json.dumps(report) if args.json else
          f"{'passed' if done.returncode == 0 else 'FAILED'} in {wall} s: " + "; ".join(
              f"{s['suite']}: {s.get('passed', 0)} passed, {s.get('failed', 0)} failed, "
              f"{s.get('skipped', 0)} skipped in {s['seconds']} s" for s in report["suites"]))
    return 0 if done.returncode == 0 else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
