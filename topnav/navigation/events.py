"""Planner events (``topnav.Event``) as short lines for people: the one formatter that task
progress, the planner's log, command output and video captions all use."""

from __future__ import annotations

from typing import Any


def _nodes(path: Any) -> str:
    path = list(path or [])
    return f"{len(path)} nodes to {path[-1]}" if path else "no path"


def _commands(commands: list[str]) -> str:
    """``["left", "left", "forward", "forward 0.10"]`` -> ``left x2, forward, forward 0.10``."""
    runs: list[list[Any]] = []
    for c in commands:
        if runs and runs[-1][0] == c:
            runs[-1][1] += 1
        else:
            runs.append([c, 1])
    return ", ".join(c if n == 1 else f"{c} x{n}" for c, n in runs) or "none"


def event_text(ev: dict[str, Any]) -> str:
    """What one event says, without its step: ``low similarity 0.74 at node 77 ->
    continue``. An event whose detail lacks what its kind carries (another planner's, or a
    stray one on the bus: the live viewer shows whatever comes) is given as it is."""
    what, detail = ev["event"], ev.get("detail") or {}
    try:
        return _text(what, detail)
    except (KeyError, TypeError, ValueError, IndexError):
        shown = ", ".join(f"{k} {v}" for k, v in detail.items() if k != "run")
        return f"{what}: {shown}" if shown else what


def _text(what: str, d: dict[str, Any]) -> str:
    if what == "started":
        goal = f", goal node {d['goal']}" if "goal" in d else ""
        eps_nav = f", eps_nav {d['eps_nav']:.2f}" if "eps_nav" in d else ""
        camera = f"; {d['camera_change']}" if "camera_change" in d else ""
        return (f"started: {d.get('keyframes', '?')} keyframes, driver {d.get('driver', '?')}"
                f"{goal}{eps_nav}{camera}")
    if what == "localized":
        cost = f" (cost {d['cost']:.1f})" if isinstance(d.get("cost"), (int, float)) else ""
        passed = ", passed: on to the next" if d.get("passed") else ""
        return (f"localized at node {d['keyframe']}{cost}{passed}; path of "
                f"{_nodes(d.get('path'))}")
    if what == "keyframe":
        where = f" (path position {d['index']})" if "index" in d else ""
        return f"keyframe {d['keyframe']} is next{where}"
    if what == "recovery":
        similarity = f" {d['similarity']:.2f}" if "similarity" in d else ""
        return (f"{str(d.get('cause', '?')).replace('_', ' ')}{similarity} at node "
                f"{d.get('keyframe', '?')} -> {d.get('action', '?')}")
    if what == "edge_removed":
        until = ", until a keyframe is reached" if d.get("restorable") else ""
        return (f"edge {d['from']} -> {d['to']} removed ({str(d['cause']).replace('_', ' ')}"
                f"{until})")
    if what == "edge_restored":
        return (f"edge {d['from']} -> {d['to']} restored at cost {d['cost']:g} (removed for "
                f"{str(d['cause']).replace('_', ' ')})")
    if what == "unreachable":
        return (f"localized at node {d['keyframe']} (cost {d['cost']:.1f}); the goal node "
                f"{d['goal']} cannot be reached from it")
    if what == "manoeuvre":
        why = {"turned": "turned {heading_deg:.0f} deg from the robot",
               "passed": "passed, behind the robot", "beside": "beside the robot"}[d["why"]]
        return (f"manoeuvre onto node {d['keyframe']} ({why.format(**d)}, "
                f"{d['distance_m']:.2f} m away): {_commands(d['commands'])}")
    if what == "replanned":
        return f"replanned from node {d['from']}: {_nodes(d.get('path'))}"
    if what == "relocalizing":
        return f"{d['reason']}: turning {d['action']} (turn {d['turn']})"
    if what == "relocalize":
        return f"localizing again (attempt {d['attempt']}): {d['reason']}"
    if what == "finished":
        return f"finished at keyframe {d['keyframe']}"
    if what == "stopped":
        return f"stopped: {d.get('reason', '?')}"
    if what == "stale":
        usual = (f" (usually {d['median_s']:.2f} s)"
                 if isinstance(d.get("median_s"), (int, float)) else "")
        return (f"waiting (no motion): {', '.join(d['inputs'])} late over the "
                f"{d['deadline_s']:g} s deadline{usual}")
    if what == "resumed":
        return (f"inputs back after {d['after_s']:.1f} s: going on" if "after_s" in d
                else f"the camera is good again after {d['after_frames']} frames")
    if what == "sensor_fault":
        return f"holding still: {d['fault']} ({d['frames']} frames)"
    if what == "waiting":
        return f"waiting for a goal ({d['reason']})" if "reason" in d else "waiting for a goal"
    if what == "view_candidate":
        return (f"node {d['place']} looks changed (similarity {d['similarity']:.2f}, "
                f"{d['inliers']} inliers, {d['distance_m']:.2f} m away): a view to learn")
    if what == "goal_rejected":
        return f"goal {d['goal']} rejected: {d['reason']}"
    if what == "guide":
        if not d.get("ok"):
            return f"keyframe {d['keyframe']}: not registered, turn to find it"
        return (f"keyframe {d['keyframe']}: {d['ahead_m']:.2f} m ahead, {d['right_m']:.2f} m "
                f"right, you are turned {d['yaw_deg']:.0f} deg from it")
    return what


def describe_event(ev: dict[str, Any]) -> str:
    """One event as a line: ``step 247  low similarity 0.74 at node 77 -> continue``."""
    return f"step {ev['seq']}  {event_text(ev)}"
