"""The navigation state machine (A5, paper 4.3.3-4.3.4): every rule on crafted inputs."""

from __future__ import annotations

import dataclasses
import math

import networkx as nx
import numpy as np
import pytest
from conftest import cam_world

from topnav.navigation.navigator import (
    FINISH_MIN_INLIERS,
    FULL_TURN,
    NO_MOTION,
    RESTORED_EDGE_COST,
    Decision,
    FrameInputs,
    Navigator,
    manoeuvre,
)
from topnav.navigation.routing import shortest_path
from topnav.params import D_STEP_M, THETA_STEP_DEG
from topnav.perception import geometry
from topnav.perception.registration import RelativePose


def seen(key: tuple, obs: tuple = (0.0, 0.0, 0.0)) -> RelativePose:
    T = np.linalg.inv(cam_world(*key)) @ cam_world(*obs)
    R, t = T[:3, :3], T[:3, 3]
    return RelativePose(R, t, geometry.quat_from_matrix(R), 0.02, 100, 80, True, "")


AHEAD = seen((1.0, 0.0, 0.0))
ON_IT = seen((0.1, 0.0, 0.0))  # within finish_radius_m: a finish the pose agrees with
# Right-front of the robot, looking further right (not so far that it takes a manoeuvre).
TO_RIGHT = seen((0.5, -0.5, -math.radians(40)))
TO_LEFT = seen((0.5, 0.5, math.radians(40)))
FAILED = RelativePose.failed(4, 0, "too few matches")


class Run:
    """Feeds frames with increasing seq to a Navigator."""

    def __init__(self, nav: Navigator) -> None:
        self.nav, self.seq = nav, 0

    def __call__(self, action: str | None = "forward", registration=AHEAD,
                 similarity: float | None = 0.95, obstacle: bool = False,
                 bumped: bool = False, turn_away: str | None = None) -> Decision:
        self.seq += 1
        return self.nav.step(FrameInputs(seq=self.seq, registration=registration, action=action,
                                         probs=None, similarity=similarity, obstacle=obstacle,
                                         bumped=bumped, turn_away=turn_away))


def names(d: Decision) -> list[str]:
    return [name for name, _ in d.events]


@pytest.fixture()
def graph() -> nx.DiGraph:
    G = nx.DiGraph()
    G.add_edges_from([(0, 1), (1, 2), (2, 3), (1, 4), (4, 5), (5, 3)])
    return G


def test_follows_proposals_and_finishes() -> None:
    run = Run(Navigator([7, 8, 9]))
    assert run.nav.active_keyframe == 7 and run.nav.previous_keyframe is None
    for action in ("left", "forward", "right"):
        d = run(action)
        assert (d.command, d.done, d.keyframe, d.events) == (action, False, 7, [])
    d = run("update")
    assert d.command == "update" and d.keyframe == 8 and not d.done
    assert d.events == [("keyframe", {"keyframe": 8, "index": 1})]
    assert run.nav.previous_keyframe == 7
    run("update")
    d = run("update", registration=ON_IT)  # on the last keyframe: finish
    assert d.command == "finish" and d.done and d.keyframe == 9 and "last keyframe" in d.reason
    assert d.events == []
    again = run("forward")
    assert again.command is None and again.done  # done stays done, no motion


def test_a_turn_that_undoes_the_last_one_goes_forward() -> None:
    run = Run(Navigator([0, 1]))
    assert run("left").command == "left"
    d = run("right")  # would swing back to the previous heading
    assert d.command == "forward"
    assert d.events == [("recovery", {"cause": "oscillation", "action": "forward",
                                      "keyframe": 0})]
    assert run("right").command == "right"  # after forward, a turn is followed again
    assert run("right").command == "right"  # the same turn twice is no oscillation
    assert run("left").command == "forward"


def test_finish_proposal_before_the_end_only_advances() -> None:
    run = Run(Navigator([0, 1]))
    d = run("finish")
    assert d.command == "update" and d.keyframe == 1 and not d.done
    assert run("finish", registration=ON_IT).command == "finish"


def test_a_finish_the_pose_contradicts_is_a_failed_registration() -> None:
    # The MLP says update on the goal keyframe while the pose puts it 1 m away: one of the
    # two is wrong and finishing cannot be undone, so the robot searches instead.
    run = Run(Navigator([0, 1], finish_radius_m=0.5))
    run("update")
    d = run("update", registration=TO_LEFT)
    assert d.command == "left" and not d.done
    (name, detail), = d.events
    assert name == "recovery" and detail["cause"] == "registration_failed"
    assert "0.71 m away (over finish_radius_m 0.5)" in detail["reason"]
    assert run("update", registration=ON_IT).command == "finish"


def test_at_the_goal_a_step_that_brings_the_robot_no_closer_is_a_finish() -> None:
    # A turn in place brings the robot no closer, nor does a forward onto a keyframe beside
    # it: near the goal keyframe on a strong registration, either is a finish. A forward that
    # a whole step would carry past the keyframe is shortened to the keyframe.
    ahead_02, beside_02 = seen((0.2, 0.0, 0.0)), seen((0.0, -0.2, 0.0))
    just_ahead = seen((0.005, 0.0, 0.0))
    for action, pose, command, distance in (
            ("forward", ahead_02, "forward", 0.2),  # a step would end 0.05 m past it
            ("left", ahead_02, "left", None),  # may line up first (> 0.15 m)
            ("left", ON_IT, "finish", None),  # within goal_radius_m
            ("forward", ON_IT, "forward", 0.1),  # a step would end 0.15 m past it
            ("forward", just_ahead, "finish", None),  # 5 mm nearer is no step
            ("forward", beside_02, "finish", None),  # would end 0.32 m away
            ("update", ahead_02, "finish", None)):
        run = Run(Navigator([0, 1]))
        run("update")
        d = run(action, registration=pose)
        assert d.command == command, (action, pose.t)
        assert d.distance_m == pytest.approx(distance, abs=1e-6) if distance else \
            d.distance_m is None, (action, pose.t, d.distance_m)
        assert d.done == (command == "finish")
    assert "within goal_radius_m 0.15" in d.reason or "within finish_radius_m" in d.reason
    run = Run(Navigator([0, 1]))
    assert run("left", registration=ON_IT).command == "left"  # not the goal keyframe yet


def test_the_last_step_onto_the_goal_is_shortened_only_there_and_not_into_an_obstacle() -> None:
    ahead_04, ahead_015 = seen((0.4, 0.0, 0.0)), seen((0.15, 0.02, 0.0))
    run = Run(Navigator([0, 1]))
    d = run("forward", registration=ahead_015)  # not the goal keyframe: a whole step
    assert d.command == "forward" and d.distance_m is None
    run("update")
    d = run("forward", registration=ahead_04)  # out of finishing reach: a whole step
    assert d.command == "forward" and d.distance_m is None
    d = run("forward", registration=ahead_015)
    assert d.command == "forward" and d.distance_m == pytest.approx(0.15, abs=1e-6)
    d = run("forward", registration=ON_IT, obstacle=True)  # rule 1: never forward
    assert d.command != "forward" and d.distance_m is None
    d = run("forward", registration=seen((0.002, 0.003, 0.0)))
    assert d.command == "finish" and d.done


def test_at_the_goal_a_weak_registration_putting_it_beside_never_drives_a_forward_of_0_m(
        ) -> None:
    # Measured (variants, house seed 4): 15 inliers put the goal keyframe 0.1 m behind the
    # robot, the policy said forward, and the forward was shortened to 0 m: the view stayed
    # the same, the sensor watch took it for a frozen camera and held the robot 150 frames.
    weak = dataclasses.replace(seen((0.0, -0.2, 0.0)), inliers=FINISH_MIN_INLIERS - 1)
    run = Run(Navigator([0, 1]))
    run("update")
    d = run("forward", registration=weak)
    assert d.command in ("left", "right") and not d.done and d.distance_m is None
    (name, detail), = d.events
    assert name == "recovery" and detail["cause"] == "registration_failed"
    assert "brings the goal keyframe no nearer" in detail["reason"]
    ahead = dataclasses.replace(seen((0.15, 0.0, 0.0)), inliers=FINISH_MIN_INLIERS - 1)
    d = run("forward", registration=ahead)  # a weak one that gains is still driven to
    assert d.command == "forward" and d.distance_m == pytest.approx(0.15, abs=1e-6)


def drive(commands: list[tuple[str, float | None]], pose: tuple = (0.0, 0.0, 0.0)) -> tuple:
    """Where unicycle commands (command, distance_m) take the robot from ``pose`` (x, y,
    yaw): the sim's moves, a theta step per turn and a d step per whole forward."""
    x, y, yaw = pose
    for command, distance in commands:
        if command in ("left", "right"):
            yaw += math.radians(THETA_STEP_DEG) * (1 if command == "left" else -1)
        elif command == "forward":
            step = D_STEP_M if distance is None else distance
            x, y = x + step * math.cos(yaw), y + step * math.sin(yaw)
    return x, y, yaw


@pytest.mark.parametrize("key", [(1.2, 0.55, math.radians(-84)),  # the room's 26 -> 5
                                 (2.56, -0.28, math.radians(-136)),  # and its 9 -> 16
                                 (-0.24, 0.1, 0.0), (0.0, 0.19, 0.0), (0.5, -0.5, math.pi)])
def test_a_manoeuvre_ends_on_the_keyframe(key: tuple) -> None:
    commands = manoeuvre(seen(key))
    x, y, yaw = drive(commands)
    far = math.hypot(key[0], key[1])
    # Whole turns leave at most half a theta step off the keyframe's bearing and heading.
    half = math.radians(THETA_STEP_DEG / 2)
    assert math.hypot(x - key[0], y - key[1]) <= far * math.sin(half) + 1e-9
    assert abs(math.remainder(yaw - key[2], math.tau)) <= half + 1e-9
    assert all(c == "forward" or d is None for c, d in commands)
    assert sum(c != "forward" for c, _ in commands) <= FULL_TURN  # never a needless circle


def test_a_keyframe_turned_away_is_driven_to_by_a_manoeuvre_whatever_the_view(graph) -> None:
    turned = seen((1.2, 0.55, math.radians(-84)))
    run = Run(Navigator([0, 1, 2], graph=graph, low_similarity_frames=1))
    run("update")
    d = run("left", registration=turned)
    (name, detail), = d.events
    assert name == "manoeuvre" and detail["why"] == "turned" and detail["keyframe"] == 1
    assert detail["heading_deg"] == pytest.approx(84.0, abs=0.1)
    driven = [(d.command, d.distance_m)]
    while len(driven) < len(detail["commands"]):  # the view on the way counts for nothing
        d = run("left", registration=FAILED, similarity=0.1)
        assert d.events == [] and not d.done and d.keyframe == 1
        driven.append((d.command, d.distance_m))
    assert driven == manoeuvre(turned)
    assert math.hypot(*np.subtract(drive(driven)[:2], (1.2, 0.55))) < 0.15
    d = run("right", registration=turned)  # the rules again, and no second manoeuvre
    assert d.command == "right" and d.events == []
    assert run("update").keyframe == 2
    d = run("left", registration=turned)  # the next keyframe gets its own
    assert names(d) == ["manoeuvre"]


def test_a_manoeuvre_never_drives_into_an_obstacle(graph) -> None:
    run = Run(Navigator([0, 1, 2], graph=graph))
    run("update")
    d = run("forward", registration=seen((2.0, 0.0, math.radians(-90))))
    assert names(d) == ["manoeuvre"] and d.command == "forward"  # straight ahead: drive first
    d = run("forward", obstacle=True, turn_away="left")  # its next forward is blocked
    assert d.command == "left" and names(d) == ["recovery"]  # rule 1's turn away
    assert d.events[0][1]["cause"] == "obstacle"
    assert names(run("forward", registration=AHEAD)) == []  # the manoeuvre is over


def test_a_goal_passed_is_driven_back_to_once_then_stops_for_localizing_again(graph) -> None:
    past = seen((-0.5, 0.0, 0.0))  # the goal keyframe half a metre behind, same heading
    run = Run(Navigator([2, 3], graph=graph))
    run("update")
    d = run("update", registration=past)
    (name, detail), = d.events
    assert name == "manoeuvre" and detail["why"] == "passed"
    driven = [(d.command, d.distance_m)]
    while len(driven) < len(detail["commands"]):
        d = run("forward", registration=FAILED)
        driven.append((d.command, d.distance_m))
    assert math.hypot(*np.subtract(drive(driven)[:2], (-0.5, 0.0))) < 0.01
    d = run("update", registration=past)  # passed again: localize again
    assert d.done and d.relocalize and d.command is None and "passed the goal keyframe 3" \
        in d.reason
    run = Run(Navigator([2, 3]))  # no map: driven back to all the same
    run("update")
    assert names(run("update", registration=past)) == ["manoeuvre"]


def test_a_goal_beside_the_robot_is_driven_to_not_turned_towards() -> None:
    # Measured (random suite, apartment task 28): 0.19 m beside the goal the policy turned
    # left 70 deg, the view turned away with it and the similarity failed.
    beside = seen((-0.05, 0.19, 0.0))
    run = Run(Navigator([0, 1]))
    run("update")
    d = run("left", registration=beside)
    (name, detail), = d.events
    assert name == "manoeuvre" and detail["why"] == "beside"
    assert run("forward", registration=seen((0.2, 0.0, 0.0))).events == []  # once
    run = Run(Navigator([0, 1]))
    run("update")
    d = run("forward", registration=beside)  # a forward there gains nothing: a finish
    assert d.command == "finish"


def test_a_finish_on_a_weak_registration_is_a_failed_registration() -> None:
    weak = dataclasses.replace(ON_IT, inliers=FINISH_MIN_INLIERS - 1)
    run = Run(Navigator([0, 1]))
    run("update")
    for action in ("update", "left"):
        d = run(action, registration=weak)
        assert not d.done
    assert "inliers" in run("update", registration=weak).events[0][1]["reason"]
    assert run("update", registration=ON_IT).command == "finish"


# --------------------------------------------------------------------------- obstacles


def test_obstacle_without_map_holds_then_stops() -> None:
    run = Run(Navigator([0, 1], max_blocked=3))
    for count in (1, 2, 3):
        d = run("forward", obstacle=True)
        assert d.command == NO_MOTION and not d.done and d.command != "forward"
        assert d.events == [("recovery", {"cause": "obstacle", "action": "hold",
                                          "keyframe": 0, "count": count})]
    d = run("forward", obstacle=True)
    assert d.command is None and d.done and "obstacle" in d.reason


def test_obstacle_only_vetoes_forward_and_clears() -> None:
    run = Run(Navigator([0, 1], max_blocked=2))
    assert run("left", obstacle=True).command == "left"
    assert run("update", obstacle=True).command == "update"
    run("forward", obstacle=True)
    run("forward", obstacle=True)
    assert run("forward").command == "forward"  # the obstacle cleared: the count restarts
    assert run("forward", obstacle=True).command == NO_MOTION


def test_bump_counts_as_an_obstacle() -> None:
    run = Run(Navigator([0, 1]))
    d = run("forward", bumped=True)
    assert d.command == NO_MOTION and d.events[0][1]["cause"] == "bumped"
    assert run("right", bumped=True).command == "right"


def test_obstacle_with_map_removes_edge_and_replans(graph: nx.DiGraph) -> None:
    path = shortest_path(graph, 0, 3)
    assert path == [0, 1, 2, 3]
    run = Run(Navigator(path, graph=graph))
    run("update")  # reached 0, heading to 1
    run("update")  # reached 1, heading to 2
    assert run.nav.active_keyframe == 2
    d = run("forward", obstacle=True)
    assert d.command == NO_MOTION and not d.done
    assert names(d) == ["recovery", "edge_removed", "replanned"]
    assert d.events[1][1] == {"from": 1, "to": 2, "cause": "obstacle", "existed": True,
                              "restorable": False}
    assert d.events[2][1]["path"] == [1, 4, 5, 3]
    assert d.keyframe == 4 and run.nav.path == [1, 4, 5, 3] and run.nav.previous_keyframe == 1
    assert not run.nav.graph.has_edge(1, 2)
    assert graph.has_edge(1, 2)  # the caller's map is untouched
    # the next frame is registered against keyframe 4 and followed to the goal
    assert run("forward").keyframe == 4
    run("update")
    run("update")
    assert run("update", registration=ON_IT).command == "finish"


def test_a_grazing_obstacle_is_turned_away_from_then_passed(graph: nx.DiGraph) -> None:
    run = Run(Navigator([0, 1, 2, 3], graph=graph))
    run("update")
    run("update")
    d = run("forward", obstacle=True, turn_away="right")
    assert d.command == "right" and not d.done
    assert d.events == [("recovery", {"cause": "obstacle", "action": "right", "keyframe": 2,
                                      "count": 1})]
    assert run.nav.graph.has_edge(1, 2)  # no edge removed
    # The policy turns back: a forward past the corner, which the frame's test lets through.
    d = run("left")
    assert d.command == "forward" and names(d) == ["recovery"]
    # Blocked again right after a turn away: no second one in a row, the edge is removed.
    run("forward", obstacle=True, turn_away="right")
    d = run("forward", obstacle=True, turn_away="right")
    assert d.command == NO_MOTION and names(d) == ["recovery", "edge_removed", "replanned"]


def test_turns_away_are_bounded_per_keyframe_and_a_bump_takes_none(graph: nx.DiGraph) -> None:
    run = Run(Navigator([0, 1, 2, 3], graph=graph))
    run("update")
    run("update")
    for _ in range(2):  # MAX_SIDESTEPS, with a forward between them
        assert run("forward", obstacle=True, turn_away="left").command == "left"
        assert run("forward").command == "forward"
    d = run("forward", obstacle=True, turn_away="left")
    assert d.command == NO_MOTION and "edge_removed" in names(d)
    # On the new active keyframe the count starts again; a bump (no depth) never turns away.
    assert run.nav.active_keyframe == 4
    assert run("forward", obstacle=True, turn_away="left").command == "left"
    assert run("forward").command == "forward"
    d = run("forward", bumped=True, turn_away="left")
    assert d.command is None and d.events[1][1]["cause"] == "bumped"  # 1 -> 4 gone: no path
    # Without a map the same: the turn first, then the hold.
    run = Run(Navigator([0, 1]))
    assert run("forward", obstacle=True, turn_away="right").command == "right"
    assert run("forward", obstacle=True, turn_away="right").command == NO_MOTION


def test_obstacle_with_map_and_no_alternative_stops(graph: nx.DiGraph) -> None:
    run = Run(Navigator([0, 1, 2, 3], graph=graph))
    run("update")
    run("update")
    run("forward", obstacle=True)  # 1 -> 2 removed, now heading to 4
    d = run("forward", obstacle=True)  # 1 -> 4 removed: 1 has no way to 3
    assert d.done and d.command is None and "no path" in d.reason
    assert names(d) == ["recovery", "edge_removed"]


def test_recovery_before_the_first_keyframe_asks_to_localize(graph: nx.DiGraph) -> None:
    run = Run(Navigator([0, 1, 2, 3], graph=graph))
    d = run("forward", obstacle=True)
    assert d.done and d.command is None and "localize again" in d.reason
    assert names(d) == ["recovery"]


def test_max_recoveries(graph: nx.DiGraph) -> None:
    run = Run(Navigator([0, 1, 2, 3], graph=graph, max_recoveries=1))
    run("update")
    run("update")
    assert run("forward", obstacle=True).command == NO_MOTION
    d = run("forward", obstacle=True)
    assert d.done and "more than 1 recoveries" in d.reason


# --------------------------------------------------------------------------- similarity


def test_low_similarity_with_map_recovers(graph: nx.DiGraph) -> None:
    run = Run(Navigator([0, 1, 2, 3], graph=graph, eps_nav=0.84))
    run("update")
    run("update")
    assert run("forward", similarity=0.841).command == "forward"
    d = run("left", similarity=0.83)
    assert d.command == NO_MOTION and d.keyframe == 4
    assert d.events[0] == ("recovery", {"cause": "low_similarity", "action": "replan",
                                        "keyframe": 2, "count": 1, "similarity": 0.83})
    assert d.events[1][1]["cause"] == "low_similarity"


def test_low_similarity_with_map_waits_for_a_streak(graph: nx.DiGraph) -> None:
    run = Run(Navigator([0, 1, 2, 3], graph=graph, eps_nav=0.84, low_similarity_frames=3))
    run("update")
    run("update")
    for _ in range(2):  # two frames below eps_nav: followed, reported as "continue"
        d = run("forward", similarity=0.8)
        assert d.command == "forward"
        assert d.events[0][1]["action"] == "continue"
    assert run("forward", similarity=0.9).events == []  # the streak is broken
    run("forward", similarity=0.8)
    run("forward", similarity=0.8)
    d = run("left", similarity=0.8)  # the third in a row: recovery
    assert d.command == NO_MOTION and d.events[0][1]["action"] == "replan"
    with pytest.raises(ValueError, match="low_similarity_frames"):
        Navigator([0, 1], low_similarity_frames=0)


def test_low_similarity_before_the_first_keyframe_follows_the_registration(
        graph: nx.DiGraph) -> None:
    # No edge to disconnect yet (the robot was just localized on keyframe 0): the frame is
    # followed; once on the edge 0 -> 1 the same similarity recovers.
    run = Run(Navigator([0, 1, 2, 3], graph=graph, eps_nav=0.84, max_lost=3))
    d = run("forward", similarity=0.5)
    assert d.command == "forward" and d.events[0][1]["action"] == "continue"
    assert run("update", similarity=0.5).command == "update"
    d = run("forward", similarity=0.5)
    assert d.command is None and d.done and d.relocalize  # no path once 0 -> 1 is removed
    assert names(d) == ["recovery", "edge_removed"]
    # A streak of max_lost frames before the first keyframe: localize again.
    run = Run(Navigator([0, 1, 2, 3], graph=graph, eps_nav=0.84, max_lost=3))
    run("left", similarity=0.5)
    run("left", similarity=0.5)
    assert run("left", similarity=0.9).command == "left"  # counted in all, not in a row
    d = run("left", similarity=0.5)
    assert d.done and d.relocalize and "in 3 frames before reaching the first keyframe 0" in (
        d.reason)


def test_oscillation_in_front_of_an_obstacle_is_a_blocked_forward(graph: nx.DiGraph) -> None:
    run = Run(Navigator([0, 1]))
    assert run("left").command == "left"
    d = run("right", obstacle=True)  # never forward; without a map: hold
    assert d.command == NO_MOTION and names(d) == ["recovery", "recovery"]
    assert [e[1]["cause"] for e in d.events] == ["oscillation", "obstacle"]
    assert run("left", bumped=True).command == "left"  # after the hold: no oscillation
    assert run("right").command == "forward"  # the way is clear: the usual rule
    run = Run(Navigator([0, 1, 2, 3], graph=graph))
    run("update")
    run("update")
    run("left")
    d = run("right", obstacle=True)  # with a map: edge 1 -> 2 is removed, 1 -> 4 taken
    assert d.command == NO_MOTION and d.keyframe == 4 and "edge_removed" in names(d)


def test_obstacle_is_checked_before_similarity(graph: nx.DiGraph) -> None:
    run = Run(Navigator([0, 1, 2, 3], graph=graph))
    run("update")
    run("update")
    d = run("forward", similarity=0.1, obstacle=True)
    assert d.events[0][1]["cause"] == "obstacle"


def test_low_similarity_without_map_continues_then_stops() -> None:
    run = Run(Navigator([0, 1], eps_nav=0.84, max_lost=3))
    d = run("right", similarity=0.5)
    assert d.command == "right"
    assert d.events == [("recovery", {"cause": "low_similarity", "action": "continue",
                                      "keyframe": 0, "similarity": 0.5, "count": 1})]
    run("forward", similarity=0.5)
    assert run("forward", similarity=0.9).events == []  # streak broken
    run("forward", similarity=0.5)
    run("forward", similarity=0.5)
    d = run("forward", similarity=0.5)
    assert d.done and d.command is None and "similarity" in d.reason
    assert Run(Navigator([0, 1]))("forward", similarity=None).command == "forward"


# --------------------------------------------------------------------------- registration


def test_failed_registration_turns_towards_the_keyframe() -> None:
    run = Run(Navigator([0, 1, 2], max_registration_failures=5))
    run("right", registration=TO_RIGHT)
    for count in (1, 2, 3):
        d = run("forward", registration=FAILED)  # the proposal of a failed pose is not used
        assert d.command == "right" and not d.done
        assert d.events == [("recovery", {"cause": "registration_failed", "action": "right",
                                          "keyframe": 0, "count": count,
                                          "reason": "too few matches"})]
    run("left", registration=TO_LEFT)
    assert run(None, registration=None).command == "left"
    run("update", registration=TO_LEFT)  # new keyframe: its direction is unknown -> left
    assert run("forward", registration=FAILED).command == "left"


def test_search_keeps_its_direction_for_the_streak() -> None:
    run = Run(Navigator([0, 1]))
    run("left", registration=TO_RIGHT)
    assert [run("forward", registration=FAILED).command for _ in range(4)] == ["right"] * 4


def test_failed_registrations_stop_without_map() -> None:
    run = Run(Navigator([0, 1], max_registration_failures=3))
    run(registration=FAILED)
    run(registration=FAILED)
    d = run(registration=FAILED)
    assert d.done and d.command is None
    assert "failed 3 times" in d.reason and "too few matches" in d.reason


def test_failed_registrations_recover_with_map(graph: nx.DiGraph) -> None:
    run = Run(Navigator([0, 1, 2, 3], graph=graph, max_registration_failures=2))
    run("update")
    run("update")
    run(registration=FAILED)
    d = run(registration=FAILED)
    assert d.command == NO_MOTION and d.keyframe == 4
    assert names(d) == ["recovery", "edge_removed", "replanned"]
    assert d.events[0][1]["cause"] == "registration_failed"


def test_ok_registration_without_proposal_stops() -> None:
    d = Run(Navigator([0, 1]))(None)
    assert d.done and d.command is None and "no policy proposal" in d.reason


# --------------------------------------------------------------------------- the machine itself


def test_stop_and_step_limit() -> None:
    run = Run(Navigator([0, 1], max_steps=2))
    run()
    run()
    d = run()
    assert d.done and d.command is None and "step limit" in d.reason
    nav = Navigator([0, 1])
    Run(nav)()
    d = nav.stop("registration of frame 2 missed the deadline")
    assert (d.command, d.done, d.seq, d.keyframe) == (None, True, 1, 0)
    assert nav.done and "deadline" in nav.reason


def test_inputs_are_checked() -> None:
    run = Run(Navigator([0, 1]))
    run()
    with pytest.raises(ValueError, match="seq 1"):
        run.nav.step(FrameInputs(seq=1, registration=AHEAD, action="forward"))
    with pytest.raises(ValueError, match="policy action"):
        run("jump")


def test_constructor_checks(graph: nx.DiGraph) -> None:
    with pytest.raises(ValueError, match="at least one"):
        Navigator([])
    with pytest.raises(ValueError, match="goal"):
        Navigator([0, 1], goal=5)
    with pytest.raises(ValueError, match="not in the map"):
        Navigator([0, 9], graph=graph)
    with pytest.raises(ValueError, match="edges missing"):
        Navigator([0, 2, 3], graph=graph)
    with pytest.raises(ValueError, match="max_blocked"):
        Navigator([0], max_blocked=0)
    assert Navigator([0, 1, 2, 3], graph=graph, goal=3).goal == 3


def test_no_keyframe_reached_for_too_long_recovers_or_relocalizes(graph) -> None:
    # Turning in place with an ok registration now and then resets every other counter.
    run = Run(Navigator([0, 1, 2, 3], graph=graph, max_steps_per_keyframe=5))
    run("update")  # keyframe 1 active, 0 -> 1 the edge
    for _ in range(5):
        assert run("left").command == "left"
    d = run("left")
    assert names(d)[:2] == ["recovery", "edge_removed"] and d.events[0][1]["cause"] == (
        "no_progress")
    first = Run(Navigator([0, 1], graph=graph, max_steps_per_keyframe=3))
    for _ in range(3):
        first("left")
    d = first("left")
    assert d.command is None and d.relocalize and "not reached in 3 frames" in d.reason


# --------------------------------------------------------------------------- edge restoration


def test_an_edge_removed_for_its_view_comes_back_once_the_robot_gets_on(
        graph: nx.DiGraph) -> None:
    graph.edges[1, 2]["similarity"] = 0.91
    run = Run(Navigator([0, 1, 2, 3], graph=graph))
    run("update")
    run("update")  # reached 1, heading to 2
    d = run("forward", similarity=0.5)
    assert names(d) == ["recovery", "edge_removed", "replanned"]
    assert d.events[1][1]["restorable"] and not run.nav.graph.has_edge(1, 2)
    assert run.nav.suspended == {(1, 2): ({"similarity": 0.91}, "low_similarity")}
    d = run("update")  # reached 4 on the new path: the replan worked
    assert names(d) == ["keyframe", "edge_restored"]
    assert d.events[1] == ("edge_restored", {"from": 1, "to": 2, "cause": "low_similarity",
                                             "cost": RESTORED_EDGE_COST, "keyframe": 4})
    assert run.nav.graph.edges[1, 2] == {"similarity": 0.91, "cost": RESTORED_EDGE_COST}
    assert run.nav.suspended == {} and "cost" not in graph.edges[1, 2]  # the caller's map


def test_an_obstacle_removal_stays_and_a_second_view_failure_stays(graph: nx.DiGraph) -> None:
    run = Run(Navigator([0, 1, 2, 3], graph=graph))
    run("update")
    run("update")
    d = run("forward", obstacle=True)
    assert not d.events[1][1]["restorable"] and run.nav.suspended == {}
    assert names(run("update")) == ["keyframe"] and not run.nav.graph.has_edge(1, 2)

    restored = graph.copy()
    restored.edges[1, 2]["cost"] = RESTORED_EDGE_COST  # came back after failing once
    run = Run(Navigator([0, 1, 2, 3], graph=restored,
                        max_registration_failures=1))
    run("update")
    run("update")
    d = run("forward", registration=FAILED)
    assert names(d) == ["recovery", "edge_removed", "replanned"]
    assert not d.events[1][1]["restorable"]
    assert names(run("update")) == ["keyframe"] and not run.nav.graph.has_edge(1, 2)


def test_a_corridor_of_look_alike_views_does_not_strip_the_map() -> None:
    # Two parallel routes 0..5 and 10..15 whose views look alike, joined each step both ways
    # (i -> 11 + i, 10 + i -> i + 1), both ending at the goal 6. Leaving every keyframe,
    # the first edge tried shows a view that differs; the replan around it works.
    G = nx.DiGraph()
    for i in range(5):
        G.add_edges_from([(i, i + 1), (10 + i, 11 + i), (i, 11 + i), (10 + i, i + 1)])
    G.add_edges_from([(5, 6), (15, 6)])
    run = Run(Navigator(shortest_path(G, 0, 6), graph=G))
    failed_from: set[int] = set()
    removed, d = 0, run("update")
    while not d.done:
        left = run.nav.previous_keyframe
        if left not in failed_from and left not in (5, 15):  # each is its one way to 6
            failed_from.add(left)
            d = run("forward", similarity=0.5)
            removed += "edge_removed" in names(d)
        else:
            d = run("update", registration=ON_IT)
    assert d.command == "finish" and removed >= 5, d.reason
    assert set(run.nav.graph.edges) == set(G.edges) and run.nav.suspended == {}
    costs = [c for *_, c in run.nav.graph.edges(data="cost", default=1)]
    assert costs.count(RESTORED_EDGE_COST) == removed  # every removal came back, dearer
