"""planner: the control loop's decision point, lock-step by frame ``seq``.

Per frame it waits (up to ``deadline_s``) for the frame's embedding, registration,
policy proposal and obstacle report, asks the navigator state machine
(topnav.navigator) what to do, and publishes ``planner/keyframe`` for the next
frame, then ``cmd/action`` and ``planner/event``. An input that misses its
deadline stops the robot (no motion) with the reason in a ``stopped`` event.

It also serves the visual memory's keyframes on ``map/<memory>/keyframe/<id>``.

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

from topnav.bus import encode
from topnav.params import EPS_NAV
from topnav.runtime import OperatorContext, operator_context

log = logging.getLogger("topnav.planner")

PARAMS = {
    "memory": "",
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


def main(argv: list[str] | None = None) -> int:
    from topnav.embedding import cosine_similarity
    from topnav.localize import localize
    from topnav.memory import VisualMemory
    from topnav.navigator import FrameInputs, Navigator
    from topnav.policy import write_dataset
    from topnav.registration import RelativePose
    from topnav.retrace import PathRetrace, guide
    from topnav.sim import retrace_action

    with operator_context("planner", PARAMS, argv) as ctx:
        p = ctx.params
        if not p["memory"]:
            raise SystemExit("planner: parameter 'memory' (a memory directory) is required")
        if p["driver"] not in ("navigator", "expert", "teleop"):
            raise SystemExit(f"planner: driver {p['driver']!r}, expected navigator, expert "
                             "or teleop")
        human = p["driver"] == "teleop"
        retracing = human or p["driver"] == "expert"
        memory = VisualMemory.load(p["memory"])
        name = memory_name(p["memory"])
        queryable = serve_keyframes(ctx, memory, name)
        box = {k: ctx.inbox(key, kind) for k, key, kind in (
            ("frame", "camera/rgbd", "topnav.RGBD"),
            ("embedding", "perception/embedding", "topnav.Embedding"),
            ("registration", "perception/registration", "topnav.Registration"),
            ("policy", "policy/action", "topnav.PolicyAction"),
            ("obstacle", "watchdog/obstacle", "topnav.Obstacle"),
            ("localization", "perception/localization", "topnav.Localization"),
        )}
        if human:
            box["label"] = ctx.inbox("cmd/action", "topnav.Command")
        ctx.ready()
        needed = ["registration", "frame"] if retracing else [
            "registration", "embedding", "policy", "obstacle", "frame"]

        def event(seq: int, what: str, **detail: Any) -> None:
            if what == "stopped" and ctx.stop.is_set():
                detail = {"reason": "the planner was shut down"}
            detail["run"] = p["run"]
            log.info("frame %d: %s %s", seq, what, detail)
            ctx.publish("planner/event", "topnav.Event", seq=seq, event=what, detail=detail)

        def ask(seq: int, keyframe: int, candidates: list[int] | None = None) -> None:
            ctx.publish("planner/keyframe", "topnav.Keyframe", seq=seq, keyframe=keyframe,
                        memory=name, candidates=candidates)

        retrace = PathRetrace(len(memory), explore=0.0 if human else p["explore"],
                              seed=p["seed"])
        frame = box["frame"].wait_next(-1, timeout=p["startup_timeout_s"], stop=ctx.stop)
        try:
            if frame is None:
                event(0, "stopped", reason="no camera frame within startup_timeout_s")
                return 0
            seq = frame["seq"]
            event(seq, "started", memory=name, keyframes=len(memory), driver=p["driver"])
            start = 0
            if p["localize"] and not retracing:
                ask(seq, 0, candidates=list(range(len(memory))))
                loc = box["localization"].wait_for(seq, p["startup_timeout_s"], ctx.stop)
                if loc is None:
                    event(seq, "stopped", reason="no localization within startup_timeout_s")
                    return 0
                poses = {int(k): RelativePose.from_tq(t, q, e, ok=ok) for k, t, q, e, ok in zip(
                    loc["keyframes"], loc["t"], loc["q"], loc["rmse"], loc["ok"], strict=True)}
                found = localize(poses)
                if found is None:
                    event(seq, "stopped", reason="no frontal keyframe: cannot localize")
                    return 0
                start = found
            event(seq, "localized", keyframe=start)
            navigator = Navigator(list(range(start, len(memory))), eps_nav=p["eps_nav"])
            active = start
            for _ in range(p["max_steps"]):
                ask(seq, active)
                got = {k: box[k].wait_for(seq, p["deadline_s"], ctx.stop) for k in needed}
                late = [k for k, v in got.items() if v is None]
                if late:
                    event(seq, "stopped", reason=f"{', '.join(late)} of frame {seq} missed "
                                                 f"the {p['deadline_s']} s deadline")
                    return 0
                if retracing:
                    pose = relative_pose_from(got["registration"])
                    if human:
                        event(seq, "guide", keyframe=retrace.active, **guide(pose))
                        label = box["label"].wait_for(seq, p["label_timeout_s"], ctx.stop)
                        if label is None:
                            event(seq, "stopped", reason=f"no label for frame {seq} within "
                                                         f"{p['label_timeout_s']} s")
                            return 0
                        label = label["action"]
                    else:
                        label = retrace_action(got["frame"]["pose_gt"],
                                               memory.poses_gt[retrace.active])
                    out = retrace.step(pose, label)
                    action, done, active = out.command, out.done, out.keyframe
                    if out.advanced:
                        event(seq, "keyframe", keyframe=active)
                else:
                    sim = float(cosine_similarity(got["embedding"]["vector"],
                                                  memory.embeddings[active]))
                    decision = navigator.step(FrameInputs(
                        seq=seq, registration=relative_pose_from(got["registration"]),
                        action=got["policy"]["action"], probs=got["policy"]["probs"],
                        similarity=sim, obstacle=got["obstacle"]["blocked"],
                        bumped=got["frame"]["blocked"]))
                    for what, detail in decision.events:
                        event(seq, what, **detail)
                    action, done, active = decision.command, decision.done, decision.keyframe
                    if action is None:
                        event(seq, "stopped", reason=decision.reason)
                        return 0
                if done:
                    if not human:  # the human's own command already went to the camera
                        ctx.publish("cmd/action", "topnav.Command", seq=seq, action="finish",
                                    source=p["driver"])
                    event(seq, "finished", keyframe=active, steps=seq)
                    return 0
                if not human:
                    ctx.publish("cmd/action", "topnav.Command", seq=seq, action=action,
                                source=p["driver"])
                nxt = box["frame"].wait_for(seq + 1, timeout=p["deadline_s"], stop=ctx.stop)
                if nxt is None:
                    event(seq, "stopped", reason=f"frame {seq + 1} missed the deadline")
                    return 0
                seq += 1
            event(seq, "stopped", reason=f"max_steps {p['max_steps']} reached")
            return 0
        finally:
            if retracing and p["dataset"]:
                write_dataset(p["dataset"], retrace.rows)
                log.info("wrote %d rows to %s (%d failed registrations skipped)",
                         len(retrace.rows), p["dataset"], retrace.skipped)
            queryable.undeclare()


if __name__ == "__main__":
    sys.exit(main())
