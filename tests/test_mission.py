"""The navigation task as a state machine (topnav.navigation.mission): A4 localization with top-k
candidates, turning in place to search, Dijkstra, the A5 navigator and relocalization."""

from __future__ import annotations

import math

import networkx as nx
import numpy as np
import pytest
from conftest import cam_world

from topnav.navigation.localize import localize
from topnav.navigation.mission import Mission, behind_obstacle
from topnav.navigation.navigator import FULL_TURN, NO_MOTION, Decision, FrameInputs
from topnav.perception import geometry
from topnav.perception.registration import RelativePose


def seen(key: tuple, obs: tuple = (0.0, 0.0, 0.0)) -> RelativePose:
    """T_key_obs of the keyframe at world pose ``key`` seen from the robot at ``obs``."""
    T = np.linalg.inv(cam_world(*key)) @ cam_world(*obs)
    R, t = T[:3, :3], T[:3, 3]
    return RelativePose(R, t, geometry.quat_from_matrix(R), 0.02, 100, 80, True, "")


NEAR = seen((0.5, 0.0, 0.0))  # A4 cost 0.5 / 0.25 = 2
ON_IT = seen((0.1, 0.0, 0.0))  # within finish_radius_m
AHEAD = seen((1.0, 0.0, 0.0))  # cost 4
TURNED = seen((0.5, 0.0, math.radians(30.0)))  # cost 2 + 3 = 5
BEHIND = seen((-1.0, 0.0, 0.0))  # not frontal
TO_RIGHT = seen((0.5, -0.5, -math.radians(40)))  # looking right, not so far as a manoeuvre
FAILED = RelativePose.failed(4, 0, "too few matches")
GOAL = 3
N = 8


def embeddings() -> np.ndarray:
    """Keyframe k's embedding points at 10 k degrees in a plane (2 * unit: not normalised)."""
    a = np.radians(10.0 * np.arange(N))
    return 2.0 * np.stack([np.cos(a), np.sin(a), np.zeros(N)], axis=1)


def at(deg: float) -> np.ndarray:
    return np.array([math.cos(math.radians(deg)), math.sin(math.radians(deg)), 0.0])


def make_graph() -> nx.DiGraph:
    """0 -> 1 -> 2 -> 3 and the detour 1 -> 4 -> 5 -> 3; 6 and 7 have no edges."""
    G = nx.DiGraph()
    G.add_nodes_from(range(N))
    G.add_edges_from([(0, 1), (1, 2), (2, 3), (1, 4), (4, 5), (5, 3)])
    return G


@pytest.fixture()
def graph() -> nx.DiGraph:
    return make_graph()


class Drive:
    """Feeds frames with increasing seq to a Mission."""

    def __init__(self, mission: Mission) -> None:
        self.mission, self.seq = mission, 0

    def localized(self, poses) -> Decision:
        self.seq += 1
        return self.mission.localized(self.seq, poses)

    def step(self, action: str | None = "forward", registration=AHEAD,
             similarity: float | None = 0.95, obstacle: bool = False) -> Decision:
        self.seq += 1
        return self.mission.step(FrameInputs(seq=self.seq, registration=registration,
                                             action=action, similarity=similarity,
                                             obstacle=obstacle))


def names(d: Decision) -> list[str]:
    return [name for name, _ in d.events]


# --------------------------------------------------------------------------- (a) map mode


def test_candidates_are_the_top_k_most_similar(graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph, top_k=3)
    # 22 deg: keyframes 2 (2 deg away), 3 (8), 1 (12), then 4 (18): the top 3, sorted
    assert m.candidates(at(22.0)) == [1, 2, 3]
    assert m.candidates(at(68.0)) == [5, 6, 7]
    assert Mission(embeddings(), GOAL, graph=graph, top_k=1).candidates(at(-50.0)) == [0]
    every = Mission(embeddings(), GOAL, graph=graph, top_k=0)
    assert every.candidates(at(22.0)) == list(range(N))
    assert every.candidates(None) == list(range(N))  # paper mode needs no embedding
    assert Mission(embeddings(), GOAL, graph=graph, top_k=N + 5).candidates(at(0)) == \
        list(range(N))
    with pytest.raises(ValueError, match="embedding"):
        m.candidates(None)


def test_candidate_ties_go_to_the_lowest_index(graph: nx.DiGraph) -> None:
    emb = embeddings()
    emb[6] = emb[2]  # a duplicated keyframe (two traversals of the same place)
    m = Mission(emb, GOAL, graph=graph, top_k=1)
    assert m.candidates(emb[2]) == [2]
    assert Mission(emb, GOAL, graph=graph, top_k=2).candidates(emb[2]) == [2, 6]


def test_before_localizing(graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph)
    assert m.localizing and m.navigator is None
    assert m.active_keyframe == GOAL and m.path == [] and m.steps == 0
    assert m.initial_node is None and m.path_initial == [] and m.removed_edges == []
    with pytest.raises(RuntimeError, match="localizing"):
        m.step(FrameInputs(seq=1, registration=AHEAD, action="forward"))


def test_localized_takes_the_cheapest_frontal_node_and_plans(graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph)
    poses = {0: AHEAD, 1: NEAR, 2: BEHIND, 4: FAILED, 5: TURNED, 6: None}
    assert localize(poses) == 1
    d = m.localized(7, poses)
    assert (d.seq, d.command, d.keyframe, d.done, d.reason) == (7, NO_MOTION, 1, False, "")
    assert d.events == [("localized", {"keyframe": 1, "cost": 2.0, "passed": False,
                                       "path": [1, 2, 3], "attempt": 0})]
    assert not d.relocalize
    assert not m.localizing
    assert m.path == [1, 2, 3] and m.initial_node == 1 and m.path_initial == [1, 2, 3]
    assert m.active_keyframe == 1 and m.navigator.graph is not None


def test_localization_ties_go_to_the_lowest_index(graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph)
    d = m.localized(1, {5: AHEAD, 0: AHEAD, 1: AHEAD})
    assert d.events[0][1]["keyframe"] == 0 and m.path == [0, 1, 2, 3]
    mirrored = Mission(embeddings(), GOAL, graph=graph)
    mirrored.localized(1, {4: seen((1.0, 0.2, 0.0)), 2: seen((1.0, -0.2, 0.0))})
    assert mirrored.initial_node == 2 and mirrored.path == [2, 3]


def test_a_near_tie_goes_to_the_lowest_index_as_in_localize(graph: nx.DiGraph) -> None:
    poses = {0: seen((1.0, 0.0, 0.0)), 4: seen((1.0 - 1e-12, 0.0, 0.0))}  # costs 4e-12 apart
    assert localize(poses) == 0
    m = Mission(embeddings(), GOAL, graph=graph)
    m.localized(1, poses)
    assert m.initial_node == 0


def test_localized_on_the_goal_finishes(graph: nx.DiGraph) -> None:
    drive = Drive(Mission(embeddings(), GOAL, graph=graph))
    drive.localized({GOAL: NEAR})
    assert drive.mission.path == [GOAL]
    d = drive.step("update", registration=ON_IT)
    assert d.command == "finish" and d.done


def test_follows_the_path_to_the_goal(graph: nx.DiGraph) -> None:
    drive = Drive(Mission(embeddings(), GOAL, graph=graph))
    drive.localized({0: NEAR})
    assert drive.step("forward").command == "forward"
    assert [drive.step("update").keyframe for _ in range(3)] == [1, 2, 3]
    d = drive.step("update", registration=ON_IT)
    assert d.command == "finish" and d.done and drive.mission.steps == 5
    assert drive.mission.removed_edges == [] and drive.mission.relocalizations == 0


# --------------------------------------------------------------------------- (b) search turns


def test_no_keyframe_registered_turns_then_stops(graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph, search_turns=3)
    for turn in (1, 2, 3):
        d = m.localized(turn, {1: FAILED, 2: None})
        assert (d.command, d.done, d.keyframe) == ("left", False, GOAL)
        assert d.events == [("relocalizing", {"reason": "no keyframe registered", "turn": turn,
                                              "action": "left"})]
        assert m.localizing
    d = m.localized(4, {})
    assert d.command is None and d.done and d.events == []
    assert d.reason == "cannot localize: no keyframe registered after turning 3 steps in place"
    assert not m.localizing and m.navigator is None and m.initial_node is None


def test_a_robot_past_a_keyframe_is_placed_there_and_drives_on_to_the_next(
        graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph)
    d = m.localized(1, {0: BEHIND, 6: FAILED})
    assert d.command == NO_MOTION and not m.localizing
    assert d.events == [("localized", {"keyframe": 0, "cost": 4.0, "passed": True,
                                       "path": [1, 2, 3], "attempt": 0})]
    assert m.initial_node == 0 and m.path == [1, 2, 3] and m.active_keyframe == 1
    # A frontal keyframe that is nearer wins, as in A4; one farther loses to the passed one.
    assert Mission(embeddings(), GOAL, graph=graph).localized(1, {0: BEHIND, 2: NEAR}).events[
        0][1]["keyframe"] == 2
    assert Mission(embeddings(), GOAL, graph=graph).localized(
        1, {1: BEHIND, 0: seen((1.5, 0.0, 0.0))}).events[0][1]["path"] == [2, 3]


def test_a_passed_keyframe_does_not_lead_on_into_what_stopped_the_robot(
        graph: nx.DiGraph) -> None:
    drive = Drive(Mission(embeddings(), GOAL, graph=graph, top_k=0))
    drive.localized({0: NEAR})
    drive.step("update")  # reached 0, heading to 1
    d = drive.step("forward", obstacle=True)  # 0 -> 1 blocked: no way on from 0
    assert names(d)[-1] == "relocalize" and drive.mission.localizing
    # Past 0 again, its path would go on to 1, the keyframe the obstacle kept it from.
    d = drive.localized({0: BEHIND})
    assert d.command == "left" and drive.mission.localizing
    # Where the watchdog says the way ahead is blocked, a passed keyframe leads through it.
    m = Mission(embeddings(), GOAL, graph=graph)
    d = m.localized(1, {0: BEHIND}, blocked_at_m=0.4)
    assert d.command == "left" and m.localizing
    assert m.localized(2, {0: BEHIND}).events[0][0] == "localized"


def test_a_goal_behind_the_robot_is_no_placement(graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph, search_turns=2)
    d = m.localized(1, {GOAL: BEHIND})
    assert d.command == "left" and m.localizing and d.events[0][1]["reason"] == (
        "no keyframe registered")


def test_along_a_route_a_passed_keyframe_goes_on_with_the_route() -> None:
    m = Mission(embeddings(), GOAL, route=[0, 1, 2, 3])
    m.localized(1, {1: BEHIND})
    assert m.initial_node == 1 and m.path == [2, 3]


def test_default_search_is_a_full_turn(graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph)
    commands = [m.localized(seq, {}).command for seq in range(1, FULL_TURN + 2)]
    assert commands == ["left"] * FULL_TURN + [None]
    assert FULL_TURN == 36


def test_turns_restart_after_localizing(graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph, search_turns=2)
    assert m.localized(1, {}).command == "left"
    assert m.localized(2, {}).command == "left"
    d = m.localized(3, {0: NEAR})
    assert d.command == NO_MOTION and d.events[0][0] == "localized"


FAR = seen((3.0, 0.0, 0.0))  # cost 12: above the default accept_cost (8)
FARTHER = seen((4.0, 0.0, 0.0))  # cost 16


def test_a_far_localization_is_taken_only_after_looking_around(graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph, search_turns=4)
    looks = [{0: FARTHER}, {1: FAR}, {0: FARTHER}, {}]  # the cheapest (12) at the 2nd heading
    decisions = [m.localized(seq, poses) for seq, poses in enumerate(looks, start=1)]
    assert [d.command for d in decisions] == ["left"] * 4 and m.localizing
    assert decisions[0].events[0][1]["reason"] == (
        "the nearest keyframe 0 is far (cost 16.0 > 8); looking around")
    # Back at the first heading after a full turn: 16 is not within the margin of 12 ...
    d = m.localized(5, {0: FARTHER})
    assert d.command == "left" and "turning back to the cheapest seen (12.0)" in (
        d.events[0][1]["reason"])
    # ... the second heading again (a little noisier) is.
    d = m.localized(6, {1: seen((3.3, 0.0, 0.0))})
    assert d.command == NO_MOTION and d.events[0][0] == "localized"
    assert d.events[0][1]["keyframe"] == 1 and m.path == [1, 2, 3]


def test_a_near_localization_is_taken_at_once(graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph, search_turns=4)
    d = m.localized(1, {0: NEAR, 1: FAR})
    assert d.command == NO_MOTION and d.events[0][1]["keyframe"] == 0


def test_looking_around_ends_after_a_second_turn_with_the_best_at_hand(
        graph: nx.DiGraph) -> None:
    # accept_cost 0: nothing is near enough; the costs drift up, so no heading matches the
    # first look within the margin, and after two full turns the robot takes what it sees.
    m = Mission(embeddings(), GOAL, graph=graph, search_turns=2, accept_cost=0.0)
    commands = [m.localized(seq, {0: seen((1.0 + seq, 0.0, 0.0))}).command
                for seq in range(1, 6)]
    assert commands == ["left"] * 4 + [NO_MOTION]
    assert m.path == [0, 1, 2, 3]


# --------------------------------------------------------------------------- (c) reachability


def test_a_frontal_node_without_path_is_skipped(graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph)
    d = m.localized(1, {6: NEAR, 7: NEAR, 4: AHEAD, 0: TURNED})  # 6 and 7 lead nowhere
    assert d.events == [("localized", {"keyframe": 4, "cost": 4.0, "passed": False,
                                       "path": [4, 5, 3], "attempt": 0})]
    assert m.initial_node == 4 and m.path == [4, 5, 3]


def test_a_far_start_without_a_path_looks_around_then_says_the_goal_is_unreachable(
        graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph, search_turns=1, accept_cost=1.0)
    d = m.localized(1, {7: NEAR, 6: AHEAD})  # cost 2 > accept_cost: not placed yet
    assert d.command == "left" and not d.done
    assert d.events == [("relocalizing", {
        "reason": "no path to the goal 3 from the keyframes [6, 7]", "turn": 1,
        "action": "left"})]
    d = m.localized(2, {7: NEAR})  # a full turn looked around: placed on 7
    assert d.done and d.command is None and names(d) == ["unreachable"]
    assert d.reason.startswith("goal node 3 cannot be reached from node 7")


def test_a_placed_start_without_a_path_stops_before_moving(graph: nx.DiGraph) -> None:
    graph.graph["memories"] = [{"first_node": 0, "last_node": 5},
                               {"first_node": 6, "last_node": 7}]
    graph.add_edge(6, 7)
    m = Mission(embeddings(), GOAL, graph=graph)
    d = m.localized(1, {6: NEAR, 7: AHEAD})
    reason = ("goal node 3 cannot be reached from node 6: no path leads from memory 1 (nodes "
              "6-7) to memory 0 (nodes 0-5), the goal's; the map's memories are not joined")
    assert d.done and d.command is None and d.reason == reason
    assert d.events == [("unreachable", {"keyframe": 6, "cost": 2.0, "goal": 3,
                                         "reason": reason})]
    assert m.initial_node is None and m.steps == 0


def test_a_placed_start_on_a_memory_cut_off_from_a_reachable_goal_looks_around_first(
        graph: nx.DiGraph) -> None:
    """Placed on memory 1 (6-7), which no path joins to the goal's memory 0; memory 2 (8)
    reaches memory 0, so another heading may show the way: a full turn before giving up."""
    graph.graph["memories"] = [{"first_node": 0, "last_node": 5},
                               {"first_node": 6, "last_node": 7}, {"first_node": 8,
                                                                    "last_node": 8}]
    graph.add_edge(6, 7)
    graph.add_edge(8, 1)
    m = Mission(np.vstack([embeddings(), embeddings()[:1]]), GOAL, graph=graph,
                search_turns=2)
    d = m.localized(1, {6: NEAR, 7: AHEAD})
    assert d.command == "left" and not d.done and names(d) == ["relocalizing"]
    d = m.localized(2, {8: NEAR})  # the other memory's keyframe, from which a path leads
    assert names(d) == ["localized"] and m.path[0] == 8 and m.path[-1] == GOAL


def test_a_placed_start_without_a_path_in_a_joined_map_looks_around_first(
        graph: nx.DiGraph) -> None:
    """Placed on a look-alike node from which the goal is out of reach, though its memory is
    the goal's: a kidnapped robot's first view may be wrong, so it turns a full turn before
    saying the goal is unreachable."""
    graph.graph["memories"] = [{"first_node": 0, "last_node": 7}]
    m = Mission(embeddings(), GOAL, graph=graph, search_turns=2)
    d = m.localized(1, {6: NEAR, 7: AHEAD})
    assert d.command == "left" and not d.done and names(d) == ["relocalizing"]
    d = m.localized(2, {6: NEAR})
    assert d.command == "left" and not d.done
    d = m.localized(3, {6: NEAR})  # a full turn: nothing with a path was seen
    assert d.done and d.command is None and names(d) == ["unreachable"]
    assert m.initial_node is None and m.steps == 0


def test_a_relocalization_without_a_path_turns_on(graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph, top_k=0)
    drive = Drive(m)
    drive.localized({2: NEAR})
    d = drive.step("forward", obstacle=True)  # before reaching 2: localize again
    assert m.localizing and names(d) == ["recovery", "relocalize"]
    d = drive.localized({6: NEAR})  # the edges removed may be what cut it off: look on
    assert d.command == "left" and names(d) == ["relocalizing"]


# --------------------------------------------------------------------------- (d) recovery


def test_recovery_then_relocalization_then_giving_up(graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph, top_k=0, max_relocalizations=2,
                search_turns=2)
    drive = Drive(m)
    drive.localized({0: NEAR})
    assert m.path == [0, 1, 2, 3]
    drive.step("update")  # reached 0, heading to 1
    drive.step("update")  # reached 1, heading to 2
    d = drive.step("forward", obstacle=True)  # 1 -> 2 blocked: replan around it
    assert d.command == NO_MOTION and not d.done and not d.relocalize
    assert names(d) == ["recovery", "edge_removed", "replanned"]
    assert m.removed_edges == [(1, 2)] and m.path == [1, 4, 5, 3] and m.active_keyframe == 4
    assert not m.localizing and m.relocalizations == 0

    d = drive.step("forward", obstacle=True)  # 1 -> 4 blocked too: no path from 1
    assert d.command == NO_MOTION and not d.done and d.keyframe == 4
    assert names(d) == ["recovery", "edge_removed", "relocalize"]
    assert d.events[-1] == ("relocalize", {
        "reason": "obstacle: no path from keyframe 1 to the goal 3 once edge 1 -> 4 is removed",
        "failed_keyframe": 4, "attempt": 1})
    assert m.localizing and m.relocalizations == 1
    assert m.removed_edges == [(1, 2), (1, 4)]
    assert not m.graph.has_edge(1, 2) and not m.graph.has_edge(1, 4)
    # the failed keyframe is excluded, and 2, which the obstacle blocked as well
    assert m.candidates(None) == [0, 1, 3, 5, 6, 7]
    with pytest.raises(RuntimeError, match="localizing"):
        drive.step()

    # 1 is the cheapest, but its edges are gone: the next cheapest with a path, 5
    d = drive.localized({1: NEAR, 5: AHEAD})
    assert d.events == [("localized", {"keyframe": 5, "cost": 4.0, "passed": False, "path": [5, 3],
                                       "attempt": 1})]
    assert m.path == [5, 3] and not m.navigator.graph.has_edge(1, 2)
    assert m.initial_node == 0 and m.path_initial == [0, 1, 2, 3]  # the first localization's

    d = drive.step("forward", obstacle=True)  # before reaching 5: nothing to remove
    assert names(d) == ["recovery", "relocalize"] and d.command == NO_MOTION
    assert d.events[-1][1]["failed_keyframe"] == 5 and d.events[-1][1]["attempt"] == 2
    assert m.localizing and m.relocalizations == 2
    assert m.candidates(None) == [0, 1, 3, 6, 7]  # no keyframe reached since 2 was blocked
    assert [drive.localized({}).command for _ in range(2)] == ["left", "left"]  # turns restart
    drive.localized({0: NEAR, 2: AHEAD})  # 0 -> 1 leads nowhere now
    assert m.path == [2, 3]

    d = drive.step("forward", obstacle=True)  # gives up a third time: the mission stops
    assert d.command is None and d.done
    assert d.reason == ("obstacle before reaching the first keyframe 2 of the path: no edge to "
                        "remove; localize again; gave up after 2 relocalizations")
    assert names(d) == ["recovery"]
    assert m.relocalizations == 2 and not m.localizing
    assert m.removed_edges == [(1, 2), (1, 4)]
    # the caller's map is never edited
    assert set(graph.edges) == set(make_graph().edges)


def test_relocalization_with_top_k_excludes_the_failed_keyframe(graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph, top_k=2)
    drive = Drive(m)
    drive.localized({2: NEAR})
    assert m.candidates(at(20.0)) == [1, 2]
    d = drive.step("forward", obstacle=True)
    assert d.events[-1] == ("relocalize", {
        "reason": "obstacle before reaching the first keyframe 2 of the path: no edge to "
                  "remove; localize again", "failed_keyframe": 2, "attempt": 1})
    assert m.candidates(at(20.0)) == [1, 3]  # 2 is left out, the next most similar is in
    assert m.removed_edges == []


def test_a_relocalization_in_front_of_an_obstacle_leaves_out_the_keyframes_behind_it(
        graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph, top_k=3)
    drive = Drive(m)
    drive.localized({1: NEAR})
    drive.step("update")  # reached 1, heading to 2
    assert names(drive.step("forward", obstacle=True)) == ["recovery", "edge_removed",
                                                           "replanned"]  # 1 -> 2: via 4
    d = drive.step("forward", obstacle=True)  # 1 -> 4 blocked too: no path from 1
    assert names(d) == ["recovery", "edge_removed", "relocalize"]
    assert d.events[-1][1]["failed_keyframe"] == 4
    # 2 was blocked as well: not a place to localize in front of the obstacle (nor is 4)
    assert m.candidates(at(20.0)) == [0, 1, 3]
    drive.localized({5: NEAR})
    drive.step("update")  # reached 5: the robot got on, 2 is a candidate again
    assert m.candidates(at(20.0)) == [1, 2, 3]


def test_low_similarity_and_failed_registrations_remove_edges(graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph, eps_nav=0.84,
                navigator_options={"max_registration_failures": 2})
    drive = Drive(m)
    drive.localized({1: NEAR})
    drive.step("update")  # reached 1, heading to 2
    d = drive.step("forward", similarity=0.5)  # lost on 1 -> 2
    assert names(d) == ["recovery", "edge_removed", "replanned"]
    assert d.events[1][1] == {"from": 1, "to": 2, "cause": "low_similarity", "existed": True,
                              "restorable": True}
    assert m.removed_edges == [(1, 2)] and m.path == [1, 4, 5, 3]
    d = drive.step("forward", registration=FAILED)  # search turn, not forward
    assert d.command == "left" and names(d) == ["recovery"]
    d = drive.step("forward", registration=FAILED)  # 1 -> 4 given up: no path from 1
    assert names(d) == ["recovery", "edge_removed", "relocalize"]
    assert d.events[0][1]["cause"] == "registration_failed"
    assert d.events[-1][1]["failed_keyframe"] == 4
    assert m.removed_edges == [(1, 2), (1, 4)]
    assert m.localizing and d.command == NO_MOTION and m.relocalizations == 1


def test_edges_suspended_before_a_relocalization_come_back_on_the_new_path(
        graph: nx.DiGraph) -> None:
    m = Mission(embeddings(), GOAL, graph=graph, top_k=0,
                navigator_options={"max_registration_failures": 1})
    drive = Drive(m)
    drive.localized({1: NEAR})
    drive.step("update")  # reached 1, heading to 2
    drive.step("forward", similarity=0.5)  # 1 -> 2 suspended, heading to 4
    d = drive.step("forward", registration=FAILED)  # 1 -> 4 suspended: no path from 1
    assert names(d)[-1] == "relocalize" and m.removed_edges == [(1, 2), (1, 4)]
    drive.localized({5: NEAR})
    d = drive.step("update")  # reached 5: both come back, dearer
    assert names(d) == ["keyframe", "edge_restored", "edge_restored"]
    assert m.removed_edges == [] and m.navigator.suspended == {}
    assert m.navigator.graph.edges[1, 2]["cost"] == m.navigator.graph.edges[1, 4]["cost"] > 1


def test_the_only_way_suspended_on_its_view_comes_back_before_giving_up() -> None:
    # 0 -> 1 -> 2 -> 3 (the goal) and 4 -> 1: 1 -> 2 is the only way into the goal's part.
    G = nx.DiGraph()
    G.add_nodes_from(range(N))
    G.add_edges_from([(0, 1), (1, 2), (2, 3), (4, 1)])
    m = Mission(embeddings(), GOAL, graph=G, top_k=0, search_turns=2)
    drive = Drive(m)
    drive.localized({1: NEAR})
    drive.step("update")  # reached 1, heading to 2
    d = drive.step("forward", similarity=0.5)  # 1 -> 2 suspended: no path left from 1
    assert names(d) == ["recovery", "edge_removed", "relocalize"]
    # Every heading of a turn shows keyframes, none with a path while 1 -> 2 is suspended.
    for _ in range(2):
        d = drive.localized({4: NEAR})
        assert d.command == "left"
    d = drive.localized({4: NEAR})  # instead of giving up: the edge comes back, dearer
    assert names(d) == ["edge_restored"] and d.command == NO_MOTION and not d.done
    assert m.removed_edges == [] and m.graph.edges[1, 2]["cost"] > 1
    d = drive.localized({4: NEAR})
    assert names(d) == ["localized"] and m.path == [4, 1, 2, 3]
    # Once only: with nothing suspended, the same dead end stops.
    m2 = Mission(embeddings(), GOAL, graph=G, top_k=0, search_turns=2)
    drive2 = Drive(m2)
    for _ in range(2):
        drive2.localized({6: NEAR})
    assert drive2.localized({6: NEAR}).done


# --------------------------------------------------------------------------- (e) memory mode


def test_memory_mode_localizes_on_the_route() -> None:
    m = Mission(embeddings()[:5], 4, route=range(5))
    assert m.graph is None and m.top_k == 0
    assert m.candidates(at(30.0)) == [0, 1, 2, 3, 4] and m.candidates(None) == [0, 1, 2, 3, 4]
    drive = Drive(m)
    d = drive.localized({2: NEAR, 0: AHEAD, 3: BEHIND})
    assert d.command == NO_MOTION and d.keyframe == 2
    assert d.events == [("localized", {"keyframe": 2, "cost": 2.0, "passed": False,
                                       "path": [2, 3, 4], "attempt": 0})]
    assert m.path == [2, 3, 4] and m.initial_node == 2 and m.path_initial == [2, 3, 4]
    assert m.navigator.graph is None
    d = drive.step("forward", obstacle=True)  # no map: hold, never relocalize
    assert d.command == NO_MOTION and names(d) == ["recovery"] and not m.localizing
    assert [drive.step("update", registration=ON_IT).command
            for _ in range(3)] == ["update", "update", "finish"]


def test_memory_mode_route_is_not_required_to_start_at_zero() -> None:
    m = Mission(embeddings(), 7, route=[3, 5, 7])
    assert m.candidates(at(0.0)) == [3, 5, 7]
    m.localized(1, {5: NEAR})
    assert m.path == [5, 7]


def test_memory_mode_without_localizing_starts_on_the_first_keyframe() -> None:
    m = Mission(embeddings()[:5], 4, route=range(5), localize=False)
    assert not m.localizing and m.path == [0, 1, 2, 3, 4]
    assert m.initial_node == 0 and m.path_initial == [0, 1, 2, 3, 4] and m.active_keyframe == 0
    d = m.step(FrameInputs(seq=1, registration=AHEAD, action="update"))
    assert d.command == "update" and d.keyframe == 1


def test_memory_mode_no_keyframe_registered_turns() -> None:
    m = Mission(embeddings()[:5], 4, route=range(5), search_turns=1)
    assert m.localized(1, {0: FAILED, 4: BEHIND}).command == "left"
    assert m.localized(2, {0: FAILED}).done


def test_constructor_errors(graph: nx.DiGraph) -> None:
    emb = embeddings()
    with pytest.raises(ValueError, match="either a map graph or a route"):
        Mission(emb, GOAL)
    with pytest.raises(ValueError, match="either a map graph or a route"):
        Mission(emb, GOAL, graph=graph, route=[0, 1, 2, 3])
    with pytest.raises(ValueError, match="goal node 42 is not in the map"):
        Mission(emb, 42, graph=graph)
    with pytest.raises(ValueError, match="goal 2 is not the last keyframe"):
        Mission(emb, 2, route=range(5))
    with pytest.raises(ValueError, match="localize=False needs a route"):
        Mission(emb, GOAL, graph=graph, localize=False)


# --------------------------------------------------------------------------- never drive blind


def test_never_forward_without_an_ok_registration(graph: nx.DiGraph) -> None:
    """Relocalization, search turns and registration failures: no "forward" is ever sent
    without an ok registration, even though the policy proposes it on every failed frame."""
    m = Mission(embeddings(), GOAL, graph=graph, top_k=0, max_relocalizations=2,
                search_turns=4, navigator_options={"max_registration_failures": 3})
    drive = Drive(m)
    decisions: list[Decision] = []
    failed_localizations = phase = 0
    for _ in range(200):
        if m.localizing:
            candidates = m.candidates(None)
            if failed_localizations < 2:  # two frames with every registration failed
                failed_localizations += 1
                d = drive.localized({k: FAILED for k in candidates})
            else:  # all frontal at one cost but the goal 3 and 6, 7 (the goal stays a
                # candidate after a failure on it, but here it is not in view): the lowest
                # with a path wins
                failed_localizations = phase = 0
                d = drive.localized({k: NEAR for k in candidates if k not in (GOAL, 6, 7)})
        elif phase == 0:
            phase += 1
            d = drive.step("update", registration=NEAR)  # reach the first keyframe
        elif phase == 1:
            phase += 1
            d = drive.step("left", registration=TO_RIGHT)  # the keyframe looked right
        else:
            d = drive.step("forward", registration=FAILED if m.steps % 2 else None)
        decisions.append(d)
        if d.done:
            break
    commands = [d.command for d in decisions]
    assert "forward" not in commands
    # per attempt: 2 search turns, localized, reached the first keyframe, the policy's left,
    # 2 search turns towards where the keyframe looked (right), then give up
    attempt = ["left", "left", NO_MOTION, NO_MOTION, "left", "right", "right"]
    assert commands == [*attempt, NO_MOTION, *attempt, NO_MOTION, *attempt, None]
    assert decisions[-1].done
    # Failed registrations suspend their edges: reaching 2 brings back 0 -> 1, reaching 0
    # brings back 2 -> 3, and 0 -> 1 failing a second time stays removed.
    assert decisions[-1].reason == ("registration_failed: no path from keyframe 0 to the goal 3 "
                                    "once edge 0 -> 1 is removed; gave up after 2 "
                                    "relocalizations")
    assert m.relocalizations == 2
    assert m.removed_edges == [(0, 1)]


# --------------------------------------------------------------------------- obstacles


def test_keyframes_behind_a_reported_obstacle_do_not_localize(graph: nx.DiGraph) -> None:
    """After an obstacle, the keyframes straight ahead beyond it cannot be driven to: the
    cheapest keyframe to the side is taken instead, or the robot turns when none is left."""
    ahead, aside = seen((1.0, 0.0, 0.0)), seen((1.2, 0.6, 0.0))
    assert behind_obstacle(ahead, 0.5) and not behind_obstacle(ahead, 1.5)
    assert not behind_obstacle(aside, 0.5)
    m = Mission(embeddings(), GOAL, graph=graph, top_k=0)
    d = m.localized(7, {1: ahead, 4: aside}, blocked_at_m=0.5)
    assert m.initial_node == 4 and d.command == NO_MOTION
    m = Mission(embeddings(), GOAL, graph=graph, top_k=0)
    assert m.localized(7, {1: ahead, 4: aside}).events[0][1]["keyframe"] == 1  # not blocked
    m = Mission(embeddings(), GOAL, graph=graph, top_k=0)
    d = m.localized(7, {1: ahead}, blocked_at_m=0.5)
    assert d.command == "left" and m.localizing


def test_a_keyframe_beside_the_robot_is_taken_only_after_looking_around(graph) -> None:
    # 0.6 m to the left, 0.1 m ahead: frontal for A4 and cheap (cost 2.4), but beyond the
    # unicycle limit; it costs accept_cost more, so the robot looks around first, and takes
    # it after a full turn when nothing drivable showed up.
    beside = seen((0.1, 0.6, 0.0))
    drive = Drive(Mission(embeddings(), GOAL, graph=graph, search_turns=4))
    for _ in range(4):
        d = drive.localized({0: beside})
        assert d.command == "left" and drive.mission.localizing
    d = drive.localized({0: beside})
    assert not drive.mission.localizing and d.events[0][1]["keyframe"] == 0
    drive = Drive(Mission(embeddings(), GOAL, graph=graph, search_turns=4))
    assert drive.localized({0: beside, 1: AHEAD}).command == NO_MOTION  # the drivable one
    assert drive.mission.initial_node == 1


def test_a_goal_the_robot_has_passed_is_no_localization(graph) -> None:
    # The goal keyframe 0.3 m ahead, looking back at the robot: frontal for A4, but the robot
    # stands in front of it along its view and can only drive further from that view.
    facing = seen((0.3, 0.0, math.pi))
    drive = Drive(Mission(embeddings(), GOAL, graph=graph, accept_cost=100.0))  # any cost
    d = drive.localized({GOAL: facing})
    assert d.command == "left" and drive.mission.localizing
    d = drive.localized({GOAL: NEAR})
    assert not drive.mission.localizing and drive.mission.active_keyframe == GOAL
