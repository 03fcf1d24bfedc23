"""Topological navigation end to end through real processes (camera, embedding,
registration, policy, watchdog, planner, recorder over Zenoh on a free loopback port): the
demo's room map of two teach routes, and an obstacle on the first route that forces a
recovery. DISK + LightGlue registration (with SIFT the robot no longer gets past the obstacle);
the shipped castle-trained navigator drives."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import demo_copy, project_flow

from topnav.mapping.topomap import TopologicalMap
from topnav.params import D_STEP_M, NEAR_MIN_TURN_DEG
from topnav.perception.backends import AUTO_BACKEND
from topnav.scenarios import DEMO_MAP, DEMO_TASK
from topnav.transport.recording import iter_messages

ROOT = Path(__file__).resolve().parents[1]


def test_the_map_holds_both_routes_and_edges_between_them(demo) -> None:
    topo = TopologicalMap.load(demo["out"] / DEMO_MAP.scene / f"map-{DEMO_MAP.scene}")
    assert [Path(m["source"]).stem for m in topo.memories] == [
        f"teach-room-{r}" for r in DEMO_MAP.routes]
    memory = {n: d["memory"] for n, d in topo.graph.nodes(data=True)}
    kinds = {d["kind"] for *_, d in topo.graph.edges(data=True)}
    assert kinds == {"teach", "visual", "near"}
    for *_, d in topo.graph.edges(data=True):  # near: within a step, not behind, turned
        if d["kind"] == "near":
            assert d["ahead"] >= 0 and math.hypot(d["ahead"], d["lateral"]) <= D_STEP_M
            assert abs(d["yaw"]) >= math.radians(NEAR_MIN_TURN_DEG)
    assert any(memory[u] != memory[v] for u, v in topo.graph.edges)
    assert topo.graph.graph["eps_visual"] == DEMO_MAP.eps_visual


def test_the_demo_recording_and_map_name_the_backend_that_made_them(demo) -> None:
    from topnav.transport.bus import decode

    used = {decode(payload).get("backend") for _t, payload, _ in iter_messages(
        demo["row"]["recording"], topics=["*/perception/registration"])}
    assert used == {AUTO_BACKEND}
    topo = TopologicalMap.load(demo["out"] / DEMO_MAP.scene / f"map-{DEMO_MAP.scene}")
    assert topo.graph.graph["feature_backend"] == AUTO_BACKEND


def test_a_taught_scene_keeps_its_map_for_its_backend_and_rebuilds_it_for_another(
        demo, tmp_path: Path, monkeypatch) -> None:
    from topnav.scenarios import teach_scene

    demo_copy(demo, tmp_path)
    built = []

    def build_map(recordings, map_dir, **kwargs):
        built.append(kwargs["backend"])
        return {"map": str(map_dir)}

    monkeypatch.setattr("topnav.tasks.build_map", build_map)
    kept = teach_scene(project_flow(), DEMO_MAP, tmp_path / DEMO_MAP.scene)
    assert built == [] and kept["map"] == str(tmp_path / DEMO_MAP.scene / "map-room")
    teach_scene(project_flow({"registration.backend": "sift"}), DEMO_MAP,
                tmp_path / DEMO_MAP.scene)
    assert built == ["sift"]  # a map of XFeat's features is not one for SIFT's registration


def test_an_obstacle_on_the_path_is_recovered_from(demo) -> None:
    row, detail = demo["row"], demo["row"]["detail"]
    causes = [r["cause"] for r in detail["recoveries"]]
    assert "obstacle" in causes, causes
    blocked = next(r for r in detail["recoveries"] if r["cause"] == "obstacle")
    assert blocked["edge"] in detail["removed_edges"]
    assert detail["path_initial"][0] == detail["initial_node"]
    assert detail["path_final"][-1] == detail["goal"]
    assert row["finished"], detail["reason"]
    assert row["goal_distance_m"] <= 0.25
    assert Path(row["png"]).stat().st_size > 10_000


def test_the_robot_never_entered_the_obstacle(demo) -> None:
    from topnav.transport.bus import decode

    x, y, size = DEMO_TASK.obstacles[0]
    poses = [decode(p, "topnav.RGBD")["pose_gt"]
             for _t, p, _s in iter_messages(demo["row"]["recording"], topics="*/camera/rgbd")]
    assert len(poses) > 10
    # The disc (radius 0.2 m) never overlaps the box: the sim refuses such moves anyway,
    # and the planner must not have driven forward into it.
    gap = np.max(np.abs(np.array(poses)[:, :2] - [x, y]), axis=1) - size / 2
    assert gap.min() > 0.0


def test_the_demo_run_as_a_video_has_a_frame_per_step(demo, tmp_path: Path) -> None:
    import cv2

    from topnav.viewers.video import write_video

    video = write_video(demo["row"]["recording"], tmp_path / "demo.mp4")
    assert video["left_out"] == []
    capture = cv2.VideoCapture(video["video"])
    frames = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, image = capture.read()
    capture.release()
    assert frames == video["frames"] == demo["row"]["auto_steps"]
    assert ok and image.shape[0] > 256 and image.std() > 10  # a picture, not a blank


def topnav(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "topnav", *args], capture_output=True,
                          text=True, timeout=120, cwd=ROOT)


def test_map_info_prints_the_summary(demo) -> None:
    out = topnav("map", "info", str(demo["out"] / "room" / "map-room"), "--json")
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout)
    assert set(info) >= {"nodes", "edges", "memories", "thresholds"}
    assert info["memories"][0]["first_node"] == 0
    assert info["thresholds"]["eps_visual"] == DEMO_MAP.eps_visual
    text = topnav("map", "info", str(demo["out"] / "room" / "map-room")).stdout
    assert "nodes" in text and "{" not in text
    edges = {(e["from"], e["to"]): e["edges"] for e in info["shape"]["edges_between_memories"]}
    assert info["shape"]["keyframes_reached"]  # the demo's two routes are joined
    for r in info["shape"]["keyframes_reached"]:
        assert 0 < r["reached"] <= r["of"] == info["memories"][r["to"]]["last_node"] - \
            info["memories"][r["to"]]["first_node"] + 1
        n = edges.get((r["from"], r["to"]), 0)
        assert (f"memory {r['from']} -> memory {r['to']}: {n} edge{'' if n == 1 else 's'}, "
                f"reaching {r['reached']} of its {r['of']} keyframes") in text


@pytest.mark.parametrize("args, words", [
    (("map", "info", "no/such/map"), "not found"),
    (("map", "build", "no/such.mcap", "--out", "x"), "no such recording"),
    (("navigate", "--map", "no/such/map", "--env", "room", "--start", "1,1,0", "--goal", "0"),
     "not found"),
    (("navigate", "--map", "m", "--env", "moon", "--start", "1,1,0", "--goal", "0"), "moon"),
])
def test_bad_input_is_one_line_and_exit_2(args, words: str, tmp_path: Path) -> None:
    out = topnav(*args)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in out.stderr


def test_map_build_refuses_a_file_that_is_not_a_recording(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    out = topnav("map", "build", str(bad), "--out", str(tmp_path / "map"))
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert str(bad) in out.stderr
    assert not (tmp_path / "map").exists()


def demo_recordings(demo) -> list[str]:
    recordings = sorted(str(p) for p in (demo["out"] / DEMO_MAP.scene).glob("teach-*.mcap"))
    assert len(recordings) == 2
    return recordings


@pytest.fixture(scope="module")
def apart(demo, tmp_path_factory) -> dict:
    """The demo's two routes mapped with a visual threshold no pair between them passes:
    ``map`` (its folder) and ``build`` (the finished `map build`)."""
    out = tmp_path_factory.mktemp("apart") / "apart"
    build = topnav("map", "build", *demo_recordings(demo), "--out", str(out),
                   "--eps-visual", "0.9999", "--eps-select", "0.94", "--backend", "sift",
                   "--quiet")
    return {"map": out, "build": build}


def test_a_map_whose_memories_share_no_edge_says_they_are_not_joined(apart) -> None:
    out = apart["build"]
    assert out.returncode == 0, out.stderr
    warned = [line for line in out.stderr.splitlines() if "not joined" in line]
    assert len(warned) == 1 and "from memory 0 to 1" in warned[0], out.stderr
    info = topnav("map", "info", str(apart["map"])).stdout
    assert "joined      no" in info and "2 pieces" in info
    assert "chosen from the memories" not in info  # --eps-visual was given


def stopped_before_moving(out: subprocess.CompletedProcess) -> tuple[str, dict]:
    """A `navigate --json` that stopped before moving: exit 2, one line on stderr holding the
    result's reason, no step driven. Returns (that line, the result)."""
    assert out.returncode == 2, out.stderr[-3000:]
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr
    result = json.loads(out.stdout)
    assert result["reason"] in lines[0]
    assert result["steps"] == 0 and result["trajectory_m"] == 0.0
    return lines[0], result


def test_navigate_to_a_goal_the_start_cannot_reach_says_so_before_moving(
        apart, tmp_path) -> None:
    from conftest import free_endpoint

    topo = TopologicalMap.load(apart["map"])
    second = topo.memories[1]
    x, y, yaw = topo.keyframes.poses_gt[second["last_node"]]  # the second route's end
    out = topnav("navigate", "--map", str(apart["map"]), "--env", DEMO_MAP.scene,
                 "--start", f"{x},{y},{yaw}", "--goal", "0", "--json", "--quiet",
                 "--recording", str(tmp_path / "unreachable.mcap"), "--endpoint",
                 free_endpoint())
    line, result = stopped_before_moving(out)
    assert line.startswith("topnav navigate: goal node 0 cannot be reached from node ")
    assert "the map's memories are not joined" in line
    assert result["unreachable"] and result["steps"] == 0 and result["trajectory_m"] == 0.0
    assert result["initial_node"] is None



def test_a_camera_of_another_field_of_view_stops_at_start_unless_allowed(demo, tmp_path) -> None:
    # The demo map was taught with the sim's 90 deg camera; this run's has 70 deg. SIFT:
    # the quickest to start, and this is about the check, not a backend.
    from conftest import free_endpoint

    from topnav.transport.bus import decode

    map_dir = demo["out"] / DEMO_MAP.scene / f"map-{DEMO_MAP.scene}"
    topo = TopologicalMap.load(map_dir)
    x, y, yaw = topo.keyframes.poses_gt[0]
    run = ["navigate", "--map", str(map_dir), "--env", DEMO_MAP.scene, "--start",
           f"{x},{y},{yaw}", "--goal", str(len(topo) - 1), "--json", "--quiet",
           "--set", "camera.hfov_deg=70", "--set", "registration.backend=sift"]
    out = topnav(*run, "--recording", str(tmp_path / "refused.mcap"),
                 "--endpoint", free_endpoint())
    line, result = stopped_before_moving(out)
    assert line.startswith("topnav navigate: the camera 256x256 (fx 182.8, fy 182.8")
    assert "is not the map's 256x256 (fx 128.0, fy 128.0" in line
    assert result["camera_change"]
    moved = [decode(p, "topnav.Command") for _t, p, _s in iter_messages(
        tmp_path / "refused.mcap", topics="*/cmd/action")]
    assert moved == []  # not even a no-motion step
    out = topnav(*run, "--allow-camera-change", "--max-steps", "3",
                 "--recording", str(tmp_path / "allowed.mcap"), "--endpoint", free_endpoint())
    assert out.returncode == 1, out.stderr[-3000:]  # on its way, not finished in 3 steps
    result = json.loads(out.stdout)
    assert not result["camera_change"] and result["reason"] == "max_steps 3 reached"
    assert result["steps"] >= 1

def test_map_build_without_eps_visual_chooses_it_from_the_memories(demo, tmp_path) -> None:
    out = topnav("map", "build", *demo_recordings(demo), "--out", str(tmp_path / "auto"),
                 "--eps-select", "0.94", "--backend", "sift", "--quiet", "--json")
    assert out.returncode == 0, out.stderr
    built = json.loads(out.stdout)
    choice = built["eps_visual_choice"]
    assert built["thresholds"]["eps_visual"] == choice["eps_visual"]
    assert 0.8 <= choice["eps_visual"] <= 0.96 and choice["judged"] > 20
    assert choice["target"] == 0.9 and len(choice["curve"]) == 17
    # Below the chosen value only between the memories, and only while they were not joined.
    between = choice["between_memories"]
    assert 0.8 <= between["eps_visual"] <= choice["eps_visual"]
    assert between["joined"] == built["shape"]["joined"]
    assert (between["pairs_registered"] > 0) == (between["eps_visual"] < choice["eps_visual"])
    assert between["edges_rejected"] >= 0 and between["checks_registered"] >= 0
    info = topnav("map", "info", str(tmp_path / "auto")).stdout
    assert f"eps_visual  {choice['eps_visual']:g} chosen from the memories" in info
    if between["pairs_registered"]:
        assert f"{between['edges_rejected']} removed that their neighbours'" in info
    assert "precision   0.80 " in info
    # Then keyframe by keyframe, where another memory does not reach them.
    joins = choice["keyframe_joins"]
    unreached = sum(m["count"] for m in built["shape"]["unreached_keyframes"])
    assert joins["unreached_after"] == unreached <= joins["unreached_before"]
    if joins["pairs_registered"]:
        assert (f"keyframes   {joins['unreached_before']} keyframes reached from no other "
                f"memory, {joins['unreached_after']} after joining them") in info


def test_a_planner_serving_goals_rejects_a_node_the_map_has_not_then_reaches_one(
        demo, tmp_path) -> None:
    # The ROS 2 robot's way (goals on /topnav/goal, through the bridge), with the sim camera:
    # the planner waits, rejects a node the map does not have, navigates to the next goal.
    from conftest import free_endpoint

    from topnav.tasks import serve_goals
    from topnav.transport.bus import GOAL_KEY, encode
    map_dir = demo["out"] / "room" / "map-room"
    topo = TopologicalMap.load(map_dir)
    goal = demo["row"]["goal"]
    x, y, yaw = topo.keyframes.poses_gt[goal]
    start = (x - 0.5 * np.cos(yaw), y - 0.5 * np.sin(yaw), yaw)  # two steps short of it
    flow = project_flow({"zenoh.endpoint": free_endpoint(),
                         "policy.model": str(ROOT / "models" / "navigator.npz")})
    sent: list[int] = []

    def until(session, events) -> bool:
        names = [e["event"] for e in events]
        send = (len(topo) + 5 if "waiting" in names and not sent else
                goal if "goal_rejected" in names and len(sent) == 1 else None)
        if send is not None:
            sent.append(send)
            # As the bridge would: of the run the planner is in (its events say which).
            session.put(flow.key(GOAL_KEY), encode("topnav.Goal", seq=len(sent), goal=send,
                                                   source="test", run=events[0]["detail"]["run"]))
        # The navigation has ended, and the planner waits for the next goal.
        return ("finished" in names or "stopped" in names) and names[-1] == "waiting"

    events = serve_goals(flow, map_dir, robot="sim", scene=DEMO_MAP.scene, start=start,
                         until=until, timeout_s=300)
    rejected = [e for e in events if e["event"] == "goal_rejected"]
    assert [e["detail"]["reason"] for e in rejected] == [
        f"not a node of map 'map-room' (0..{len(topo) - 1})"]
    started = [e for e in events if e["event"] == "started"]
    assert [e["detail"]["goal"] for e in started] == [goal]
    ends = [e for e in events if e["event"] in ("finished", "stopped")]
    assert [(e["event"], e["detail"].get("keyframe")) for e in ends] == [("finished", goal)]
