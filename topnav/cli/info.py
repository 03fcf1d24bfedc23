"""`topnav info FILE.mcap [--json]`: what a recording holds.

A recording a restarted recorder continued has segments (``FILE.seg1.mcap``, ... before
``FILE.mcap``, topnav.transport.recording.segments): each is summarised, then the total; ``--json``
then prints ``{"segments": [...], "message_count": n}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from topnav.transport.recording import RecordingError, segments, summarize


def _utc(ns: int | None) -> str:
    if ns is None:
        return "-"
    return time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(ns / 1e9)) + f".{ns % 10**9:09d}"[:4]


def _size(n: int) -> str:
    for unit in ("B", "kB", "MB", "GB"):
        if n < 1000 or unit == "GB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n} B"


# What the recorder counted as not written, as its topnav.end metadata names it.
LOSSES = {"dropped": "every sample received was written",
          "missed": "the bus lost no sample on its way to the recorder"}


def _losses(info: dict[str, Any]) -> list[str]:
    """A line per loss the recorder counted (its queue full; samples that never arrived),
    when the file says."""
    end = info.get("metadata", {}).get("topnav.end", {})
    lines = []
    for name, none in LOSSES.items():
        if name not in end:
            continue
        try:
            counts = {str(k): int(n) for k, n in json.loads(end[name]).items()}
        except (ValueError, TypeError, AttributeError):
            lines.append(f"{name:<9} unknown (the file's count is unreadable)")
            continue
        total = sum(counts.values())
        detail = (" (" + ", ".join(f"{k}: {n}" for k, n in sorted(counts.items())) + ")"
                  if total else f" (none: {none})")
        lines.append(f"{name:<9} {total}{detail}")
    return lines


def format_table(info: dict[str, Any]) -> str:
    """The human-readable summary of :func:`topnav.transport.recording.summarize`'s result."""
    if info["finalized"]:
        status = "finalized"
    else:
        status = "NOT finalized (recorder stopped early): read up to its last complete chunk"
    lines = [
        f"file      {info['path']}",
        f"status    {status}",
        *([f"tail      {info['error']}"] if info["truncated"] else []),
        f"messages  {info['message_count']} on {info['channel_count']} channels",
        *_losses(info),
        f"duration  {info['duration_s']:.3f} s",
        f"first     {_utc(info['first_stamp_ns'])} UTC ({info['first_stamp_ns']} ns)",
        f"last      {_utc(info['last_stamp_ns'])} UTC ({info['last_stamp_ns']} ns)",
        "",
    ]
    rows = [("topic", "schema", "messages", "rate_hz", "size")]
    rows += [(c["topic"], c["schema"] or "-", str(c["message_count"]), f"{c['rate_hz']:.2f}",
              _size(c["bytes"])) for c in info["channels"]]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for row in rows:
        left = [f"{row[i]:<{widths[i]}}" for i in (0, 1)]
        right = [f"{row[i]:>{widths[i]}}" for i in (2, 3, 4)]
        lines.append("  ".join(left + right).rstrip())
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav info", description=__doc__)
    parser.add_argument("file", help="an MCAP recording")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    kept = [p for p in segments(args.file) if p not in (args.file, args.file + ".part")]
    try:
        infos = [summarize(path) for path in kept] + [summarize(args.file)]
    except RecordingError as exc:
        print(f"topnav info: {exc}", file=sys.stderr)
        return 2
    if len(infos) == 1:
        print(json.dumps(infos[0], indent=2) if args.json else format_table(infos[0]))
        return 0
    total = sum(info["message_count"] for info in infos)
    if args.json:
        print(json.dumps({"segments": infos, "message_count": total}, indent=2))
    else:
        print("\n\n".join(format_table(info) for info in infos))
        print(f"\n{len(infos)} segments, {total} messages in all")
    return 0
