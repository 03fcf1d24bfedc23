"""What the robot sees, in Foxglove: topnav's messages as Foxglove schemas, one topic layout.

:class:`FoxgloveView` turns decoded messages (``topnav.transport.bus.decode``) into Foxglove
messages on the channels of one ``foxglove.Context``. Three uses share it: the live bridge
(:class:`LiveBridge`, ``topnav view``), the offline export (:func:`export`, ``topnav export
--foxglove``) and the recording player (:class:`RecordingPlayer`, ``topnav play --foxglove``).

Topics (Foxglove schema: what from):

- ``/camera/color``: RawImage rgb8 (with ``compressed``, ``/camera/color/compressed``:
  CompressedImage jpeg); ``/camera/depth``: RawImage 32FC1 (metres, 0 or NaN invalid);
  ``/camera/calibration``: CameraCalibration from the frame's ``K``;
- ``/tf``: FrameTransforms: ``world -> base_link`` (the sim's ground truth, where the frame
  has it), ``base_link -> camera`` (the mount) and ``camera -> keyframe`` (the registration:
  where the robot thinks the active keyframe is);
- ``/map``: SceneUpdate in ``world``: nodes, edges, the planned path (orange), removed edges
  (red), the active node (green), from the map, the planner's events and keyframe requests;
- ``/obstacles``: SceneUpdate: the scene's obstacle boxes, where the run's parameters say;
- ``/events``: Log: the planner's events;
- JSON for the Plot panel: ``/registration`` (keyframe, ok, matches, inliers, rmse,
  ahead_m, lateral_m, yaw_deg, reason), ``/similarity`` (cosine of the frame's embedding and
  the active keyframe's), ``/policy`` (action, ``probs`` per class), ``/watchdog``,
  ``/command``, ``/latency`` (``<stage>_ms``: an answer's stamp minus its frame's).

Camera frames use OpenCV axes (x right, y down, z forward); ``world`` and ``base_link`` have z
up. Where the map has no ground-truth poses, its nodes are laid out by a spring layout in
``world`` (a picture of the graph, not of the floor).
"""

from __future__ import annotations

import bisect
import logging
import math
import os
import threading
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import foxglove
import networkx as nx
import numpy as np
from foxglove import channels as fc
from foxglove import messages as fm
from foxglove.websocket import (
    Capability,
    PlaybackCommand,
    PlaybackControlRequest,
    PlaybackState,
    PlaybackStatus,
    ServerListener,
)

from topnav.files import atomic_output
from topnav.navigation.events import describe_event
from topnav.perception.embedding import cosine_similarity
from topnav.perception.geometry import (
    ahead_and_lateral,
    matrix_from_quat,
    quat_from_matrix,
    yaw_from_matrix,
)
from topnav.sim.world import OBSTACLE_HEIGHT_M, OBSTACLE_SIZE_M, camera_pose_world
from topnav.transport import bus
from topnav.transport.recording import (
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    RecordingError,
    iter_messages,
    recorded_dataflow,
    recorded_folder,
    schema_for,
    schema_json,
    summarize,
)

log = logging.getLogger("topnav.foxglove_view")

WORLD, BASE, CAMERA, KEYFRAME = "world", "base_link", "camera", "keyframe"
# The answers whose delay after their frame /latency plots, by schema.
LATENCY_STAGES = {"topnav.Embedding": "embedding", "topnav.Registration": "registration",
                  "topnav.PolicyAction": "policy", "topnav.Obstacle": "watchdog",
                  "topnav.Command": "command"}
EVENT_LEVELS = {"stopped": fm.LogLevel.Error, "recovery": fm.LogLevel.Warning,
                "edge_removed": fm.LogLevel.Warning, "relocalize": fm.LogLevel.Warning,
                "unreachable": fm.LogLevel.Error,
                "stale": fm.LogLevel.Warning, "sensor_fault": fm.LogLevel.Warning}
FRAME_STAMPS_KEPT = 64  # frames whose stamps are kept for /latency (answers come within a few)
NODE_Z_M = 0.05
CAMERA_MOUNT = camera_pose_world((0.0, 0.0, 0.0))  # the camera in base_link


def _timestamp(ns: int) -> fm.Timestamp:
    return fm.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


def _color(r: float, g: float, b: float, a: float = 1.0) -> fm.Color:
    return fm.Color(r=r, g=g, b=b, a=a)


GREY, BLUE, ORANGE, RED, GREEN = (_color(0.6, 0.6, 0.6, 0.8), _color(0.2, 0.45, 0.9),
                                  _color(1.0, 0.6, 0.1), _color(0.9, 0.1, 0.1),
                                  _color(0.1, 0.85, 0.2))


def _transform(stamp_ns: int, parent: str, child: str, R: np.ndarray,
               t: np.ndarray) -> fm.FrameTransform:
    """``child`` placed in ``parent``: ``p_parent = R @ p_child + t``."""
    w, x, y, z = quat_from_matrix(R)
    return fm.FrameTransform(
        timestamp=_timestamp(stamp_ns), parent_frame_id=parent, child_frame_id=child,
        translation=fm.Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
        rotation=fm.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)))


def _pose(x: float, y: float, z: float, yaw: float = 0.0) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=x, y=y, z=z),
                   orientation=fm.Quaternion(z=math.sin(yaw / 2), w=math.cos(yaw / 2)))


def _point(p: np.ndarray) -> fm.Point3:
    return fm.Point3(x=float(p[0]), y=float(p[1]), z=NODE_Z_M)


# --------------------------------------------------------------------------- the map


@dataclass
class MapLayout:
    """What the 3D panel draws of a map: node positions (x, y, yaw) in ``world``, edges, and
    the embeddings that similarity to the active keyframe is computed from."""

    name: str
    positions: np.ndarray  # (N, 3)
    edges: list[tuple[int, int]]
    embeddings: np.ndarray | None = None
    metric: bool = True  # positions are ground truth (metres), not a drawing of the graph


def graph_layout(count: int, edges: Iterable[tuple[int, int]]) -> np.ndarray:
    """(x, y, 0) per node for a map without ground truth: a seeded spring layout, about a
    metre between neighbours."""
    G = nx.Graph()
    G.add_nodes_from(range(count))
    G.add_edges_from(edges)
    spread = nx.spring_layout(G, seed=0, scale=max(1.0, math.sqrt(count)))
    return np.array([[*spread[i], 0.0] for i in range(count)], dtype=np.float64)


def layout_from_graph(graph: dict[str, Any], positions: np.ndarray | None = None) -> MapLayout:
    """The layout of a decoded ``topnav.MapGraph`` (a route's nodes are joined in order);
    ``positions`` (N, 3) where the map folder has ground truth."""
    count = len(graph["embeddings"])
    edges = [(int(u), int(v)) for u, v in graph["edges"]]
    if graph["layout"] == "route":
        edges = [(i, i + 1) for i in range(count - 1)]
    metric = positions is not None and len(positions) == count
    return MapLayout(graph["name"], positions if metric else graph_layout(count, edges), edges,
                     graph["embeddings"], metric)


def layout_from_folder(path: str | os.PathLike[str], route: bool = False) -> MapLayout:
    """The layout of a map (or memory) folder on disk, as the map operator serves it (a map
    folder served as a route is its memory): its graph, embeddings, and ground-truth node
    poses where it has them."""
    from topnav.mapping.topomap import load_keyframes

    keyframes, topo_graph = load_keyframes(path, route)
    if topo_graph is not None:
        edges, layout = np.array(list(topo_graph.edges)), "graph"
    else:
        edges, layout = np.zeros((0, 2)), "route"
    graph = {"name": bus.map_name(os.fspath(path)), "layout": layout,
             "embeddings": keyframes.embeddings, "edges": edges.reshape(-1, 2)}
    return layout_from_graph(graph, keyframes.poses_gt)


# --------------------------------------------------------------------------- the view


@dataclass
class _MapState:
    layout: MapLayout | None = None
    path: list[int] = field(default_factory=list)
    removed: set[tuple[int, int]] = field(default_factory=set)
    active: int | None = None


class FoxgloveView:
    """topnav messages -> Foxglove channels of ``context`` (module text: the topics).

    :meth:`show` converts one message; with ``emit=False`` it only follows the state (map
    path, active node, frame stamps), as a player does when it seeks. ``compressed``: the
    colour image as JPEG ``CompressedImage`` instead of ``RawImage``.
    """

    def __init__(self, context: foxglove.Context, compressed: bool = False) -> None:
        self.compressed = compressed
        if compressed:
            self._color_jpeg = fc.CompressedImageChannel("/camera/color/compressed",
                                                         context=context)
        else:
            self._color = fc.RawImageChannel("/camera/color", context=context)
        self._depth = fc.RawImageChannel("/camera/depth", context=context)
        self._calibration = fc.CameraCalibrationChannel("/camera/calibration", context=context)
        self._tf = fc.FrameTransformsChannel("/tf", context=context)
        self._map = fc.SceneUpdateChannel("/map", context=context)
        self._obstacles = fc.SceneUpdateChannel("/obstacles", context=context)
        self._events = fc.LogChannel("/events", context=context)
        self._json = {name: foxglove.Channel(f"/{name}", context=context, schema={
            "type": "object", "title": f"topnav.view.{name}"}) for name in (
            "registration", "similarity", "policy", "watchdog", "command", "latency")}
        self._state = _MapState()
        self._frame_stamps: dict[int, int] = {}
        self._last_scene: tuple[Any, ...] | None = None

    # ------------------------------------------------------------------ inputs

    def set_map(self, layout: MapLayout, log_time_ns: int) -> None:
        """Draw ``layout`` (a new map: no path, nothing removed yet)."""
        self._state = _MapState(layout=layout)
        self._emit_map(log_time_ns)

    @property
    def has_map(self) -> bool:
        return self._state.layout is not None

    def set_obstacles(self, boxes: Iterable[Iterable[float]], log_time_ns: int) -> None:
        """Boxes ``[x, y]`` / ``[x, y, size]`` (the camera's ``obstacles`` parameter)."""
        cubes = []
        for box in boxes:
            x, y, *rest = (float(v) for v in box)
            size = rest[0] if rest else OBSTACLE_SIZE_M
            cubes.append(fm.CubePrimitive(
                pose=_pose(x, y, OBSTACLE_HEIGHT_M / 2),
                size=fm.Vector3(x=size, y=size, z=OBSTACLE_HEIGHT_M), color=_color(0.8, 0.3,
                                                                                   0.1, 0.7)))
        self._obstacles.log(fm.SceneUpdate(entities=[fm.SceneEntity(
            timestamp=_timestamp(log_time_ns), frame_id=WORLD, id="obstacles", cubes=cubes)]),
            log_time=log_time_ns)

    def reset(self) -> None:
        """Forget the run's state (path, removed edges, active node, frame stamps); keep the
        map."""
        self._state = _MapState(layout=self._state.layout)
        self._frame_stamps = {}
        self._last_scene = None

    def redraw_map(self, log_time_ns: int) -> None:
        """Send the map scene again (after a seek, or to a viewer that joined late)."""
        self._last_scene = None
        self._emit_map(log_time_ns)

    def show(self, msg: dict[str, Any], log_time_ns: int, emit: bool = True) -> None:
        """Convert one decoded message received at ``log_time_ns``."""
        kind = msg["kind"]
        if kind == "topnav.RGBD":
            self._frame_stamps[msg["seq"]] = msg["stamp_ns"]
            while len(self._frame_stamps) > FRAME_STAMPS_KEPT:
                del self._frame_stamps[min(self._frame_stamps)]
        elif kind == "topnav.Keyframe":
            if not msg["candidates"]:
                self._state.active = msg["keyframe"]
        elif kind == "topnav.Event":
            self._follow_event(msg)
        if emit:
            self._emit(msg, log_time_ns)
        if kind in ("topnav.Keyframe", "topnav.Event") and emit:
            self._emit_map(log_time_ns)

    # ------------------------------------------------------------------ state

    def _follow_event(self, msg: dict[str, Any]) -> None:
        what, detail, state = msg["event"], msg["detail"], self._state
        if what in ("localized", "replanned") and isinstance(detail.get("path"), list):
            state.path = [int(n) for n in detail["path"]]
        if what == "localized" and isinstance(detail.get("keyframe"), int):
            state.active = detail["keyframe"]
        if what == "edge_removed" and detail.get("existed"):
            state.removed.add((int(detail["from"]), int(detail["to"])))
        if what == "edge_restored":
            state.removed.discard((int(detail["from"]), int(detail["to"])))
        if what == "started":
            state.path, state.removed, state.active = [], set(), None

    # ------------------------------------------------------------------ outputs

    def _emit(self, msg: dict[str, Any], t: int) -> None:
        kind, stamp = msg["kind"], msg["stamp_ns"]
        stage = LATENCY_STAGES.get(kind)
        if stage is not None and msg["seq"] in self._frame_stamps:
            delay_ms = (stamp - self._frame_stamps[msg["seq"]]) / 1e6
            self._json["latency"].log({"seq": msg["seq"], f"{stage}_ms": delay_ms}, log_time=t)
        if kind == "topnav.RGBD":
            self._emit_frame(msg, t)
        elif kind == "topnav.Registration":
            self._emit_registration(msg, t)
        elif kind == "topnav.Embedding":
            self._emit_similarity(msg, t)
        elif kind == "topnav.PolicyAction":
            probs = {str(c): float(p) for c, p in zip(msg["classes"], msg["probs"], strict=False)}
            self._json["policy"].log({"seq": msg["seq"], "action": msg["action"] or "none",
                                      "probs": probs}, log_time=t)
        elif kind == "topnav.Obstacle":
            self._json["watchdog"].log({"seq": msg["seq"], "blocked": msg["blocked"],
                                        "nearest_m": msg["nearest_m"],
                                        "turn_away": msg.get("turn_away") or "none"},
                                       log_time=t)
        elif kind == "topnav.Command":
            self._json["command"].log({"seq": msg["seq"], "action": msg["action"],
                                       "source": msg["source"]}, log_time=t)
        elif kind == "topnav.Event":
            self._events.log(fm.Log(
                timestamp=_timestamp(stamp), level=EVENT_LEVELS.get(msg["event"],
                                                                    fm.LogLevel.Info),
                message=describe_event(msg), name="planner"), log_time=t)

    def _emit_frame(self, msg: dict[str, Any], t: int) -> None:
        stamp, rgb, depth = _timestamp(msg["stamp_ns"]), msg["rgb"], msg["depth"]
        height, width = depth.shape
        if self.compressed:
            ok, jpeg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            if ok:
                self._color_jpeg.log(fm.CompressedImage(timestamp=stamp, frame_id=CAMERA,
                                                        data=jpeg.tobytes(), format="jpeg"),
                                     log_time=t)
        else:
            self._color.log(fm.RawImage(timestamp=stamp, frame_id=CAMERA, width=width,
                                        height=height, encoding="rgb8", step=width * 3,
                                        data=np.ascontiguousarray(rgb).tobytes()), log_time=t)
        self._depth.log(fm.RawImage(timestamp=stamp, frame_id=CAMERA, width=width, height=height,
                                    encoding="32FC1", step=width * 4,
                                    data=np.ascontiguousarray(depth, "<f4").tobytes()),
                        log_time=t)
        K = msg["K"]
        P = np.hstack([K, np.zeros((3, 1))])
        self._calibration.log(fm.CameraCalibration(
            timestamp=stamp, frame_id=CAMERA, width=width, height=height,
            distortion_model="plumb_bob", D=[0.0] * 5, K=K.ravel().tolist(),
            R=np.eye(3).ravel().tolist(), P=P.ravel().tolist()), log_time=t)
        transforms = [_transform(msg["stamp_ns"], BASE, CAMERA, CAMERA_MOUNT[:3, :3],
                                 CAMERA_MOUNT[:3, 3])]
        if msg["pose_gt"] is not None:
            x, y, yaw = msg["pose_gt"]
            c, s = math.cos(yaw), math.sin(yaw)
            transforms.append(_transform(msg["stamp_ns"], WORLD, BASE,
                                         np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]]),
                                         np.array([x, y, 0.0])))
        self._tf.log(fm.FrameTransforms(transforms=transforms), log_time=t)

    def _emit_registration(self, msg: dict[str, Any], t: int) -> None:
        R, tr = matrix_from_quat(msg["q"]), msg["t"]
        ahead, lateral = ahead_and_lateral(R, tr)
        self._json["registration"].log({
            "seq": msg["seq"], "keyframe": msg["keyframe"], "ok": msg["ok"],
            "matches": msg["matches"], "inliers": msg["inliers"], "rmse": msg["rmse"],
            "ahead_m": ahead, "lateral_m": lateral,
            "yaw_deg": math.degrees(yaw_from_matrix(R)), "reason": msg["reason"]}, log_time=t)
        if msg["ok"]:
            # T_key_obs maps the robot's camera frame into the keyframe's; the keyframe in the
            # camera frame is its inverse.
            self._tf.log(fm.FrameTransforms(transforms=[
                _transform(msg["stamp_ns"], CAMERA, KEYFRAME, R.T, -R.T @ tr)]), log_time=t)

    def _emit_similarity(self, msg: dict[str, Any], t: int) -> None:
        layout, active = self._state.layout, self._state.active
        if layout is None or layout.embeddings is None or active is None or not (
                0 <= active < len(layout.embeddings)):
            return
        key, vector = layout.embeddings[active], msg["vector"]
        if key.shape != vector.shape:
            return
        self._json["similarity"].log({"seq": msg["seq"], "keyframe": active,
                                      "similarity": float(cosine_similarity(key, vector))},
                                     log_time=t)

    def _emit_map(self, t: int) -> None:
        state = self._state
        layout = state.layout
        if layout is None:
            return
        scene_key = (id(layout), tuple(state.path), tuple(sorted(state.removed)), state.active)
        if scene_key == self._last_scene:
            return
        self._last_scene = scene_key
        pos = layout.positions
        on_path = set(zip(state.path, state.path[1:], strict=False))
        kept = [e for e in layout.edges if e not in state.removed and e not in on_path]

        def lines(edges: Iterable[tuple[int, int]], color: fm.Color,
                  thickness: float) -> fm.LinePrimitive:
            points = [_point(pos[n]) for e in edges for n in e]
            return fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineList, thickness=thickness,
                                    scale_invariant=True, points=points, color=color)

        path_nodes = set(state.path)
        spheres, texts = [], []
        for n, (x, y, _yaw) in enumerate(pos):
            active = n == state.active
            size = 0.25 if active else 0.12
            spheres.append(fm.SpherePrimitive(
                pose=_pose(float(x), float(y), NODE_Z_M), size=fm.Vector3(x=size, y=size,
                                                                          z=size),
                color=GREEN if active else BLUE if n in path_nodes else GREY))
            texts.append(fm.TextPrimitive(pose=_pose(float(x), float(y), 0.3), billboard=True,
                                          font_size=12, scale_invariant=True,
                                          color=_color(1, 1, 1), text=str(n)))
        stamp = _timestamp(t)
        entities = [
            fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id="map/nodes", spheres=spheres,
                           texts=texts, metadata=[fm.KeyValuePair(key="map", value=layout.name),
                                                  fm.KeyValuePair(key="metric",
                                                                  value=str(layout.metric))]),
            fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id="map/edges",
                           lines=[lines(kept, GREY, 1.5)]),
            fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id="map/path",
                           lines=[lines(sorted(on_path), ORANGE, 4.0)]),
            fm.SceneEntity(timestamp=stamp, frame_id=WORLD, id="map/removed_edges",
                           lines=[lines(sorted(state.removed), RED, 4.0)]),
        ]
        self._map.log(fm.SceneUpdate(entities=entities), log_time=t)


# --------------------------------------------------------------------------- a recording


def recorded_scene(recording: str | os.PathLike[str],
                   map_dir: str | os.PathLike[str] | None = None,
                   ) -> tuple[MapLayout | None, list[list[float]]]:
    """The map (``map_dir``, else the one the recorded run served, when it is on disk) and the
    obstacle boxes of a recording; a missing recorded map is logged and left out."""
    described = recorded_dataflow(recording) or {"operators": {}}
    boxes = described["operators"].get("camera", {}).get("params", {}).get("obstacles") or []
    if map_dir is not None:
        return layout_from_folder(map_dir), boxes
    served = described["operators"].get("map", {}).get("params", {})
    named = served.get("path")
    if not named:
        return None, boxes
    folder = recorded_folder(recording, described, named)
    if folder is None:
        log.warning("%s: the map it ran on (%s) is not here; exporting without it",
                    recording, named)
        return None, boxes
    return layout_from_folder(folder, bool(served.get("route"))), boxes


def _raw_channel(context: foxglove.Context, topic: str, payload: bytes) -> foxglove.Channel:
    """A channel for a recorded topic as it was: msgpack, with the recording's JSON Schema."""
    name = schema_for(topic, payload)
    schema = foxglove.Schema(name=name or "", encoding=SCHEMA_ENCODING,
                             data=schema_json(name) if name else b"")
    return foxglove.Channel(topic, schema=schema, message_encoding=MESSAGE_ENCODING,
                            context=context)


def export(recording: str | os.PathLike[str], out: str | os.PathLike[str],
           map_dir: str | os.PathLike[str] | None = None,
           compressed: bool = False) -> dict[str, Any]:
    """Write ``out``: the Foxglove topics of ``recording`` and every recorded channel as it was.

    Written to a temporary file beside ``out``, renamed when complete. Returns ``messages``
    (recorded, all copied), ``converted``, ``undecodable`` (copied, not converted) and ``map``
    (its name or None).
    """
    info = summarize(recording)  # RecordingError names a missing or broken file
    layout, boxes = recorded_scene(recording, map_dir)
    out = Path(out)
    if not out.parent.is_dir():
        raise RecordingError(f"{out}: its folder {out.parent} does not exist")
    context = foxglove.Context()
    view = FoxgloveView(context, compressed=compressed)
    raw: dict[str, foxglove.Channel] = {}
    copied = converted = undecodable = 0
    with atomic_output(out) as part, foxglove.open_mcap(part, allow_overwrite=True,
                                                        context=context) as writer:
        for name, values in info["metadata"].items():
            writer.write_metadata(name, values)
        start = info["first_stamp_ns"] or 0
        if layout is not None:
            view.set_map(layout, start)
        if boxes:
            view.set_obstacles(boxes, start)
        for topic, payload, log_ns in iter_messages(recording):
            channel = raw.get(topic)
            if channel is None:
                channel = raw[topic] = _raw_channel(context, topic, payload)
            channel.log(payload, log_time=log_ns)
            copied += 1
            try:
                msg = bus.decode(payload)
            except bus.MessageError:
                undecodable += 1
                continue
            view.show(msg, log_ns)
            converted += 1
    return {"recording": os.fspath(recording), "out": os.fspath(out), "messages": copied,
            "converted": converted, "undecodable": undecodable,
            "map": layout.name if layout is not None else None}


# --------------------------------------------------------------------------- live


class NewestSamples:
    """Samples handed from Zenoh's threads to one converter: for each key only the newest
    ``keep`` (camera frames: 1), so a slow converter skips frames and never holds up the
    publisher."""

    def __init__(self, keep: dict[str, int], default_keep: int = 32) -> None:
        self._keep, self._default = keep, default_keep
        self._queues: dict[str, deque[tuple[int, bytes, int]]] = {}
        self._order = 0
        self._cond = threading.Condition()
        self.skipped = 0

    def put(self, key: str, payload: bytes) -> None:
        with self._cond:
            q = self._queues.get(key)
            if q is None:
                suffix = next((k for k in self._keep if key.endswith("/" + k)), None)
                q = self._queues[key] = deque(maxlen=self._keep.get(suffix, self._default))
            if len(q) == q.maxlen:
                self.skipped += 1
            self._order += 1
            q.append((self._order, payload, time.time_ns()))
            self._cond.notify()

    def take(self, timeout: float) -> list[tuple[str, bytes, int]]:
        """Everything waiting, in arrival order (waits up to ``timeout`` for something)."""
        with self._cond:
            if not any(self._queues.values()):
                self._cond.wait(timeout)
            items = [(order, key, payload, t) for key, q in self._queues.items()
                     for order, payload, t in q]
            for q in self._queues.values():
                q.clear()
        return [(key, payload, t) for _o, key, payload, t in sorted(items)]


class LiveBridge:
    """Subscribe to everything under ``prefix`` and convert it in a thread of its own.

    Zenoh's callback only hands the bytes over (:class:`NewestSamples`); decoding and
    conversion happen on the bridge's thread. The map comes from the map operator
    (``map/*/graph``), asked for until it answers and again after each ``started`` event;
    ``positions`` (from a map folder, :func:`layout_from_folder`) puts its nodes where the
    sim's ground truth has them.
    """

    MAP_RETRY_S = 1.0

    def __init__(self, session: Any, prefix: str, view: FoxgloveView,
                 map_layout: MapLayout | None = None) -> None:
        self.session, self.prefix, self.view = session, prefix, view
        self.folder_layout = map_layout
        self.samples = NewestSamples({bus.FRAME_KEY: 1})
        self.converted = 0
        self._stop = threading.Event()
        self._want_map = True
        self._asked_at = -math.inf
        self._sub = session.declare_subscriber(
            f"{prefix}/**", lambda s: self.samples.put(str(s.key_expr), s.payload.to_bytes()))
        self._thread = threading.Thread(target=self._run, name="foxglove-bridge", daemon=True)
        self._thread.start()

    def _fetch_map(self) -> None:
        self._asked_at = time.monotonic()
        try:
            graph = bus.fetch(self.session, f"{self.prefix}/{bus.map_graph_key('*')}",
                              "topnav.MapGraph", timeout=self.MAP_RETRY_S)
        except bus.MessageError:
            return
        self._want_map = False
        folder = self.folder_layout
        positions = folder.positions if folder is not None and folder.metric else None
        self.view.set_map(layout_from_graph(graph, positions), time.time_ns())

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._want_map and time.monotonic() - self._asked_at >= self.MAP_RETRY_S:
                self._fetch_map()
            for _key, payload, t in self.samples.take(timeout=0.2):
                try:
                    msg = bus.decode(payload)
                except bus.MessageError:
                    continue
                if msg["kind"] == "topnav.Event" and msg["event"] == "started":
                    self._want_map, self._asked_at = True, -math.inf
                self.view.show(msg, t)
                self.converted += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self._sub.undeclare()


# --------------------------------------------------------------------------- playback


class RecordingPlayer(ServerListener):
    """A recording served to the Foxglove app with its playback controls: play, pause, seek,
    speed (the WebSocket server's ``PlaybackControl`` capability).

    It starts paused at the first message. A seek moves to the requested time: the map state
    is rebuilt from the messages before it, and the newest camera frame at or before it is
    shown, so a paused seek shows what the robot saw then. Every message is decoded when
    played; the recording's payloads are held in memory.
    """

    def __init__(self, recording: str | os.PathLike[str], host: str = "127.0.0.1",
                 port: int = 8765, map_dir: str | os.PathLike[str] | None = None,
                 compressed: bool = False) -> None:
        items = list(iter_messages(recording))
        if not items:
            raise RecordingError(f"recording {os.fspath(recording)!r}: holds no messages")
        self._topics = [topic for topic, _p, _t in items]
        self._payloads = [payload for _topic, payload, _t in items]
        self.times = [t for _topic, _p, t in items]
        self._layout, self._boxes = recorded_scene(recording, map_dir)
        self._context = foxglove.Context()
        self.view = FoxgloveView(self._context, compressed=compressed)
        self._draw_scene()
        self._lock = threading.Condition()
        self.index, self.speed, self.playing = 0, 1.0, False
        self.current_ns = self.times[0]
        self._anchor = (time.monotonic(), self.current_ns)
        self._stop = threading.Event()
        self.server = foxglove.start_server(
            name=f"topnav play {Path(recording).name}", host=host, port=port,
            context=self._context, server_listener=self, capabilities=[Capability.Time],
            playback_time_range=(self.times[0], self.times[-1]))
        self._thread = threading.Thread(target=self._run, name="foxglove-player", daemon=True)
        self._thread.start()

    def _draw_scene(self) -> None:
        """The map and obstacles as at the start of the run."""
        if self._layout is not None:
            self.view.set_map(self._layout, self.times[0])
        if self._boxes:
            self.view.set_obstacles(self._boxes, self.times[0])

    @property
    def port(self) -> int:
        return self.server.port

    def _decoded(self, i: int) -> dict[str, Any] | None:
        try:
            return bus.decode(self._payloads[i])
        except bus.MessageError:
            return None

    def _state(self, did_seek: bool = False, request_id: str | None = None) -> PlaybackState:
        status = (PlaybackStatus.Ended if self.index >= len(self.times) else
                  PlaybackStatus.Playing if self.playing else PlaybackStatus.Paused)
        return PlaybackState(status=status, current_time=self.current_ns,
                             playback_speed=self.speed, did_seek=did_seek,
                             request_id=request_id)

    def seek(self, time_ns: int) -> None:
        """Move playback to ``time_ns`` (clamped to the recording)."""
        with self._lock:
            time_ns = min(max(int(time_ns), self.times[0]), self.times[-1])
            self.index = bisect.bisect_left(self.times, time_ns)
            self.current_ns = time_ns
            self._anchor = (time.monotonic(), time_ns)
            self.view.reset()
            newest_frame = None
            for i in range(self.index):
                if self._topics[i].endswith("/" + bus.FRAME_KEY):
                    newest_frame = i
                    continue
                msg = self._decoded(i)
                if msg is not None:
                    self.view.show(msg, self.times[i], emit=False)
            self.view.redraw_map(time_ns)
            frame = self._decoded(newest_frame) if newest_frame is not None else None
            if frame is not None:
                self.view.show(frame, self.times[newest_frame])
            self._lock.notify_all()

    def on_playback_control_request(self, request: PlaybackControlRequest) -> PlaybackState:
        """The app's play / pause / seek / speed (ServerListener)."""
        if request.seek_time is not None:
            self.seek(request.seek_time)
        with self._lock:
            if request.playback_speed > 0:
                self.speed = float(request.playback_speed)
            self.playing = request.playback_command == PlaybackCommand.Play
            if self.index >= len(self.times) and self.playing:  # play at the end: again
                self.index, self.current_ns = 0, self.times[0]
                self.view.reset()
                self.view.redraw_map(self.current_ns)
            self._anchor = (time.monotonic(), self.current_ns)
            self._lock.notify_all()
            return self._state(did_seek=request.seek_time is not None,
                               request_id=request.request_id)

    def _run(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                if not self.playing or self.index >= len(self.times):
                    self._lock.wait(0.2)
                    continue
                wall0, t0 = self._anchor
                due = wall0 + (self.times[self.index] - t0) / 1e9 / self.speed
                wait = due - time.monotonic()
                if wait > 0:
                    self._lock.wait(min(wait, 0.2))
                    continue
                i = self.index
                self.index += 1
                self.current_ns = self.times[i]
                msg = self._decoded(i)
                if msg is not None:
                    self.view.show(msg, self.times[i])
                self.server.broadcast_time(self.times[i])
                if self.index >= len(self.times):
                    self.playing = False
                    self.server.broadcast_playback_state(self._state())

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.server.stop()


__all__ = ["FoxgloveView", "LiveBridge", "MapLayout", "RecordingPlayer", "export",
           "layout_from_folder", "layout_from_graph", "recorded_scene"]
