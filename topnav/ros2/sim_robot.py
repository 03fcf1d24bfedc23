"""The pybullet world as a ROS 2 robot: ``topnav ros2 sim``.

A disc robot on a unicycle, driven continuously by ``geometry_msgs/Twist`` on ``cmd_vel``
(``TwistStamped`` with ``stamped``): speeds clipped to the base's limits, integrated every
``1 / rate_hz`` s, and a motion that would touch a wall, furniture or an obstacle is not
made (the base stops against it). Like a base's own watchdog it stops when ``cmd_vel``
goes quiet for ``cmd_timeout_s``.

It publishes what a RealSense on a TurtleBot-like base would, under the same names: colour
``rgb8`` and depth (``32FC1`` metres, or ``16UC1`` millimetres) registered to it, with one
``CameraInfo``, at ``camera_hz``; and ``nav_msgs/Odometry`` at ``rate_hz``. Odometry is not
ground truth: it integrates the wheels' motion with a scale error of ``odom_noise`` of the
distance driven and ``odom_turn_noise_deg`` per 10 deg turned (signs drawn once per run from
``seed``, as a wheel radius that is off), plus a little noise each step. Ground truth goes
on ``ground_truth`` (``Odometry`` in the ``map`` frame), for scoring only.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rclpy
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, Image

from topnav.datasets.bag import DEPTH_ENCODINGS
from topnav.params import THETA_STEP_RAD
from topnav.ros2 import topics
from topnav.ros2.messages import (
    camera_info_message,
    image_message,
    odometry_message,
    velocity_of,
)
from topnav.ros2.motion import wrap

log = logging.getLogger("topnav.ros2.sim")


@dataclass
class SimRobotConfig:
    """What ``topnav ros2 sim`` takes (its options, one for one)."""

    env: str = "room"
    seed: int = 0
    start: tuple[float, float, float] | None = None  # None: the first route's start
    obstacles: list[list[float]] = field(default_factory=list)
    changes: list[list[float]] = field(default_factory=list)
    odom_noise: float = 0.01  # scale error, fraction of the distance driven
    odom_turn_noise_deg: float = 0.5  # scale error per 10 deg turned
    rate_hz: float = 50.0
    camera_hz: float = 10.0
    cmd_timeout_s: float = 0.5
    max_linear: float = 0.5  # m/s, the base's own limits
    max_angular: float = 1.5  # rad/s
    depth_encoding: str = "32FC1"
    stamped: bool = False
    colour_topic: str = topics.COLOUR
    depth_topic: str = topics.DEPTH
    camera_info_topic: str = topics.CAMERA_INFO
    odom_topic: str = topics.ODOM
    cmd_vel_topic: str = topics.CMD_VEL
    ground_truth_topic: str = topics.GROUND_TRUTH

    def __post_init__(self) -> None:
        if self.depth_encoding not in DEPTH_ENCODINGS:
            raise ValueError(f"depth encoding {self.depth_encoding!r}: expected "
                             f"{' or '.join(DEPTH_ENCODINGS)}")
        for name in ("rate_hz", "camera_hz", "cmd_timeout_s", "max_linear", "max_angular"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} {getattr(self, name)!r}: expected a number > 0")
        if not (0 <= self.odom_noise < 1 and 0 <= self.odom_turn_noise_deg < 10):
            raise ValueError(f"odometry noise {self.odom_noise!r}, {self.odom_turn_noise_deg!r} "
                             "deg: expected a fraction in [0, 1) and degrees in [0, 10)")


class Unicycle:
    """The true pose and the odometry's estimate of it, advanced by body velocities."""

    def __init__(self, start: tuple[float, float, float], odom_noise: float,
                 odom_turn_noise_deg: float, seed: int) -> None:
        self.rng = np.random.default_rng(seed)
        signs = self.rng.choice([-1.0, 1.0], size=2)
        self.linear_scale = 1.0 + signs[0] * odom_noise
        self.angular_scale = 1.0 + signs[1] * math.radians(odom_turn_noise_deg) / THETA_STEP_RAD
        self.jitter = odom_noise / 10  # white noise per step, a tenth of the bias
        self.true = np.array(start, dtype=float)
        self.odom = np.zeros(3)  # the odometry frame starts where the robot does

    def advance(self, linear: float, angular: float, dt: float, free: Any) -> bool:
        """Move for ``dt`` s; ``free(x, y)`` says whether the disc may stand there. Returns
        False (and stays) when the motion would collide."""
        x, y, yaw = self.true
        ds, dth = linear * dt, angular * dt
        mid = yaw + dth / 2
        nx, ny = x + ds * math.cos(mid), y + ds * math.sin(mid)
        if ds != 0.0 and not free(nx, ny):
            ds, nx, ny = 0.0, x, y
            moved = False
        else:
            moved = True
        self.true[:] = (nx, ny, wrap(yaw + dth))
        ods = ds * self.linear_scale * (1.0 + self.jitter * self.rng.standard_normal())
        odth = dth * self.angular_scale * (1.0 + self.jitter * self.rng.standard_normal())
        oyaw = self.odom[2] + odth / 2
        self.odom[:] = (self.odom[0] + ods * math.cos(oyaw), self.odom[1] + ods * math.sin(oyaw),
                        wrap(self.odom[2] + odth))
        return moved


class SimRobot(Node):
    """The node ``topnav_sim_robot``."""

    def __init__(self, cfg: SimRobotConfig) -> None:
        from topnav.sim import apply_scene_edits, make_env

        super().__init__("topnav_sim_robot")
        self.cfg = cfg
        self.env = make_env(cfg.env, seed=cfg.seed)
        apply_scene_edits(self.env, cfg.obstacles, cfg.changes)
        start = cfg.start or next(iter(self.env.routes.values())).start
        self.robot = Unicycle(start, cfg.odom_noise, cfg.odom_turn_noise_deg, cfg.seed)
        self.K = self.env.intrinsics
        self._cmd = (0.0, 0.0)
        self._cmd_time = -math.inf
        self._velocity = (0.0, 0.0)
        self._last = time.monotonic()
        self.collisions = 0
        sensor = qos_profile_sensor_data
        self.colour_pub = self.create_publisher(Image, cfg.colour_topic, sensor)
        self.depth_pub = self.create_publisher(Image, cfg.depth_topic, sensor)
        self.info_pub = self.create_publisher(CameraInfo, cfg.camera_info_topic,
                                              QoSProfile(depth=5))
        self.odom_pub = self.create_publisher(Odometry, cfg.odom_topic, QoSProfile(depth=20))
        self.truth_pub = self.create_publisher(Odometry, cfg.ground_truth_topic,
                                               QoSProfile(depth=20))
        self.create_subscription(TwistStamped if cfg.stamped else Twist, cfg.cmd_vel_topic,
                                 self._on_cmd_vel, QoSProfile(depth=10))
        self.create_timer(1.0 / cfg.rate_hz, self._tick)
        self.create_timer(1.0 / cfg.camera_hz, self._publish_camera)
        self.get_logger().info(f"scene {cfg.env} seed {cfg.seed}, start {tuple(start)}, "
                               f"odometry scale {self.robot.linear_scale:.3f} / "
                               f"{self.robot.angular_scale:.3f}")

    def _on_cmd_vel(self, msg: Twist | TwistStamped) -> None:
        linear, angular = velocity_of(msg)
        if not (math.isfinite(linear) and math.isfinite(angular)):
            self.get_logger().warning(f"cmd_vel ({linear}, {angular}) is not finite: stopping")
            linear = angular = 0.0
        cfg = self.cfg
        self._cmd = (max(-cfg.max_linear, min(cfg.max_linear, linear)),
                     max(-cfg.max_angular, min(cfg.max_angular, angular)))
        self._cmd_time = time.monotonic()

    def _tick(self) -> None:
        now = time.monotonic()
        dt, self._last = min(now - self._last, 0.2), now
        linear, angular = self._cmd if now - self._cmd_time <= self.cfg.cmd_timeout_s else (0, 0)
        moved = self.robot.advance(linear, angular, dt,
                                   lambda x, y: not self.env.collides(x, y))
        if not moved:
            self.collisions += 1
            linear = 0.0
        self._velocity = (linear, angular)
        ns = self.get_clock().now().nanoseconds
        self.odom_pub.publish(odometry_message(tuple(self.robot.odom), linear, angular, ns))
        self.truth_pub.publish(odometry_message(tuple(self.robot.true), linear, angular, ns,
                                                frame_id="map"))

    def _publish_camera(self) -> None:
        obs = self.env.reset(tuple(self.robot.true))
        ns = self.get_clock().now().nanoseconds
        frame = "camera_color_optical_frame"
        h, w = obs.depth.shape
        self.colour_pub.publish(image_message(obs.rgb, "rgb8", ns, frame))
        self.depth_pub.publish(image_message(obs.depth, self.cfg.depth_encoding, ns, frame))
        self.info_pub.publish(camera_info_message(self.K, w, h, ns, frame))

    def close(self) -> None:
        self.env.close()
        self.destroy_node()


def run(cfg: SimRobotConfig, stop: threading.Event | None = None) -> int:
    """Run the sim robot until ``stop`` is set, SIGINT or SIGTERM."""
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.ALL)
    robot = SimRobot(cfg)
    executor = SingleThreadedExecutor()
    executor.add_node(robot)
    try:
        while rclpy.ok() and not (stop is not None and stop.is_set()):
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        robot.close()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
