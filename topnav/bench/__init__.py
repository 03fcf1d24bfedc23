"""The benchmarks, one module per ``topnav bench NAME``; each prints one JSON report that
names the machine it ran on."""

from __future__ import annotations

from typing import Any

from topnav.perception.cpu import machine


def with_machine(report: dict[str, Any]) -> dict[str, Any]:
    """``report`` with ``"machine"``: the CPU it ran on (``topnav.perception.cpu.machine``),
    so that a figure always says where it came from."""
    return {**report, "machine": machine()}
