"""`topnav bench nav`'s task draws (cross-route, kidnapped), its resume and its argument
errors: no suite is run here (a suite takes hours)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import networkx as nx
import numpy as np
import pytest
from conftest import project_flow

from topnav.bench import nav
from topnav.scenarios import CHOSEN, SCENE_MAPS, TUNED, Task, keyframe_of, node_of
from topnav.sim.textures import rng_for


class Topo(SimpleNamespace):
    """A map's stand-in: ``memories``, ``keyframes.poses_gt``, ``graph`` and its length."""

    def __len__(self) -> int:
        return len(self.keyframes.poses_gt)


ROUTES = ("west", "east", "north")


@pytest.fixture
def topo() -> Topo:
    """In the room: route "west" along y = 1.0 eastwards (8 keyframes), route "east" from
    (3, 3.5) southwards, then east along y = 1.2 beside "west"'s last keyframes (8), route
    "north" far from both, facing away (4)."""
    west = [(0.5 + 0.5 * i, 1.0, 0.0) for i in range(8)]
    east = ([(3.0, 3.5 - 0.5 * i, -math.pi / 2) for i in range(4)]
            + [(3.0 + 0.5 * i, 1.2, 0.0) for i in range(4)])
    north = [(0.5 + 0.5 * i, 3.5, math.pi) for i in range(4)]
    memories = [{"first_node": 0, "last_node": 7}, {"first_node": 8, "last_node": 15},
                {"first_node": 16, "last_node": 19}]
    graph = nx.DiGraph()
    for span in memories:
        nx.add_path(graph, range(span["first_node"], span["last_node"] + 1))
    return Topo(memories=memories, keyframes=SimpleNamespace(poses_gt=np.array(west + east
                                                                                + north)),
                graph=graph)


def test_ground_truth_joins_routes_only_where_keyframes_stand_together(topo) -> None:
    joins = nav.ground_truth_joins(topo)
    memory = nav.memory_of_nodes(topo)
    across = {(u, v) for u, v in joins.edges if memory[u] != memory[v]}
    # "east"'s eastward keyframes (12..15 at x 3.0..4.5) lie 0.2 m beside "west"'s 5..7.
    # Each joins the other's keyframes ahead: 0.5 m on, 0.2 m aside.
    assert (5, 13) in across and (12, 6) in across and (7, 15) in across
    # 15 -> 7: "west"'s 7 lies 0.5 m behind "east"'s 15, beyond a forward-driving robot;
    # 5 -> 12: side by side with no turn to make: neither move of unicycle_move reaches it
    assert (15, 7) not in across and (5, 12) not in across
    assert not any(max(u, v) >= 16 for u, v in across)  # "north" faces the other way
    assert not any(8 <= u <= 11 and v < 8 for u, v in across)  # "east"'s turn: 90 deg off


def test_edges_between_memories_that_the_ground_truth_puts_elsewhere_are_look_alikes(
        topo) -> None:
    # 5 -> 13 (west's x 3.0 to east's x 3.5, 0.2 m aside) as registered; 6 -> 14 registered
    # 1.5 m further ahead than it lies; 7 -> 15 0.3 m off; teach edges and one within a
    # memory (0 -> 2, wrong by metres) do not count.
    topo.graph.add_edge(5, 13, kind="visual", ahead=0.5, lateral=0.2)
    topo.graph.add_edge(6, 14, kind="visual", ahead=2.0, lateral=0.2)
    topo.graph.add_edge(7, 15, kind="near", ahead=0.2, lateral=0.2)
    topo.graph.add_edge(0, 2, kind="visual", ahead=5.0, lateral=0.0)
    assert nav.look_alike_edges(topo) == {"between": 3, "look_alikes": 1}
    assert nav.look_alike_edges(topo, off_m=0.25) == {"between": 3, "look_alikes": 2}


def test_a_cross_route_draw_starts_on_one_route_and_ends_on_another(topo) -> None:
    joins = nav.ground_truth_joins(topo)
    draws = [nav.cross_route_draw(topo, ROUTES, joins, rng_for(1, "room", "draw", k))
             for k in range(40)]
    for start, drawn in draws:
        assert drawn["start_route"] != drawn["goal_route"]
        assert keyframe_of(topo, ROUTES, drawn["goal"]) == (drawn["goal_route"],
                                                            drawn["goal_keyframe"])
        assert node_of(topo, ROUTES, (drawn["start_route"], drawn["start_keyframe"])) == \
            drawn["start_node"]
        assert np.allclose(start, topo.keyframes.poses_gt[drawn["start_node"]])
        assert nx.has_path(joins, drawn["start_node"], drawn["goal"])
        assert drawn["start_route"] != "north" and drawn["goal_route"] != "north"
    assert any(d["start_keyframe"] == 0 for _, d in draws)  # a route's teach start
    assert any(d["start_keyframe"] > 0 for _, d in draws)
    assert {d["start_route"] for _, d in draws} == {"west", "east"}
    # Deterministic per (seed, scene, task); another seed draws other tasks.
    again = [nav.cross_route_draw(topo, ROUTES, joins, rng_for(1, "room", "draw", k))[1]
             for k in range(40)]
    other = [nav.cross_route_draw(topo, ROUTES, joins, rng_for(2, "room", "draw", k))[1]
             for k in range(40)]
    assert again == [d for _, d in draws] and other != again


def test_a_kidnapped_draw_is_near_its_node_and_deterministic(topo) -> None:
    joins = nav.ground_truth_joins(topo)
    draws = [nav.kidnapped_draw(joins, topo.keyframes.poses_gt, "room", 1,
                                rng_for(1, "room", "kidnap", k), max_path=30)
             for k in range(3)]
    for start, drawn in draws:
        near = topo.keyframes.poses_gt[drawn["near_node"]]
        assert math.hypot(start[0] - near[0], start[1] - near[1]) <= nav.KIDNAP_RADIUS_M
        assert 2 <= drawn["planned_edges"] <= 30
        assert nx.shortest_path_length(joins, drawn["near_node"], drawn["goal"]) == \
            drawn["planned_edges"]
    again = nav.kidnapped_draw(joins, topo.keyframes.poses_gt, "room", 1,
                               rng_for(1, "room", "kidnap", 0), max_path=30)
    assert again[1] == draws[0][1]


def test_resume_keeps_the_same_task_and_runs_another(tmp_path: Path, monkeypatch) -> None:
    ran = []

    def run_task(flow, task, out, seed, progress, spec, stem, robot, teach_robot):
        assert (robot, teach_robot) == ("sim", "sim")
        ran.append(stem)
        return {"success": True, "finished": True, "goal_distance_m": 0.1,
                "trajectory_m": 2.0, "recovery": "none", "reason": "", "recording":
                str(out / f"{stem}.mcap"), "detail": {}}

    monkeypatch.setattr("topnav.scenarios.run_task", run_task)
    identity = {"task": 0, "env": "room", "seed": 1, "thresholds": CHOSEN, "goal": 7}
    task = Task(0, "room", "t", (1.0, 1.0, 0.0), ("west", 7))
    row_file = tmp_path / "variants-0-room-seed1-chosen.json"
    rest = (task, SCENE_MAPS["room"], 1, tmp_path, "variants-0-room-seed1-chosen", row_file)
    args = (project_flow({"registration.backend": "xfeat+lighterglue"}), *rest)
    row = nav.run_suite_task(*args, identity, nav.Progress(quiet=True), resume=True)
    assert ran == ["variants-0-room-seed1-chosen"] and "detail" not in row
    assert json.loads(row_file.read_text()) == row and row["goal"] == 7
    assert row["feature_backend"] == "xfeat+lighterglue"
    assert nav.run_suite_task(*args, identity, nav.Progress(quiet=True), resume=True) == row
    assert len(ran) == 1  # kept
    nav.run_suite_task(*args, {**identity, "goal": 8}, nav.Progress(quiet=True), resume=True)
    assert len(ran) == 2  # another goal: run again
    nav.run_suite_task(project_flow({"registration.backend": "sift"}), *rest,
                       {**identity, "goal": 8}, nav.Progress(quiet=True), resume=True)
    assert len(ran) == 3  # the same task on another feature backend: run again


def test_tags_keep_each_variant_and_kind_of_thresholds_apart() -> None:
    assert nav.variant_tag(0, TUNED) == ""  # earlier runs' file names
    assert nav.variant_tag(0, CHOSEN) == "-chosen"
    assert nav.variant_tag(2, CHOSEN) == "-seed2-chosen"


BAD_ARGS = {
    "--suite": (["--suite", "nope"], "--suite"),
    "--seeds": (["--suite", "variants", "--seeds", "1,x"], "--seeds"),
    "--seeds twice": (["--suite", "variants", "--seeds", "2,2"], "--seeds"),
    "--scenes": (["--suite", "variants", "--scenes", "room,moon"], "--scenes"),
    "--seeds on paper": (["--suite", "paper", "--seeds", "1"], "--seeds"),
    "--seed on variants": (["--suite", "variants", "--seed", "1"], "--seed"),
    "--thresholds on variants": (["--suite", "variants", "--thresholds", "tuned"],
                                 "--thresholds"),
    "--thresholds": (["--thresholds", "guessed"], "--thresholds"),
    "--tasks": (["--suite", "variants", "--tasks", "0"], "--tasks"),
    "--only": (["--only", "3,x"], "--only"),
    "--only unknown": (["--only", "9"], "--only"),
    "--only past the random tasks": (["--suite", "random", "--tasks", "4", "--only", "4"],
                                     "--only"),
    "--only past the variants tasks": (["--suite", "variants", "--only", "10"], "--only"),
}


def test_only_takes_each_suite_s_own_task_numbers() -> None:
    assert nav.parse_args(["--suite", "random", "--only", "5,33"]).only == [5, 33]
    assert nav.parse_args(["--only", "8"]).only == [8]
    assert nav.parse_args(["--suite", "variants", "--only", "9"]).only == [9]


@pytest.mark.parametrize("case", list(BAD_ARGS))
def test_an_argument_mistake_is_one_line_naming_it(case: str, capsys) -> None:
    argv, named = BAD_ARGS[case]
    with pytest.raises(SystemExit) as stop:
        nav.parse_args(argv)
    assert stop.value.code == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and named in lines[0] and lines[0].startswith("topnav bench nav:")


def test_the_command_says_it_in_one_line_without_a_traceback() -> None:
    out = subprocess.run([sys.executable, "-m", "topnav", "bench", "nav", "--suite",
                          "variants", "--seeds", "one"], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert len(out.stderr.strip().splitlines()) == 1 and "--seeds" in out.stderr


def test_the_defaults_per_suite() -> None:
    variants = nav.parse_args(["--suite", "variants"])
    assert variants.seeds == nav.VARIANT_SEEDS and variants.scenes == tuple(SCENE_MAPS)
    assert variants.tasks == nav.TASKS_PER_VARIANT and variants.max_path == 30
    paper = nav.parse_args([])
    assert paper.thresholds == TUNED and paper.seed == 0
    assert nav.parse_args(["--suite", "random"]).tasks == 40
