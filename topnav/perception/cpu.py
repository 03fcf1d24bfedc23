"""This machine's CPU as the networks see it: its model, usable cores and the instruction
sets that decide how fast they run (AVX2 alone, AVX-512, native bf16 with AMX or
AVX512-BF16). Cheap to import: no torch."""

from __future__ import annotations

import os
import platform
from pathlib import Path
from typing import Any

ISA_FLAGS: tuple[str, ...] = ("avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16",
                              "amx_tile", "amx_bf16", "amx_int8")


def machine(cpuinfo: str | Path = "/proc/cpuinfo") -> dict[str, Any]:
    """``{"cpu": model name, "cores": usable cores, "isa": the ISA_FLAGS it has}``, read from
    ``cpuinfo`` (Linux); elsewhere the platform's processor name and no ISA list."""
    model, flags = platform.processor() or platform.machine(), set()
    try:
        for line in Path(cpuinfo).read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and value.strip():
                model = value.strip()
            elif key.strip() == "flags":
                flags = set(value.split())
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"cpu": model, "cores": cores, "isa": [f for f in ISA_FLAGS if f in flags]}

