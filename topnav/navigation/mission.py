"""One navigation task, start to goal, as a pure state machine: localize (A4), plan (Dijkstra),
follow and recover (A5, :class:`topnav.navigation.navigator.Navigator`), and relocalize when
recovery runs out.

The caller (the planner operator) feeds it one frame at a time. While :attr:`Mission.localizing`
it asks :meth:`candidates` which keyframes to register the frame against and hands the
resulting poses to :meth:`localized`; otherwise it registers against
:attr:`active_keyframe` and calls :meth:`step` with the frame's inputs. Both return a
:class:`~topnav.navigation.navigator.Decision`. No I/O, no clock.

Two settings:

- **a map** (``graph`` given): localization registers the ``top_k`` keyframes most similar
  to the frame by embedding (0: all, paper mode); the path is Dijkstra's from the localized
  node to ``goal``, and the navigator recovers on the graph;
- **a single memory** (``graph`` None, ``route`` the keyframes in order): localization
  registers every keyframe and the path is the rest of the route, as in the paper's
  path-retracing tasks 1 and 2.

Relocalization (beyond the paper): when no keyframe registers, the robot turns in place one
``theta_step`` at a time, localizing at each heading, for at most a full turn. A localization
dearer than ``accept_cost`` is not taken at once either: the robot looks around for a full
turn, remembering the cheapest cost it saw, then turns on until a heading gives one within
``LOOK_AROUND_MARGIN`` of it (at most a second full turn). With a map,
when the navigator gives up (no edge left to remove, no path once an edge is removed) the
mission localizes again (the ``top_k`` keyframes most similar to the view, the one it
failed on excluded, and so are those an obstacle or a bump kept it from since it last
reached a keyframe: they lie behind the obstacle it stands at; measured through ROS 2, the
demo's robot localized onto such a keyframe and was blocked again) and replans on the
edited graph from there, at most ``max_relocalizations`` times; the edges the navigator
suspended (removed because a view differed) go on to the next navigator, which restores
them once it reaches a keyframe.
Among the placements of least cost (A4's frontal keyframes and the keyframes the robot has
passed, :func:`topnav.navigation.localize.placements`) it takes the cheapest one from which
the goal is still reachable; placed at a keyframe it has passed, the robot drives on to the
next keyframe of the path from it. A keyframe beyond A3's unicycle limit, ``lateral >
max_lateral_ratio * |ahead| + d_step`` (``eps_lateral``; None: A4's cost alone), costs
``accept_cost`` more: it is taken only after looking around, when nothing drivable showed
up. When no placement of the first localization has a path to the goal, the mission
stops with an ``unreachable`` event whose ``reason`` says why
(:func:`topnav.navigation.routing.unreachable_reason`): before moving at all when the robot
is placed (a keyframe within ``accept_cost``) on a memory that no path joins to the
goal's, and no other memory reaches the goal's either, else once a full turn of looking
around has shown no keyframe with a path (a kidnapped robot's first view may look like
another route's, one that the goal cannot be reached from); a relocalization in that case
turns on instead, as the edges it removed may be what cut the goal off. A goal the robot
has passed (:func:`topnav.navigation.navigator.passed_goal`), or stands behind, is not a
localization. The robot never moves forward without a registration to follow, except in a
manoeuvre (the navigator's module text), which drives on the one it was planned from.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import networkx as nx
import numpy as np

from topnav.navigation.localize import (
    LOCALIZE_ACCEPT_COST,
    LOCALIZE_TOP_K,
    candidate_keyframes,
    placements,
)
from topnav.navigation.navigator import (
    FINISH_RADIUS_M,
    FULL_TURN,
    NO_MOTION,
    RESTORED_EDGE_COST,
    Decision,
    FrameInputs,
    Navigator,
    Suspended,
    passed_goal,
)
from topnav.navigation.routing import (
    memories_joined,
    reached_from_other_memories,
    replan,
    restore_edge,
    unreachable_reason,
)
from topnav.params import EPS_LATERAL, EPS_NAV
from topnav.perception import geometry

SEARCH_TURN = "left"
# A keyframe this close to the straight line ahead (m, either side) is reached through the
# corridor the robot's disc sweeps: blocked when that corridor is.
CORRIDOR_HALF_WIDTH_M = 0.3
# After a full turn of looking around, a heading whose cost is within this of the cheapest
# seen is taken (A4 cost units: 2 = half a metre or 20 deg; registration noise between
# the two looks at one heading).
LOOK_AROUND_MARGIN = 2.0


def behind_obstacle(pose: Any, blocked_at_m: float) -> bool:
    """Whether the keyframe of ``pose`` (T_key_obs) lies in the blocked corridor ahead."""
    offset = geometry.keyframe_offset(np.asarray(pose.R), pose.t)
    return bool(offset[2] >= blocked_at_m and abs(offset[0]) < CORRIDOR_HALF_WIDTH_M)


# Recovery causes that say the way to a keyframe was blocked (topnav.navigation.navigator).
BLOCKED_CAUSES = ("obstacle", "bumped")


class Mission:
    """Navigate to ``goal`` on ``graph`` (or along ``route`` without a map)."""

    def __init__(
        self,
        embeddings: np.ndarray,
        goal: int,
        graph: nx.DiGraph | None = None,
        route: Sequence[int] | None = None,
        eps_nav: float = EPS_NAV,
        top_k: int = LOCALIZE_TOP_K,
        max_relocalizations: int = 5,
        search_turns: int = FULL_TURN,
        accept_cost: float = LOCALIZE_ACCEPT_COST,
        max_lateral_ratio: float | None = EPS_LATERAL,
        localize: bool = True,
        navigator_options: Mapping[str, Any] | None = None,
    ) -> None:
        self.embeddings = np.asarray(embeddings)
        if (graph is None) == (route is None):
            raise ValueError("give either a map graph or a route, not both or neither")
        if graph is not None:
            if goal not in graph:
                raise ValueError(f"goal node {goal} is not in the map (0.."
                                 f"{graph.number_of_nodes() - 1})")
            graph = graph.copy()  # recoveries edit the mission's copy, never the caller's map
        self.route = [int(n) for n in route] if route is not None else None
        if self.route is not None and goal != self.route[-1]:
            raise ValueError(f"goal {goal} is not the last keyframe of the route")
        self.graph = graph
        self.goal = int(goal)
        self.eps_nav = eps_nav
        self.top_k = top_k if graph is not None else 0
        self.max_relocalizations = max_relocalizations
        self.search_turns = search_turns
        self.accept_cost = float(accept_cost)
        self.max_lateral_ratio = max_lateral_ratio
        self.navigator_options = dict(navigator_options or {})
        self._finish_radius_m = float(self.navigator_options.get("finish_radius_m",
                                                                 FINISH_RADIUS_M))
        self.navigator: Navigator | None = None
        self.localizing = True
        self.relocalizations = 0
        self.initial_node: int | None = None
        self.path_initial: list[int] = []
        self.removed_edges: list[tuple[int, int]] = []  # those still removed
        self._suspended: Suspended = {}  # the navigators' suspended edges, across relocalizations
        self._turns = 0
        self._best_seen = math.inf  # the cheapest localization seen while looking around
        self._exclude: set[int] = set()
        # Keyframes an obstacle kept the robot from since it last reached one: not where a
        # relocalization in front of that obstacle puts it (they lie behind it).
        self._blocked_from: set[int] = set()
        if not localize:
            first = self.route[0] if self.route is not None else None
            if first is None:
                raise ValueError("localize=False needs a route (start on its first keyframe)")
            self._start(first, [])

    # ------------------------------------------------------------------ state

    @property
    def active_keyframe(self) -> int:
        """The keyframe being approached (while localizing: the goal, or the keyframe the
        mission failed on; registration then uses :meth:`candidates`)."""
        return self.navigator.active_keyframe if self.navigator is not None else self.goal

    @property
    def path(self) -> list[int]:
        return self.navigator.path if self.navigator is not None else []

    @property
    def steps(self) -> int:
        return self.navigator.steps if self.navigator is not None else 0

    # ------------------------------------------------------------------ localization

    def candidates(self, embedding: np.ndarray | None,
                   place_embeddings: np.ndarray | None = None) -> list[int]:
        """Keyframes to register the current frame against while localizing, ranked by
        ``place_embeddings`` (each place's view most like the frame, topnav.mapping.views;
        default: the keyframes' own embeddings)."""
        if self.route is not None:
            return list(self.route)
        if embedding is None and self.top_k > 0:
            raise ValueError("a map localization needs the frame's embedding")
        ranked = self.embeddings if place_embeddings is None else place_embeddings
        return candidate_keyframes(embedding, ranked, self.top_k,
                                   exclude=sorted(self._left_out()))

    def _left_out(self) -> set[int]:
        """The keyframes localization does not place the robot at, nor drives it on to: the
        ones it failed on and those an obstacle kept it from (never the goal)."""
        return self._exclude | (self._blocked_from - {self.goal})

    def localized(self, seq: int, poses: Mapping[int, Any],
                  blocked_at_m: float | None = None) -> Decision:
        """A4 over this frame's registrations: start (or resume) navigating, or turn on.

        ``blocked_at_m``: the watchdog's nearest depth ahead when it reports the way ahead
        blocked; a keyframe straight ahead beyond it cannot be driven to, so it does not count
        (without this, relocalizing after an obstacle picks the keyframes behind it again).
        """
        ranked = placements(poses, self.max_lateral_ratio, self.accept_cost)
        if blocked_at_m is not None:
            # With the way ahead blocked, a keyframe passed leads on through the obstacle.
            ranked = [p for p in ranked
                      if not p.passed and not behind_obstacle(poses[p.keyframe], blocked_at_m)]
        # Forward driving cannot come back to a goal passed, nor go on from it.
        ranked = [p for p in ranked if p.keyframe != self.goal
                  or not (p.passed or passed_goal(poses[self.goal], self._finish_radius_m))]
        choice = next(((p, path) for p in ranked
                       if (path := self._plan(p.keyframe, p.passed)) is not None), None)
        if (choice is None and ranked and self.graph is not None and self.initial_node is None
                and self._surely_unreachable(ranked[0].keyframe, ranked[0].cost)):
            return self._unreachable(seq, ranked[0].keyframe, ranked[0].cost)
        if choice is not None:
            placed, path = choice
            node, cost = placed.keyframe, placed.cost
            self._best_seen = min(self._best_seen, cost)
            looked = self._turns >= self.search_turns
            if (cost <= self.accept_cost or self._turns >= 2 * self.search_turns
                    or (looked and cost <= self._best_seen + LOOK_AROUND_MARGIN)):
                self.localizing = False
                self._turns = 0
                self._best_seen = math.inf
                events = [("localized", {"keyframe": node, "cost": round(cost, 3),
                                         "passed": placed.passed, "path": path,
                                         "attempt": self.relocalizations})]
                self._start(node, path)
                return Decision(seq, NO_MOTION, self.active_keyframe, False, "", events)
            why = (f"the nearest keyframe {node} is far (cost {cost:.1f} > "
                   f"{self.accept_cost:g}); looking around" if not looked else
                   f"keyframe {node} at cost {cost:.1f}; turning back to the cheapest seen "
                   f"({self._best_seen:.1f})")
        else:
            why = ("no keyframe registered" if not ranked else
                   f"no path to the goal {self.goal} from the keyframes "
                   f"{sorted(p.keyframe for p in ranked)}")
        self._turns += 1
        # Nothing seen in a full turn: give up; something seen: at most a second turn.
        limit = self.search_turns if math.isinf(self._best_seen) else 2 * self.search_turns
        if self._turns > limit and ranked and self._suspended:
            return self._restore_suspended(seq)
        if self._turns > limit:
            return self._stop(seq, f"cannot localize: {why} after turning {limit} steps in "
                                   "place")
        event = ("relocalizing", {"reason": why, "turn": self._turns, "action": SEARCH_TURN})
        return Decision(seq, SEARCH_TURN, self.active_keyframe, False, "", [event])

    def _restore_suspended(self, seq: int) -> Decision:
        """Keyframes registered, none with a path, and edges suspended on their views (the
        navigator's, weaker evidence than an obstacle): rather than stop, put them back, at
        the navigator's restored cost, and look around once more. The only way into a part
        of the map may be an edge a low similarity suspended."""
        events = []
        for (u, v), (attrs, cause) in sorted(self._suspended.items()):
            restore_edge(self.graph, u, v, attrs, RESTORED_EDGE_COST)
            if (u, v) in self.removed_edges:
                self.removed_edges.remove((u, v))
            events.append(("edge_restored", {"from": u, "to": v, "cause": cause,
                                             "cost": RESTORED_EDGE_COST, "keyframe": None}))
        self._suspended = {}
        self._turns = 0
        self._best_seen = math.inf
        return Decision(seq, NO_MOTION, self.active_keyframe, False, "", events)

    def _surely_unreachable(self, node: int, cost: float) -> bool:
        """Whether a start localized on ``node`` at ``cost``, with no keyframe leading
        to the goal, is to be told the goal is unreachable: at once when it is placed on a
        memory that no path joins to the goal's and no other memory reaches the goal's
        either (no other heading can help, but one on the goal's own route), else only after
        a full turn of looking around: a kidnapped robot's first view may look like another
        part of the map, from which the goal is out of reach."""
        placed = cost <= self.accept_cost
        return (self._turns >= self.search_turns
                or (placed and memories_joined(self.graph, node, self.goal) is False
                    and reached_from_other_memories(self.graph, self.goal) is False))

    def _unreachable(self, seq: int, node: int, cost: float) -> Decision:
        """The start is localized on ``node`` and no keyframe leads to the goal: stop
        before moving, saying why (the map's shape, not a recovery, is to blame)."""
        reason = unreachable_reason(self.graph, node, self.goal)
        event = ("unreachable", {"keyframe": node, "cost": round(cost, 3), "goal": self.goal,
                                 "reason": reason})
        return self._stop(seq, reason, [event])

    def _plan(self, node: int, passed: bool = False) -> list[int] | None:
        """The path from ``node`` to the goal; from a keyframe the robot has passed, the
        rest of it after that keyframe (None when nothing is left, or when it goes on to a
        keyframe that localization leaves out: the one failed on, one an obstacle kept the
        robot from)."""
        if self.route is not None:
            path = self.route[self.route.index(node):]
        else:
            path = replan(self.graph, node, self.goal)
        if path is None or not passed:
            return path
        return path[1:] if len(path) > 1 and path[1] not in self._left_out() else None

    def _start(self, node: int, path: list[int]) -> None:
        path = path or (self.route[self.route.index(node):] if self.route is not None else [node])
        if self.initial_node is None:
            self.initial_node, self.path_initial = node, list(path)
        self.navigator = Navigator(path, eps_nav=self.eps_nav, graph=self.graph,
                                   suspended=self._suspended, **self.navigator_options)
        self.localizing = False

    # ------------------------------------------------------------------ navigation

    def step(self, inp: FrameInputs) -> Decision:
        """The navigator's decision on one frame; relocalizes where it gives up on a map."""
        if self.navigator is None or self.localizing:
            raise RuntimeError("the mission is localizing: register against candidates()")
        decision = self.navigator.step(inp)
        for what, detail in decision.events:
            if what == "edge_removed" and detail.get("existed"):
                self.removed_edges.append((int(detail["from"]), int(detail["to"])))
            elif what == "edge_restored":  # suspended edges were all removed
                self.removed_edges.remove((int(detail["from"]), int(detail["to"])))
            if what == "edge_removed" and detail["cause"] in BLOCKED_CAUSES:
                self._blocked_from.add(int(detail["to"]))
            elif what == "keyframe":
                self._blocked_from.clear()
        if not decision.relocalize or self.graph is None:
            return decision
        self.graph = self.navigator.graph  # keep the edges it removed
        self._suspended = self.navigator.suspended
        failed = self.navigator.active_keyframe
        if self.relocalizations >= self.max_relocalizations:
            return self._stop(inp.seq, f"{decision.reason}; gave up after "
                                       f"{self.relocalizations} relocalizations",
                              decision.events)
        self.relocalizations += 1
        if failed != self.goal:  # excluding the goal would make it unreachable for good
            self._exclude.add(failed)
        self.localizing = True
        self._turns = 0
        self._best_seen = math.inf
        events = [*decision.events, ("relocalize", {
            "reason": decision.reason, "failed_keyframe": failed,
            "attempt": self.relocalizations})]
        return Decision(inp.seq, NO_MOTION, failed, False, "", events)

    def _stop(self, seq: int, reason: str, events: Sequence[Any] = ()) -> Decision:
        self.localizing = False
        return Decision(seq, None, self.active_keyframe, True, reason, list(events))
