"""`topnav sim list|show` and `topnav bench sim` (real scenes, the small room for renders)."""

from __future__ import annotations

import json
import subprocess
import sys

from topnav.cli import main as topnav
from topnav.sim import SCENES, build_scene


def test_sim_list_json(capsys) -> None:
    assert topnav(["sim", "list", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["scenes"]) == set(SCENES)
    for name in SCENES:
        spec = build_scene(name)
        routes = out["scenes"][name]["routes"]
        assert list(routes) == list(spec.routes)
        for rname, r in routes.items():
            assert r == spec.routes[rname].to_json()
            assert len(r["start"]) == 3 and all(len(w) == 2 for w in r["waypoints"])
            assert r["length_m"] > 0


def test_sim_show_writes_pictures(tmp_path) -> None:
    out = tmp_path / "show"
    assert topnav(["sim", "show", "--env", "room", "--seed", "0", "--out", str(out),
                   "--per-route", "2"]) == 0
    for name in ("topdown.png", "views.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_bench_sim_json_on_stdout() -> None:
    proc = subprocess.run([sys.executable, "-m", "topnav", "bench", "sim", "--json", "--env",
                           "room"], capture_output=True, text=True, timeout=300, check=True)
    result = json.loads(proc.stdout)
    room = result["scenes"]["room"]
    for key in ("frames", "render_ms_median", "sift_median", "sift_frac_ge_120"):
        assert key in room
    assert room["frames"] == sum(r["frames"] for r in room["routes"].values())
    assert room["sift_median"] >= 250 and room["sift_frac_ge_120"] >= 0.95
    assert "bench sim: room/" in proc.stderr
