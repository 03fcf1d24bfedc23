"""A recorded navigation run again, through today's operators (``topnav replay``).

The recording's camera frames go, lock-step, through the map, embedding, registration,
policy, watchdog and planner operators of the run as its recorder described it (the
dataflow: modules and parameters), with today's code and with any parameter that
``overrides`` changes. The ``recorded_camera`` operator takes the camera's place: it serves
the recorded frames in order, each once the previous one is answered. Every frame whose
decision differs from the recorded one is listed with both: the command (``cmd/action``)
and what the planner asked registration for (``planner/keyframe``: a keyframe, or the
candidates of a localization). Identical code and parameters give no difference.

After a first difference the planner still sees the recorded frames, which no longer follow
from its decisions: later rows say what today's code decides from those frames, not where
the robot would have gone.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from topnav.progress import QUIET, Progress, advance
from topnav.transport.bus import COMMAND_KEY, EVENT_KEY, KEYFRAME_KEY, Inbox, decode
from topnav.transport.dataflow import Dataflow, DataflowError, with_overrides, with_params
from topnav.transport.recording import iter_messages, recorded_dataflow, recorded_frames

# What the replay runs again: the recorded run's deciding operators (the camera's frames
# come from the recording, nothing else is needed to decide).
REPLAYED = ("map", "embedding", "registration", "policy", "watchdog", "planner")
DECISION_KEYS = (COMMAND_KEY, KEYFRAME_KEY)


def decision_of(key: str, msg: dict[str, Any]) -> dict[str, Any]:
    """The part of a ``cmd/action`` or ``planner/keyframe`` message that is a decision."""
    if key == COMMAND_KEY:
        return {"action": msg["action"]}
    if msg.get("candidates"):
        return {"localize": sorted(int(k) for k in msg["candidates"])}
    return {"keyframe": int(msg["keyframe"])}


def add_decision(decisions: dict[int, dict[str, Any]], key: str, msg: dict[str, Any]) -> None:
    """Record one message's decision under its ``seq`` (the first of each key per ``seq``)."""
    row = decisions.setdefault(int(msg["seq"]), {})
    for name, value in decision_of(key, msg).items():
        row.setdefault(name, value)


def recorded_decisions(path: str | Path) -> dict[int, dict[str, Any]]:
    """seq -> the recorded planner's decisions on that frame."""
    decisions: dict[int, dict[str, Any]] = {}
    for topic, payload, _t in iter_messages(path, topics=[f"*/{k}" for k in DECISION_KEYS]):
        key = next(k for k in DECISION_KEYS if topic.endswith("/" + k))
        add_decision(decisions, key, decode(payload))
    return decisions


def differences(recorded: dict[int, dict[str, Any]],
                replayed: dict[int, dict[str, Any]]) -> list[dict[str, Any]]:
    """Each seq whose decisions differ, with both (None: no decision on that frame)."""
    return [{"seq": s, "recorded": recorded.get(s), "replayed": replayed.get(s)}
            for s in sorted(set(recorded) | set(replayed))
            if recorded.get(s) != replayed.get(s)]


def replay_flow(flow: Dataflow, recording: Path, described: dict[str, Any],
                overrides: Iterable[str]) -> Dataflow:
    """``flow`` with the recorded run's parameters, then ``overrides``, and the
    recorded camera in the camera's place."""
    recorded = described["operators"]
    missing = [name for name in REPLAYED if name not in recorded]
    if missing:
        raise ValueError(f"{recording}: the recorded run has no {', '.join(missing)} operator")
    planner = recorded["planner"]["params"]
    if planner.get("driver", "navigator") != "navigator":
        raise ValueError(f"{recording}: a {planner['driver']!r} run; replay takes navigation "
                         "runs (planner driver navigator)")
    params = {name: recorded[name]["params"] for name in REPLAYED if recorded[name]["params"]}
    try:
        flow = with_params(flow, **params)
        flow = with_overrides(flow, list(overrides)) if overrides else flow
    except DataflowError as exc:
        raise ValueError(f"{recording}: cannot run it again with today's operators: "
                         f"{exc}") from None
    from topnav.tasks import OBSERVER

    return with_params(flow,
        recorded_camera={"recording": str(recording), "wait_for": [*REPLAYED, OBSERVER]})


def replay(flow: Dataflow, recording: Path, overrides: Iterable[str] = (),
           timeout_s: float = 3600.0, progress: Progress = QUIET) -> dict[str, Any]:
    """Run a navigation recording again (see the module text); the decisions that differ."""
    from topnav.tasks import TaskError, observer_ready, running, supervise_until

    described = recorded_dataflow(recording)
    if described is None:
        raise TaskError(f"{recording}: no dataflow in its metadata (recorded by hand, or "
                        "before recordings kept one): nothing to run again")
    last_seq = max((f["seq"] for f in recorded_frames(recording)), default=None)
    if last_seq is None:
        raise TaskError(f"{recording}: no camera frames to replay")
    recorded = recorded_decisions(recording)
    run = uuid.uuid4().hex[:12]
    try:
        flow = replay_flow(flow, recording, described, overrides)
    except ValueError as exc:
        raise TaskError(str(exc)) from None
    replayed: dict[int, dict[str, Any]] = {}
    ended: list[dict[str, Any]] = []
    with running(flow, [*REPLAYED, "recorded_camera"], recording.parent / "logs", run) as (
            sup, session):
        inboxes = [Inbox(session, flow.key(key), kind, on_message=lambda m, key=key:
                         add_decision(replayed, key, m))
                   for key, kind in ((COMMAND_KEY, "topnav.Command"),
                                     (KEYFRAME_KEY, "topnav.Keyframe"))]

        def on_event(ev: dict[str, Any]) -> None:
            if ev["detail"].get("run") == run and ev["event"] in ("finished", "stopped"):
                ended.append(ev)

        inboxes.append(Inbox(session, flow.key(EVENT_KEY), "topnav.Event",
                             on_message=on_event))
        ready = observer_ready(session, flow)
        with progress.bar(f"replay {recording.name}", total=last_seq + 1, unit="frame") as bar:

            def done() -> bool:
                advance(bar, len(replayed))
                return bool(ended) or "action" in replayed.get(last_seq, {})

            supervise_until(sup, done, timeout_s, f"replay {recording}")
        ready.undeclare()
        for inbox in inboxes:
            inbox.close()
    diffs = differences(recorded, replayed)
    return {"recording": str(recording), "frames": last_seq + 1,
            "recorded_decisions": len(recorded), "replayed_decisions": len(replayed),
            "overrides": list(overrides), "differences": diffs,
            "first_difference": diffs[0]["seq"] if diffs else None,
            "replayed_end": ended[0]["event"] if ended else "recording ended"}
