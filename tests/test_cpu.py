"""The CPU as the benchmarks and the backend choice read it (topnav.perception.cpu)."""

from __future__ import annotations

from pathlib import Path

from topnav.perception.cpu import machine

AMX = """processor\t: 0
vendor_id\t: GenuineIntel
model name\t: Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz
flags\t\t: fpu sse avx avx2 fma avx512f avx512_vnni avx512_bf16 amx_bf16 amx_tile amx_int8
"""
EPYC = """processor\t: 0
model name\t: AMD EPYC
flags\t\t: fpu sse avx avx2 fma sha_ni vaes
"""


def test_isa_and_model_from_cpuinfo(tmp_path: Path) -> None:
    (tmp_path / "amx").write_text(AMX)
    (tmp_path / "epyc").write_text(EPYC)
    amx, epyc = machine(tmp_path / "amx"), machine(tmp_path / "epyc")
    assert amx["cpu"].startswith("Intel(R) Xeon(R) Platinum 8481C")
    assert amx["isa"] == ["avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16", "amx_tile",
                          "amx_bf16", "amx_int8"]
    assert (epyc["cpu"], epyc["isa"]) == ("AMD EPYC", ["avx2", "fma"])
    assert amx["cores"] >= 1


def test_no_cpuinfo_is_no_isa_not_an_error(tmp_path: Path) -> None:
    m = machine(tmp_path / "missing")
    assert m["isa"] == [] and m["cores"] >= 1 and isinstance(m["cpu"], str)
