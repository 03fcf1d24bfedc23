"""Teach -> memory -> retrace -> repeat through the real operator graph (processes, Zenoh,
MCAP), on the short `room` routes with SIFT so that it stays quick."""

from __future__ import annotations

import csv
import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import free_endpoint, project_flow

from topnav.bench.loop import stage_latencies
from topnav.mapping.memory import VisualMemory
from topnav.progress import Progress
from topnav.replay import recorded_decisions, replay
from topnav.tasks import (
    JITTER_ALONG_M,
    JITTER_LATERAL_M,
    JITTER_YAW_RAD,
    build_memory,
    jittered_start,
    repeat,
    retrace,
    teach,
)
from topnav.transport.dataflow import load_dataflow
from topnav.transport.recording import recorded_dataflow, summarize

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "navigator.npz"


def test_jittered_start_stays_within_its_bounds_in_the_pose_frame():
    pose = (1.0, 2.0, np.pi / 2)  # facing +y: "along" is +y, "lateral" is -x
    starts = [jittered_start(pose, np.random.default_rng(k)) for k in range(200)]
    assert starts[0] == jittered_start(pose, np.random.default_rng(0))  # seeded
    d = np.array(starts) - np.array(pose)
    assert np.abs(d[:, 1]).max() <= JITTER_ALONG_M + 1e-12
    assert np.abs(d[:, 0]).max() <= JITTER_LATERAL_M + 1e-12
    assert np.abs(d[:, 2]).max() <= JITTER_YAW_RAD + 1e-12
    assert np.abs(d[:, 1]).max() > JITTER_ALONG_M / 2  # it does move the start
    assert len({s[:2] for s in starts}) == len(starts)


@pytest.fixture(scope="module")
def flow():
    # A free hub port per run, SIFT registration (fast), the shipped navigator.
    return project_flow({
        "zenoh.endpoint": free_endpoint(), "registration.backend": "sift",
        "policy.model": str(MODEL),
    })


@pytest.fixture(scope="module")
def taught(flow, tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("teach")
    result = teach(flow, "room", "left", out / "room-left.mcap")
    memory = build_memory(Path(result["recording"]), out / "memory", eps_select=0.94,
                          backends=("sift",))
    return {"dir": out, "teach": result, "memory": memory}


def test_teach_records_every_frame_to_a_finalized_mcap(taught):
    result = taught["teach"]
    assert result["blocked"] == 0 and result["frames"] > 10
    info = summarize(result["recording"])
    assert info["finalized"]
    counts = {c["topic"].rsplit("/", 2)[-2] + "/" + c["topic"].rsplit("/", 1)[-1]:
              c["message_count"] for c in info["channels"]}
    # One frame per executed command, plus the start frame (heartbeats may repeat it).
    assert counts["camera/rgbd"] >= result["frames"]
    assert counts["cmd/action"] == result["frames"] - 1


def test_memory_follows_a2_and_caches_features(taught):
    mem = VisualMemory.load(taught["memory"]["memory"])
    frames = taught["memory"]["frames"]
    assert mem.frame_indices[0] == 0 and mem.frame_indices[-1] == frames - 1
    feats = mem.keyframe_features("sift")
    assert feats is not None and len(feats) == len(mem)


def test_retrace_writes_a_training_csv(flow, taught):
    out = taught["dir"] / "room-left.csv"
    result = retrace(flow, "room", Path(taught["memory"]["memory"]), out)
    assert result["finished"], result
    rows = list(csv.DictReader(out.open()))
    assert rows and set(rows[0]) == {"x", "y", "z", "q0", "q1", "q2", "q3", "rmse", "action",
                                     "memory_index"}
    assert {r["action"] for r in rows} <= {"forward", "left", "right", "update"}
    assert any(r["action"] == "update" for r in rows)


def test_retrace_by_a_human_at_the_teleop_keyboard(flow, taught, tmp_path):
    # The teleop operator itself is tested on a pty (test_teleop.py); here a scripted human
    # takes its place and its keys, so that retrace --teleop runs unattended.
    memory = Path(taught["memory"]["memory"])
    raw = json.loads(json.dumps(flow.raw))
    raw["operators"]["teleop"] = {
        "module": str(ROOT / "tests" / "fake_operators" / "scripted_human.py"),
        "autostart": False, "inputs": ["camera/rgbd", "planner/keyframe"],
        "outputs": ["cmd/action"], "params": {"memory": str(memory), "first": "left"}}
    path = tmp_path / "human.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    out = tmp_path / "human.csv"
    result = retrace(load_dataflow(path), "room", memory, out, teleop=True)
    assert result["finished"], result
    rows = list(csv.DictReader(out.open()))
    assert rows[0]["action"] == "left"  # the human's key, not what the expert would say
    assert {r["action"] for r in rows} <= {"forward", "left", "right", "update"}
    updates = [int(r["memory_index"]) for r in rows if r["action"] == "update"]
    assert updates == sorted(updates) and len(updates) >= len(VisualMemory.load(memory)) - 2
    with pytest.raises(ValueError, match="explore is the expert's"):
        retrace(flow, "room", memory, out, teleop=True, explore=0.3)


@pytest.fixture(scope="module")
def repeated(flow, taught) -> dict:
    recording = taught["dir"] / "repeat.mcap"
    stderr = io.StringIO()
    result = repeat(flow, "room", Path(taught["memory"]["memory"]), recording=recording,
                    progress=Progress(stream=stderr))
    return {"recording": recording, "result": result, "stderr": stderr.getvalue()}


def frame_count(video: Path) -> int:
    import cv2

    capture = cv2.VideoCapture(str(video))
    try:
        assert capture.isOpened(), video
        return int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        capture.release()


def test_a_run_video_has_one_frame_per_step(repeated, tmp_path):
    from topnav.viewers.video import write_video

    video = write_video(repeated["recording"], tmp_path / "run.mp4", gif=True)
    assert video["left_out"] == []
    assert frame_count(tmp_path / "run.mp4") == video["frames"] == repeated["result"]["steps"]
    assert Path(video["gif"]).read_bytes()[:6] == b"GIF89a"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.gif", "run.mp4"]  # no temp file


def test_a_video_whose_memory_moved_still_shows_every_step(repeated, taught, tmp_path):
    memory = Path(taught["memory"]["memory"])
    moved = memory.with_name("memory-moved")
    memory.rename(moved)
    try:
        out = subprocess.run([sys.executable, "-m", "topnav", "video",
                              str(repeated["recording"]), "--out", str(tmp_path / "v.mp4"),
                              "--json"], capture_output=True, text=True, timeout=300)
    finally:
        moved.rename(memory)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["frames"] == repeated["result"]["steps"]
    assert frame_count(tmp_path / "v.mp4") == repeated["result"]["steps"]
    assert "left out keyframe images" in out.stderr and str(memory) in out.stderr


def test_task_progress_and_the_repeat_output_read_as_text(repeated):
    from topnav.cli.repeat import format_result

    lines = repeated["stderr"].splitlines()
    assert any(line.startswith("repeat room: step 0  started") for line in lines), lines[:3]
    assert any("finished at keyframe" in line for line in lines)
    text = format_result({**repeated["result"], "png": "x.png"})
    for shown in (repeated["stderr"], text):
        assert "{'" not in shown and "np." not in shown and "[np.float" not in shown
    assert text.splitlines()[0] == "outcome        finished"


def test_repeat_reaches_the_goal_with_the_shipped_navigator(repeated):
    result, recording = repeated["result"], repeated["recording"]
    assert result["finished"], json.dumps({k: v for k, v in result.items()
                                           if k != "trajectory"})
    assert result["goal_distance_m"] <= 0.15
    assert summarize(recording)["finalized"]
    # The loop bench reads per-stage latencies back from such a recording.
    stages = stage_latencies(recording)
    for stage in ("render", "transport", "embedding", "extraction", "matching", "fit",
                  "registration", "policy", "watchdog", "decision", "step_period"):
        assert stages[stage]["n"] >= 1 and stages[stage]["median_ms"] >= 0.0, stage
    # The registration operator's own stages fit inside its latency.
    inner = sum(stages[s]["median_ms"] for s in ("extraction", "matching", "fit"))
    assert inner <= stages["registration"]["median_ms"] * 1.5


def test_a_repeat_on_a_later_day_sees_that_days_world(flow, taught):
    from topnav.sim import make_env
    from topnav.transport.recording import recorded_frames

    memory = Path(taught["memory"]["memory"])
    recording = taught["dir"] / "repeat-day3.mcap"
    result = repeat(flow, "room", memory, day=3, recording=recording)
    assert result["steps"] > 0
    first = next(iter(recorded_frames(recording)))
    start = VisualMemory.load(memory).poses_gt[0]
    with make_env("room", 0, day=3) as day3, make_env("room", 0) as day0:
        # The camera's first render of day 3: its light, camera response and first noise.
        assert np.array_equal(first["rgb"], day3.reset(start).rgb)
        assert not np.array_equal(first["rgb"], day0.reset(start).rgb)
    # The day's world reaches the goal too (the room on day 3: light, a chair moved).
    assert result["finished"] and result["goal_distance_m"] <= 0.25, result.get("detail")


def test_the_recording_keeps_the_run_it_was_made_by(repeated):
    described = recorded_dataflow(repeated["recording"])
    ops = described["operators"]
    assert ops["registration"]["params"]["backend"] == "sift"
    assert ops["map"]["params"]["route"] is True
    assert ops["planner"]["params"]["driver"] == "navigator"


def test_replay_with_the_same_code_differs_nowhere_and_a_changed_threshold_shows(
        flow, repeated):
    recording = repeated["recording"]
    same = replay(flow, recording)
    assert same["differences"] == [], same["differences"][:5]
    assert same["replayed_end"] == "finished"
    assert same["replayed_decisions"] == same["recorded_decisions"] >= 10
    # A step limit the recorded run went past: the replayed planner stops there, so the
    # frame it stops on and every later one differ, each listed with both decisions.
    changed = replay(flow, recording, overrides=["planner.max_steps=5"])
    diffs = changed["differences"]
    assert changed["replayed_end"] == "stopped"
    assert diffs[0]["recorded"] is not None and diffs[0]["replayed"] != diffs[0]["recorded"]
    assert 4 <= diffs[0]["seq"] <= 6
    assert [d["seq"] for d in diffs] == sorted(s for s in recorded_decisions(recording)
                                               if s >= diffs[0]["seq"])


def test_bench_repeat_reports_and_plots_every_route(tmp_path, capsys):
    from topnav.bench.repeat import main as bench_repeat

    code = bench_repeat(["--routes", "room/right-top", "--out", str(tmp_path), "--json",
                         "--dataflow", str(ROOT / "dataflow.yaml"),
                         "--set", f"zenoh.endpoint={free_endpoint()}",
                         "--set", "registration.backend=sift", "--video"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)  # stdout holds the JSON and nothing else
    assert report["count"] == 1 and report["target_m"] == 0.10
    row = report["routes"][0]
    assert (row["scene"], row["route"]) == ("room", "right-top")
    assert row["finished"] and row["goal_distance_m"] <= 0.10, row
    assert report["within_target"] == 1
    for png in (row["png"], report["png"]):
        assert Path(png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "repeat-room-right-top.mcap").is_file()
    assert frame_count(Path(row["video"])) == row["steps"]
