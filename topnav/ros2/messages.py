"""ROS 2 messages to and from topnav's arrays (runs with rclpy, in ``.venv-ros2``).

Reading uses the real-data conversions of :mod:`topnav.datasets.bag` (the same fields as a
bag's messages: colour ``rgb8`` / ``bgr8`` / ``mono8``, depth ``16UC1`` mm or ``32FC1`` m,
CameraInfo's ``k``, Odometry's planar pose), so a live camera and a recorded one are read
alike and fail alike (:class:`topnav.datasets.frames.DatasetError`, naming the topic).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header

from topnav.datasets.bag import IMAGE, colour_image


def stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def time_of(ns: int) -> Time:
    return Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))


def read_colour(msg: Image, where: str) -> np.ndarray:
    """A colour ``Image`` as uint8 RGB (H, W, 3)."""
    return colour_image(msg, IMAGE, where)


def image_message(pixels: np.ndarray, encoding: str, ns: int, frame_id: str) -> Image:
    """An ``Image`` of ``pixels``: ``rgb8`` (H, W, 3 uint8), ``32FC1`` (H, W float32 metres)
    or ``16UC1`` (the same metres as uint16 millimetres, 0 for none, REP 118)."""
    if encoding == "16UC1":
        pixels = np.clip(np.round(pixels * 1000.0), 0, 65535).astype("<u2")
    elif encoding == "32FC1":
        pixels = pixels.astype("<f4")
    elif encoding != "rgb8":
        raise ValueError(f"image encoding {encoding!r}: expected rgb8, 32FC1 or 16UC1")
    pixels = np.ascontiguousarray(pixels)
    h, w = pixels.shape[:2]
    return Image(header=Header(stamp=time_of(ns), frame_id=frame_id), height=h, width=w,
                 encoding=encoding, is_bigendian=0, step=pixels.nbytes // h,
                 data=pixels.tobytes())


def camera_info_message(K: np.ndarray, width: int, height: int, ns: int,
                        frame_id: str) -> CameraInfo:
    """A pinhole, undistorted ``CameraInfo`` of ``K``."""
    K = np.asarray(K, dtype=float)
    P = np.zeros((3, 4))
    P[:, :3] = K
    return CameraInfo(header=Header(stamp=time_of(ns), frame_id=frame_id), width=width,
                      height=height, distortion_model="plumb_bob", d=[0.0] * 5,
                      k=K.reshape(-1).tolist(), r=np.eye(3).reshape(-1).tolist(),
                      p=P.reshape(-1).tolist())


def odometry_message(pose: tuple[float, float, float], linear: float, angular: float, ns: int,
                     frame_id: str = "odom", child_frame_id: str = "base_link") -> Odometry:
    """An ``Odometry`` of a planar pose (x, y, yaw) and its body velocities."""
    msg = Odometry(header=Header(stamp=time_of(ns), frame_id=frame_id),
                   child_frame_id=child_frame_id)
    msg.pose.pose.position.x, msg.pose.pose.position.y = float(pose[0]), float(pose[1])
    msg.pose.pose.orientation.z = math.sin(pose[2] / 2)
    msg.pose.pose.orientation.w = math.cos(pose[2] / 2)
    msg.twist.twist.linear.x, msg.twist.twist.angular.z = float(linear), float(angular)
    return msg


def velocity_message(linear: float, angular: float, stamped: bool, ns: int = 0,
                     frame_id: str = "base_link") -> Twist | TwistStamped:
    """``cmd_vel``: a ``Twist``, or a ``TwistStamped`` (Nav2 from Kilted on)."""
    twist = Twist()
    twist.linear.x, twist.angular.z = float(linear), float(angular)
    if not stamped:
        return twist
    return TwistStamped(header=Header(stamp=time_of(ns), frame_id=frame_id), twist=twist)


def velocity_of(msg: Twist | TwistStamped) -> tuple[float, float]:
    """(linear x, angular z) of a ``Twist`` or ``TwistStamped``."""
    twist = msg.twist if isinstance(msg, TwistStamped) else msg
    return float(twist.linear.x), float(twist.angular.z)
