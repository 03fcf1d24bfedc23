"""Bench results kept as files: one JSON file per run of ``topnav bench NAME --save``.

A result file holds the bench's ``--json`` report (``result``) with where it came from:
the bench, the exact command, the commit of the code that ran (and whether the work tree
had changes), when it ran (UTC), and the machine (``topnav.perception.cpu.machine``).
``topnav bench report`` renders ``docs/benchmarks.md`` from a folder of them.

A file whose ``source`` is ``transcribed`` holds figures measured by hand or by an earlier
version of a bench whose JSON was not kept; its ``note`` says what it is, and the report
prints that note beside its table.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import json
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

SCHEMA = "topnav.bench-result/1"
RESULTS_DIR = Path("benchmarks/results")
# Arguments that say where a run writes or how it shows progress, not what it measures:
# left out of a result file's name, so a re-run of the same measurement replaces its file.
UNNAMED_FLAGS = {"--json", "--quiet", "--resume", "--video"}
UNNAMED_OPTIONS = {"--out", "--save"}
REQUIRED = ("bench", "command", "date", "machine", "result")


class ResultError(ValueError):
    """A result file that cannot be read: names the file and what was expected."""


def code_version() -> dict[str, Any]:
    """The commit of topnav's source tree and whether it had uncommitted changes (None
    outside a git checkout)."""
    root = Path(__file__).resolve().parents[2]

    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", "-C", str(root), *args], capture_output=True,
                                  text=True, timeout=10, check=False)
        except (OSError, subprocess.SubprocessError):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    # The kept results are the benches' own output, not the code they measured.
    status = git("status", "--porcelain", "--untracked-files=no", "--", ".",
                 f":!{RESULTS_DIR.as_posix()}") if commit else None
    return {"commit": commit, "dirty": bool(status) if status is not None else None}


def isa_tag(machine: dict[str, Any]) -> str:
    """The widest vector ISA a machine report lists: ``amx``, ``avx512`` or ``avx2``
    (else ``cpu``): what sets the networks' speed apart between the CPUs seen here."""
    isa = " ".join(machine.get("isa") or [])
    for tag in ("amx", "avx512", "avx2"):
        if tag in isa:
            return tag
    return "gpu" if machine.get("gpu") else "cpu"


def measured_args(argv: list[str]) -> list[str]:
    """A bench's arguments less those that only place its output or show its progress."""
    kept, skip = [], False
    for arg in argv:
        if skip:
            skip = False
            continue
        name = arg.split("=", 1)[0]
        if name in UNNAMED_FLAGS:
            continue
        if name in UNNAMED_OPTIONS:
            skip = "=" not in arg
            continue
        kept.append(arg)
    return kept


def result_name(bench: str, argv: list[str], machine: dict[str, Any]) -> str:
    """``BENCH[-ARGS].ISA.json``: the bench, what it was asked to measure (its arguments,
    without those that only place its output; a path by its last name) and the machine's ISA."""
    words = [Path(arg).name if "/" in arg else arg.lstrip("-") for arg in measured_args(argv)]
    slug = re.sub(r"[^A-Za-z0-9.]+", "-", "-".join([bench, *words])).strip("-")[:80]
    return f"{slug}.{isa_tag(machine)}.json"


def make_result(bench: str, argv: list[str], report: dict[str, Any], started: str,
                finished: str, version: dict[str, Any] | None = None) -> dict[str, Any]:
    """A result record of a bench's report (which carries ``machine``); ``version``: the
    code's :func:`code_version` when the run started (None: now)."""
    result = {k: v for k, v in report.items() if k != "machine"}
    return {"schema": SCHEMA, "bench": bench,
            "command": " ".join(["topnav", "bench", bench, *argv]),
            **(version or code_version()),
            "started": started, "finished": finished, "date": finished[:10],
            "machine": report.get("machine") or {}, "source": "run", "result": result}


def save_result(record: dict[str, Any], argv: list[str], folder: Path = RESULTS_DIR) -> Path:
    """Write ``record`` into ``folder`` (temp file, then rename) and return its path."""
    from topnav.files import atomic_write_bytes

    folder.mkdir(parents=True, exist_ok=True)
    path = folder / result_name(record["bench"], argv, record["machine"])
    atomic_write_bytes(path, (json.dumps(record, indent=1) + "\n").encode())
    return path


def load_result(path: Path) -> dict[str, Any]:
    try:
        record = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ResultError(f"{path}: cannot read it ({exc})") from exc
    except ValueError as exc:
        raise ResultError(f"{path}: expected a JSON result file ({exc})") from exc
    if not isinstance(record, dict) or record.get("schema") != SCHEMA:
        raise ResultError(f"{path}: expected a result file of schema {SCHEMA!r}")
    missing = [k for k in REQUIRED if k not in record]
    if missing:
        raise ResultError(f"{path}: expected the fields {', '.join(missing)}")
    return record


def load_results(folder: Path) -> list[dict[str, Any]]:
    """Every result file of ``folder``, each with ``file`` (its name), in name order."""
    if not folder.is_dir():
        raise ResultError(f"{folder}: expected a folder of bench result files")
    return [{**load_result(p), "file": p.name} for p in sorted(folder.glob("*.json"))]


def utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def run_and_save(bench: str, argv: list[str], folder: Path = RESULTS_DIR) -> int:
    """Run ``topnav bench BENCH ARGV`` with ``--json``, pass its JSON through to stdout and
    keep it as a result file in ``folder``; the bench's exit status (1 when it printed no
    JSON report)."""
    if "--json" not in argv:
        argv = [*argv, "--json"]
    # The code that runs is the one at the start: a checkout during a long run changes
    # the tree, not the modules already loaded.
    started, version, out = utc_now(), code_version(), io.StringIO()
    with contextlib.redirect_stdout(out):
        code = int(importlib.import_module(f"topnav.bench.{bench}").main(argv) or 0)
    text = out.getvalue()
    sys.stdout.write(text)
    sys.stdout.flush()
    if code != 0:
        print(f"topnav bench {bench}: exited {code}; no result saved", file=sys.stderr)
        return code
    lines = [line for line in text.splitlines() if line.strip()]
    try:
        report = json.loads(lines[-1]) if lines else None
    except ValueError:
        report = None
    if not isinstance(report, dict):
        print(f"topnav bench {bench}: printed no JSON report; no result saved", file=sys.stderr)
        return 1
    path = save_result(make_result(bench, argv, report, started, utc_now(), version), argv,
                       folder)
    print(f"topnav bench {bench}: result saved to {path}", file=sys.stderr)
    return 0
