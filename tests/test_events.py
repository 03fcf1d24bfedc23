"""The planner's events as lines for people (topnav.navigation.events): one test per event kind,
with the details the planner, navigator and mission put in them."""

from __future__ import annotations

import re

import numpy as np
import pytest

from topnav.navigation.events import describe_event, event_text
from topnav.transport.bus import SCHEMAS, decode, encode

# One event of each kind as the planner publishes it, and what its line must say.
EXAMPLES = {
    "started": ({"memory": "map-room", "keyframes": 42, "driver": "navigator", "goal": 17,
                 "eps_nav": 0.75},
                ["started", "42 keyframes", "goal node 17", "eps_nav 0.75"]),
    "localized": ({"keyframe": 3, "cost": 1.2345678, "passed": True, "path": [4, 9, 17],
                   "attempt": 0},
                  ["localized at node 3", "cost 1.2", "passed: on to the next", "3 nodes to 17"]),
    "keyframe": ({"keyframe": 9, "index": 2}, ["keyframe 9 is next", "path position 2"]),
    "recovery": ({"cause": "low_similarity", "action": "continue", "keyframe": 77,
                  "similarity": np.float32(0.7412), "count": 1},
                 ["low similarity 0.74 at node 77 -> continue"]),
    "edge_removed": ({"from": 4, "to": 9, "cause": "low_similarity", "existed": True,
                      "restorable": True},
                     ["edge 4 -> 9 removed (low similarity, until a keyframe is reached)"]),
    "edge_restored": ({"from": 4, "to": 9, "cause": "low_similarity", "cost": 3.0,
                       "keyframe": 5}, ["edge 4 -> 9 restored at cost 3", "low similarity"]),
    "unreachable": ({"keyframe": 4, "cost": 0.4012, "goal": 150,
                     "reason": "goal node 150 cannot be reached from node 4: no path leads"},
                    ["localized at node 4 (cost 0.4)", "goal node 150 cannot be reached"]),
    "manoeuvre": ({"keyframe": 5, "why": "turned", "distance_m": 1.234, "bearing_deg": -24.6,
                   "heading_deg": 84.0, "commands": ["left", "left", "forward", "forward 0.10",
                                                     "right"]},
                  ["manoeuvre onto node 5 (turned 84 deg from the robot, 1.23 m away)",
                   "left x2, forward, forward 0.10, right"]),
    "replanned": ({"from": 4, "goal": 17, "path": [4, 5, 17], "cause": "obstacle",
                   "keyframe": 5}, ["replanned from node 4", "3 nodes to 17"]),
    "relocalizing": ({"reason": "no keyframe registered", "turn": 3, "action": "left"},
                     ["no keyframe registered", "turning left (turn 3)"]),
    "relocalize": ({"reason": "similarity below eps_nav", "failed_keyframe": 9,
                    "attempt": 2}, ["localizing again (attempt 2)", "similarity below"]),
    "finished": ({"keyframe": 17, "steps": 250, "initial_node": 3, "path_initial": [3, 17],
                  "path_final": [3, 17], "removed_edges": [[4, 9]]},
                 ["finished at keyframe 17"]),
    "stopped": ({"reason": "max_steps 3000 reached"}, ["stopped: max_steps 3000 reached"]),
    "stale": ({"inputs": ["registration", "policy"], "deadline_s": 1.2, "median_s": 0.548},
              ["waiting (no motion): registration, policy late", "1.2 s deadline",
               "usually 0.55 s"]),
    "resumed": ({"after_s": 2.3456}, ["inputs back after 2.3 s"]),
    "sensor_fault": ({"fault": "no contrast", "frames": 50},
                     ["holding still: no contrast (50 frames)"]),
    "guide": ({"keyframe": 5, "ok": True, "ahead_m": 1.24, "right_m": -0.31, "yaw_deg": 12.0},
              ["keyframe 5: 1.24 m ahead", "-0.31 m right", "12 deg"]),
    "waiting": ({"reason": "map map-room of 35 nodes"},
                ["waiting for a goal (map map-room of 35 nodes)"]),
    "goal_rejected": ({"goal": 99, "reason": "not a node of map 'map-room' (0..34)"},
                      ["goal 99 rejected: not a node of map 'map-room' (0..34)"]),
    "view_candidate": ({"place": 12, "view": 40, "similarity": 0.8712, "inliers": 96,
                        "distance_m": 0.114},
                       ["node 12 looks changed (similarity 0.87, 96 inliers, 0.11 m away)"]),
}
REPR = re.compile(r"\{'|\[np\.|np\.|array\(|\bdict\(")


def test_every_event_kind_of_the_schema_has_an_example() -> None:
    kinds = SCHEMAS["topnav.Event"].fields["event"].choices
    assert set(EXAMPLES) == set(kinds)


@pytest.mark.parametrize("kind", sorted(EXAMPLES))
def test_an_event_reads_as_one_short_line(kind: str) -> None:
    detail, words = EXAMPLES[kind]
    # Through the codec, as a task receives it (numpy scalars become plain numbers there).
    payload = encode("topnav.Event", seq=247, event=kind,
                     detail={k: float(v) if isinstance(v, np.floating) else v
                             for k, v in {**detail, "run": "abc"}.items()})
    line = describe_event(decode(payload, "topnav.Event"))
    assert line.startswith("step 247  "), line
    for word in words:
        assert word in line, (word, line)
    assert "\n" not in line and len(line) < 120 and not REPR.search(line), line
    assert "abc" not in line  # the run id is for tasks, not for people


def test_a_numpy_detail_and_the_other_resumed_and_a_failed_guide() -> None:
    recovery = {"seq": 3, "event": "recovery", "detail": EXAMPLES["recovery"][0]}
    assert describe_event(recovery) == "step 3  low similarity 0.74 at node 77 -> continue"
    assert "good again after 4 frames" in describe_event(
        {"seq": 1, "event": "resumed", "detail": {"after_frames": 4}})
    assert "not registered" in describe_event(
        {"seq": 1, "event": "guide", "detail": {"keyframe": 2, "ok": False}})
    # A first wait has no latency measured yet: the deadline alone.
    assert describe_event({"seq": 0, "event": "stale", "detail": {
        "inputs": ["obstacle"], "deadline_s": 10.0, "median_s": None}}) == (
        "step 0  waiting (no motion): obstacle late over the 10 s deadline")



def test_a_start_on_another_camera_says_so_on_its_line() -> None:
    line = "the camera 256x256 (fx 182.8, ...) is not the map's 256x256 (fx 128.0, ...)"
    started = {"seq": 0, "event": "started", "detail": {
        **EXAMPLES["started"][0], "camera_change": line}}
    assert describe_event(started) == (
        f"step 0  started: 42 keyframes, driver navigator, goal node 17, eps_nav 0.75; {line}")

def test_an_event_without_the_detail_its_kind_carries_is_shown_as_it_is() -> None:
    # The live viewer formats whatever the bus carries (another planner's events, strays).
    assert event_text({"event": "finished", "detail": {}}) == "finished"
    assert event_text({"event": "edge_removed", "detail": {"from": 3, "run": "r1"}}) == (
        "edge_removed: from 3")
