"""The ``topnav_bridge`` node: a ROS 2 robot in the camera operator's place.

In: colour and depth ``sensor_msgs/Image`` (paired by stamp within ``max_pair_dt_s``),
``CameraInfo`` (K), ``nav_msgs/Odometry``; optionally a ground-truth ``Odometry`` that only
scores a simulated run. Out: ``cmd_vel`` (``Twist``, or ``TwistStamped``); the navigation's
state as ``/topnav/status`` (JSON, at 1 Hz and on every change) and ``/topnav/event`` (each
planner event as its one-line text); ``/diagnostics`` for stale inputs, sensor faults and
frames that cannot be read. ``/topnav/goal`` (``std_msgs/UInt32``, a map node) is handed to
the operator (a planner serving goals navigates to it); ``/topnav/cancel`` (``std_srvs/
Trigger``) stops the robot, ends the navigation and executes no further command until a
new goal.

:meth:`BridgeNode.execute` drives one discrete step closed loop on odometry
(:class:`topnav.ros2.motion.StepMotion`), then stops, settles, and :meth:`frame_after`
returns the first pair captured after it. Zero velocity is sent at once when a step ends,
is aborted (:meth:`abort`: a planner stop, a stale input, a fault, a cancel) and when the
node starts or closes.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point, Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header, String, UInt32
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from topnav.datasets.bag import camera_of, depth_image, planar_odometry
from topnav.datasets.frames import DatasetError
from topnav.navigation.events import describe_event
from topnav.ros2 import topics
from topnav.ros2.messages import (
    image_message,
    read_colour,
    stamp_ns,
    time_of,
    velocity_message,
)
from topnav.ros2.motion import MOVES, MotionLimits, StepMotion

log = logging.getLogger("topnav.ros2.bridge")
LEVELS = {"warn": DiagnosticStatus.WARN, "error": DiagnosticStatus.ERROR}
# Planner events after which the base must not move until told again.
HALTING = ("stopped", "finished", "stale", "sensor_fault")
# Zero velocity at 20 Hz from the node's start until this long after cmd_vel first has a
# subscriber, and at most STARTUP_ZERO_WAIT_S: a base discovered late still gets its zeros.
STARTUP_ZERO_S = 2.0
STARTUP_ZERO_WAIT_S = 30.0


@dataclass
class BridgeConfig:
    """The bridge's parameters (``ros2_bridge`` in the dataflow): topics, limits, timing."""

    colour_topic: str = topics.COLOUR
    depth_topic: str = topics.DEPTH
    camera_info_topic: str = topics.CAMERA_INFO
    odom_topic: str = topics.ODOM
    cmd_vel_topic: str = topics.CMD_VEL
    stamped: bool = False  # TwistStamped on cmd_vel (Nav2 from Kilted on)
    ground_truth_topic: str = ""  # a simulator's true pose, for scoring only ("": none)
    limits: MotionLimits = field(default_factory=MotionLimits)
    map_path: str = ""  # the map folder navigated, drawn on /topnav/map where it has poses
    control_hz: float = 30.0
    settle_s: float = topics.SETTLE_S
    max_pair_dt_s: float = topics.MAX_PAIR_DT_S
    status_hz: float = 1.0
    # False: someone else drives the base (a person's Twist teleop); the bridge sends nothing
    # on cmd_vel, not even zero (send_velocity, which every command goes through).
    drives: bool = True


@dataclass
class Frame:
    """One colour + depth pair with the camera's K, the odometry and truth at its time."""

    stamp_ns: int
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    odom: tuple[float, float, float] | None
    pose_gt: tuple[float, float, float] | None


class BridgeNode(Node):
    """The ROS 2 side of the bridge; the operator drives it (``operators/ros2_bridge.py``)."""

    def __init__(self, cfg: BridgeConfig) -> None:
        super().__init__("topnav_bridge")
        self.cfg = cfg
        self._lock = threading.Lock()
        self._colour: deque[Image] = deque(maxlen=8)
        self._depth: deque[Image] = deque(maxlen=8)
        self._K: np.ndarray | None = None
        self._odom: tuple[float, float, float] | None = None
        self._truth: tuple[float, float, float] | None = None
        self._abort = threading.Event()
        self.cancelled = threading.Event()
        self._complained: set[str] = set()
        self.status: dict[str, Any] = {"state": "waiting", "active_node": None, "path": [],
                                       "goal": None, "active_distance_m": None, "recoveries": 0}
        sensor = qos_profile_sensor_data
        self.create_subscription(Image, cfg.colour_topic, self._on_colour, sensor)
        self.create_subscription(Image, cfg.depth_topic, self._on_depth, sensor)
        self.create_subscription(CameraInfo, cfg.camera_info_topic, self._on_info,
                                 QoSProfile(depth=5))
        self.create_subscription(Odometry, cfg.odom_topic, self._on_odom, QoSProfile(depth=20))
        if cfg.ground_truth_topic:
            self.create_subscription(Odometry, cfg.ground_truth_topic, self._on_truth,
                                     QoSProfile(depth=20))
        self.cmd_pub = self.create_publisher(TwistStamped if cfg.stamped else Twist,
                                             cfg.cmd_vel_topic, QoSProfile(depth=10))
        self.status_pub = self.create_publisher(String, topics.STATUS, QoSProfile(depth=10))
        self.event_pub = self.create_publisher(String, topics.EVENT, QoSProfile(depth=50))
        self.diag_pub = self.create_publisher(DiagnosticArray, topics.DIAGNOSTICS,
                                              QoSProfile(depth=10))
        self.create_service(Trigger, topics.CANCEL, self._on_cancel)
        # Latched: rviz or Foxglove opened later still get the map.
        self.map_pub = self.create_publisher(
            MarkerArray, topics.MAP_MARKERS,
            QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        if cfg.map_path:
            self.publish_map(cfg.map_path)
        self.matches_pub = self.create_publisher(Image, topics.MATCHES, QoSProfile(depth=2))
        self._views: deque[tuple[int, np.ndarray]] = deque(maxlen=4)  # (seq, rgb) published
        self._keyframe_rgb: Any = None  # the map's keyframe images, read when first drawn
        self.create_subscription(UInt32, topics.GOAL, self._on_goal, QoSProfile(depth=5))
        # Who takes a goal (a map node; -1 cancels): the operator puts it on the topnav bus.
        self.on_goal: Callable[[int], None] | None = None
        self.create_timer(1.0 / cfg.status_hz, self.publish_status)
        # A bridge restarted mid-step must not leave the base moving: zero velocity now and
        # until a while after DDS has matched the base's subscription (a message sent before
        # that reaches nobody, and on a busy machine matching can take seconds).
        self._started = time.monotonic()
        self._subscribed: float | None = None  # when cmd_vel first had a subscriber
        self._startup_zero = self.create_timer(0.05, self._zero_while_starting)
        self.halt()

    def _zero_while_starting(self) -> None:
        now = time.monotonic()
        if self._subscribed is None and self.cmd_pub.get_subscription_count() > 0:
            self._subscribed = now
        if (now - self._started > STARTUP_ZERO_WAIT_S or
                (self._subscribed is not None and now - self._subscribed > STARTUP_ZERO_S)):
            self._startup_zero.cancel()
            return
        self.halt()

    # ------------------------------------------------------------------ inputs

    def _on_colour(self, msg: Image) -> None:
        with self._lock:
            self._colour.append(msg)

    def _on_depth(self, msg: Image) -> None:
        with self._lock:
            self._depth.append(msg)

    def _on_info(self, msg: CameraInfo) -> None:
        try:
            K, _ = camera_of(msg, self.cfg.camera_info_topic)
        except DatasetError as exc:
            self.complain("camera_info", str(exc))
            return
        self._complained.discard("camera_info")
        with self._lock:
            self._K = K

    def _on_odom(self, msg: Odometry) -> None:
        try:
            pose = planar_odometry(msg, self.cfg.odom_topic)
        except DatasetError as exc:
            self.complain("odometry", str(exc))
            return
        self._complained.discard("odometry")
        with self._lock:
            self._odom = pose

    def _on_truth(self, msg: Odometry) -> None:
        with self._lock:
            self._truth = planar_odometry(msg, self.cfg.ground_truth_topic)

    def _on_goal(self, msg: UInt32) -> None:
        self.cancelled.clear()
        self.announce(f"goal node {msg.data} received")
        if self.on_goal is not None:
            self.on_goal(int(msg.data))

    def _on_cancel(self, request: Any, response: Any) -> Any:
        self.cancelled.set()
        self.abort()
        self.set_status(state="cancelled")
        self.announce("cancelled: the robot stops; no further command is executed")
        if self.on_goal is not None:
            self.on_goal(-1)
        response.success, response.message = True, "topnav navigation cancelled"
        return response

    # ------------------------------------------------------------------ outputs

    def announce(self, text: str) -> None:
        """One line on ``/topnav/event`` and the log."""
        log.info("%s", text)
        self.event_pub.publish(String(data=text))

    def complain(self, what: str, text: str) -> None:
        """A bad input, once per kind until it reads again: one event line and a
        diagnostic, never a crash."""
        if what in self._complained:
            return
        self._complained.add(what)
        log.warning("%s", text)
        self.event_pub.publish(String(data=text))
        self.diagnose(what, "error", text)

    def diagnose(self, what: str, level: str, text: str, **values: Any) -> None:
        """A ``DiagnosticArray`` of one status, ``level`` "warn" or "error"."""
        status = DiagnosticStatus(level=LEVELS[level], name=f"topnav_bridge: {what}", message=text,
                                  hardware_id="topnav",
                                  values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        self.diag_pub.publish(DiagnosticArray(
            header=Header(stamp=time_of(self.get_clock().now().nanoseconds)), status=[status]))

    def publish_map(self, path: str) -> None:
        """The map's nodes and edges as a MarkerArray in the ``map`` frame, where the map
        folder has node poses (a sim-taught map's ground truth); else nothing to draw."""
        from topnav.viewers.foxglove_view import layout_from_folder

        layout = layout_from_folder(path)
        if not layout.metric:
            log.info("map %s has no node poses: no markers", path)
            return
        self.map_pub.publish(map_markers(layout.positions, layout.edges,
                                         time_of(self.get_clock().now().nanoseconds)))

    def set_status(self, **changes: Any) -> None:
        changed = any(self.status.get(k) != v for k, v in changes.items())
        self.status.update(changes)
        if changed:
            self.publish_status()

    def follow_event(self, ev: dict[str, Any]) -> None:
        """A planner event: the base halted where it must not move on, the event's line on
        ``/topnav/event``, the status it changes, a diagnostic for a stale input or a fault."""
        line = describe_event(ev)
        if ev["event"] in HALTING:
            self.abort()
        self.announce(line)
        self.set_status(**status_changes(self.status, ev))
        if ev["event"] in ("stale", "sensor_fault"):
            self.diagnose(ev["event"], "warn", line,
                          **{k: v for k, v in ev["detail"].items() if k != "run"})

    def follow_registration(self, reg: dict[str, Any]) -> None:
        """The registered distance to the active keyframe, for the status; the frame beside
        the keyframe with the inlier matches on ``/topnav/matches`` while anyone watches."""
        self.status["active_distance_m"] = (
            round(float(np.linalg.norm(reg["t"])), 3) if reg["ok"] else None)
        if reg["inliers_uv"] is None or not self.matches_pub.get_subscription_count():
            return
        with self._lock:
            rgb = next((view for seq, view in self._views if seq == reg["seq"]), None)
        if rgb is None:
            return  # a frame this bridge did not take (a replay, another run)
        self.matches_pub.publish(image_message(
            matches_view(rgb, self._keyframe(reg["keyframe"]), reg["keyframe"],
                         reg["inliers_uv"]), "rgb8", self.now_ns(), "topnav_matches"))

    def frame_published(self, seq: int, rgb: np.ndarray) -> None:
        """Frame ``seq`` went onto the bus: its view is what ``/topnav/matches`` draws on."""
        with self._lock:
            self._views.append((seq, rgb))

    def _keyframe(self, node: int) -> np.ndarray | None:
        if not self.cfg.map_path:
            return None
        if self._keyframe_rgb is None:
            from topnav.mapping.topomap import load_keyframes

            self._keyframe_rgb = load_keyframes(self.cfg.map_path)[0].rgb
        return self._keyframe_rgb[node] if 0 <= node < len(self._keyframe_rgb) else None

    def publish_status(self) -> None:
        self.status_pub.publish(String(data=json.dumps(self.status, sort_keys=True)))

    def send_velocity(self, linear: float, angular: float) -> None:
        if not self.cfg.drives:
            return
        self.cmd_pub.publish(velocity_message(linear, angular, self.cfg.stamped,
                                              self.get_clock().now().nanoseconds))

    def halt(self) -> None:
        """Zero velocity, now."""
        self.send_velocity(0.0, 0.0)

    def abort(self) -> None:
        """End the step being driven, if any, with zero velocity at once."""
        self._abort.set()
        self.halt()

    # ------------------------------------------------------------------ motion and frames

    def odometry(self) -> tuple[float, float, float] | None:
        with self._lock:
            return self._odom

    def execute(self, action: str, stop: threading.Event,
                distance_m: float | None = None) -> bool:
        """Drive ``action`` (forward / left / right; ``distance_m`` a forward shorter than the
        step) closed loop on odometry, then stop; returns whether the robot was blocked (no
        progress; or no odometry). A step aborted (:meth:`abort`, ``stop``) ends at once, not
        blocked."""
        if action not in MOVES:
            return False
        self._startup_zero.cancel()  # the step's own commands from now on
        self._abort.clear()
        start = self.odometry()
        if start is None:
            self.complain("odometry", f"{self.cfg.odom_topic}: no odometry; a {action} step "
                          "cannot be driven (reported blocked)")
            return True
        motion = StepMotion(action, start, time.monotonic(), self.cfg.limits, distance_m)
        period = 1.0 / self.cfg.control_hz
        try:
            while not (motion.ended or self._abort.is_set() or stop.is_set()):
                linear, angular = motion.command(self.odometry(), time.monotonic())
                self.send_velocity(linear, angular)
                self._abort.wait(period)
        finally:
            self.halt()
        if motion.timed_out:
            self.announce(f"{action} did not end within {self.cfg.limits.timeout_s:g} s "
                          f"({motion.progress:.3f} of {motion.target:.3f}): reported blocked")
        return motion.blocked or motion.timed_out

    def frame_after(self, after_ns: int, timeout_s: float, stop: threading.Event
                    ) -> Frame | None:
        """The first colour + depth pair stamped at or after ``after_ns`` (ROS time) with
        a K to go with it, or None after ``timeout_s``. Frames that cannot be read are
        complained about and skipped."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not stop.is_set():
            pair = self._pair(after_ns)
            if pair is not None:
                frame = self._read(*pair)
                if frame is not None:
                    return frame
                after_ns = stamp_ns(pair[0].header) + 1
            time.sleep(0.01)
        return None

    def now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _pair(self, after_ns: int) -> tuple[Image, Image, np.ndarray] | None:
        with self._lock:
            # A run scored on ground truth takes no frame without it.
            if self._K is None or (self.cfg.ground_truth_topic and self._truth is None):
                return None
            gap = self.cfg.max_pair_dt_s * 1e9
            for colour in self._colour:
                t = stamp_ns(colour.header)
                if t < after_ns:
                    continue
                depth = min(self._depth, key=lambda d: abs(stamp_ns(d.header) - t), default=None)
                if depth is not None and abs(stamp_ns(depth.header) - t) <= gap:
                    return colour, depth, self._K
        return None

    def _read(self, colour: Image, depth: Image, K: np.ndarray) -> Frame | None:
        try:
            rgb = read_colour(colour, self.cfg.colour_topic)
            metres = depth_image(depth, self.cfg.depth_topic)
        except DatasetError as exc:
            self.complain("image", str(exc))
            return None
        if rgb.shape[:2] != metres.shape:
            self.complain("image", f"{self.cfg.depth_topic}: depth of {metres.shape[1]} x "
                          f"{metres.shape[0]} beside colour of {rgb.shape[1]} x {rgb.shape[0]};"
                          " expected depth registered to colour (aligned_depth_to_color)")
            return None
        self._complained.discard("image")
        with self._lock:
            odom, truth = self._odom, self._truth
        return Frame(stamp_ns(colour.header), rgb, metres, K, odom, truth)


def matches_view(rgb: np.ndarray, key_rgb: np.ndarray | None, keyframe: int,
                 inliers_uv: np.ndarray) -> np.ndarray:
    """The camera view beside keyframe ``keyframe`` (its image, or a panel naming it), with
    the inlier matches as lines (RGB)."""
    from topnav.viewers.video import views_with_matches

    bgr = views_with_matches(rgb, key_rgb, inliers_uv[:, :2], inliers_uv[:, 2:],
                             f"keyframe {keyframe}")
    return np.ascontiguousarray(bgr[..., ::-1])


def status_changes(status: dict[str, Any], ev: dict[str, Any]) -> dict[str, Any]:
    """The status fields a planner event changes."""
    what, d = ev["event"], ev["detail"]
    if what == "started":
        return {"state": "navigating", "goal": d.get("goal")}
    if what in ("localized", "replanned"):
        return {"active_node": d.get("keyframe"), "path": list(d.get("path") or [])}
    if what == "keyframe":
        return {"active_node": d.get("keyframe")}
    if what == "recovery":
        return {"recoveries": status["recoveries"] + 1}
    if what in ("finished", "stopped", "stale", "resumed", "relocalizing", "waiting"):
        return {"state": "navigating" if what == "resumed" else what}
    return {}


def map_markers(positions: np.ndarray, edges: list[tuple[int, int]], stamp: Any
                ) -> MarkerArray:
    """Nodes as a sphere list, edges as a line list, in the ``map`` frame."""
    header = Header(stamp=stamp, frame_id="map")
    nodes = Marker(header=header, ns="topnav_map", id=0, type=Marker.SPHERE_LIST,
                   action=Marker.ADD)
    nodes.scale.x = nodes.scale.y = nodes.scale.z = 0.12
    nodes.color.r, nodes.color.g, nodes.color.b, nodes.color.a = 0.2, 0.5, 1.0, 1.0
    nodes.pose.orientation.w = 1.0
    links = Marker(header=header, ns="topnav_map", id=1, type=Marker.LINE_LIST,
                   action=Marker.ADD)
    links.scale.x = 0.02
    links.color.r = links.color.g = links.color.b = 0.6
    links.color.a = 0.8
    links.pose.orientation.w = 1.0
    points = [Point(x=float(x), y=float(y), z=0.0) for x, y, _ in positions]
    nodes.points = points
    links.points = [points[i] for edge in edges for i in edge]
    return MarkerArray(markers=[nodes, links])


class Spinner:
    """rclpy initialised and a node spun on a thread of its own, until :meth:`close`."""

    def __init__(self, node_factory: Any) -> None:
        # Signals stay the operator's (its stop flag); rclpy already up is someone else's.
        self._owns_rclpy = not rclpy.ok()
        if self._owns_rclpy:
            rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
        self.node = node_factory()
        self._closing = False
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, name="rclpy", daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while rclpy.ok() and not self._closing:
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except Exception:  # noqa: BLE001 - a shutdown mid-spin
                if rclpy.ok():
                    raise
                return

    def close(self) -> None:
        self._closing = True
        self.thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        if self._owns_rclpy and rclpy.ok():
            rclpy.shutdown()

