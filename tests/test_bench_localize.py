"""`topnav bench localize` on a tiny map: the JSON it prints and its ranges."""

from __future__ import annotations

import json

import pytest

from topnav.bench.localize import main
from topnav.perception.cpu import ISA_FLAGS


def test_tiny_run_prints_the_acceptance_json(capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["--keyframes", "12", "--queries", "2", "--k", "4", "--sweep", "2",
            "--backend", "sift", "--scene", "room", "--json"]
    assert main(argv) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"keyframes", "default", "paper", "backend", "queries"} <= set(out)
    assert (out["keyframes"], out["queries"], out["backend"]) == (12, 2, "sift")
    assert out["default"]["k"] == 4 and out["default"]["registrations"] == 4
    assert out["paper"]["registrations"] == 12
    assert [s["k"] for s in out["sweep"]] == [2]
    for mode in (out["default"], out["paper"], *out["sweep"]):
        assert isinstance(mode["ms_median"], float) and mode["ms_median"] > 0
        for rate in ("correct_rate", "within_0_5m_rate", "none_rate"):
            assert 0.0 <= mode[rate] <= 1.0
    assert out["paper"]["correct_rate"] == 1.0  # the paper mode is the reference
    # Every bench names the machine it ran on.
    assert out["machine"]["cores"] >= 1 and out["machine"]["cpu"]
    assert set(out["machine"]["isa"]) <= set(ISA_FLAGS)


def test_map_is_every_frame_over_the_passes_then_duplicates() -> None:
    from topnav.bench.localize import map_frames
    from topnav.sim import drive_route, make_env

    env = make_env("room", seed=0)
    try:
        frames, index = map_frames(env, 500)
        first = drive_route(env, next(iter(env.routes.values())))
    finally:
        env.close()
    # The passes together hold every frame of every drive once (room: 94), in pass order.
    assert len(frames) == 94
    assert index == [i % 94 for i in range(500)]
    assert [f.pose.tolist() for f in frames[:3]] == [s.obs.pose.tolist() for s in first[0:9:3]]
