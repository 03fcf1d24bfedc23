"""planner: the control loop's decision point, lock-step by frame ``seq``.

Per frame it gathers (under one deadline for them all) the frame's embedding,
registration, policy proposal and obstacle report, asks the mission state machine
(topnav.navigation.mission: localization, Dijkstra, the A5 navigator, relocalization) what to do,
and publishes ``planner/keyframe`` for the next frame, then ``cmd/action`` and ``planner/event``.

**Deadlines.** Each kind of wait (a navigation frame's inputs, a localizing frame's, the
next frame, a retrace's) has its own deadline, which follows how long that wait took on the
last ``deadline_window`` frames (topnav.navigation.deadline): ``deadline_factor`` times the
median, within ``deadline_floor_s`` .. ``deadline_ceiling_s``; the ceiling until a few were
measured, ``deadline_first_s`` for the first (warm-ups). A slow operator is waited for; a
stalled one is late after at most the ceiling.

**Stale inputs.** An input (or the next frame) that misses the deadline makes the loop
stale: a ``stale`` event names what is late and the deadline it missed, no command at all is
sent (the robot stays where it is), and the request is sent again every deadline (a
restarted registration needs it; the camera re-sends its frame by itself), until the inputs
arrive (a ``resumed`` event, and the loop goes on where it was) or ``stale_timeout_s`` has
passed (``stopped``).

The planner exits 0 once its task finished, ``STOPPED_EXIT`` after a stop (the supervisor
restarts it then, as any operator that did not finish its job; Ctrl-C / SIGTERM exit 0).

The map comes over the bus from the map operator (``map/<name>/graph``: embeddings,
edges and the keyframes' camera; ``map``, default: the one map served). A map is navigated
to node ``goal``; a visual memory is followed to its last keyframe.

**Another camera.** The first frame's camera is checked against the map's
(topnav.perception.sensors.camera_change: another size, or K off by more than 5%). A
changed camera stops the run there, before any motion (``stopped`` with the line as its
reason and ``cause: camera_change``), unless ``allow_camera_change``: then the line is
logged as a warning, carried in the ``started`` event, and the run goes on.

With ``driver: expert`` or ``driver: teleop`` it is the paper's manual path retracing
(4.1.3) of a memory: each frame's label comes over the bus (the sim-side expert's on
``expert/label``, which the planner executes; a human's on ``cmd/action``, which the camera
already executed) and each step's registration + label is written to ``dataset`` as a
navigator training row. For the human, a ``guide`` event per frame says where the active
keyframe is (``ahead_m``, ``right_m``, and ``yaw_deg``: the robot's heading minus the
keyframe's).
"""

from __future__ import annotations

import functools
import logging
import sys
import time
from collections import defaultdict
from typing import Any

import numpy as np

from topnav.mapping.views import Views, worth_a_view
from topnav.navigation.deadline import LatencyDeadline
from topnav.navigation.events import describe_event
from topnav.navigation.localize import LOCALIZE_ACCEPT_COST, LOCALIZE_TOP_K
from topnav.navigation.navigator import NO_MOTION, eps_nav_for
from topnav.perception.geometry import rotation_angle_deg
from topnav.perception.sensors import camera_change
from topnav.transport.bus import (
    COMMAND_KEY,
    EMBEDDING_KEY,
    EVENT_KEY,
    FRAME_KEY,
    GOAL_KEY,
    KEYFRAME_KEY,
    LABEL_KEY,
    LOCALIZATION_KEY,
    OBSTACLE_KEY,
    POLICY_KEY,
    REGISTRATION_KEY,
    MessageError,
    decode,
    fetch,
    gather,
    map_graph_key,
)
from topnav.transport.runtime import OperatorContext, SetupError, operator_context

log = logging.getLogger("topnav.planner")

STOPPED_EXIT = 3  # the task stopped short (the reason is on planner/event)

PARAMS = {
    "map": "",  # name of the map on the bus (map/<name>/graph); "": the one that is served
    "goal": -1,  # a map's goal node; a memory's goal is its last keyframe
    # Serve goals (a map only): wait for them on planner/goal (a ROS 2 robot's /topnav/goal,
    # through the bridge); each navigates from where the robot is, a newer one or -1 ends
    # the one going on, a goal the map has not is rejected (an event); until shut down.
    "goals": False,
    "top_k": LOCALIZE_TOP_K,  # keyframes registered per localization; 0: all (paper A4)
    "max_relocalizations": 5,
    # A dearer localization is taken only after looking around (topnav.navigation.mission).
    "accept_cost": LOCALIZE_ACCEPT_COST,
    # Low similarity must last this many frames before a map recovery: one frame below eps_nav
    # is often a view between keyframes (our embedder's cosines are compressed, see
    # topnav.scenarios), and the ok registration beside it says the robot is on its way.
    "low_similarity_frames": 3,
    "driver": "navigator",  # "expert" / "teleop": path retracing (ground truth / human)
    "dataset": "",
    # Low similarity to the active keyframe (A5): 0 takes the one of the embedder that the
    # run's embeddings name (topnav.params.EPS_NAV_BY_EMBEDDER: the paper's 0.84 is ResNet50's).
    "eps_nav": 0.0,
    # Deadlines (see the module text). DISK + LightGlue takes 450-650 ms a step on two cores,
    # and a step whose keyframe is new to the registration extracts twice: 3 x the median
    # covers that and some CPU contention. The ceiling, about twice its slowest healthy
    # step, is what a stall costs at most before it is reported (the next frame takes under
    # 0.1 s, so within 1.5 s of the stall). The floor keeps the fast waits (the camera's
    # frame, SIFT) from calling a scheduling hiccup stale. The first wait includes models'
    # first inference and keyframe fetches (DISK's first extraction: 2.1 s, then 0.9 s).
    "deadline_factor": 3.0,
    "deadline_floor_s": 0.5,
    "deadline_ceiling_s": 1.2,
    "deadline_first_s": 10.0,
    "deadline_window": 15,  # frames; about 10 s of a DISK + LightGlue run
    # The longest a commanded step takes to drive (s), added to the next frame's ceiling: 0
    # for the sim camera, which moves at once; a ROS 2 base drives 0.25 m under speed and
    # acceleration limits (ros2_bridge: about 1.3 s at 0.25 m/s, then it settles).
    "motion_s": 0.0,
    "stale_timeout_s": 60.0,  # stale this long: stop
    "label_timeout_s": 600.0,  # teleop driver: the most a human may take over one label
    "startup_timeout_s": 120.0,
    # A localization registers up to every keyframe of a route (146 took over 120 s on two
    # busy cores); the robot stays still meanwhile.
    "localize_timeout_s": 600.0,
    "max_steps": 3000,
    "max_fault_frames": 150,  # a faulty camera this many frames in a row: stop
    "localize": True,  # False: start at keyframe 0
    # Expert driver only: the chance that a turn is executed instead of the expert's
    # label (which is still what the row records), so that the training data also
    # holds the states a navigator reaches when it errs and must correct.
    "explore": 0.0,
    "seed": 0,
    # A camera other than the map's (its size, or K off by more than 5%) is refused at
    # start; true: warn and go on (registration uses each side's own K).
    "allow_camera_change": False,
}

# Where a retrace's labels come from, per driver: key and schema.
LABEL_KEYS = {"expert": (LABEL_KEY, "topnav.Label"),
              "teleop": (COMMAND_KEY, "topnav.Command")}


def relative_pose_from(msg: dict[str, Any]) -> Any:
    """The RelativePose a ``topnav.Registration`` message carries."""
    from topnav.perception.registration import RelativePose

    return RelativePose.from_tq(msg["t"], msg["q"], msg["rmse"], msg["matches"],
                                msg["inliers"], msg["ok"], msg["reason"])


def poses_from(loc: dict[str, Any]) -> dict[int, Any]:
    """keyframe id -> RelativePose of a ``topnav.Localization`` message."""
    from topnav.perception.registration import RelativePose

    return {int(k): RelativePose.from_tq(t, q, e, ok=ok) for k, t, q, e, ok in zip(
        loc["keyframes"], loc["t"], loc["q"], loc["rmse"], loc["ok"], strict=True)}


def map_checks(nodes: int, dim: int) -> dict[str, Any]:
    """Per input, what a well-formed message must also be for this map (topnav.transport.bus.Inbox's
    ``check``): an embedding of the map's length, keyframe ids among its nodes."""

    def embedding(msg: dict[str, Any]) -> str | None:
        n = len(msg["vector"])
        return None if n == dim else f"an embedding of {n} values; the map's have {dim}"

    def keyframe(msg: dict[str, Any]) -> str | None:
        k = msg["keyframe"]
        return None if k < nodes else f"keyframe {k}; the map has nodes 0..{nodes - 1}"

    def localization(msg: dict[str, Any]) -> str | None:
        bad = [int(k) for k in msg["keyframes"] if not 0 <= k < nodes]
        return f"keyframes {bad[:5]} are not nodes of the map" if bad else None

    return {"embedding": embedding, "registration": keyframe, "localization": localization}


def fetch_map(ctx: OperatorContext, name: str, timeout_s: float) -> dict[str, Any]:
    """The ``topnav.MapGraph`` named ``name`` (or the only one served), waiting up to
    ``timeout_s`` for the map operator; SystemExit saying what is wrong otherwise."""
    deadline = time.monotonic() + timeout_s
    while not ctx.stop.is_set():
        if name:
            try:
                return fetch(ctx.session, ctx.key(map_graph_key(name)), "topnav.MapGraph",
                             timeout=2.0)
            except MessageError as exc:
                problem = str(exc)
        else:
            graphs = {}
            for reply in ctx.session.get(ctx.key(map_graph_key("*")), timeout=2.0):
                if reply.ok is not None:
                    try:
                        msg = decode(reply.ok.payload.to_bytes(), "topnav.MapGraph")
                    except MessageError as exc:
                        log.warning("%s: %s", reply.ok.key_expr, exc)
                        continue
                    graphs[msg["name"]] = msg
            if len(graphs) == 1:
                return next(iter(graphs.values()))
            if len(graphs) > 1:
                raise SetupError(f"planner: {len(graphs)} maps are served ({sorted(graphs)}); "
                                 "name one with the parameter 'map'")
            problem = "no map operator answered map/*/graph"
        if time.monotonic() > deadline:
            raise SystemExit(f"planner: no map within startup_timeout_s ({timeout_s:.0f} s): "
                             f"{problem}")
        time.sleep(0.2)
    raise SystemExit("planner: shut down while waiting for the map")


def main(argv: list[str] | None = None) -> int:
    from topnav.navigation.routing import graph_from_edges

    with operator_context("planner", PARAMS, argv) as ctx:
        p = ctx.params
        if p["driver"] not in ("navigator", *LABEL_KEYS):
            raise SetupError(f"planner: driver {p['driver']!r}, expected navigator, expert "
                             "or teleop")
        if not -1.0 <= p["eps_nav"] <= 1.0:
            raise SetupError(f"planner: eps_nav {p['eps_nav']!r}: expected a cosine in -1..1 "
                             "(0: the embedder's)")
        served = fetch_map(ctx, p["map"], p["startup_timeout_s"])
        name, embeddings = served["name"], served["embeddings"]
        try:
            views = Views.of_map(embeddings, served.get("view_places"),
                                 served.get("view_embeddings"))
        except ValueError as exc:
            raise SetupError(f"planner: map {name!r}: {exc}") from None
        graph = None
        if served["layout"] == "graph":
            try:
                graph = graph_from_edges(len(embeddings), served["edges"], served["memories"],
                                         served.get("edge_costs"))
            except ValueError as exc:
                raise SetupError(f"planner: map {name!r}: {exc}") from None
            if p["driver"] != "navigator":
                raise SetupError("planner: path retracing (driver expert or teleop) follows a "
                                 f"memory, and {name!r} is a map")
            if not p["localize"]:
                raise SetupError(f"planner: localize false starts on a memory's first "
                                 f"keyframe, and {name!r} is a map (no first keyframe)")
            if not p["goals"] and not 0 <= p["goal"] < len(embeddings):
                raise SetupError(f"planner: goal {p['goal']} is not a node of map {name!r} "
                                 f"(0..{len(embeddings) - 1})")
        elif p["goals"]:
            raise SetupError(f"planner: goals are a map's nodes, and {name!r} is a memory")
        waits = deadlines(p)
        checks = map_checks(len(views), embeddings.shape[1])
        box = {k: ctx.inbox(key, kind, check=checks.get(k)) for k, key, kind in (
            ("frame", FRAME_KEY, "topnav.RGBD"),
            ("embedding", EMBEDDING_KEY, "topnav.Embedding"),
            ("registration", REGISTRATION_KEY, "topnav.Registration"),
            ("policy", POLICY_KEY, "topnav.PolicyAction"),
            ("obstacle", OBSTACLE_KEY, "topnav.Obstacle"),
            ("localization", LOCALIZATION_KEY, "topnav.Localization"),
        )}
        box["next"] = box["frame"]  # the frame after a command (next_frame)
        if p["driver"] in LABEL_KEYS:
            box["label"] = ctx.inbox(*LABEL_KEYS[p["driver"]])
        if p["goals"]:
            box["goal"] = ctx.inbox(GOAL_KEY, "topnav.Goal")
        ctx.ready()

        outcome = {"finished": False}

        def event(seq: int, what: str, **detail: Any) -> None:
            outcome["finished"] |= what == "finished"
            if what == "stopped" and ctx.stop.is_set():
                detail = {"reason": "the planner was shut down"}
            detail["run"] = ctx.run  # a task knows its own run's events
            log.info("%s", describe_event({"seq": seq, "event": what, "detail": detail}))
            ctx.publish(EVENT_KEY, "topnav.Event", seq=seq, event=what, detail=detail)

        def ask(seq: int, keyframe: int, candidates: list[int] | None = None) -> None:
            ctx.publish(KEYFRAME_KEY, "topnav.Keyframe", seq=seq, keyframe=keyframe,
                        memory=name, candidates=candidates)

        frame = box["frame"].wait_next(-1, timeout=p["startup_timeout_s"], stop=ctx.stop)
        if frame is None:
            event(0, "stopped", reason="no camera frame within startup_timeout_s")
            return 0 if ctx.stop.is_set() else STOPPED_EXIT
        seq = frame["seq"]
        height, width = frame["rgb"].shape[:2]
        changed = camera_change(served["K"], tuple(served["image_size"]), frame["K"],
                                (width, height))
        if changed is not None and not p["allow_camera_change"]:
            event(seq, "stopped", reason=changed, cause="camera_change")
            return STOPPED_EXIT
        if changed is not None:
            log.warning("%s; allow_camera_change: going on", changed)
        if p["goals"]:
            serve_goals(ctx, box, waits, name, views, graph, event, ask)
            return 0
        if seq > 0 and p["driver"] != "teleop":
            # A run already going (this planner was restarted): the operators answered this
            # frame before, so ask for a fresh one (no motion), which every operator answers.
            command(ctx, seq, NO_MOTION)
            if not next_frame(ctx, box, waits, seq, event, NO_MOTION):
                return 0 if ctx.stop.is_set() else STOPPED_EXIT
            seq += 1
        eps_nav = None
        if p["driver"] == "navigator":
            eps_nav = run_eps_nav(ctx, box, seq, event)
            if eps_nav is None:
                return 0 if ctx.stop.is_set() else STOPPED_EXIT
        event(seq, "started", memory=name, keyframes=len(embeddings), driver=p["driver"],
              **({"eps_nav": eps_nav} if eps_nav is not None else {}),
              **({"goal": p["goal"]} if graph is not None else {}),
              **({"camera_change": changed} if changed is not None else {}))
        if p["driver"] == "navigator":
            navigate(ctx, box, waits, views, graph, seq, event, ask,
                     p["goal"] if graph is not None else len(embeddings) - 1, eps_nav)
        else:
            retrace(ctx, box, waits, len(embeddings), seq, event, ask)
        return 0 if outcome["finished"] or ctx.stop.is_set() else STOPPED_EXIT


def serve_goals(ctx: OperatorContext, box: dict[str, Any], waits: Waits, name: str,
                views: Views, graph: Any, event: Any, ask: Any) -> None:
    """Goals from ``planner/goal``, one navigation each, until shut down (``goals``)."""
    nodes = views.places
    taken = None  # the seq of the last goal message acted on
    event(box["frame"].latest["seq"], "waiting", reason=f"map {name} of {nodes} nodes")
    while not ctx.stop.is_set():
        msg = box["goal"].wait_new(taken, timeout=0.5, stop=ctx.stop)
        if msg is None:
            continue
        taken = msg["seq"]
        seq, goal = box["frame"].latest["seq"], msg["goal"]
        if goal == -1:
            continue  # a cancel with nothing going on
        if not 0 <= goal < nodes:
            event(seq, "goal_rejected", goal=goal,
                  reason=f"not a node of map {name!r} (0..{nodes - 1})")
            continue
        # A frame from where the robot is now, which every operator answers afresh.
        command(ctx, seq, NO_MOTION)
        if not next_frame(ctx, box, waits, seq, event, NO_MOTION):
            return
        seq += 1
        eps_nav = run_eps_nav(ctx, box, seq, event)
        if eps_nav is None:
            return
        event(seq, "started", memory=name, keyframes=nodes, driver="navigator", goal=goal,
              eps_nav=eps_nav)

        def interrupted(started: int = taken) -> str | None:
            latest = box["goal"].latest
            if latest is None or latest["seq"] == started:
                return None
            return "cancelled" if latest["goal"] == -1 else f"a new goal, {latest['goal']}"

        navigate(ctx, box, waits, views, graph, seq, event, ask, goal, eps_nav, interrupted)
        event(box["frame"].latest["seq"], "waiting", reason="the last goal ended")


def command(ctx: OperatorContext, seq: int, action: str,
            distance_m: float | None = None) -> None:
    ctx.publish(COMMAND_KEY, "topnav.Command", seq=seq, action=action, distance_m=distance_m,
                source=ctx.params["driver"])


NAVIGATION_INPUTS = ("registration", "embedding", "policy", "obstacle", "frame")
LOCALIZING_INPUTS = ("embedding", "obstacle", "frame")

Waits = defaultdict[tuple[str, ...], LatencyDeadline]


def deadlines(p: dict[str, Any]) -> Waits:
    """A deadline per kind of wait (its inputs' names), from the planner's parameters;
    SetupError for parameters no deadline can have."""
    def make(motion_s: float = 0.0) -> LatencyDeadline:
        return LatencyDeadline(p["deadline_factor"], p["deadline_floor_s"] + motion_s,
                               p["deadline_ceiling_s"] + motion_s, p["deadline_first_s"],
                               p["deadline_window"])

    if not p["motion_s"] >= 0:
        raise SetupError(f"planner: motion_s {p['motion_s']!r}: expected seconds >= 0")
    try:
        make()
    except ValueError as exc:
        raise SetupError(f"planner: {exc}") from None
    waits: Waits = defaultdict(make)
    waits[("next",)] = make(p["motion_s"])  # the frame after a command waits for the motion
    return waits


def frame_inputs(ctx: OperatorContext, box: dict[str, Any], waits: Waits,
                 names: tuple[str, ...], seq: int, event: Any,
                 again: Any) -> dict[str, Any] | None:
    """Frame ``seq``'s messages from ``names`` under one deadline, ``waits[names]``, which
    learns how long they took. Any late: stale (see the module text), calling ``again()``
    (the request, sent once more) every deadline; None (after a ``stopped`` event) once
    stale for ``stale_timeout_s``."""
    p = ctx.params
    wait = waits[names]
    deadline_s = wait.deadline_s
    started = time.monotonic()
    got = gather({k: box[k] for k in names}, seq, deadline_s, ctx.stop)
    late = [k for k, v in got.items() if v is None]
    if not late:
        wait.observe(time.monotonic() - started)
        return got
    since = time.monotonic()
    median = wait.median_s
    event(seq, "stale", inputs=late, deadline_s=round(deadline_s, 3),
          median_s=None if median is None else round(median, 3))
    while not ctx.stop.is_set() and time.monotonic() - since < p["stale_timeout_s"]:
        again()
        more = gather({k: box[k] for k in late}, seq, deadline_s, ctx.stop)
        got.update({k: v for k, v in more.items() if v is not None})
        late = [k for k in late if got[k] is None]
        if not late:
            now = time.monotonic()
            # A stall is learnt too: one in the window leaves the median where it was, and an
            # operator that got slower for good (a busier CPU) stops being stale every step.
            wait.observe(now - started)
            event(seq, "resumed", after_s=round(now - since, 3))
            return got
    event(seq, "stopped", reason=f"{', '.join(late)} of frame {seq} stale for "
                                 f"{p['stale_timeout_s']:g} s")
    return None


def next_frame(ctx: OperatorContext, box: dict[str, Any], waits: Waits, seq: int, event: Any,
               action: str) -> bool:
    """Wait for frame ``seq + 1``, the camera's answer to ``action`` (sent again while
    stale: the camera takes a command for its current frame only, so a repeat is harmless)."""
    return frame_inputs(ctx, box, waits, ("next",), seq + 1, event,
                        functools.partial(command, ctx, seq, action)) is not None


def held_for_fault(ctx: OperatorContext, box: dict[str, Any], waits: Waits, watch: Any,
                   frame: dict[str, Any], seq: int, event: Any) -> str:
    """``go`` for a good camera frame (after faulty ones, with a ``resumed`` event); ``held``
    for a faulty one (topnav.perception.sensors: no motion, and the next frame came); ``end`` once
    the fault has lasted ``watch.max_frames`` or the next frame did not come (``stopped``)."""
    before = watch.faulty
    fault = watch.check(frame)
    if fault is None:
        if before:
            event(seq, "resumed", after_frames=before)
        return "go"
    if watch.faulty == 1 or watch.faulty % 50 == 0:
        event(seq, "sensor_fault", fault=fault, frames=watch.faulty)
    if watch.exhausted:
        event(seq, "stopped", reason=f"{fault} for {watch.faulty} frames")
        return "end"
    command(ctx, seq, NO_MOTION)
    return "held" if next_frame(ctx, box, waits, seq, event, NO_MOTION) else "end"


def run_eps_nav(ctx: OperatorContext, box: dict[str, Any], seq: int,
                event: Any) -> float | None:
    """The run's eps_nav: the parameter, or (0) that of the model frame ``seq``'s embedding
    names; None after a ``stopped`` event when there is none."""
    p = ctx.params
    if p["eps_nav"]:
        return float(p["eps_nav"])
    first = box["embedding"].wait_for(seq, p["startup_timeout_s"], ctx.stop)
    if first is None:
        event(seq, "stopped", reason=f"no embedding of frame {seq} within startup_timeout_s "
                                     f"({p['startup_timeout_s']:g} s)")
        return None
    try:
        return eps_nav_for(first["model"])
    except ValueError as exc:
        event(seq, "stopped", reason=str(exc))
        return None


def navigate(ctx: OperatorContext, box: dict[str, Any], waits: Waits, views: Views,
             graph: Any, seq: int, event: Any, ask: Any, goal: int, eps_nav: float,
             interrupted: Any = None) -> None:
    """The autonomous loop (A4 + A5) to ``goal`` until the mission finishes or stops, or
    ``interrupted()`` gives a reason to stop (a goal served: cancelled, or a newer one).

    Each place is registered against its view most like the last frame (its teach keyframe
    where the map learned none; the registration operator gives the pose in the place's
    frame), and its similarity is that of its view most like this frame. A frame worth a
    view of the place (topnav.mapping.views.worth_a_view) is told in a ``view_candidate``
    event with its pose in the place's frame, and each keyframe reached names the view it
    was reached by, its similarity and its registration's inliers."""
    from topnav.navigation.mission import Mission
    from topnav.navigation.navigator import FrameInputs
    from topnav.perception.sensors import SensorWatch

    p = ctx.params
    places = views.places
    mission = Mission(views.embeddings[:places], goal, graph=graph,
                      route=None if graph is not None else range(places),
                      eps_nav=eps_nav, top_k=p["top_k"],
                      max_relocalizations=p["max_relocalizations"],
                      accept_cost=p["accept_cost"], localize=p["localize"],
                      navigator_options={"low_similarity_frames": p["low_similarity_frames"]})
    watch = SensorWatch(p["max_fault_frames"])
    last_embedding = None
    for _ in range(p["max_steps"]):
        why = interrupted() if interrupted is not None else None
        if why:
            event(seq, "stopped", reason=why, cause="goal")
            return
        localizing = mission.localizing
        active = mission.active_keyframe
        # The view to register against, chosen by the last frame: this one's embedding
        # comes with its registration, not before.
        view = views.best_view(active, last_embedding)
        if not localizing:
            ask(seq, view)
        got = frame_inputs(ctx, box, waits,
                           LOCALIZING_INPUTS if localizing else NAVIGATION_INPUTS,
                           seq, event, (lambda: None) if localizing else
                           functools.partial(ask, seq, view))
        if got is None:
            return
        state = held_for_fault(ctx, box, waits, watch, got["frame"], seq, event)
        if state == "end":
            return
        if state == "held":
            seq += 1
            continue
        embedding = got["embedding"]["vector"]
        last_embedding = embedding
        best_views, similarities = views.best(embedding)
        if localizing:
            candidates = mission.candidates(embedding, views.place_embeddings(embedding))
            if not candidates:
                event(seq, "stopped", reason="no keyframe left to localize against")
                return
            asked = [int(best_views[c]) for c in candidates]
            ask(seq, asked[0], candidates=asked)
            loc = box["localization"].wait_for(seq, p["localize_timeout_s"], ctx.stop)
            if loc is None:
                event(seq, "stopped", reason=f"no localization of frame {seq} within "
                                             f"localize_timeout_s ({p['localize_timeout_s']:g} s)")
                return
            blocked = got["obstacle"]["nearest_m"] if got["obstacle"]["blocked"] else None
            poses = {int(views.place_of[v]): pose for v, pose in poses_from(loc).items()}
            decision = mission.localized(seq, poses, blocked_at_m=blocked)
        else:
            registration = relative_pose_from(got["registration"])
            decision = mission.step(FrameInputs(
                seq=seq, registration=registration,
                action=got["policy"]["action"], probs=got["policy"]["probs"],
                similarity=float(similarities[active]),
                obstacle=got["obstacle"]["blocked"], bumped=got["frame"]["blocked"],
                turn_away=got["obstacle"].get("turn_away")))
            distance = float(np.linalg.norm(registration.t))
            turn = rotation_angle_deg(registration.R)
            if not decision.events and worth_a_view(registration.ok, registration.inliers,
                                                    float(similarities[active]), distance,
                                                    turn):
                event(seq, "view_candidate", place=active, view=view,
                      similarity=round(float(similarities[active]), 4),
                      inliers=registration.inliers, distance_m=round(distance, 3),
                      t=[round(float(v), 5) for v in registration.t],
                      q=[round(float(v), 6) for v in registration.q])
        for what, detail in decision.events:
            if what == "keyframe" and not localizing:
                # How the place looked when reached: by which view, how alike, how many
                # inliers (topnav.tasks reads them into a run's result).
                detail = {**detail, "reached": active, "view": view,
                          "similarity": round(float(similarities[active]), 4),
                          "inliers": registration.inliers}
            event(seq, what, **detail)
        if decision.command is None:
            event(seq, "stopped", reason=decision.reason)
            return
        if decision.done:
            command(ctx, seq, "finish")
            event(seq, "finished", keyframe=decision.keyframe, steps=seq,
                  initial_node=mission.initial_node, path_initial=mission.path_initial,
                  path_final=mission.path, removed_edges=mission.removed_edges)
            return
        command(ctx, seq, decision.command, decision.distance_m)
        if not next_frame(ctx, box, waits, seq, event, decision.command):
            return
        seq += 1
    event(seq, "stopped", reason=f"max_steps {p['max_steps']} reached")


def retrace(ctx: OperatorContext, box: dict[str, Any], waits: Waits, keyframes: int, seq: int,
            event: Any, ask: Any) -> None:
    """Manual path retracing (4.1.3): each frame's label (the expert's or a human's, over the
    bus) is executed and becomes a training row with the frame's registration."""
    from topnav.navigation.policy import write_dataset
    from topnav.navigation.retrace import PathRetrace, guide

    p = ctx.params
    human = p["driver"] == "teleop"
    retracer = PathRetrace(keyframes, explore=0.0 if human else p["explore"], seed=p["seed"])
    event(seq, "localized", keyframe=0)
    try:
        for _ in range(p["max_steps"]):
            active = retracer.active
            ask(seq, active)
            # The expert labels each frame at once (its label is an input like the others);
            # a human takes up to label_timeout_s.
            got = frame_inputs(ctx, box, waits, ("registration",) if human else
                               ("registration", "label"), seq, event,
                               functools.partial(ask, seq, active))
            if got is None:
                return
            pose = relative_pose_from(got["registration"])
            if human:
                event(seq, "guide", keyframe=retracer.active, **guide(pose))
                got["label"] = box["label"].wait_for(seq, p["label_timeout_s"], ctx.stop)
                if got["label"] is None:
                    event(seq, "stopped", reason=f"no label for frame {seq} within "
                                                 f"{p['label_timeout_s']:g} s")
                    return
            label = got["label"]
            out = retracer.step(pose, label["action"])
            if out.advanced:
                event(seq, "keyframe", keyframe=out.keyframe)
            if out.done:
                if not human:  # the human's own command already went to the camera
                    command(ctx, seq, "finish")
                event(seq, "finished", keyframe=out.keyframe, steps=seq)
                return
            if not human:
                command(ctx, seq, out.command)
                if not next_frame(ctx, box, waits, seq, event, out.command):
                    return
            elif not frame_inputs(ctx, box, waits, ("next",), seq + 1, event, lambda: None):
                return  # the human's command went to the camera directly
            seq += 1
        event(seq, "stopped", reason=f"max_steps {p['max_steps']} reached")
    finally:
        if p["dataset"]:
            write_dataset(p["dataset"], retracer.rows)
            log.info("wrote %d rows to %s (%d failed registrations skipped)",
                     len(retracer.rows), p["dataset"], retracer.skipped)


if __name__ == "__main__":
    sys.exit(main())
