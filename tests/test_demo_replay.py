"""The demo's navigation run again (its teach runs and map are the demo fixture's,
conftest): replayed from its recording, and run live while its recording is played into the
same prefix and a second `topnav run` tries the endpoint."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import demo_copy, free_endpoint, project_flow

from topnav.scenarios import DEMO_TASK

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_the_demo_run_replayed_differs_nowhere_and_a_stricter_eps_nav_shows_where(
        demo) -> None:
    from topnav.replay import replay

    flow = project_flow({"zenoh.endpoint": free_endpoint()})
    recording = Path(demo["row"]["recording"])
    same = replay(flow, recording)
    assert same["differences"] == [], same["differences"][:5]
    assert same["replayed_decisions"] == same["recorded_decisions"] >= 20
    # Similarity to the active keyframe below eps_nav removes the edge: at 0.99 nearly every
    # frame is "too different", so the replayed planner leaves the recorded path early.
    changed = replay(flow, recording, overrides=["planner.eps_nav=0.99"])
    diffs = changed["differences"]
    assert diffs, "a stricter eps_nav changed no decision"
    assert all(d["replayed"] != d["recorded"] for d in diffs)
    assert diffs[0]["recorded"] is not None and diffs[0]["replayed"] is not None


def _planner_foreign(session, prefix: str) -> int:
    """Frames of another run the live planner has dropped so far."""
    for reply in session.get(f"{prefix}/stats/planner", timeout=5.0):
        if reply.ok is not None:
            return sum(s["foreign"] for s in json.loads(reply.ok.payload.to_bytes()).values())
    return -1


@pytest.mark.slow
def test_a_recording_played_into_a_live_run_and_a_second_run_change_nothing(
        demo, tmp_path: Path) -> None:
    # The demo task again, on a bus of its own, while (1) `topnav play` pushes the demo's own
    # recording into the live prefix (--into-live: the hardest case, every message another
    # run's) and (2) a second `topnav run` tries the same endpoint. Same outcome as alone.
    import threading

    from topnav.scenarios import run_task
    from topnav.transport.bus import open_session
    from topnav.transport.runtime import wait_alive

    endpoint = free_endpoint()
    flow = project_flow({"zenoh.endpoint": endpoint, "robot": "live-test",
                         "policy.model": str(ROOT / "models" / "navigator.npz")})
    demo_copy(demo, tmp_path)
    seen: dict = {}

    def interfere() -> None:
        session = open_session(connect=[endpoint])
        try:
            if wait_alive(session, flow.prefix, ["planner", "camera"], timeout=300.0):
                return
            play = subprocess.Popen(
                [sys.executable, "-m", "topnav", "play", demo["row"]["recording"],
                 "--endpoint", endpoint, "--prefix", flow.prefix, "--into-live", "--rate", "4",
                 "--max-loops", "3", "--wait", "0"],
                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
            seen["second"] = subprocess.run(
                [sys.executable, "-m", "topnav", "run", "dataflow.yaml", "--endpoint", endpoint],
                capture_output=True, text=True, timeout=60, cwd=ROOT)
            for _ in range(100):  # bounded: until the planner has dropped foreign frames
                seen["foreign"] = _planner_foreign(session, flow.prefix)
                if seen["foreign"] > 0:
                    break
                time.sleep(0.1)
            play.terminate()
            play.wait(timeout=30)
        finally:
            session.close()

    thread = threading.Thread(target=interfere)
    thread.start()
    row = run_task(flow, DEMO_TASK, tmp_path)
    thread.join(timeout=120)
    assert seen.get("foreign", 0) > 0, "the played frames never reached the live planner"
    second = seen["second"]
    assert second.returncode == 2 and len(second.stderr.strip().splitlines()) == 1
    assert "is in use" in second.stderr and "--endpoint" in second.stderr
    here = demo["row"]
    assert row["finished"], row["detail"]["reason"]
    for what in ("initial_node", "path_initial", "path_final", "removed_edges"):
        assert row["detail"][what] == here["detail"][what], what
    assert abs(row["goal_distance_m"] - here["goal_distance_m"]) < 0.05
