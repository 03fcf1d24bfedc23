"""Places with several views (topnav.mapping.views): which view a frame takes, what is worth a
view, the bounds, the learned views on disk, and a map that learns in a room's later day
through the operator graph."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import demo_copy, free_endpoint, project_flow

from topnav.mapping.memory import VisualMemory
from topnav.mapping.topomap import MapFileError, TopologicalMap
from topnav.mapping.views import (
    CONFIRM_INLIERS,
    LEARN_SIMILARITY,
    MAX_VIEWS_PER_PLACE,
    NEAR_PLACE_DEG,
    NEAR_PLACE_M,
    Candidate,
    Views,
    chosen,
    learn,
    worth_a_view,
)

ROOT = Path(__file__).resolve().parents[1]


def unit(*rows: list[float]) -> np.ndarray:
    e = np.array(rows, np.float32)
    return e / np.linalg.norm(e, axis=1, keepdims=True)


def test_each_place_takes_its_view_most_like_the_frame() -> None:
    teach = unit([1, 0, 0], [0, 1, 0])
    views = Views.of_map(teach, [0, 1, 0], unit([0.6, 0.8, 0], [0, 0.2, 1], [0.8, 0, 0.6]))
    assert len(views) == 5 and views.of(0).tolist() == [0, 2, 4]
    best, sims = views.best(unit([0.7, 0.7, 0])[0])
    assert best.tolist() == [2, 1]  # place 0: its learned view 2; place 1: its keyframe
    assert sims[0] == pytest.approx(float(unit([0.6, 0.8, 0])[0] @ unit([0.7, 0.7, 0])[0]))
    assert views.best_view(0, None) == 0  # no frame yet: the teach keyframe
    assert views.best_view(0, unit([0, 0, 1])[0]) == 4
    assert np.allclose(views.place_embeddings(unit([0.7, 0.7, 0])[0]), views.embeddings[[2, 1]])
    # A map that learned nothing: one view per place, the keyframe itself.
    plain = Views.of_map(teach)
    assert plain.best(unit([0, 1, 0])[0])[0].tolist() == [0, 1]


def test_views_refuse_a_place_outside_the_map() -> None:
    with pytest.raises(ValueError, match="place outside"):
        Views.of_map(unit([1, 0], [0, 1]), [2], unit([1, 1]))


def test_a_view_is_worth_keeping_when_the_pose_holds_and_the_place_looks_changed() -> None:
    near, ok_inliers = NEAR_PLACE_M / 2, CONFIRM_INLIERS + 100
    assert worth_a_view(True, ok_inliers, LEARN_SIMILARITY - 0.05, near)
    assert not worth_a_view(True, ok_inliers + 200, LEARN_SIMILARITY + 0.05, near)  # looks alike
    assert not worth_a_view(False, ok_inliers, 0.5, near)  # no pose
    assert not worth_a_view(True, CONFIRM_INLIERS - 1, 0.5, near)  # pose not confirmed
    assert not worth_a_view(True, ok_inliers, 0.5, NEAR_PLACE_M + 0.1)  # not at the place
    assert worth_a_view(True, CONFIRM_INLIERS + 1, LEARN_SIMILARITY + 0.05, near)  # few inliers
    assert not worth_a_view(True, ok_inliers, 0.5, near, NEAR_PLACE_DEG + 5)  # another heading


def test_of_a_runs_candidates_the_nearest_to_each_place_wins() -> None:
    picks = chosen([Candidate(3, 10, 0.8, 100, 0.2), Candidate(3, 11, 0.85, 90, 0.05),
                    Candidate(5, 12, 0.7, 80, 0.1)])
    assert picks[3].seq == 11 and picks[5].seq == 12


def memory(n: int, seed: int = 0) -> VisualMemory:
    rng = np.random.default_rng(seed)
    return VisualMemory(rgb=rng.integers(0, 255, (n, 8, 8, 3), np.uint8),
                        depth=np.ones((n, 8, 8), np.float32), K_cam=np.eye(3),
                        embeddings=unit(*rng.normal(size=(n, 4)).tolist()),
                        frame_indices=np.arange(n), poses_gt=np.zeros((n, 3)),
                        meta={"embedder": "efficientnet-lite0"})


def frame(seed: int) -> dict:
    rng = np.random.default_rng(100 + seed)
    return {"rgb": rng.integers(0, 255, (8, 8, 3), np.uint8), "depth": np.ones((8, 8)),
            "embedding": rng.normal(size=4), "T_place": np.eye(4), "pose_gt": np.zeros(3)}


def test_learning_bounds_views_per_place_and_drops_the_least_recently_matched() -> None:
    teach = memory(4)
    learned, report = learn(teach, None, {1: frame(1), 2: frame(2)}, [], run=1)
    assert report == {"added": 2, "dropped": 0, "learned_views": 2}
    assert learned.meta["places"] == [1, 2]
    for run in range(2, 2 + MAX_VIEWS_PER_PLACE):
        # View 4 (place 1's first learned one) is matched in every run: it stays.
        learned, report = learn(teach, learned, {1: frame(run)}, [0, 4], run=run)
    places = learned.meta["places"]
    assert places.count(1) == MAX_VIEWS_PER_PLACE - 1  # with the teach keyframe: the bound
    assert learned.meta["added"][0] == 1 and learned.meta["last_matched"][0] == 1 + \
        MAX_VIEWS_PER_PLACE
    # In all, at most as many learned views as teach keyframes (MAX_LEARNED_PER_TEACH 1).
    learned, report = learn(teach, learned, {0: frame(20), 3: frame(21)}, [], run=20)
    assert len(learned) <= len(teach) and report["dropped"] >= 1
    with pytest.raises(ValueError, match="place 9"):
        learn(teach, learned, {9: frame(0)}, [], run=21)


def small_map(tmp_path: Path) -> Path:
    import networkx as nx

    G = nx.DiGraph()
    G.add_nodes_from(range(4))
    G.add_edges_from([(0, 1), (1, 2), (2, 3)], kind="teach", similarity=1.0)
    G.graph["memories"] = [{"source": "a", "first_node": 0, "last_node": 3}]
    TopologicalMap(G, memory(4)).save(tmp_path / "map")
    return tmp_path / "map"


def test_learned_views_are_saved_beside_the_keyframes_and_loaded(tmp_path: Path) -> None:
    path = small_map(tmp_path)
    topo = TopologicalMap.load(path)
    keyframes_id = topo.keyframes.save_id
    topo.learned, _ = learn(topo.keyframes, None, {2: frame(2)}, [], run=1)
    topo.graph.graph["learning"] = {"runs": 1}
    topo.save(path, keyframes=False)
    again = TopologicalMap.load(path)
    assert again.keyframes.save_id == keyframes_id  # the keyframes were not rewritten
    assert again.learned.meta["places"] == [2]
    assert again.views.of(2).tolist() == [2, 4]
    summary = again.summary()["views"]
    assert summary["views"] == 5 and summary["learned"] == 1
    assert summary["views_per_place"] == {"1": 3, "2": 1} and summary["runs_learned_from"] == 1
    assert len(list(path.glob("views-*"))) == 1  # an older save's folder is gone


def test_a_save_that_dies_before_its_graph_leaves_the_last_map(tmp_path: Path) -> None:
    path = small_map(tmp_path)
    topo = TopologicalMap.load(path)
    topo.learned, _ = learn(topo.keyframes, None, {1: frame(1)}, [], run=1)
    topo.save(path, keyframes=False)
    before = (path / "graph.json").read_bytes()
    # A second learning whose process dies after writing its views, before graph.json.
    topo.learned, _ = learn(topo.keyframes, topo.learned, {3: frame(3)}, [], run=2)
    topo.learned.save(path / "views-torn")
    assert (path / "graph.json").read_bytes() == before
    loaded = TopologicalMap.load(path)
    assert loaded.learned.meta["places"] == [1]
    # And a graph naming views that are gone is refused in one line, not half-loaded.
    doc = json.loads(before)
    doc["views"]["folder"] = "views-missing"
    (path / "graph.json").write_text(json.dumps(doc))
    with pytest.raises(MapFileError, match="learned views"):
        TopologicalMap.load(path)


def test_map_info_shows_the_views(tmp_path: Path) -> None:
    path = small_map(tmp_path)
    out = subprocess.run([sys.executable, "-m", "topnav", "map", "info", str(path)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "views       4 (0 learned, from 0 runs); places: 4 with 1" in out.stdout


def test_a_map_learns_views_on_a_later_day_and_uses_them(demo, tmp_path: Path) -> None:
    from topnav.scenarios import DEMO_MAP
    from topnav.tasks import navigate

    demo_copy(demo, tmp_path)
    map_dir = tmp_path / DEMO_MAP.scene / f"map-{DEMO_MAP.scene}"
    topo = TopologicalMap.load(map_dir)
    places = len(topo)
    first = topo.memories[0]
    start = tuple(topo.keyframes.poses_gt[first["first_node"]])
    flow = project_flow({"zenoh.endpoint": free_endpoint(),
                         "policy.model": str(ROOT / "models" / "navigator.npz")})
    day = 6
    learned = navigate(flow, "room", map_dir, first["last_node"], start, day=day,
                       recording=tmp_path / "day6-a.mcap", learn=True)
    assert learned["finished"], learned["reason"]
    report = learned["learned"]
    assert report["run"] == 1 and report["added"] >= 1, report
    topo = TopologicalMap.load(map_dir)
    assert len(topo.learned) == report["learned_views"]
    assert all(0 <= q < places for q in topo.learned.meta["places"])
    # The same day again: places are reached by the views of this day, and the run, steered
    # by poses given in the places' frames, still ends on the goal.
    again = navigate(flow, "room", map_dir, first["last_node"], start, day=day,
                     recording=tmp_path / "day6-b.mcap")
    assert again["finished"], again["reason"]
    assert again["learned_views_used"] >= 1
    assert again["goal_distance_m"] <= 0.25


def test_a_learning_run_killed_mid_way_leaves_the_map_as_it_was(demo, tmp_path: Path) -> None:
    import hashlib
    import os
    import signal
    import time

    from topnav.scenarios import DEMO_MAP

    demo_copy(demo, tmp_path)
    map_dir = tmp_path / DEMO_MAP.scene / f"map-{DEMO_MAP.scene}"

    def files() -> dict[str, str]:
        return {str(p.relative_to(map_dir)): hashlib.sha1(p.read_bytes()).hexdigest()
                for p in sorted(map_dir.rglob("*")) if p.is_file()}

    before = files()
    topo = TopologicalMap.load(map_dir)
    first = topo.memories[0]
    x, y, yaw = topo.keyframes.poses_gt[first["first_node"]]
    endpoint = free_endpoint()

    def operators(*names: str) -> list[int]:
        """This run's operator processes of ``names`` (their command lines name its hub)."""
        found = []
        for proc in Path("/proc").iterdir():
            try:
                cmd = (proc / "cmdline").read_bytes().decode(errors="replace").split("\0")
            except OSError:
                continue
            if endpoint in cmd and any(f"topnav.operators.{n}" in cmd for n in names):
                found.append(int(proc.name))
        return found

    run = subprocess.Popen(
        [sys.executable, "-m", "topnav", "navigate", "--env", "room", "--day", "6",
         "--map", str(map_dir), "--goal", str(first["last_node"]), "--start",
         f"{x},{y},{yaw}", "--learn", "--recording", str(tmp_path / "killed.mcap"),
         "--endpoint", endpoint, "--set",
         f"policy.model={ROOT / 'models' / 'navigator.npz'}"],
        stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        for line in run.stderr:  # bounded: the run's own progress lines, or the deadline
            if " is next " in line or time.monotonic() > deadline:
                break
        assert run.poll() is None, "the run ended before it drove"
        killed = operators("planner", "map")
        assert len(killed) == 2, killed
        for pid in killed:
            os.kill(pid, signal.SIGKILL)
    finally:
        os.killpg(run.pid, signal.SIGKILL)  # and the command that would learn after the run
        run.wait(timeout=60)
    assert files() == before
    assert TopologicalMap.load(map_dir).learned is None


def test_a_blocked_edge_is_closed_dearer_and_reopened_when_driven() -> None:
    import networkx as nx

    from topnav.mapping.closures import (
        CLOSED_COST_PER_RUN,
        CLOSURE_EXPIRY_RUNS,
        closed_edges,
        edge_costs,
        update_closures,
    )
    from topnav.navigation.routing import graph_from_edges, replan

    G = nx.DiGraph([(0, 1), (1, 3), (0, 2), (2, 4), (4, 3)])
    changed = update_closures(G, [(1, 3), (7, 8)], [(0, 1)], run=1)
    assert changed == {"closed": [[1, 3]], "reopened": [], "expired": []}  # (7, 8): no edge
    update_closures(G, [(1, 3)], [], run=2)
    assert closed_edges(G) == [[1, 3, 2]]
    costs = edge_costs(G)
    assert costs[list(G.edges).index((1, 3))] == 1 + 2 * CLOSED_COST_PER_RUN
    # Planning on the served graph goes round a closed edge, and takes it if it must.
    served = graph_from_edges(5, np.array(list(G.edges)), costs=np.array(costs))
    assert replan(served, 0, 3) == [0, 2, 4, 3]
    served.remove_edge(4, 3)
    assert replan(served, 0, 3) == [0, 1, 3]
    # A run that drives along it reopens it; one not confirmed for long expires.
    assert update_closures(G, [], [(1, 3)], run=3)["reopened"] == [[1, 3]]
    update_closures(G, [(2, 4)], [], run=4)
    assert update_closures(G, [], [], run=4 + CLOSURE_EXPIRY_RUNS)["expired"] == [[2, 4]]
    assert closed_edges(G) == []
    with pytest.raises(ValueError, match="edge costs"):
        graph_from_edges(2, np.array([[0, 1]]), costs=np.array([0.5]))


def test_a_run_blocked_by_an_obstacle_leaves_the_edge_closed_for_the_next(
        demo, tmp_path: Path) -> None:
    from topnav.scenarios import DEMO_MAP, DEMO_TASK
    from topnav.tasks import navigate

    demo_copy(demo, tmp_path)
    map_dir = tmp_path / DEMO_MAP.scene / f"map-{DEMO_MAP.scene}"
    topo = TopologicalMap.load(map_dir)
    first = topo.memories[0]
    start = tuple(topo.keyframes.poses_gt[first["first_node"]])
    flow = project_flow({"zenoh.endpoint": free_endpoint(),
                         "policy.model": str(ROOT / "models" / "navigator.npz")})
    edits = {"obstacles": [list(o) for o in DEMO_TASK.obstacles], "changes": []}
    blocked = navigate(flow, "room", map_dir, first["last_node"], start, edits=edits,
                       recording=tmp_path / "blocked.mcap", learn=True)
    assert blocked["finished"], blocked["reason"]
    closed = blocked["learned"]["closed"]
    assert closed and all(e in blocked["removed_edges"] for e in closed)
    assert TopologicalMap.load(map_dir).summary()["views"]["closed_edges"]
    # The next run plans round the closed edges from the start. (Here the obstacle stands
    # before the start's every way out, so it meets it again on the open ones, and the
    # closures only grow: each blocked edge confirmed by a second run.)
    again = navigate(flow, "room", map_dir, first["last_node"], start, edits=edits,
                     recording=tmp_path / "again.mcap", learn=True)
    assert again["finished"], again["reason"]
    path = again["path_initial"]
    assert not any([u, v] in closed for u, v in zip(path[:-1], path[1:], strict=True))
    runs = {(u, v): n for u, v, n in TopologicalMap.load(map_dir).summary()["views"][
        "closed_edges"]}
    assert all(runs[(u, v)] == 2 for u, v in again["learned"]["closed"])


def test_a_registration_against_a_view_is_given_in_its_places_frame() -> None:
    from conftest import cam_world

    from topnav.perception import geometry
    from topnav.perception.registration import RelativePose

    key, view, obs = cam_world(1.0, 2.0, 0.3), cam_world(1.2, 2.1, 0.45), cam_world(1.5, 2.0, 0.1)

    def rel(a: np.ndarray, b: np.ndarray) -> RelativePose:  # T_a_b
        T = np.linalg.inv(a) @ b
        return RelativePose(T[:3, :3], T[:3, 3], geometry.quat_from_matrix(T[:3, :3]), 0.01,
                            100, 80, True, "")

    composed = rel(view, obs).seen_from(np.linalg.inv(key) @ view)
    direct = rel(key, obs)
    assert np.allclose(composed.R, direct.R) and np.allclose(composed.t, direct.t)
    assert composed.inliers == 80 and rel(view, obs).seen_from(None).t is not None
    failed = RelativePose.failed(3, 0, "too few matches")
    assert failed.seen_from(np.eye(4)) is failed
