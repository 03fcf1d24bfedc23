"""The paper's phases as runs of the operator graph: teach, retrace, repeat.

Each task starts the operators it needs from the dataflow file (as processes,
through :class:`topnav.transport.dataflow.Supervisor`), watches the bus from its own Zenoh
session and returns a summary. There is no second control loop: the planner
operator decides, the camera operator executes.

Building a visual memory from a recording is offline work over MCAP
(:func:`build_memory`).
"""

from __future__ import annotations

import logging
import math
import queue
import time
import uuid
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

import numpy as np

from topnav.navigation.events import describe_event
from topnav.params import (
    D_STEP_M,
    EPS_LATERAL,
    EPS_SELECT,
    EPS_VISUAL,
    EPS_VISUAL_BIN,
    EPS_VISUAL_RANGE,
    EPS_Z_M,
    MAX_KEYFRAME_GAP,
    THETA_STEP_RAD,
)
from topnav.perception.backends import AUTO, DEFAULT_BACKEND, describe_backend, resolve_backend
from topnav.progress import QUIET, Progress, advance
from topnav.transport.bus import EVENT_KEY, FRAME_KEY, Inbox, map_name, open_session
from topnav.transport.dataflow import DEFAULT_MACHINE, Dataflow, Supervisor, with_params
from topnav.transport.dataflow.loading import operator_params
from topnav.transport.recording import recorded_frames
from topnav.transport.runtime import alive_key

log = logging.getLogger("topnav.tasks")


class TaskError(RuntimeError):
    """A task that could not run to its end (an operator gave up, a time-out)."""


@contextmanager
def running(flow: Dataflow, operators: list[str], log_dir: Path,
            run: str | None = None) -> Iterator[tuple[Any, Any]]:
    """Start ``operators`` of ``flow`` (as run ``run``; default a fresh id) and open an
    observer session on its hub.

    A task runs on the hub's machine: operators the file places on another machine are that
    machine's launcher's (``topnav run FILE --machine NAME``), and the camera waits for them.
    """
    here = [name for name in operators if flow.operators[name].machine == flow.hub]
    for name in sorted(set(operators) - set(here)):
        log.info("%s runs on machine %s: expected from its launcher there", name,
                 flow.operators[name].machine)
    with Supervisor(flow, machine=flow.hub, only=here, log_dir=log_dir, run_id=run) as sup:
        session = open_session(connect=[flow.endpoint], listen=flow.listen_for(flow.hub),
                               tls=flow.tls_for(flow.hub))
        try:
            yield sup, session
        finally:
            session.close()


# The task's own session counts as a participant: the camera's first frame waits for it,
# so that the task sees (and scores) every frame.
OBSERVER = "task"


def observer_ready(session: Any, flow: Dataflow) -> Any:
    """Announce that the task's subscriptions are declared; keep the token while running."""
    return session.liveliness().declare_token(alive_key(flow.prefix, OBSERVER))


class Trajectory:
    """The camera frames' actions and ground-truth poses (where they have one: a simulator's,
    for scoring), by ``seq``."""

    def __init__(self, session: Any, flow: Dataflow, run: str | None = None) -> None:
        self.poses: dict[int, np.ndarray] = {}
        self.actions: dict[int, str] = {}
        self.blocked = 0
        self._inbox = Inbox(session, flow.key(FRAME_KEY), "topnav.RGBD",
                            on_message=self._add, keep=2, run=run)

    def _add(self, msg: dict[str, Any]) -> None:
        if msg["seq"] not in self.actions:
            if msg["pose_gt"] is not None:
                self.poses[msg["seq"]] = msg["pose_gt"]
            self.actions[msg["seq"]] = msg["action"]
            self.blocked += bool(msg["blocked"])

    def ordered(self) -> np.ndarray:
        return np.array([self.poses[k] for k in sorted(self.poses)]).reshape(-1, 3)

    def length_m(self) -> float:
        xy = self.ordered()[:, :2]
        return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum()) if len(xy) > 1 else 0.0

    def close(self) -> None:
        self._inbox.close()


def supervise_until(sup: Any, done: Callable[[], bool], timeout_s: float, what: str) -> None:
    """Poll the supervisor until ``done()``; TaskError when it gave up on an operator or
    ``timeout_s`` passed."""
    deadline = time.monotonic() + timeout_s
    while not done():
        sup.poll()
        if sup.failed:
            why = "; ".join(f"{name}: {reason}" for name, reason in sup.gave_up_on().items())
            raise TaskError(f"{what}: gave up on {', '.join(sup.failed)} ({why}; logs in "
                            f"{sup.log_dir})")
        if time.monotonic() > deadline:
            raise TaskError(f"{what}: not done within {timeout_s:.0f} s")
        time.sleep(0.05)


def driven_for(sup: Any, poll: Callable[[], bool], seconds: float, what: str) -> None:
    """Supervise a drive by someone else for ``seconds`` or until Ctrl-C (either ends it
    well); TaskError when the supervisor gave up on an operator."""
    end = time.monotonic() + seconds
    with suppress(KeyboardInterrupt):
        supervise_until(sup, lambda: poll() or time.monotonic() > end, math.inf, what)


def teach(flow: Dataflow, scene: str, route: str, out: Path, seed: int = 0,
          teleop: bool = False, timeout_s: float = 1800.0,
          progress: Progress = QUIET, robot: str = "sim", twist: bool = False,
          day: int = 0) -> dict[str, Any]:
    """Drive ``route`` (scripted expert, or a human with ``teleop``) and record it to ``out``;
    ``robot``: what is driven (:func:`robot_source`; the expert steers by ground truth, so a
    ROS 2 robot is taught with ``ros2-sim``). ``twist``: a person drives a ROS 2 base with a
    Twist teleop of their own, the bridge takes a frame at each step of odometry, and the
    teach ends after ``timeout_s`` or on Ctrl-C."""
    from topnav.sim import scene_name

    if twist and robot == "sim":
        raise TaskError("a Twist teleop drives a ROS 2 robot: expected --robot ros2 or ros2-sim")
    driver = "teleop" if teleop else "expert"
    drivers = [] if twist else [driver]
    out.parent.mkdir(parents=True, exist_ok=True)
    log_dir = out.parent / "logs"
    with robot_source(flow, robot, scene, seed, None, None, log_dir, route,
                      day) as (source, camera):
        flow = with_params(flow,
            **{source: {**camera, "wait_for": ["recorder", *drivers, OBSERVER],
                        **({"capture": "odometry"} if twist else {})}},
            recorder={"out": str(out)},
            **({} if teleop or twist else {"expert": {"scene": scene, "seed": seed,
                                                      "route": route}}),
        )
        what = (f"teach {scene_name(scene)}/{route}" if not twist
                else f"teach {out.name} by Twist teleop")
        with running(flow, ["recorder", *drivers, source], log_dir) as (sup, session):
            traj = Trajectory(session, flow)
            ready = observer_ready(session, flow)
            with progress.bar(what, unit="frame") as bar:

                def finished() -> bool:
                    if len(traj.actions) != bar.n:
                        advance(bar, len(traj.actions), m=f"{traj.length_m():.1f}")
                    return "finish" in traj.actions.values()

                if twist:
                    driven_for(sup, finished, timeout_s, what)
                else:
                    supervise_until(sup, finished, timeout_s, what)
            ready.undeclare()
            time.sleep(0.5)  # let the recorder write the last frame
            traj.close()
    return {"recording": str(out), "frames": len(traj.actions), "blocked": traj.blocked,
            "trajectory_m": round(traj.length_m(), 3) if traj.poses else None}


def memory_from_recording(recording: Path, eps_select: float = EPS_SELECT,
                          embedder: str = "efficientnet-lite0",
                          backends: tuple[str, ...] = (DEFAULT_BACKEND,),
                          progress: Progress = QUIET,
                          max_gap: int = MAX_KEYFRAME_GAP) -> Any:
    """Visual memory (Algorithm A2) of a recorded traversal, with cached keyframe features."""
    from topnav.mapping.memory import build_visual_memory
    from topnav.perception.backends import make_backend
    from topnav.perception.embedding import make_embedder

    with progress.bar(f"memory: reading {Path(recording).name}", unit="frame") as bar:
        frames = []
        for frame in recorded_frames(recording):
            frames.append(frame)
            bar.update()
    if not frames:
        raise TaskError(f"{recording}: no camera/rgbd frames in this recording")
    model = make_embedder(embedder)
    poses = [f["pose_gt"] for f in frames]
    # Ground truth only where every frame has it (an imported bag's frames have none).
    poses_gt = None if any(p is None for p in poses) else np.stack(poses)
    rgb = np.stack([f["rgb"] for f in frames])
    progress(f"memory: embedding {len(frames)} frames of {recording}")
    embeddings = model.embed(rgb)  # batched inside the embedder
    memory = build_visual_memory(
        rgb=rgb,
        depth=np.stack([f["depth"] for f in frames]),
        K_cam=frames[0]["K"], embeddings=embeddings, eps_select=eps_select,
        max_gap=max_gap, poses_gt=poses_gt,
        meta={"embedder": model.name, "source": str(recording)})
    # "auto" caches the features of the backend it chooses here, under that backend's name.
    for name in dict.fromkeys(resolve_backend(b) for b in backends):
        memory.set_keyframe_features(name, keyframe_features(make_backend(name), memory.rgb,
                                                             f"memory: {name} features",
                                                             progress))
    return memory


def keyframe_features(backend: Any, images: np.ndarray, what: str,
                      progress: Progress = QUIET) -> list[Any]:
    """``backend.extract`` of each keyframe image, with a bar."""
    with progress.bar(what, total=len(images), unit="keyframe") as bar:
        features = []
        for image in images:
            features.append(backend.extract(image))
            bar.update()
    return features


def build_memory(recording: Path, out: Path, eps_select: float = EPS_SELECT,
                 embedder: str = "efficientnet-lite0",
                 backends: tuple[str, ...] = (DEFAULT_BACKEND,),
                 progress: Progress = QUIET,
                 max_gap: int = MAX_KEYFRAME_GAP) -> dict[str, Any]:
    """:func:`memory_from_recording`, saved to ``out``; returns a summary."""
    memory = memory_from_recording(recording, eps_select, embedder, backends, progress,
                                   max_gap)
    memory.save(out)
    frames = int(memory.meta["source_frames"])
    return {"memory": str(out), "frames": frames, "keyframes": len(memory),
            "frames_per_keyframe": round(frames / len(memory), 2)}


def build_map(sources: list[Path], out: Path, eps_select: float = EPS_SELECT,
              eps_visual: float | None = EPS_VISUAL, eps_z: float = EPS_Z_M,
              eps_lateral: float = EPS_LATERAL, backend: str = DEFAULT_BACKEND,
              mode: str = "robust", symmetric: bool = True,
              progress: Progress = QUIET, max_gap: int = MAX_KEYFRAME_GAP,
              keyframe_joins: bool = True) -> dict[str, Any]:
    """Topological map (Algorithm A3) of teach recordings and/or visual memories.

    Every source becomes a visual memory (a recording through A2 with ``eps_select`` and
    ``max_gap``; a
    memory folder as it is); all keyframes become nodes, memory by memory; edges join the
    pairs that pass the cosine prefilter and then A3's geometric criteria on a registration
    from cached features. ``eps_visual`` None: chosen from the memories
    (:mod:`topnav.mapping.thresholds`; how, in the graph's ``eps_visual_choice``), and then
    the memories joined below it (:mod:`topnav.mapping.joins`; keyframe by keyframe unless
    ``keyframe_joins`` is False). Writes the self-contained map to ``out``; returns its
    summary.
    """
    from topnav.mapping.joins import Registrations, join_keyframes, join_memories
    from topnav.mapping.memory import VisualMemory
    from topnav.mapping.thresholds import eps_visual_from_pairs
    from topnav.mapping.topomap import (
        TopologicalMap,
        add_teach_edges,
        build_topological_map,
        merge_memories,
        teach_pairs,
    )
    from topnav.perception.backends import make_backend
    from topnav.perception.registration import Registrar

    t0 = time.monotonic()
    backend = resolve_backend(backend)
    registrar = Registrar(make_backend(backend), mode=mode)
    memories = []
    for src in sources:
        mem = (VisualMemory.load(src) if Path(src).is_dir()
               else memory_from_recording(Path(src), eps_select, backends=(), progress=progress,
                                          max_gap=max_gap))
        if backend not in mem.features:
            mem.set_keyframe_features(backend, keyframe_features(
                registrar.backend, mem.rgb, f"map: {backend} features of {Path(src).name}",
                progress))
        memories.append(mem)
    keyframes, spans = merge_memories(memories, [str(s) for s in sources], backend)
    feats = keyframes.keyframe_features(backend)
    nodes = []
    for m, span in enumerate(spans):
        for k, node in enumerate(range(span["first_node"], span["last_node"] + 1)):
            info: dict[str, Any] = {"memory": m, "keyframe": k}
            if keyframes.poses_gt is not None:
                info["pose_gt"] = keyframes.poses_gt[node].round(4).tolist()
            nodes.append(info)

    def register(i: int, j: int) -> Any:  # keyframe j seen from keyframe i (T_j_i)
        return registrar.register(feats[i], keyframes.depth[i], feats[j], keyframes.depth[j],
                                  keyframes.K_cam)

    pose = Registrations(register, symmetric)  # each pair once, from the sample to the joins

    def follow(bar: Any) -> Callable[[int, int], None]:
        def registered(done: int, total: int) -> None:
            bar.total = total
            advance(bar, done)
        return registered

    choice = None
    if eps_visual is None:
        progress(f"map: choosing eps_visual: registering a sample of the pairs of the "
                 f"{len(keyframes)} keyframes with cosine similarity above "
                 f"{EPS_VISUAL_RANGE[0]}")
        with progress.bar("map: eps_visual sample", unit="pair") as bar:
            choice, _ = eps_visual_from_pairs(keyframes.embeddings, pose,
                                              joined=teach_pairs(spans), progress=follow(bar))
        eps_visual = choice.eps_visual
    progress(f"map: {len(keyframes)} keyframes from {len(sources)} memories; registering the "
             f"pairs with cosine similarity above {eps_visual}")
    with progress.bar("map: registering pairs", unit="pair") as bar:
        G = build_topological_map(keyframes.embeddings, pose, eps_visual, eps_z, eps_lateral,
                                  progress=follow(bar), nodes=nodes, symmetric=symmetric,
                                  joined=teach_pairs(spans))
    teach = add_teach_edges(G, spans, keyframes.embeddings)
    G.graph.update(memories=spans, teach_edges=teach, feature_backend=backend, mode=mode,
                   embedder=keyframes.meta.get("embedder"), eps_select=eps_select,
                   max_gap=max_gap, symmetric=symmetric)
    if choice is not None:
        # A chosen eps_visual (not the user's) goes lower between memories until they join.
        with progress.bar("map: joining the memories", unit="pair") as bar:
            joining = join_memories(G, keyframes.embeddings, pose, EPS_VISUAL_RANGE[0],
                                    EPS_VISUAL_BIN, eps_z, eps_lateral, symmetric,
                                    progress=follow(bar))
        G.graph["eps_visual_choice"] = {**choice.as_dict(), "between_memories": joining}
        if keyframe_joins:
            with progress.bar("map: joining keyframes", unit="memory pair") as bar:
                G.graph["eps_visual_choice"]["keyframe_joins"] = join_keyframes(
                    G, keyframes.embeddings, pose, eps_z=eps_z, eps_lateral=eps_lateral,
                    symmetric=symmetric, judged_above=joining["eps_visual"],
                    progress=follow(bar))
    topo = TopologicalMap(G, keyframes)
    topo.save(out)
    summary = topo.summary()
    summary.update(map=str(out), pairs_registered=G.graph["pairs_registered"],
                   wall_s=round(time.monotonic() - t0, 1))
    return summary


def _events(session: Any, flow: Dataflow) -> tuple[queue.Queue, Inbox]:
    events: queue.Queue = queue.Queue()
    return events, Inbox(session, flow.key(EVENT_KEY), "topnav.Event", on_message=events.put)


def registration_text(flow: Dataflow) -> str:
    """How the flow's registration runs (``auto`` resolved), as one line for people: on this
    machine's CPU, unless the file puts the operator on another machine."""
    registration = flow.operators["registration"]
    p = operator_params("registration", registration.params)
    if registration.machine != DEFAULT_MACHINE and p["backend"] == AUTO:
        return f"auto, chosen on machine {registration.machine}"
    return describe_backend(p["backend"], p["runtime"], p["precision"], p["device"])


def registration_backend(flow: Dataflow) -> str:
    """The feature backend the flow's registration runs, ``auto`` resolved on this machine:
    the one a map for it must be built with."""
    p = operator_params("registration", flow.operators["registration"].params)
    return resolve_backend(p["backend"])


# What a run drives (see robot_source): the pybullet camera, a ROS 2 robot, the ROS 2 sim robot.
ROBOTS = ("sim", "ros2", "ros2-sim")


@contextmanager
def robot_source(flow: Dataflow, robot: str, scene: str, seed: int,
                 start: tuple[float, float, float] | None,
                 edits: dict[str, list[list[float]]] | None, log_dir: Path,
                 route: str | None = None, day: int = 0
                 ) -> Iterator[tuple[str, dict[str, Any]]]:
    """The operator that gives a run its frames and executes its commands, and its
    parameters, for ``robot`` (:data:`ROBOTS`): ``sim``, the camera operator's pybullet
    world at ``start`` (or ``route``'s start); ``ros2``, a ROS 2 robot already running,
    through the ``ros2_bridge`` operator; ``ros2-sim``, the ROS 2 sim robot (``topnav ros2
    sim``) started here for the run at that pose, on a ROS_DOMAIN_ID of its own (which the
    run's operators inherit), its ground truth scoring the run. ``day``: the sim world's
    day (topnav.sim.days), for the camera operator's world only."""
    if robot not in ROBOTS:
        raise TaskError(f"robot {robot!r}: expected one of {', '.join(ROBOTS)}")
    if day and robot != "sim":
        raise TaskError(f"day {day}: days are the sim robot's world; expected day 0 with "
                        f"robot {robot!r}")
    if robot == "sim":
        where = {"route": route} if start is None else {"start": list(start)}
        yield "camera", {"scene": scene, "seed": seed, "day": day, **where, **(edits or {})}
        return
    if robot == "ros2":
        yield "ros2_bridge", {}  # the dataflow's ground_truth_topic: none by default
        return
    from topnav.ros2 import environment as ros
    from topnav.ros2 import topics

    if start is None:
        from topnav.sim import build_scene

        start = build_scene(scene, seed).routes[route].start
    domain_id = ros.free_domain_id()
    with ros.sim_robot(scene, seed, start, edits, domain_id, log_dir / "ros2-sim.log"), \
            ros.domain(domain_id):
        yield "ros2_bridge", {"ground_truth_topic": topics.GROUND_TRUTH}


def bridge_motion_s(flow: Dataflow) -> float:
    """How long the frame after a command may take beyond the usual deadline on a ROS 2
    base (the planner's ``motion_s``): twice a step's ideal drive under the bridge's limits,
    for the slow creep onto the target and the settling."""
    from topnav.ros2.motion import MotionLimits, step_duration_s

    bridge = flow.operators["ros2_bridge"].params
    limits = MotionLimits(**{k: bridge[k] for k in ("max_linear", "max_angular",
                                                    "linear_accel", "angular_accel")
                             if k in bridge})
    return round(2 * step_duration_s(limits), 2)


def _run_planner(flow: Dataflow, operators: list[str], scene: str, seed: int,
                 start: tuple[float, float, float], recording: Path | None,
                 log_dir: Path, timeout_s: float, progress: Progress, map_path: Path,
                 planner: dict[str, Any], what: str,
                 edits: dict[str, list[list[float]]] | None = None,
                 expert: dict[str, Any] | None = None, route: bool = False,
                 during: Callable[[Any, Any, list[dict[str, Any]]], None] | None = None,
                 goal_xy: Any = None, robot: str = "sim", day: int = 0
                 ) -> tuple[list[dict[str, Any]], Trajectory]:
    """Run ``operators`` (the map operator serving ``map_path`` besides, as one route with
    ``route``) until the planner finishes or stops; the planner's events of this run and the
    trajectory. ``during(supervisor, session, events)`` is called while it runs (a fault
    bench's hand). Progress: the events as lines, and a bar of the steps with the active
    node, the distance to ``goal_xy`` (ground truth, where the sim gives it) and the
    recoveries so far.

    ``robot``, ``day``: what drives, in which day's world (:func:`robot_source`)."""
    with robot_source(flow, robot, scene, seed, start, edits, log_dir,
                      day=day) as (source, camera):
        return _run_source(flow, operators, source, camera, recording, log_dir, timeout_s,
                           progress, map_path, planner, what, expert, route, during, goal_xy)


def _run_source(flow: Dataflow, operators: list[str], source: str, camera: dict[str, Any],
                recording: Path | None, log_dir: Path, timeout_s: float, progress: Progress,
                map_path: Path, planner: dict[str, Any], what: str,
                expert: dict[str, Any] | None, route: bool,
                during: Callable[[Any, Any, list[dict[str, Any]]], None] | None,
                goal_xy: Any) -> tuple[list[dict[str, Any]], Trajectory]:
    run = uuid.uuid4().hex[:12]
    name = map_name(str(map_path))
    operators = ["map", *operators]
    camera = {**camera, "wait_for": [*operators, OBSERVER],
              "state": str(log_dir / "camera-state.json")}
    if source == "ros2_bridge":
        planner = {"motion_s": bridge_motion_s(flow), **planner}
        camera["map_path"] = str(map_path)
    params = {source: camera, "map": {"path": str(map_path), "name": name, "route": route},
              "planner": {"map": name, **planner}}
    if expert is not None:
        params["expert"] = expert
    if recording is not None:
        params["recorder"] = {"out": str(recording)}
        operators = [*operators, "recorder"]
        camera["wait_for"] = [*operators, OBSERVER]
    flow = with_params(flow, **params)
    progress(f"{what}: registration {registration_text(flow)}")
    with running(flow, [*operators, source], log_dir, run) as (sup, session):
        events, inbox = _events(session, flow)
        traj = Trajectory(session, flow, run)
        ready = observer_ready(session, flow)
        seen: list[dict[str, Any]] = []
        with progress.bar(what, unit="step") as bar:

            def ended() -> bool:
                while not events.empty():
                    ev = events.get()
                    if ev["detail"].get("run") != run:
                        continue  # another run's planner on the same hub
                    seen.append(ev)
                    # A bar shows the active keyframe; without one, its line does.
                    if ev["event"] != "keyframe" or not progress.bars:
                        progress(f"{what}: {describe_event(ev)}")
                steps = max(len(traj.poses) - 1, 0)
                if steps != bar.n:
                    advance(bar, steps, **run_status(seen, traj, goal_xy))
                if during is not None:
                    during(sup, session, seen)
                return any(e["event"] in ("finished", "stopped") for e in seen)

            supervise_until(sup, ended, timeout_s, what)
        ready.undeclare()
        time.sleep(0.5)
        inbox.close()
        traj.close()
    return seen, traj


def run_status(events: list[dict[str, Any]], traj: Trajectory, goal_xy: Any = None
               ) -> dict[str, Any]:
    """A running task at a glance: the active node and its position on the path, the
    ground-truth distance to the goal (None without ``goal_xy`` or poses), the recoveries."""
    node = position = length = None
    for ev in reversed(events):
        d = ev["detail"]
        if node is None and ev["event"] in ("keyframe", "localized", "replanned"):
            node = d["keyframe"]
            # A new plan starts on its first node (localized) or heads for its second.
            position = {"keyframe": d.get("index"), "localized": 0, "replanned": 1}[ev["event"]]
        if ev["event"] in ("localized", "replanned"):
            length = len(d.get("path") or []) or None
            break
    distance = None
    if goal_xy is not None and traj.poses:
        last = traj.poses[max(traj.poses)]
        distance = f"{float(np.hypot(*(np.asarray(last[:2]) - goal_xy[:2]))):.2f} m"
    return {"node": node,
            "path": None if position is None or length is None else f"{position}/{length}",
            "goal": distance, "recoveries": sum(e["event"] == "recovery" for e in events)}


# Start jitter for retraces (``jitter=True``): the repeat starts exactly where the teacher did,
# so without it every retraced step lands on the teaching's 0.25 m / 10 deg lattice and the
# navigator never sees the in-between offsets it meets once a turn comes a step early or late.
JITTER_ALONG_M = D_STEP_M / 2
JITTER_LATERAL_M = 0.08
JITTER_YAW_RAD = THETA_STEP_RAD / 2


def jittered_start(pose: Any, rng: np.random.Generator) -> tuple[float, float, float]:
    """``pose`` (x, y, yaw) moved by a random offset along and across its heading and turned."""
    x, y, yaw = (float(v) for v in pose)
    along = rng.uniform(-JITTER_ALONG_M, JITTER_ALONG_M)
    lateral = rng.uniform(-JITTER_LATERAL_M, JITTER_LATERAL_M)
    c, s = np.cos(yaw), np.sin(yaw)
    return (x + along * c - lateral * s, y + along * s + lateral * c,
            yaw + rng.uniform(-JITTER_YAW_RAD, JITTER_YAW_RAD))


def retrace(flow: Dataflow, scene: str, memory: Path, out: Path, seed: int = 0,
            start: tuple[float, float, float] | None = None, explore: float = 0.0,
            explore_seed: int = 0, jitter: bool = False, teleop: bool = False,
            timeout_s: float = 3600.0, progress: Progress = QUIET) -> dict[str, Any]:
    """Manual path retracing (paper 4.1.3): a training CSV, labelled by the ground-truth
    expert, or by a human at the keyboard with ``teleop``.

    ``explore`` (expert only) and ``jitter`` are seeded by ``explore_seed`` (``seed`` is the
    scene's).
    """
    from topnav.sim import scene_name

    if teleop and explore:
        raise ValueError("explore is the expert's; a human retracing explores by hand")
    from topnav.mapping.memory import VisualMemory

    mem = VisualMemory.load(memory)
    start = tuple(mem.poses_gt[0]) if start is None else start
    if jitter:
        start = jittered_start(start, np.random.default_rng([explore_seed, 1]))
    out.parent.mkdir(parents=True, exist_ok=True)
    labeller = "teleop" if teleop else "expert"
    events, traj = _run_planner(
        flow, ["registration", "planner", labeller], scene, seed, start, None,
        out.parent / "logs", timeout_s, progress, memory,
        {"driver": labeller, "dataset": str(out), "localize": False, "explore": explore,
         "seed": explore_seed},
        f"retrace {scene_name(scene)}", route=True, goal_xy=mem.poses_gt[-1],
        expert=None if teleop else {"scene": scene, "seed": seed, "route": "",
                                    "memory": str(memory)})
    end = events[-1] if events else {"event": "none", "detail": {}}
    return {"dataset": str(out), "finished": end["event"] == "finished",
            "steps": len(traj.poses), "start": [round(float(v), 4) for v in start],
            "detail": end["detail"]}


def repeat(flow: Dataflow, scene: str, memory: Path, seed: int = 0,
           start: tuple[float, float, float] | None = None, recording: Path | None = None,
           model: str | None = None, timeout_s: float = 3600.0,
           progress: Progress = QUIET,
           edits: dict[str, list[list[float]]] | None = None, day: int = 0) -> dict[str, Any]:
    """Follow a visual memory autonomously (paper tasks 1 and 2) and score it, in ``day``'s
    world (topnav.sim.days)."""
    from topnav.mapping.memory import VisualMemory
    from topnav.sim import scene_name

    mem = VisualMemory.load(memory)
    start = tuple(mem.poses_gt[0]) if start is None else start
    # A bounded run: three times the taught traversal's frames is far more than a
    # successful repeat needs (the paper's took fewer steps than the teaching).
    taught = int(mem.meta.get("source_frames", len(mem)))
    planner: dict[str, Any] = {"driver": "navigator", "max_steps": max(200, 3 * taught)}
    if model is not None:
        flow = with_params(flow, policy={"model": model})
    log_dir = (recording.parent if recording is not None else Path(memory)) / "logs"
    events, traj = _run_planner(flow, NAVIGATION_OPERATORS, scene, seed, start, recording,
                                log_dir, timeout_s, progress, memory, planner,
                                f"repeat {scene_name(scene)}", edits, route=True, day=day,
                                goal_xy=mem.poses_gt[-1])
    end = events[-1] if events else {"event": "none", "detail": {}}
    poses = traj.ordered()
    goal = mem.poses_gt[-1]
    return {
        "finished": end["event"] == "finished",
        "goal_distance_m": round(float(np.linalg.norm(poses[-1, :2] - goal[:2])), 4),
        "steps": max(len(poses) - 1, 0),
        "trajectory_m": round(traj.length_m(), 3),
        "recoveries": sum(e["event"] == "recovery" for e in events),
        "eps_nav": eps_nav_of(events),
        "end": end["event"], "detail": end["detail"],
        "recording": str(recording) if recording is not None else None,
        "trajectory": poses.round(4).tolist(),
    }


def navigate(flow: Dataflow, scene: str, map_dir: Path, goal: int,
             start: tuple[float, float, float], seed: int = 0, recording: Path | None = None,
             model: str | None = None, max_steps: int = 3000, timeout_s: float = 3600.0,
             progress: Progress = QUIET,
             edits: dict[str, list[list[float]]] | None = None,
             during: Callable[[Any, Any, list[dict[str, Any]]], None] | None = None,
             robot: str = "sim", day: int = 0, learn: bool = False) -> dict[str, Any]:
    """Navigate the topological map to node ``goal`` from ``start`` (A4 + A5) and score it
    against the goal keyframe's ground-truth pose (``during``, ``robot``, ``day``: see
    :func:`_run_planner`; a ROS 2 robot without ground truth is not scored). With ``learn``
    the map learns the run's views (:func:`learn_from_run`; it needs ``recording``)."""
    if learn and recording is None:
        raise TaskError("learning from a run needs its recording (its frames become views)")
    from topnav.mapping.topomap import TopologicalMap
    from topnav.sim import scene_name

    topo = TopologicalMap.load(map_dir)
    if not 0 <= goal < len(topo):
        raise TaskError(f"goal node {goal} is not in the map {map_dir} (0..{len(topo) - 1})")
    if model is not None:
        flow = with_params(flow, policy={"model": model})
    planner = {"goal": int(goal), "driver": "navigator", "max_steps": max_steps}
    poses_gt = topo.keyframes.poses_gt
    log_dir = (recording.parent if recording is not None else Path(map_dir)) / "logs"
    events, traj = _run_planner(flow, NAVIGATION_OPERATORS, scene, seed, start, recording,
                                log_dir, timeout_s, progress, map_dir, planner,
                                f"navigate {scene_name(scene)}", edits, during=during,
                                goal_xy=None if poses_gt is None else poses_gt[goal],
                                robot=robot, day=day)
    end = events[-1] if events else {"event": "none", "detail": {}}
    poses = traj.ordered()
    result: dict[str, Any] = {
        "finished": end["event"] == "finished",
        "goal": int(goal),
        "goal_distance_m": None,
        "steps": max(len(poses) - 1, 0),
        "trajectory_m": round(traj.length_m(), 3),
        "initial_node": None, "path_initial": [], "path_final": [],
        "recoveries": recoveries(events), "removed_edges": [], "eps_nav": eps_nav_of(events),
        "end": end["event"], "reason": end["detail"].get("reason", ""),
        # The start localized, no path from there to the goal: stopped before moving.
        "unreachable": any(e["event"] == "unreachable" for e in events),
        # The camera is not the map's (and not allowed): stopped at the first frame.
        "camera_change": end["event"] == "stopped"
        and end["detail"].get("cause") == "camera_change",
        "recording": str(recording) if recording is not None else None,
        "trajectory": poses.round(4).tolist(),
    }
    if topo.keyframes.poses_gt is not None and len(poses):
        goal_xy = topo.keyframes.poses_gt[goal][:2]
        result["goal_distance_m"] = round(float(np.linalg.norm(poses[-1, :2] - goal_xy)), 4)
    located = [e for e in events if e["event"] == "localized"]
    if located:
        result["initial_node"] = located[0]["detail"]["keyframe"]
        result["path_initial"] = located[0]["detail"]["path"]
    result["path_final"] = next(
        (list(e["detail"]["path"]) for e in reversed(events)
         if e["event"] in ("replanned", "localized")), result["path_initial"])
    result["removed_edges"] = removed_edges(events)
    result.update(reached_views(events, len(topo)))
    if learn:
        # A run that did not finish teaches nothing: where it went wrong, its poses may
        # have been confirmed against the wrong place.
        result["learned"] = (learn_from_run(map_dir, recording, events) if result["finished"]
                             else {"run": None, "reason": "the run did not finish"})
    return result


def reached_views(events: list[dict[str, Any]], places: int) -> dict[str, Any]:
    """How a run's places looked when reached (the planner's ``keyframe`` events): the median
    similarity and inliers, and how many were reached by a view the map learned."""
    reached = [e["detail"] for e in events if e["event"] == "keyframe" and "view" in e["detail"]]

    def median(key: str) -> float | None:
        values = [d[key] for d in reached if d.get(key) is not None]
        return round(float(np.median(values)), 4) if values else None

    return {"similarity_median": median("similarity"), "inliers_median": median("inliers"),
            "learned_views_used": sum(int(d["view"]) >= places for d in reached)}


def learn_from_run(map_dir: Path, recording: Path, events: list[dict[str, Any]]
                   ) -> dict[str, Any]:
    """Keep what a navigation run saw as new views of the map's places (topnav.mapping.views):
    its ``view_candidate`` events (one frame per place, the nearest, from ``recording``) and
    the views its keyframes were reached by; and the edges an obstacle or a bump blocked, or
    that it drove along, as closures (topnav.mapping.closures). The map at ``map_dir`` is
    rewritten in place, its keyframes untouched (graph.json last: a crash leaves the map as
    it was)."""
    from topnav.mapping.closures import update_closures
    from topnav.mapping.topomap import TopologicalMap
    from topnav.mapping.views import Candidate, chosen, learn
    from topnav.navigation.mission import BLOCKED_CAUSES
    from topnav.perception.geometry import homogeneous, matrix_from_quat
    from topnav.transport.recording import recorded_embeddings, recorded_frames

    topo = TopologicalMap.load(map_dir)
    picks = chosen(Candidate(int(e["detail"]["place"]), int(e["seq"]),
                             float(e["detail"]["similarity"]), int(e["detail"]["inliers"]),
                             float(e["detail"]["distance_m"]),
                             homogeneous(matrix_from_quat(e["detail"]["q"]), e["detail"]["t"]))
                   for e in events if e["event"] == "view_candidate")
    matched = [int(e["detail"]["view"]) for e in events
               if e["event"] == "keyframe" and "view" in e["detail"]]
    wanted = {c.seq: c for c in picks.values()}
    new: dict[int, dict[str, Any]] = {}
    if wanted:
        # The run's own embeddings of those frames: no second forward pass.
        embeddings = recorded_embeddings(recording)
        for frame in recorded_frames(recording):
            pick = wanted.get(int(frame["seq"]))
            if pick is not None and int(frame["seq"]) in embeddings:
                new[pick.place] = {"rgb": frame["rgb"], "depth": frame["depth"],
                                   "embedding": embeddings[int(frame["seq"])],
                                   "T_place": pick.T_place, "pose_gt": frame.get("pose_gt")}
    learning = dict(topo.graph.graph.get("learning", {}))
    run = int(learning.get("runs", 0)) + 1
    topo.learned, report = learn(topo.keyframes, topo.learned, new, matched, run)
    blocked = [(e["detail"]["from"], e["detail"]["to"]) for e in events
               if e["event"] == "edge_removed" and e["detail"].get("existed")
               and e["detail"]["cause"] in BLOCKED_CAUSES]
    reached = [int(e["detail"]["reached"]) for e in events
               if e["event"] == "keyframe" and "reached" in e["detail"]]
    driven = list(zip(reached[:-1], reached[1:], strict=True))
    report.update(update_closures(topo.graph, blocked, driven, run))
    topo.graph.graph["learning"] = {**learning, "runs": run}
    topo.save(map_dir, keyframes=False)
    return {"run": run, "candidates": sum(e["event"] == "view_candidate" for e in events),
            **report}


def serve_goals(flow: Dataflow, map_dir: Path, robot: str = "ros2", scene: str = "room",
                seed: int = 0, start: tuple[float, float, float] | None = None,
                recording: Path | None = None, progress: Progress = QUIET,
                until: Callable[[Any, list[dict[str, Any]]], bool] | None = None,
                timeout_s: float = math.inf) -> list[dict[str, Any]]:
    """Navigate the map at ``map_dir`` to each goal that comes on ``planner/goal`` (a ROS 2
    robot's ``/topnav/goal``, through the bridge), one after the other, until interrupted
    (Ctrl-C) or ``until(session, events)`` is true; the planner's events. ``robot``,
    ``scene``, ``seed``, ``start``: see :func:`robot_source`."""
    name = map_name(str(map_dir))
    log_dir = (recording.parent if recording is not None else Path(map_dir)) / "logs"
    operators = ["map", *NAVIGATION_OPERATORS]
    with robot_source(flow, robot, scene, seed, start, None, log_dir) as (source, camera):
        planner = {"map": name, "goals": True}
        if source == "ros2_bridge":
            planner["motion_s"] = bridge_motion_s(flow)
            camera = {**camera, "map_path": str(map_dir)}
        params = {source: {**camera, "wait_for": [*operators, OBSERVER]}, "planner": planner,
                  "map": {"path": str(map_dir), "name": name}}
        if recording is not None:
            params["recorder"] = {"out": str(recording)}
            operators.append("recorder")
            params[source]["wait_for"].append("recorder")
        flow = with_params(flow, **params)
        progress(f"serving goals on map {name}: registration {registration_text(flow)}")
        seen: list[dict[str, Any]] = []
        with running(flow, [*operators, source], log_dir) as (sup, session):
            events, inbox = _events(session, flow)
            ready = observer_ready(session, flow)

            def done() -> bool:
                while not events.empty():
                    seen.append(events.get())
                    progress(f"goals: {describe_event(seen[-1])}")
                return until is not None and until(session, seen)

            try:
                supervise_until(sup, done, timeout_s, "serving goals")
            finally:
                ready.undeclare()
                inbox.close()
    return seen


def eps_nav_of(events: list[dict[str, Any]]) -> float | None:
    """The eps_nav the planner navigated with (its ``started`` event); None before it began."""
    return next((e["detail"].get("eps_nav") for e in events if e["event"] == "started"), None)


def removed_edges(events: list[dict[str, Any]]) -> list[list[int]]:
    """The edges the run removed and did not restore (``[from, to]``, in removal order)."""
    removed: list[list[int]] = []
    for e in events:
        edge = [e["detail"].get("from"), e["detail"].get("to")]
        if e["event"] == "edge_removed" and e["detail"].get("existed"):
            removed.append(edge)
        elif e["event"] == "edge_restored":
            removed.remove(edge)
    return removed


def recoveries(events: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The recoveries that changed the plan: an edge removed (obstacle, low similarity, ...)
    or a relocalization, with the frame (= trajectory index) each happened at."""
    out = []
    for e in events:
        d = e["detail"]
        if e["event"] == "edge_removed":
            out.append({"step": e["seq"], "cause": d["cause"], "edge": [d["from"], d["to"]]})
        elif e["event"] == "relocalize":
            out.append({"step": e["seq"], "cause": "relocalized", "edge": None,
                        "failed_keyframe": d["failed_keyframe"]})
    return out


NAVIGATION_OPERATORS = ["embedding", "registration", "policy", "watchdog", "planner"]


def teach_and_repeat(flow: Dataflow, scene: str, route: str, out: Path, seed: int = 0,
                     eps_select: float = EPS_SELECT, plot: bool = True,
                     progress: Progress = QUIET) -> dict[str, Any]:
    """The paper's tasks 1 and 2 end to end: teach ``route``, build its memory (A2) with the
    flow's registration backend's features, repeat it from the route's start.

    Writes ``out/teach-NAME.mcap``, ``out/memory-NAME``, ``out/repeat-NAME.mcap`` and, with
    ``plot``, ``out/repeat-NAME.png`` (NAME = scene-route). Returns the three stages' results.
    """
    from topnav.viewers.plots import plot_run

    backend = registration_backend(flow)
    name = f"{scene}-{route}"
    progress(f"teach {name}: the scripted expert drives, the recorder records")
    taught = teach(flow, scene, route, out / f"teach-{name}.mcap", seed=seed, progress=progress)
    progress(f"visual memory of {name} (A2, eps_select {eps_select}, {backend} features)")
    memory = build_memory(Path(taught["recording"]), out / f"memory-{name}",
                          eps_select=eps_select, backends=(backend,), progress=progress)
    progress(f"repeat {name}: localize, follow the memory with the MLP navigator until finish")
    result = repeat(flow, scene, Path(memory["memory"]), seed=seed,
                    recording=out / f"repeat-{name}.mcap", progress=progress)
    trajectory = result.pop("trajectory")
    if plot:
        result["png"] = str(out / f"repeat-{name}.png")
        plot_run(scene, seed, memory["memory"], trajectory, result["png"])
    return {"teach": taught, "memory": memory, "repeat": result}
