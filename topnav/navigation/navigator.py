"""The autonomous navigation loop (paper 4.3.3, 4.3.4, Algorithm A5) as a pure state machine.

One frame's inputs go in (:class:`FrameInputs`), one :class:`Decision` comes out; there is no
I/O and no clock (deadlines are the caller's: it calls :meth:`Navigator.stop`). The robot
follows ``path``, a list of keyframe ids; the *active* keyframe is the one it registers
against and drives to.

Rules, in the order they are applied to a frame:

1. **Obstacle** (A5 line 9): the watchdog reports blocked (or the robot refused the previous
   move: ``bumped``, a collision the depth test could not see) while the policy proposes
   ``forward`` -> never forward. Where the watchdog finds one turn step after which its frame
   shows the way clear (an obstacle that grazes the corridor: a corner beside the path,
   :func:`topnav.navigation.obstacle.turn_away`), the robot first takes that turn (a
   ``recovery`` event with that action; beyond the paper), not twice in a row and at most
   :data:`MAX_SIDESTEPS` times per active keyframe; the policy's turn back after it becomes
   a forward (the oscillation rule below), which the next frame's test checks again. Measured
   through ROS 2: a route passing 0.30 m from an obstacle's corner, 5 cm outside the corridor,
   was blocked whenever the robot's heading was a few degrees off. Otherwise, with a map:
   recovery. Without: hold still (a no-motion step) for up to ``max_blocked`` consecutive
   frames, then stop: a memory path has no alternative route, and the paper assumes static
   obstacles, but a passing one may clear.
2. **Low similarity** (A5 line 16): embedding similarity to the active keyframe below
   ``eps_nav``. With a map: recovery, once it has lasted ``low_similarity_frames`` frames in a
   row (1, the paper's rule, by default; until then the frame goes on to the rules below),
   and only on an edge: before the first keyframe of the path (just localized, with a
   registration that found it frontal) there is no edge to disconnect, and localizing again
   would pick the same keyframe (always so for the goal, which is never excluded), so the
   frame goes on as without a map, until ``max_lost`` such frames (in all) say the
   localization was wrong: then it stops for localizing again.
   Without a map there is nothing to replan; a ``recovery``
   event (``action: "continue"``) is reported and the frame goes on to the rules below: the
   registration is local geometric evidence, stronger than a global embedding, so an ok
   registration is still followed; a ``low_similarity`` streak of ``max_lost`` frames stops.
3. **Registration failed** (``ok`` False, or none): the proposal is not used. The robot turns
   in place (safe for a disc robot) towards where the active keyframe looked, judged from the
   last ok registration against it (the point ``search_depth_m`` in front of the keyframe;
   ``left`` when unknown), keeping the same direction for the whole streak so that a streak of
   36 turns covers a full circle. After ``max_registration_failures`` in a row: recovery with a
   map, stop without. A finish that the pose contradicts counts as a failed registration too:
   ``update`` on the last keyframe while the registered pose puts it more than
   ``finish_radius_m`` away (finishing cannot be undone; measured: 10 inliers gave a pose
   2.1 m off, the MLP said update, and the robot stopped 0.58 m from the goal), or on a
   registration with fewer than ``finish_min_inliers`` inliers (measured: 12 inliers put
   the goal 0.25 m away where it was 0.41 m).
4. **Proposal**: ``forward``/``left``/``right`` are executed. ``update`` (or ``finish``) moves
   to the next keyframe of the path (command ``update``); on the last keyframe it is
   ``finish`` and the navigation is done. A missing proposal with an ok registration stops.
   A turn proposed right after the opposite turn becomes ``forward`` (an ``oscillation``
   recovery event) before rule 1 is applied: the keyframe's bearing lies between the two
   headings, within one turn step, and an MLP boundary off by a few degrees would otherwise
   swing between them forever; where the way ahead is blocked, that forward is an obstacle
   (measured: the demo's robot turned left and right in front of the obstacle for 3000 steps).

**At the goal** (beyond the paper): on the last keyframe, a registration with at least
``finish_min_inliers`` inliers that puts it within ``goal_radius_m`` finishes where the
policy proposes a turn (or ``update``): turning in place brings the robot no closer (a
``forward`` is left to the policy; checked before rule 1, the robot does not move). The MLP
learned ``update``
from teach, where keyframes are reached along their own heading; measured on a kidnapped
start: 0.14 m beside its goal (306 inliers), it turned a full circle, drove off and ended
1.4 m away. Over 40 random tasks the registered distance to the goal agreed with the true
one within 0.01 m on every frame with 30 inliers or more. Within ``finish_radius_m``, a
``forward`` that a whole step would carry past the keyframe is shortened to the keyframe's
distance ahead (:attr:`Decision.distance_m`, :func:`last_step`; the paper's robot moves in
whole steps only): measured, the demo's last step from 0.151 m short of its goal ended 0.100
m past it. A ``forward`` that would bring the robot less than ``MIN_STEP_GAIN_M`` nearer
finishes instead (rule 1 still holds a shortened forward where the way is blocked); on a
registration under ``finish_min_inliers``, which cannot finish, it is a failed registration
(rule 3), never a forward of 0 m.

**Manoeuvres** (beyond the paper): a keyframe whose registered heading is turned more than
``MANOEUVRE_MIN_ANGLE_DEG`` from the robot's, over a step away, leaves the camera's view while
the robot drives to it: the policy turns to face it, registration fails and the similarity
drops, and the edge is removed though it is true. The navigator drives such a keyframe by a
manoeuvre planned on one registration (:func:`manoeuvre`: turn to face it, drive straight to
it, turn to its heading; whole steps, the last forward shortened; event ``manoeuvre``): the
commands go out one a frame whatever the frames show, except that a forward whose way is
blocked ends it and that frame goes through the rules (rule 1 holds it). The goal keyframe
gets one too when a strong registration puts it behind the robot (:func:`passed_goal`) or,
within ``finish_radius_m``, beside it while the policy turns. One manoeuvre per active
keyframe; then the rules again. It drives at most ``MANOEUVRE_MAX_M``, the one place where the
robot moves forward on a registration older than the frame.

With a map, a strong registration that puts the robot past the goal keyframe once its
manoeuvre is spent stops for localizing again: the MLP says ``update`` there (a keyframe
passed), which cannot finish, and searching for it drove robots further away (measured: 0.47
m past the goal, then 1.4 m). The mission then never localizes onto a goal it has passed.

**No progress**: no keyframe reached in ``max_steps_per_keyframe`` frames (4 full turns) is a
recovery on an edge (cause ``no_progress``), a stop for localizing again before the path's
first keyframe: turns at which a few registrations pass reset every other counter, and such a
robot turned in place for 1200 frames.

**Recovery** (4.3.3, with a map): the edge ``previous -> active`` (the last keyframe reached ->
the one being approached) is disconnected, the path is replanned from ``previous`` to the goal
by Dijkstra and the robot heads to the new path's second node; events ``recovery``,
``edge_removed``, ``replanned``. Beyond the paper, an edge removed because the view differed
(:data:`VIEW_CAUSES`: low similarity, failed registration; not an obstacle, a bump or no
progress) is only suspended (``edge_removed`` with ``restorable``): once the robot reaches a
keyframe after it (the replanned path, or a new one after localizing again, worked
elsewhere), every suspended edge is put back at :data:`RESTORED_EDGE_COST` (an
``edge_restored`` event each). In a corridor of look-alike views each such failure would
otherwise strip an edge for good, until no path was left. An edge that fails on its view
again after it came back stays removed. The command is a no-motion step (:data:`NO_MOTION`),
so the next frame is registered against the new active keyframe from the same place. With no
previous node (still heading to the first keyframe after localization), no path left, or
more than ``max_recoveries``, it stops (the caller may localize again, Algorithm A4, and
start a new Navigator on the edited ``graph`` and the suspended edges).

A :class:`Decision` with ``command None`` is a stop (``done`` True, ``reason`` says why); one
with ``command "finish"`` and ``done`` True is success. Those two outcomes are not repeated in
``events`` (the caller reports them as ``stopped`` / ``finished``); ``events`` holds the
intermediate ones: ``keyframe``, ``recovery``, ``edge_removed``, ``replanned``,
``edge_restored``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np

from topnav.navigation.routing import remove_edge, replan, restore_edge
from topnav.params import ALL_ACTIONS, D_STEP_M, EPS_NAV, EPS_NAV_BY_EMBEDDER, THETA_STEP_DEG
from topnav.perception import geometry

# On the last keyframe, a registration this close (m) finishes where the policy turns: a turn
# in place brings the robot no closer (within FINISH_RADIUS_M it may turn to line up first).
GOAL_RADIUS_M = 0.6 * D_STEP_M
TURNS = ("left", "right")
# A forward on the goal keyframe that brings the robot less than this (m) nearer finishes
# instead; registration is good to about 1 cm there (the module text, "At the goal").
MIN_STEP_GAIN_M = 0.01
# A finish needs this many registration inliers; below it the pose is too weak to stop on.
FINISH_MIN_INLIERS = 30
# A finish (update on the goal) further than this (m) is refused: the suites' success bar.
FINISH_RADIUS_M = D_STEP_M
# Recovery causes that say the view differed from the keyframe's, not that the way is blocked:
# the edge is suspended, and restored once the robot gets on elsewhere.
VIEW_CAUSES = ("low_similarity", "registration_failed")
# Dijkstra's cost of a restored edge (any other edge costs 1): a replan takes it again only
# where every other way is at least two edges longer.
RESTORED_EDGE_COST = 3.0
# Turns away from an obstacle that grazes the way (rule 1) per active keyframe, never two in
# a row: past a corner that takes one or two; more would wander off the path.
MAX_SIDESTEPS = 2


# A keyframe turned further than this from the robot (its registered yaw) goes out of view
# while the robot drives to it, and so does one this far beside or behind at the goal: it is
# driven to by a manoeuvre (:func:`manoeuvre`). Measured on the room's chosen map (random
# suite, tasks 5 and 9): edges 26 -> 5 (1.2 m, turned 84 deg) and 9 -> 16 (2.6 m, 136 deg)
# joined its left route to the others, and following their views failed every time.
MANOEUVRE_MIN_ANGLE_DEG = 45.0
# A manoeuvre drives on one registration, with nothing to correct it until it ends: no
# further than this (m).
MANOEUVRE_MAX_M = 3.0


def last_step(pose: Any, d_step_m: float = D_STEP_M) -> tuple[float, float]:
    """The forward move (m, at most one step) that brings the robot nearest the keyframe of
    ``pose`` (T_key_obs) in the ground plane (camera x and z), and how much nearer it brings
    it (m): a keyframe less than a step ahead is driven to, not past."""
    offset = geometry.keyframe_offset(np.asarray(pose.R), pose.t)
    move = min(max(float(offset[2]), 0.0), d_step_m)
    gain = math.hypot(offset[0], offset[2]) - math.hypot(offset[0], offset[2] - move)
    return move, float(gain)


def passed_goal(pose: Any, finish_radius_m: float = FINISH_RADIUS_M) -> bool:
    """Whether ``pose`` (T_key_obs) puts the robot past the goal keyframe, out of finishing
    reach: in front of it along its view (``t_z > 0``) and over ``finish_radius_m`` away. A
    robot that only drives forward cannot come back to it while keeping its view."""
    t = np.asarray(pose.t, dtype=np.float64)
    return bool(t[2] > 0 and float(np.linalg.norm(t)) > finish_radius_m)


def bearings_deg(pose: Any) -> tuple[float, float, float]:
    """Where the keyframe of ``pose`` (T_key_obs) lies seen from the robot, in the ground
    plane: its distance (m), its bearing and its camera's heading (deg, > 0 to the right)."""
    R = np.asarray(pose.R, dtype=np.float64)
    offset = geometry.keyframe_offset(R, pose.t)
    view = R.T @ np.array([0.0, 0.0, 1.0])  # the keyframe camera's axis in the robot's frame
    return (math.hypot(offset[0], offset[2]), math.degrees(math.atan2(offset[0], offset[2])),
            math.degrees(math.atan2(view[0], view[2])))


def manoeuvre(pose: Any, theta_step_deg: float = THETA_STEP_DEG,
              d_step_m: float = D_STEP_M) -> list[tuple[str, float | None]]:
    """The commands that take the robot onto the keyframe of ``pose`` (T_key_obs) without
    its view: turn to face the keyframe, drive straight to it, turn to its heading; each as
    (command, distance_m), distance_m None for a whole step (a turn, a full forward)."""
    far, bearing, heading = bearings_deg(pose)
    first = round(bearing / theta_step_deg)
    # Driven along the heading the whole turns give: the projection of the way on it.
    ahead = far * math.cos(math.radians(bearing - first * theta_step_deg))
    last = round(math.remainder(heading - first * theta_step_deg, 360.0) / theta_step_deg)
    steps, rest = divmod(ahead, d_step_m)

    def turns(n: int) -> list[tuple[str, float | None]]:
        return [("right" if n > 0 else "left", None)] * abs(n)

    forwards: list[tuple[str, float | None]] = [("forward", None)] * int(steps)
    if rest > MIN_STEP_GAIN_M:
        forwards.append(("forward", float(rest)))
    return [*turns(first), *forwards, *turns(last)]


def eps_nav_for(embedder: str) -> float:
    """The low-similarity threshold on ``embedder``'s cosines (``params.EPS_NAV_BY_EMBEDDER``);
    ValueError naming it for a model with none."""
    try:
        return EPS_NAV_BY_EMBEDDER[embedder]
    except KeyError:
        raise ValueError(f"embedder {embedder!r} has no eps_nav of its own (known: "
                         f"{', '.join(sorted(EPS_NAV_BY_EMBEDDER))}): set the planner's "
                         "eps_nav") from None

# The camera executes update/finish without moving and returns a fresh frame: the one
# no-motion step of the command set.
NO_MOTION = "update"
FULL_TURN = round(360.0 / THETA_STEP_DEG)
UNDO = {"left": "right", "right": "left"}

Event = tuple[str, dict[str, Any]]
# An edge removed for a view cause, not yet restored: its attributes and the cause.
Suspended = dict[tuple[int, int], tuple[dict[str, Any], str]]


@dataclass(frozen=True)
class FrameInputs:
    """Everything the navigator uses from one frame ``seq``."""

    seq: int
    registration: Any | None  # RelativePose-like: ok, R, t (None: not registered)
    action: str | None  # the policy's proposal
    probs: Sequence[float] | None = None
    similarity: float | None = None  # cosine similarity to the active keyframe
    obstacle: bool = False  # the watchdog's frontal test
    turn_away: str | None = None  # where blocked, the turn that clears the way (the watchdog's)
    bumped: bool = False  # the robot refused the previous move (a collision, the sim's blocked)


@dataclass(frozen=True)
class Decision:
    """What to do after frame ``seq``: ``command`` for the camera (None: stop)."""

    seq: int
    command: str | None
    keyframe: int  # the active keyframe for the next frame
    done: bool
    reason: str = ""
    events: list[Event] = field(default_factory=list)
    relocalize: bool = False  # a stop that localizing again (A4) may get past
    # A forward shorter than the step (m): the last one, onto the goal keyframe. None: a step.
    distance_m: float | None = None


class Navigator:
    """Follow ``path`` (keyframe ids) to its last node; with ``graph``, recover by replanning."""

    def __init__(
        self,
        path: Sequence[int],
        eps_nav: float = EPS_NAV,
        graph: nx.DiGraph | None = None,
        goal: int | None = None,
        max_recoveries: int = 20,
        max_registration_failures: int = FULL_TURN,
        max_blocked: int = 10,
        max_lost: int = FULL_TURN,
        low_similarity_frames: int = 1,
        max_steps: int | None = None,
        search_depth_m: float = 2.0,
        finish_radius_m: float = FINISH_RADIUS_M,
        goal_radius_m: float = GOAL_RADIUS_M,
        finish_min_inliers: int = FINISH_MIN_INLIERS,
        max_steps_per_keyframe: int = 4 * FULL_TURN,
        suspended: Suspended | None = None,
    ) -> None:
        path = [int(n) for n in path]
        if not path:
            raise ValueError("path must hold at least one keyframe")
        if goal is not None and int(goal) != path[-1]:
            raise ValueError(f"goal {goal} is not the last node of the path {path}")
        if graph is not None:
            missing = [n for n in path if n not in graph]
            if missing:
                raise ValueError(f"path nodes {missing} are not in the map")
            gaps = [(u, v) for u, v in zip(path[:-1], path[1:], strict=True)
                    if not graph.has_edge(u, v)]
            if gaps:
                raise ValueError(f"path {path} uses edges missing from the map: {gaps}")
            graph = graph.copy()  # recovery edits our copy, never the caller's map
        for name, value in (("max_recoveries", max_recoveries),
                            ("max_registration_failures", max_registration_failures),
                            ("max_blocked", max_blocked), ("max_lost", max_lost),
                            ("low_similarity_frames", low_similarity_frames)):
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        self.eps_nav = float(eps_nav)
        self.graph = graph
        self.goal = path[-1]
        self.max_recoveries = max_recoveries
        self.max_registration_failures = max_registration_failures
        self.max_blocked = max_blocked
        self.max_lost = max_lost
        self.low_similarity_frames = low_similarity_frames
        self.max_steps = max_steps
        self.search_depth_m = search_depth_m
        self.finish_radius_m = finish_radius_m
        self.goal_radius_m = goal_radius_m
        self.finish_min_inliers = finish_min_inliers
        self.max_steps_per_keyframe = max_steps_per_keyframe
        # Edges suspended by an earlier Navigator of the same mission come back here too.
        self.suspended: Suspended = dict(suspended or {})
        self._since_keyframe = 0  # frames since the active keyframe became active
        self._path = path
        self._index = 0
        self._done = False
        self._reason = ""
        self._last_seq: int | None = None
        self.steps = 0
        self.recoveries = 0
        self._failures = 0
        self._blocked = 0
        self._lost = 0
        self._lost_unreached = 0  # low-similarity frames before the path's first keyframe
        self._search: str | None = None  # turn of the current registration-failure streak
        self._hint: str | None = None  # search turn from the last ok registration
        self._last_command: str | None = None
        self._sidesteps = 0  # turns away from an obstacle on the way to the active keyframe
        self._sidestepped = False  # the last command was one
        self._manoeuvre: list[tuple[str, float | None]] = []  # the commands left to drive
        self._manoeuvred = False  # one manoeuvre per active keyframe

    # ------------------------------------------------------------------ state

    @property
    def path(self) -> list[int]:
        return list(self._path)

    @property
    def index(self) -> int:
        """Position of the active keyframe in :attr:`path`."""
        return self._index

    @property
    def active_keyframe(self) -> int:
        return self._path[self._index]

    @property
    def previous_keyframe(self) -> int | None:
        """The last keyframe reached (None before the first one)."""
        return self._path[self._index - 1] if self._index > 0 else None

    @property
    def done(self) -> bool:
        return self._done

    @property
    def reason(self) -> str:
        return self._reason

    # ------------------------------------------------------------------ decisions

    def stop(self, reason: str, seq: int | None = None, events: list[Event] | None = None,
             relocalize: bool = False) -> Decision:
        """End the navigation without motion (deadline missed, operator stopped, ...)."""
        self._done, self._reason = True, reason
        last = self._last_seq if self._last_seq is not None else -1
        return Decision(last if seq is None else seq, None, self.active_keyframe, True, reason,
                        list(events or []), relocalize)

    def step(self, inp: FrameInputs) -> Decision:
        """Decide on one frame (see the module text for the rules)."""
        if self._done:
            return Decision(inp.seq, None, self.active_keyframe, True, self._reason, [])
        if self._last_seq is not None and inp.seq <= self._last_seq:
            raise ValueError(f"frame seq {inp.seq} is not after the last decided frame "
                             f"{self._last_seq}")
        if inp.action is not None and inp.action not in ALL_ACTIONS:
            raise ValueError(f"policy action {inp.action!r}, expected one of {ALL_ACTIONS}")
        self._last_seq = inp.seq
        self.steps += 1
        if self.max_steps is not None and self.steps > self.max_steps:
            return self.stop(f"step limit {self.max_steps} reached", inp.seq)
        self._since_keyframe += 1
        if self._since_keyframe > self.max_steps_per_keyframe:
            # No keyframe reached for this long: the robot cycles (turns whose few ok
            # registrations reset every other counter). Measured: 1200 steps turning in place.
            if self.graph is not None and self.previous_keyframe is not None:
                return self._recover("no_progress", inp.seq)
            return self.stop(f"keyframe {self.active_keyframe} not reached in "
                             f"{self.max_steps_per_keyframe} frames", inp.seq,
                             relocalize=self.graph is not None)
        if self._manoeuvre:
            if not (self._manoeuvre[0][0] == "forward" and (inp.obstacle or inp.bumped)):
                return self._manoeuvre_step(inp.seq, [])
            self._manoeuvre.clear()  # the way is blocked: this frame goes through the rules
        reg = inp.registration
        reg_ok = reg is not None and bool(reg.ok)
        proposal = inp.action if reg_ok else None
        reason = "" if reg is None else str(getattr(reg, "reason", ""))
        distance: float | None = None
        if self._index == len(self._path) - 1 and reg_ok:
            verdict = self._at_goal(reg, proposal)
            if isinstance(verdict, Decision):
                return verdict
            if verdict:
                reg_ok, proposal, reason = False, None, verdict
            elif proposal == "forward" and float(np.linalg.norm(reg.t)) <= self.finish_radius_m:
                move = last_step(reg)[0]  # a forward _at_goal let through: it gains
                distance = move if move < D_STEP_M - MIN_STEP_GAIN_M else None
        events: list[Event] = []
        if proposal in UNDO and self._last_command == UNDO[proposal]:
            # A turn that undoes the previous one: the keyframe lies between the two
            # headings, within one turn step, so this is a forward proposal (and where the
            # way ahead is blocked, rule 1 holds it: turning back and forth there never ends).
            events.append(("recovery", {"cause": "oscillation", "action": "forward",
                                        "keyframe": self.active_keyframe}))
            proposal = "forward"

        # 1. obstacle while the proposal is forward: never forward.
        if (inp.obstacle or inp.bumped) and proposal == "forward":
            if (inp.obstacle and inp.turn_away in TURNS and not self._sidestepped
                    and self._sidesteps < MAX_SIDESTEPS):
                self._sidesteps += 1
                return self._decide(inp.seq, inp.turn_away, [*events, ("recovery", {
                    "cause": "obstacle", "action": inp.turn_away,
                    "keyframe": self.active_keyframe, "count": self._sidesteps})],
                    sidestep=True)
            self._blocked += 1
            if self.graph is not None:
                return self._recover("obstacle" if inp.obstacle else "bumped", inp.seq,
                                     events=events)
            if self._blocked > self.max_blocked:
                return self.stop(f"obstacle ahead for {self._blocked} frames and no map to "
                                 "replan around it", inp.seq, events)
            return self._decide(inp.seq, NO_MOTION, [*events, ("recovery", {
                "cause": "obstacle" if inp.obstacle else "bumped", "action": "hold",
                "keyframe": self.active_keyframe, "count": self._blocked})])
        self._blocked = 0

        # 2. low similarity to the active keyframe.
        if inp.similarity is not None and inp.similarity < self.eps_nav:
            self._lost += 1
            on_edge = self.previous_keyframe is not None
            self._lost_unreached += not on_edge
            if self.graph is not None and on_edge and self._lost >= self.low_similarity_frames:
                return self._recover("low_similarity", inp.seq, similarity=inp.similarity)
            if self.graph is not None and self._lost_unreached >= self.max_lost:
                # Counted in all, not in a row: a wrong localization shows as low similarity
                # broken now and then by a frame that passes, and must not be followed for ever.
                return self.stop(f"similarity below eps_nav {self.eps_nav} in "
                                 f"{self._lost_unreached} frames before reaching the first "
                                 f"keyframe {self.active_keyframe}; localize again", inp.seq,
                                 relocalize=True)
            if self.graph is None and self._lost >= self.max_lost:
                return self.stop(f"similarity below eps_nav {self.eps_nav} for {self._lost} "
                                 "frames and no map to replan", inp.seq)
            events.append(("recovery", {
                "cause": "low_similarity", "action": "continue", "keyframe": self.active_keyframe,
                "similarity": float(inp.similarity), "count": self._lost}))
        else:
            self._lost = 0

        # 3. failed registration: turn in place towards where the keyframe looked.
        if not reg_ok:
            self._failures += 1
            if self._failures >= self.max_registration_failures:
                if self.graph is not None:
                    return self._recover("registration_failed", inp.seq, events=events)
                return self.stop(f"registration against keyframe {self.active_keyframe} failed "
                                 f"{self._failures} times in a row ({reason or 'no pose'})",
                                 inp.seq, events)
            if self._search is None:
                self._search = self._hint or "left"
            events.append(("recovery", {
                "cause": "registration_failed", "action": self._search,
                "keyframe": self.active_keyframe, "count": self._failures, "reason": reason}))
            return self._decide(inp.seq, self._search, events)
        self._failures = 0
        self._search = None
        self._hint = self._search_turn(reg)
        far, _, heading = bearings_deg(reg)
        if (D_STEP_M < far <= MANOEUVRE_MAX_M and abs(heading) > MANOEUVRE_MIN_ANGLE_DEG
                and not self._manoeuvred):
            return self._start_manoeuvre(reg, inp.seq, "turned", events)

        # 4. the policy's proposal.
        if proposal is None:
            return self.stop("registration ok but no policy proposal", inp.seq, events)
        if proposal in ("update", "finish"):
            if self._index == len(self._path) - 1:
                self._done, self._reason = True, f"reached the last keyframe {self.goal}"
                return Decision(inp.seq, "finish", self.active_keyframe, True, self._reason,
                                events)
            reached = self.active_keyframe
            self._advance()
            events.append(("keyframe", {"keyframe": self.active_keyframe,
                                        "index": self._index}))
            return self._decide(inp.seq, "update", [*events, *self._restore(reached)])
        return self._decide(inp.seq, proposal, events, distance)

    # ------------------------------------------------------------------ helpers

    def _at_goal(self, reg: Any, proposal: str | None) -> Decision | str:
        """The goal keyframe's rules (module text, "At the goal"): a finish or a stop as a
        Decision, the reason the proposal (a finish, or a forward of 0 m) is refused, or ""
        to go on."""
        seq = self._last_seq if self._last_seq is not None else -1
        far = float(np.linalg.norm(reg.t))
        if int(reg.inliers) < self.finish_min_inliers:
            if proposal in ("update", "finish"):
                return (f"the policy said update on a registration with {reg.inliers} "
                        f"inliers (finish_min_inliers {self.finish_min_inliers})")
            if (proposal == "forward" and far <= self.finish_radius_m
                    and last_step(reg)[1] <= MIN_STEP_GAIN_M):
                # It puts the goal keyframe beside or behind, and it cannot finish: the
                # forward, shortened to the keyframe, would be one of 0 m, which leaves the
                # view as it was (the sensor watch took that for a frozen camera until the
                # run stopped).
                return (f"a forward that brings the goal keyframe no nearer, on a "
                        f"registration with {reg.inliers} inliers")
            return ""
        within = ("goal_radius_m", self.goal_radius_m) if far <= self.goal_radius_m else (
            ("finish_radius_m", self.finish_radius_m) if far <= self.finish_radius_m else None)
        closer = proposal == "forward" and last_step(reg)[1] > MIN_STEP_GAIN_M
        if within and (proposal in ("update", "finish")
                       or (within[0] == "goal_radius_m" and proposal in TURNS)
                       or (proposal == "forward" and not closer)):
            self._done = True
            self._reason = (f"reached the last keyframe {self.goal}: {far:.2f} m away "
                            f"(within {within[0]} {within[1]:g})")
            return Decision(seq, "finish", self.active_keyframe, True, self._reason, [])
        _, bearing, _ = bearings_deg(reg)
        passed = passed_goal(reg, self.finish_radius_m)
        if not self._manoeuvred and far <= MANOEUVRE_MAX_M and (
                passed
                or (within and proposal in TURNS and abs(bearing) > MANOEUVRE_MIN_ANGLE_DEG)):
            # Behind the robot, or beside it within reach: turning to line up with it turns
            # the view away (measured: 0.19 m beside the goal, the policy turned 70 deg until
            # the similarity failed).
            return self._start_manoeuvre(reg, seq, "passed" if passed else "beside", [])
        if self.graph is not None and passed:
            return self.stop(f"passed the goal keyframe {self.goal}: {reg.t[2]:.2f} m in "
                             "front of it; localize again", seq, relocalize=True)
        if proposal in ("update", "finish") and far > self.finish_radius_m:
            return (f"the policy said update, but the pose puts the goal keyframe {far:.2f} m "
                    f"away (over finish_radius_m {self.finish_radius_m:g})")
        return ""

    def _decide(self, seq: int, command: str, events: list[Event],
                distance_m: float | None = None, sidestep: bool = False) -> Decision:
        # A search turn counts too: the policy's turn back after it becomes forward, which
        # breaks the two-frame cycle of a registration that fails at one heading only. So
        # does a sidestep: the policy's turn back after it is a forward past the corner.
        self._last_command = command
        self._sidestepped = sidestep
        return Decision(seq, command, self.active_keyframe, False, "", events,
                        distance_m=distance_m)

    def _start_manoeuvre(self, reg: Any, seq: int, why: str, events: list[Event]) -> Decision:
        """Drive onto the active keyframe by :func:`manoeuvre` (event ``manoeuvre``): its first
        command now, the rest on the next frames, whatever they show unless the way ahead of
        a forward is blocked."""
        self._manoeuvred = True
        self._lost = 0  # the view on the way is not the keyframe's: counted again after it
        far, bearing, heading = bearings_deg(reg)
        self._manoeuvre = manoeuvre(reg)
        events = [*events, ("manoeuvre", {
            "keyframe": self.active_keyframe, "why": why, "distance_m": round(far, 3),
            "bearing_deg": round(bearing, 1), "heading_deg": round(heading, 1),
            "commands": [c if d is None else f"{c} {d:.2f}" for c, d in self._manoeuvre]})]
        if not self._manoeuvre:
            return self._decide(seq, NO_MOTION, events)
        return self._manoeuvre_step(seq, events)

    def _manoeuvre_step(self, seq: int, events: list[Event]) -> Decision:
        """The manoeuvre's next command (no turn of it counts for the oscillation rule)."""
        command, distance_m = self._manoeuvre.pop(0)
        self._last_command, self._sidestepped = None, False
        return Decision(seq, command, self.active_keyframe, False, "", events,
                        distance_m=distance_m)

    def _advance(self) -> None:
        self._index += 1
        self._since_keyframe = 0
        self._manoeuvred = False
        self._sidesteps = 0
        self._hint = None  # the last registration was against the previous keyframe
        self._lost = 0

    def _search_turn(self, reg: Any) -> str | None:
        """Turn towards the point the keyframe's camera looked at (``search_depth_m`` ahead)."""
        try:
            R = np.asarray(reg.R, dtype=np.float64)
            offset = geometry.keyframe_offset(R, reg.t)
        except (AttributeError, ValueError):
            return None
        target = offset + self.search_depth_m * R.T @ np.array([0.0, 0.0, 1.0])
        bearing = math.atan2(target[0], target[2])  # x right, z forward: > 0 is to the right
        if not math.isfinite(bearing) or bearing == 0.0:
            return None
        return "right" if bearing > 0 else "left"

    def _restore(self, reached: int) -> list[Event]:
        """Put back every suspended edge: keyframe ``reached`` says the robot got on."""
        events: list[Event] = []
        for (u, v), (attrs, cause) in self.suspended.items():
            restore_edge(self.graph, u, v, attrs, RESTORED_EDGE_COST)
            events.append(("edge_restored", {"from": u, "to": v, "cause": cause,
                                             "cost": RESTORED_EDGE_COST, "keyframe": reached}))
        self.suspended.clear()
        return events

    def _recover(self, cause: str, seq: int, similarity: float | None = None,
                 events: list[Event] | None = None) -> Decision:
        """4.3.3: disconnect previous -> active, replan from previous to the goal."""
        assert self.graph is not None
        events = list(events or [])
        self.recoveries += 1
        detail: dict[str, Any] = {"cause": cause, "action": "replan",
                                  "keyframe": self.active_keyframe, "count": self.recoveries}
        if similarity is not None:
            detail["similarity"] = float(similarity)
        events.append(("recovery", detail))
        if self.recoveries > self.max_recoveries:
            return self.stop(f"{cause}: more than {self.max_recoveries} recoveries", seq, events)
        u, v = self.previous_keyframe, self.active_keyframe
        if u is None:
            return self.stop(f"{cause} before reaching the first keyframe {v} of the path: no "
                             "edge to remove; localize again", seq, events, relocalize=True)
        # A view that differed suspends the edge, unless it came back once already.
        restorable = (cause in VIEW_CAUSES and self.graph.has_edge(u, v)
                      and "cost" not in self.graph.edges[u, v])
        if restorable:
            self.suspended[u, v] = (dict(self.graph.edges[u, v]), cause)
        removed = remove_edge(self.graph, u, v)
        events.append(("edge_removed", {"from": u, "to": v, "cause": cause,
                                        "existed": removed, "restorable": restorable}))
        new = replan(self.graph, u, self.goal)
        if new is None or len(new) < 2:
            return self.stop(f"{cause}: no path from keyframe {u} to the goal {self.goal} once "
                             f"edge {u} -> {v} is removed", seq, events, relocalize=True)
        self._path, self._index = new, 1
        self._since_keyframe = 0
        self._manoeuvred = False
        self._sidesteps = 0
        self._hint, self._search = None, None
        self._failures = self._blocked = self._lost = 0
        events.append(("replanned", {"from": u, "goal": self.goal, "path": list(new),
                                     "cause": cause, "keyframe": self.active_keyframe}))
        return self._decide(seq, NO_MOTION, events)
