"""Test-only operator for tests/test_dataflow.py: publishes ticks, can crash or ignore signals.

Every start, clean stop and crash is appended to ``marker`` as ``EVENT PID MONOTONIC``
(time.monotonic is one system-wide clock on Linux, so the test can compare times).
"""

from __future__ import annotations

import os
import signal
import sys
import time

from topnav.transport.runtime import operator_context

PARAMS = {
    "period_s": 0.05,
    "crash_after_s": -1.0,  # < 0: never crash
    "exit_code": 3,
    "marker": "",
    "key": "test/tick",
    "ignore_signals": False,  # to test the SIGTERM / SIGKILL escalation
    "label": "",
}
REQUIRED = ("label",)


def _note(path: str, event: str) -> None:
    if path:
        with open(path, "a") as out:
            out.write(f"{event} {os.getpid()} {time.monotonic():.6f}\n")


def main(argv: list[str] | None = None) -> int:
    with operator_context("ticker", PARAMS, argv) as ctx:
        p = ctx.params
        if p["ignore_signals"]:
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, signal.SIG_IGN)
        _note(p["marker"], "start")
        start, n = time.monotonic(), 0
        while not ctx.stop.wait(p["period_s"]):
            ctx.publish(p["key"], "topnav.Event", seq=n, event="started",
                        detail={"label": p["label"], "pid": os.getpid(), "n": n})
            n += 1
            if 0 <= p["crash_after_s"] <= time.monotonic() - start:
                _note(p["marker"], "crash")
                os._exit(p["exit_code"])
        _note(p["marker"], "stop")
    return 0


if __name__ == "__main__":
    sys.exit(main())
