"""planner: the control loop's decision point, lock-step by frame ``seq``.

Per frame it gathers (under one ``deadline_s`` for them all) the frame's embedding,
registration, policy proposal and obstacle report, asks the mission state machine
(topnav.mission: localization, Dijkstra, the A5 navigator, relocalization) what to do, and
publishes ``planner/keyframe`` for the next frame, then ``cmd/action`` and ``planner/event``.
An input that misses its deadline stops the robot (no motion) with the reason in a
``stopped`` event.

It navigates a topological map (``map``, to node ``goal``) or follows one visual memory
(``memory``, to its last keyframe), and serves the keyframes on
``map/<name>/keyframe/<id>``.

With ``driver: expert`` it is the paper's manual path retracing (4.1.3) done by a
ground-truth expert: the expert's label is executed and each step's
registration + label is written to ``dataset`` as a navigator training row.
With ``driver: teleop`` a human labels instead: the teleop operator's command
for frame ``seq`` is the label (the camera executes it), and a ``guide`` event
per frame tells the human where the active keyframe is (``ahead_m``,
``right_m``, and ``yaw_deg``: the robot's heading minus the keyframe's).
"""

from __future__ import annotations

import logging
import re
import sys
from pathlib import Path
from typing import Any

from topnav.bus import encode, gather
from topnav.localize import LOCALIZE_ACCEPT_COST, LOCALIZE_TOP_K
from topnav.params import EPS_NAV
from topnav.runtime import OperatorContext, operator_context

log = logging.getLogger("topnav.planner")

PARAMS = {
    "memory": "",
    "map": "",  # a topological map folder: navigate to node `goal` (instead of `memory`)
    "goal": -1,
    "top_k": LOCALIZE_TOP_K,  # keyframes registered per localization; 0: all (paper A4)
    "max_relocalizations": 5,
    # A dearer localization is taken only after looking around (topnav.mission).
    "accept_cost": LOCALIZE_ACCEPT_COST,
    # Low similarity must last this many frames before a map recovery: one frame below eps_nav
    # is often a view between keyframes (our embedder's cosines are compressed, see
    # topnav.scenarios), and the ok registration beside it says the robot is on its way.
    "low_similarity_frames": 3,
    "driver": "navigator",  # "expert" / "teleop": path retracing (ground truth / human)
    "dataset": "",
    "eps_nav": EPS_NAV,
    "deadline_s": 10.0,
    "label_timeout_s": 600.0,  # teleop driver: the most a human may take over one label
    "startup_timeout_s": 120.0,
    "max_steps": 3000,
    "localize": True,  # False: start at keyframe 0
    "run": "",  # copied into every event, so a task knows its own run's events
    # Expert driver only: the chance that a turn is executed instead of the expert's
    # label (which is still what the row records), so that the training data also
    # holds the states a navigator reaches when it errs and must correct.
    "explore": 0.0,
    "seed": 0,
}


def memory_name(path: str) -> str:
    """A key-expression-safe name for a memory directory."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", Path(path).resolve().name) or "memory"


def serve_keyframes(ctx: OperatorContext, memory: Any, name: str) -> Any:
    """Declare the ``map/<name>/keyframe/*`` queryable."""

    def on_query(query: Any) -> None:
        kid_text = str(query.key_expr).rsplit("/", 1)[-1]
        if not kid_text.isdigit() or int(kid_text) >= len(memory):
            query.reply_err(f"no keyframe {kid_text!r} in memory {name!r} "
                            f"(0..{len(memory) - 1})".encode())
            return
        kid = int(kid_text)
        query.reply(query.key_expr, encode(
            "topnav.KeyframeData", seq=kid, keyframe=kid, rgb=memory.rgb[kid],
            depth=memory.depth[kid], K=memory.K_cam))

    return ctx.session.declare_queryable(ctx.key(f"map/{name}/keyframe/*"), on_query)


def relative_pose_from(msg: dict[str, Any]) -> Any:
    """The RelativePose a ``topnav.Registration`` message carries."""
    from topnav.registration import RelativePose

    return RelativePose.from_tq(msg["t"], msg["q"], msg["rmse"], msg["matches"],
                                msg["inliers"], msg["ok"], msg["reason"])


def poses_from(loc: dict[str, Any]) -> dict[int, Any]:
    """keyframe id -> RelativePose of a ``topnav.Localization`` message."""
    from topnav.registration import RelativePose

    return {int(k): RelativePose.from_tq(t, q, e, ok=ok) for k, t, q, e, ok in zip(
        loc["keyframes"], loc["t"], loc["q"], loc["rmse"], loc["ok"], strict=True)}


def main(argv: list[str] | None = None) -> int:
    from topnav.memory import VisualMemory
    from topnav.topomap import TopologicalMap

    with operator_context("planner", PARAMS, argv) as ctx:
        p = ctx.params
        if bool(p["map"]) == bool(p["memory"]):
            raise SystemExit("planner: give exactly one of the parameters 'map' (a map folder) "
                             "and 'memory' (a memory folder)")
        if p["driver"] not in ("navigator", "expert", "teleop"):
            raise SystemExit(f"planner: driver {p['driver']!r}, expected navigator, expert "
                             "or teleop")
        if p["map"] and p["driver"] != "navigator":
            raise SystemExit("planner: path retracing (driver expert or teleop) follows a "
                             "'memory', not a map")
        graph = None
        if p["map"]:
            topo = TopologicalMap.load(p["map"])
            keyframes, graph = topo.keyframes, topo.graph
            if not 0 <= p["goal"] < len(keyframes):
                raise SystemExit(f"planner: goal {p['goal']} is not a node of {p['map']} "
                                 f"(0..{len(keyframes) - 1})")
        else:
            keyframes = VisualMemory.load(p["memory"])
        name = memory_name(p["map"] or p["memory"])
        queryable = serve_keyframes(ctx, keyframes, name)
        box = {k: ctx.inbox(key, kind) for k, key, kind in (
            ("frame", "camera/rgbd", "topnav.RGBD"),
            ("embedding", "perception/embedding", "topnav.Embedding"),
            ("registration", "perception/registration", "topnav.Registration"),
            ("policy", "policy/action", "topnav.PolicyAction"),
            ("obstacle", "watchdog/obstacle", "topnav.Obstacle"),
            ("localization", "perception/localization", "topnav.Localization"),
        )}
        if p["driver"] == "teleop":
            box["label"] = ctx.inbox("cmd/action", "topnav.Command")
        ctx.ready()

        def event(seq: int, what: str, **detail: Any) -> None:
            if what == "stopped" and ctx.stop.is_set():
                detail = {"reason": "the planner was shut down"}
            detail["run"] = p["run"]
            log.info("frame %d: %s %s", seq, what, detail)
            ctx.publish("planner/event", "topnav.Event", seq=seq, event=what, detail=detail)

        def ask(seq: int, keyframe: int, candidates: list[int] | None = None) -> None:
            ctx.publish("planner/keyframe", "topnav.Keyframe", seq=seq, keyframe=keyframe,
                        memory=name, candidates=candidates)

        frame = box["frame"].wait_next(-1, timeout=p["startup_timeout_s"], stop=ctx.stop)
        try:
            if frame is None:
                event(0, "stopped", reason="no camera frame within startup_timeout_s")
                return 0
            event(frame["seq"], "started", memory=name, keyframes=len(keyframes),
                  driver=p["driver"], **({"goal": p["goal"]} if graph is not None else {}))
            if p["driver"] == "navigator":
                navigate(ctx, box, keyframes, graph, frame["seq"], event, ask)
            else:
                retrace(ctx, box, keyframes, frame["seq"], event, ask)
            return 0
        finally:
            queryable.undeclare()


def command(ctx: OperatorContext, seq: int, action: str) -> None:
    ctx.publish("cmd/action", "topnav.Command", seq=seq, action=action,
                source=ctx.params["driver"])


NAVIGATION_INPUTS = ("registration", "embedding", "policy", "obstacle", "frame")


def frame_inputs(ctx: OperatorContext, box: dict[str, Any], names: tuple[str, ...], seq: int,
                 event: Any) -> dict[str, Any] | None:
    """Frame ``seq``'s messages from ``names`` under one deadline; None (and a ``stopped``
    event naming the late ones) when any missed it."""
    got = gather({k: box[k] for k in names}, seq, ctx.params["deadline_s"], ctx.stop)
    late = [k for k, v in got.items() if v is None]
    if late:
        event(seq, "stopped", reason=f"{', '.join(late)} of frame {seq} missed the "
                                     f"{ctx.params['deadline_s']} s deadline")
        return None
    return got


def next_frame(ctx: OperatorContext, box: dict[str, Any], seq: int, event: Any) -> bool:
    """Wait for frame ``seq + 1`` (the answer to the command just sent)."""
    if box["frame"].wait_for(seq + 1, timeout=ctx.params["deadline_s"], stop=ctx.stop) is None:
        event(seq, "stopped", reason=f"frame {seq + 1} missed the deadline")
        return False
    return True


def navigate(ctx: OperatorContext, box: dict[str, Any], keyframes: Any, graph: Any, seq: int,
             event: Any, ask: Any) -> None:
    """The autonomous loop (A4 + A5) until the mission finishes or stops."""
    from topnav.embedding import cosine_similarity
    from topnav.mission import Mission
    from topnav.navigator import FrameInputs

    p = ctx.params
    goal = p["goal"] if graph is not None else len(keyframes) - 1
    mission = Mission(keyframes.embeddings, goal, graph=graph,
                      route=None if graph is not None else range(len(keyframes)),
                      eps_nav=p["eps_nav"], top_k=p["top_k"],
                      max_relocalizations=p["max_relocalizations"],
                      accept_cost=p["accept_cost"], localize=p["localize"],
                      navigator_options={"low_similarity_frames": p["low_similarity_frames"]})
    for _ in range(p["max_steps"]):
        if mission.localizing:
            got = frame_inputs(ctx, box, ("embedding", "obstacle"), seq, event)
            if got is None:
                return
            candidates = mission.candidates(got["embedding"]["vector"])
            if not candidates:
                event(seq, "stopped", reason="no keyframe left to localize against")
                return
            ask(seq, candidates[0], candidates=candidates)
            loc = box["localization"].wait_for(seq, p["startup_timeout_s"], ctx.stop)
            if loc is None:
                event(seq, "stopped", reason=f"no localization of frame {seq} within "
                                             "startup_timeout_s")
                return
            blocked = got["obstacle"]["nearest_m"] if got["obstacle"]["blocked"] else None
            decision = mission.localized(seq, poses_from(loc), blocked_at_m=blocked)
        else:
            ask(seq, mission.active_keyframe)
            got = frame_inputs(ctx, box, NAVIGATION_INPUTS, seq, event)
            if got is None:
                return
            active = mission.active_keyframe
            decision = mission.step(FrameInputs(
                seq=seq, registration=relative_pose_from(got["registration"]),
                action=got["policy"]["action"], probs=got["policy"]["probs"],
                similarity=float(cosine_similarity(got["embedding"]["vector"],
                                                   keyframes.embeddings[active])),
                obstacle=got["obstacle"]["blocked"], bumped=got["frame"]["blocked"]))
        for what, detail in decision.events:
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
        command(ctx, seq, decision.command)
        if not next_frame(ctx, box, seq, event):
            return
        seq += 1
    event(seq, "stopped", reason=f"max_steps {p['max_steps']} reached")


def retrace(ctx: OperatorContext, box: dict[str, Any], memory: Any, seq: int, event: Any,
            ask: Any) -> None:
    """Manual path retracing (4.1.3): labels from the expert or a human become training rows."""
    from topnav.policy import write_dataset
    from topnav.retrace import PathRetrace, guide
    from topnav.sim import retrace_action

    p = ctx.params
    human = p["driver"] == "teleop"
    retracer = PathRetrace(len(memory), explore=0.0 if human else p["explore"], seed=p["seed"])
    event(seq, "localized", keyframe=0)
    try:
        for _ in range(p["max_steps"]):
            ask(seq, retracer.active)
            got = frame_inputs(ctx, box, ("registration", "frame"), seq, event)
            if got is None:
                return
            pose = relative_pose_from(got["registration"])
            if human:
                event(seq, "guide", keyframe=retracer.active, **guide(pose))
                label = box["label"].wait_for(seq, p["label_timeout_s"], ctx.stop)
                if label is None:
                    event(seq, "stopped", reason=f"no label for frame {seq} within "
                                                 f"{p['label_timeout_s']} s")
                    return
                label = label["action"]
            else:
                label = retrace_action(got["frame"]["pose_gt"], memory.poses_gt[retracer.active])
            out = retracer.step(pose, label)
            if out.advanced:
                event(seq, "keyframe", keyframe=out.keyframe)
            if out.done:
                if not human:  # the human's own command already went to the camera
                    command(ctx, seq, "finish")
                event(seq, "finished", keyframe=out.keyframe, steps=seq)
                return
            if not human:
                command(ctx, seq, out.command)
            if not next_frame(ctx, box, seq, event):
                return
            seq += 1
        event(seq, "stopped", reason=f"max_steps {p['max_steps']} reached")
    finally:
        if p["dataset"]:
            write_dataset(p["dataset"], retracer.rows)
            log.info("wrote %d rows to %s (%d failed registrations skipped)",
                     len(retracer.rows), p["dataset"], retracer.skipped)


if __name__ == "__main__":
    sys.exit(main())
