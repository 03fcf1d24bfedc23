"""ROS 2 bags as topnav recordings.

A bag is read with ``rosbags`` (pure Python, no ROS install): a bag folder (``metadata.yaml``
and its MCAP or sqlite3 files) or one ``.mcap`` / ``.db3`` file of one. Message types come from
the definitions the bag carries, else from ROS 2 Humble's (older sqlite3 bags carry none).

- colour: ``sensor_msgs/msg/Image`` (``rgb8``, ``bgr8``, ``mono8``) or
  ``sensor_msgs/msg/CompressedImage`` (what ``cv2.imdecode`` reads: JPEG, PNG);
- depth: ``sensor_msgs/msg/Image``, ``16UC1`` millimetres or ``32FC1`` metres (REP 118; 0, NaN
  and the infinities are no depth), registered to the colour camera (a RealSense's
  ``aligned_depth_to_color``): one K serves both, so it must be the colour image's size.
  Depth of its own camera (a driver's ``depth/image_rect_raw``) is registered to the colour
  camera when ``depth_camera_info`` names that camera's ``CameraInfo``: each depth pixel
  back-projected with its K, moved by the static transform between the two cameras' frames
  (``header.frame_id`` of the two camera infos, composed from the bag's ``/tf_static``;
  the identity where the bag has no path between them, said in the summary) and projected
  into the colour camera (:func:`topnav.datasets.frames.register_depth`);
- camera info: ``sensor_msgs/msg/CameraInfo``; its first message gives K (``k``). Its
  distortion (``distortion_model``, ``d``) is recorded in the recording's metadata and the
  frames are **not** undistorted: registration takes them as pinhole images, which is right
  for a camera that rectifies on board (a RealSense's colour stream publishes ``d`` zero)
  and an approximation for one that does not;
- odometry (optional): ``nav_msgs/msg/Odometry``.

:func:`import_bag` pairs colour and depth by header stamp within ``max_dt``
(:func:`topnav.datasets.tum.associate`). With odometry, the planar pose of the robot (x, y,
yaw in the odometry frame) is interpolated at each colour stamp, frames outside the
odometry's time span are left out, and a frame is kept only once the robot moved ``every_m``
metres or turned ``every_deg`` degrees since the last kept one: the paper's memory was taught
in discrete steps, a human drives continuously. Odometry is not ground truth: the frames'
``pose_gt`` stays empty.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection
from rosbags.typesys import Stores, get_typestore

from topnav.datasets.frames import DatasetError, RGBDFrame, register_depth, write_recording
from topnav.datasets.tum import MAX_DT_S, associate
from topnav.params import D_STEP_M, THETA_STEP_DEG
from topnav.perception.geometry import homogeneous, matrix_from_quat
from topnav.progress import QUIET, Progress
from topnav.transport import bus

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
ODOMETRY = "nav_msgs/msg/Odometry"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
TF_STATIC = "/tf_static"
# encoding -> channels, and the conversion to RGB (None: already RGB)
COLOUR_ENCODINGS: dict[str, tuple[int, int | None]] = {
    "rgb8": (3, None), "bgr8": (3, cv2.COLOR_BGR2RGB), "mono8": (1, cv2.COLOR_GRAY2RGB)}
# encoding -> pixel type, units per metre (REP 118)
DEPTH_ENCODINGS: dict[str, tuple[str, float]] = {"16UC1": ("u2", 1000.0), "32FC1": ("f4", 1.0)}
EXPECTED_BAG = "expected a ROS 2 bag: a folder with metadata.yaml, or one .mcap or .db3 file"


@contextmanager
def _opened(bag: Path) -> Iterator[AnyReader]:
    if not bag.exists():
        raise DatasetError(f"{bag}: no such file or folder; {EXPECTED_BAG}")
    if bag.suffix == ".bag":  # AnyReader would read it as ROS 1, whose messages differ
        raise DatasetError(f"{bag}: a ROS 1 bag; {EXPECTED_BAG} (rosbags-convert makes one)")
    try:
        reader = AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except (AnyReaderError, OSError) as exc:
        reason = str(exc).rstrip(".")
        raise DatasetError(f"{bag}: unreadable as a bag ({reason}); {EXPECTED_BAG}") from None
    try:
        yield reader
    finally:
        reader.close()


def _connections(reader: AnyReader, bag: Path, topic: str, types: tuple[str, ...],
                 option: str) -> list[Connection]:
    """The bag's connections of ``topic`` with a message type of ``types``; DatasetError
    listing the bag's topics of those types where there is none."""
    found = [c for c in reader.connections if c.topic == topic and c.msgtype in types]
    if found:
        return found
    others = sorted({c.topic for c in reader.connections if c.msgtype in types})
    actual = sorted({c.msgtype for c in reader.connections if c.topic == topic})
    there = f" (it is {', '.join(actual)})" if actual else ""
    raise DatasetError(f"{bag}: {option} {topic}: no {' or '.join(types)} topic of that name"
                       f"{there}; the bag's topics of that type: {', '.join(others) or 'none'}")


def _messages(reader: AnyReader, bag: Path,
              connections: list[Connection]) -> Iterator[tuple[str, str, Any]]:
    """(topic, message type, message) of ``connections``, in the bag's order."""
    try:
        for connection, _, raw in reader.messages(connections=connections):
            yield connection.topic, connection.msgtype, reader.deserialize(raw,
                                                                           connection.msgtype)
    except AnyReaderError as exc:
        raise DatasetError(f"{bag}: {exc}") from None


def _stamp_ns(msg: Any) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _pixels(msg: Any, dtype: np.dtype, channels: int, where: str) -> np.ndarray:
    """An ``Image`` message's pixels, (H, W) or (H, W, C) of ``dtype`` in the message's byte
    order, each row's padding beyond ``width`` dropped."""
    row = msg.width * channels * dtype.itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if min(msg.width, msg.height) < 1 or msg.step < row or len(data) < msg.step * msg.height:
        raise DatasetError(
            f"{where}: a {msg.encoding} image of {msg.width} x {msg.height}, step {msg.step}, "
            f"{len(data)} bytes; expected a non-empty image of step >= {row} and step x height "
            "bytes")
    rows = data[:msg.step * msg.height].reshape(msg.height, msg.step)[:, :row]
    pixels = np.ascontiguousarray(rows).view(dtype.newbyteorder(">" if msg.is_bigendian else "<"))
    return pixels.reshape((msg.height, msg.width) if channels == 1 else
                          (msg.height, msg.width, channels))


def colour_image(msg: Any, msgtype: str, where: str) -> np.ndarray:
    """An ``Image`` or ``CompressedImage`` message as uint8 RGB (H, W, 3); DatasetError
    naming ``where`` for an encoding not supported or data that does not decode."""
    if msgtype == COMPRESSED_IMAGE:
        bgr = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise DatasetError(f"{where}: a CompressedImage ({msg.format!r}) that OpenCV cannot "
                               "decode; expected JPEG or PNG colour")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if msg.encoding not in COLOUR_ENCODINGS:
        raise DatasetError(f"{where}: image encoding {msg.encoding!r}; expected one of "
                           f"{', '.join(COLOUR_ENCODINGS)}, or a CompressedImage topic")
    channels, to_rgb = COLOUR_ENCODINGS[msg.encoding]
    pixels = _pixels(msg, np.dtype(np.uint8), channels, where)
    return pixels if to_rgb is None else cv2.cvtColor(pixels, to_rgb)


def depth_image(msg: Any, where: str) -> np.ndarray:
    """A depth ``Image`` message as float32 metres (H, W), 0 where there is no depth;
    DatasetError naming ``where`` for an encoding not supported."""
    if msg.encoding not in DEPTH_ENCODINGS:
        raise DatasetError(f"{where}: depth encoding {msg.encoding!r}; expected 16UC1 "
                           "(millimetres) or 32FC1 (metres), as REP 118")
    kind, per_metre = DEPTH_ENCODINGS[msg.encoding]
    metres = _pixels(msg, np.dtype(kind), 1, where).astype(np.float32) / np.float32(per_metre)
    return np.where(np.isfinite(metres) & (metres > 0), metres, np.float32(0))


def camera_of(msg: Any, where: str) -> tuple[np.ndarray, dict[str, Any]]:
    """K (3, 3) of a ``CameraInfo`` message, and its image size and distortion as plain data;
    DatasetError naming ``where`` for a focal length that is not positive."""
    K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
    if not (np.all(np.isfinite(K)) and K[0, 0] > 0 and K[1, 1] > 0):
        raise DatasetError(f"{where}: CameraInfo with focal lengths fx {K[0, 0]:g}, fy "
                           f"{K[1, 1]:g}; expected both > 0 (a calibrated camera)")
    return K, {"camera_info_size": [int(msg.width), int(msg.height)],
               "distortion_model": msg.distortion_model,
               "distortion": np.asarray(msg.d, dtype=np.float64).tolist()}


def static_transform(transforms: list[Any], target: str, source: str) -> np.ndarray | None:
    """T_target_source (4, 4: p_target = T @ p_source) composed from ``/tf_static``'s
    ``geometry_msgs/msg/TransformStamped`` values (each T_parent_child), or None when they hold
    no path between the two frames; the identity when the frames are one."""
    edges: dict[str, list[tuple[str, np.ndarray]]] = {}
    for tf in transforms:
        r, t = tf.transform.rotation, tf.transform.translation
        T = homogeneous(matrix_from_quat(np.array([r.w, r.x, r.y, r.z])),
                        np.array([t.x, t.y, t.z]))
        edges.setdefault(tf.header.frame_id, []).append((tf.child_frame_id, T))
        edges.setdefault(tf.child_frame_id, []).append((tf.header.frame_id, np.linalg.inv(T)))
    # T_target_frame for every frame reached from the target, breadth first.
    known, queue = {target: np.eye(4)}, [target]
    while queue:
        frame = queue.pop(0)
        for other, T_frame_other in edges.get(frame, []):
            if other not in known:
                known[other] = known[frame] @ T_frame_other
                queue.append(other)
    return known.get(source)


def planar_odometry(msg: Any, where: str) -> tuple[float, float, float]:
    """(x, y, yaw) of an ``Odometry`` message's pose; yaw counter-clockwise about z."""
    q = msg.pose.pose.orientation
    try:
        R = matrix_from_quat(np.array([q.w, q.x, q.y, q.z]))
    except ValueError:
        raise DatasetError(f"{where}: an orientation ({q.x}, {q.y}, {q.z}, {q.w}) that is "
                           "not a rotation; expected a unit quaternion") from None
    return msg.pose.pose.position.x, msg.pose.pose.position.y, math.atan2(R[1, 0], R[0, 0])


def odometry_at(stamps_ns: np.ndarray, poses: np.ndarray, at_ns: np.ndarray) -> np.ndarray:
    """(x, y, yaw) (M, 3) at each time of ``at_ns``, interpolated between the odometry samples
    around it (yaw unwrapped, so the shorter way round and continuous); NaN rows outside the
    samples' span. ``stamps_ns`` sorted, without repeats."""
    t = (stamps_ns - stamps_ns[0]).astype(np.float64)  # float64 ns since 1970 lose precision
    at = (np.asarray(at_ns) - stamps_ns[0]).astype(np.float64)
    yaw = np.unwrap(poses[:, 2])
    out = np.column_stack([np.interp(at, t, poses[:, 0]), np.interp(at, t, poses[:, 1]),
                           np.interp(at, t, yaw)])
    out[(at < t[0]) | (at > t[-1])] = np.nan
    return out


def select_by_motion(poses: np.ndarray, every_m: float = D_STEP_M,
                     every_deg: float = THETA_STEP_DEG) -> list[int]:
    """Indices of the poses (x, y, yaw, yaw continuous) kept: the first, then each one at
    least ``every_m`` metres or ``every_deg`` degrees from the last one kept."""
    kept = [0]
    for k in range(1, len(poses)):
        dx, dy, dyaw = poses[k] - poses[kept[-1]]
        if math.hypot(dx, dy) >= every_m or abs(math.degrees(dyaw)) >= every_deg:
            kept.append(k)
    return kept


def _frames(reader: AnyReader, bag: Path, connections: list[Connection], rgb: str, depth: str,
            pairs: list[tuple[int, int]], K: np.ndarray, size: tuple[int, int] | None,
            depth_camera: tuple[np.ndarray, tuple[int, int], np.ndarray] | None = None,
            ) -> Iterator[RGBDFrame]:
    """The frames of ``pairs`` (colour stamp, depth stamp), decoded, in that order; ``size``
    (width, height) the colour images must have, None: the first one's. ``depth_camera``:
    (K, size, T_colour_depth) of a depth camera of its own, whose images are registered to
    the colour camera; None: depth is registered already."""
    colour_slot = {c: k for k, (c, _) in enumerate(pairs)}
    depth_slot = {d: k for k, (_, d) in enumerate(pairs)}
    colours: dict[int, np.ndarray] = {}
    depths: dict[int, np.ndarray] = {}
    following = 0  # the next pair to yield; ones that are complete early wait for it
    for topic, msgtype, msg in _messages(reader, bag, connections):
        stamp = _stamp_ns(msg)
        where = f"{bag}, {topic} at {stamp / 1e9:.6f} s"
        if topic == rgb and (k := colour_slot.pop(stamp, None)) is not None:
            colours[k] = colour_image(msg, msgtype, where)
            height, width = colours[k].shape[:2]
            if size is None:
                size = (width, height)
            if (width, height) != size:
                raise DatasetError(f"{where}: {width} x {height}; expected {size[0]} x "
                                   f"{size[1]} as its camera info and the images before it")
        elif topic == depth and (k := depth_slot.pop(stamp, None)) is not None:
            depths[k] = depth_image(msg, where)
            if depth_camera is not None:
                K_depth, depth_size, T_colour_depth = depth_camera
                if (msg.width, msg.height) != depth_size:
                    raise DatasetError(f"{where}: {msg.width} x {msg.height}; expected "
                                       f"{depth_size[0]} x {depth_size[1]} as the depth "
                                       "camera's info")
        while following in colours and following in depths:
            colour, metres = colours.pop(following), depths.pop(following)
            if depth_camera is not None:
                metres = register_depth(metres, depth_camera[0], K,
                                        (colour.shape[1], colour.shape[0]), depth_camera[2])
            if metres.shape != colour.shape[:2]:
                raise DatasetError(
                    f"{bag}, {depth} at {pairs[following][1] / 1e9:.6f} s: {metres.shape[1]} x "
                    f"{metres.shape[0]}; expected {colour.shape[1]} x {colour.shape[0]} as its "
                    f"colour image on {rgb} (depth registered to the colour camera)")
            yield RGBDFrame(pairs[following][0], colour, metres, K)
            following += 1


def import_bag(bag: str | Path, out: str | Path, rgb: str, depth: str, camera_info: str,
               odom: str | None = None, every_m: float = D_STEP_M,
               every_deg: float = THETA_STEP_DEG, max_dt: float = MAX_DT_S,
               robot: str = bus.DEFAULT_ROBOT, progress: Progress = QUIET,
               depth_camera_info: str | None = None) -> dict[str, Any]:
    """Write the bag's frames to the recording ``out`` (see the module text): the colour
    topic ``rgb``, the depth topic ``depth``, K from ``camera_info``, with ``odom`` a frame
    every ``every_m`` metres or ``every_deg`` degrees; with ``depth_camera_info``, depth from a
    camera of its own, registered to the colour camera. The recording appears only once
    complete: a bad message met on the way leaves no file. Returns what was written, as plain
    data; its ``undistorted`` is False (the frames are as recorded)."""
    bag = Path(bag)
    if not (max_dt > 0 and every_m > 0 and every_deg > 0):
        raise ValueError(f"max_dt {max_dt}, every_m {every_m}, every_deg {every_deg}: "
                         "expected each > 0")
    topics = [t for t in (rgb, depth, camera_info, odom, depth_camera_info) if t is not None]
    if len(set(topics)) < len(topics):
        raise DatasetError(f"topics {', '.join(topics)}: expected a different topic for each")
    with _opened(bag) as reader:
        images = (_connections(reader, bag, rgb, (IMAGE, COMPRESSED_IMAGE), "--rgb")
                  + _connections(reader, bag, depth, (IMAGE,), "--depth"))
        info = _connections(reader, bag, camera_info, (CAMERA_INFO,), "--camera-info")
        if depth_camera_info is not None:
            info += _connections(reader, bag, depth_camera_info, (CAMERA_INFO,),
                                 "--depth-camera-info")
            info += [c for c in reader.connections
                     if c.topic == TF_STATIC and c.msgtype == TF_MESSAGE]
        odometry = [] if odom is None else _connections(reader, bag, odom, (ODOMETRY,), "--odom")
        stamps: dict[str, list[int]] = {rgb: [], depth: []}
        motion = []
        firsts: dict[str, Any] = {}
        static: list[Any] = []
        # Stamps first: which images pair up and are kept is known before any is decoded.
        for topic, _, msg in _messages(reader, bag, images + info + odometry):
            if topic == TF_STATIC:
                static += list(msg.transforms)
            elif topic in (camera_info, depth_camera_info):
                firsts.setdefault(topic, msg)
            elif topic == odom:
                motion.append((_stamp_ns(msg), *planar_odometry(msg, f"{bag}, {odom}")))
            else:
                stamps[topic].append(_stamp_ns(msg))
        first_info = firsts.get(camera_info)
        if first_info is None:
            raise DatasetError(f"{bag}, {camera_info}: no messages; expected the colour "
                               "camera's CameraInfo")
        K, camera = camera_of(first_info, f"{bag}, {camera_info}")
        depth_camera, registration = None, None
        if depth_camera_info is not None:
            depth_camera, registration = _depth_camera(
                firsts.get(depth_camera_info), first_info, static,
                f"{bag}, {depth_camera_info}")
        # A stamp sent twice on a topic is one image (the first).
        colour, depths = (list(dict.fromkeys(stamps[t])) for t in (rgb, depth))
        pairs = sorted((colour[i], depths[j]) for i, j in associate(
            np.array(colour) / 1e9, np.array(depths) / 1e9, max_dt))
        if not pairs:
            raise DatasetError(f"{bag}: no colour image on {rgb} has a depth image on {depth} "
                               f"within {max_dt} s by header stamp")
        left_out = {"unpaired": len(colour) - len(pairs)}
        if odom is not None:
            pairs, left_out["no_odometry"], left_out["within_step"] = _kept_by_motion(
                pairs, motion, every_m, every_deg, f"{bag}, {odom}")
        source = {"dataset": "ros2-bag", "bag": str(bag.resolve()), "rgb": rgb, "depth": depth,
                  "camera_info": camera_info, "odom": odom,
                  "every_m": every_m if odom else None, "every_deg": every_deg if odom else None,
                  "max_dt_s": max_dt, "K": K.tolist(), **camera, "undistorted": False,
                  "depth_registration": registration}
        width, height = camera["camera_info_size"]
        written = write_recording(
            out, _frames(reader, bag, images, rgb, depth, pairs, K,
                         (width, height) if width and height else None, depth_camera),
            source, len(pairs), bag.name, robot, progress)
    return {"recording": str(out), **written, "ground_truth": False, **left_out, **source}


def _depth_camera(info: Any, colour_info: Any, static: list[Any], where: str,
                  ) -> tuple[tuple[np.ndarray, tuple[int, int], np.ndarray], dict[str, Any]]:
    """(K, size, T_colour_depth) of the depth camera from its first ``CameraInfo`` and the
    bag's static transforms, and how its depth is registered, as plain data."""
    if info is None:
        raise DatasetError(f"{where}: no messages; expected the depth camera's CameraInfo")
    K_depth, _ = camera_of(info, where)
    size = (int(info.width), int(info.height))
    if min(size) < 1:
        raise DatasetError(f"{where}: CameraInfo of {size[0]} x {size[1]}; expected the depth "
                           "images' size")
    colour_frame, depth_frame = colour_info.header.frame_id, info.header.frame_id
    T = static_transform(static, colour_frame, depth_frame)
    how = TF_STATIC if colour_frame != depth_frame else "identity: one frame"
    if T is None:
        T = np.eye(4)
        how = f"identity: {TF_STATIC} has no path from {depth_frame!r} to {colour_frame!r}"
    return (K_depth, size, T), {"K_depth": K_depth.tolist(), "depth_size": list(size),
                                "colour_frame": colour_frame, "depth_frame": depth_frame,
                                "T_colour_depth": np.round(T, 6).tolist(), "extrinsics": how}


def _kept_by_motion(pairs: list[tuple[int, int]], motion: list[tuple[int, float, float, float]],
                    every_m: float, every_deg: float,
                    where: str) -> tuple[list[tuple[int, int]], int, int]:
    """The pairs kept by :func:`select_by_motion` of the odometry at their colour stamps, and
    how many were left out outside the odometry's span and within a step."""
    if not motion:
        raise DatasetError(f"{where}: no messages; expected the robot's Odometry")
    motion = sorted(motion)
    stamps, first = np.unique(np.array([m[0] for m in motion], dtype=np.int64),
                              return_index=True)
    samples = np.array([m[1:] for m in motion], dtype=np.float64)[first]
    poses = odometry_at(stamps, samples, np.array([c for c, _ in pairs], dtype=np.int64))
    inside = [k for k in range(len(pairs)) if np.all(np.isfinite(poses[k]))]
    if not inside:
        raise DatasetError(f"{where}: no colour image lies within its time span")
    kept = select_by_motion(poses[inside], every_m, every_deg)
    return ([pairs[inside[k]] for k in kept], len(pairs) - len(inside),
            len(inside) - len(kept))


__all__ = [
    "CAMERA_INFO", "COLOUR_ENCODINGS", "COMPRESSED_IMAGE", "DEPTH_ENCODINGS", "IMAGE",
    "ODOMETRY", "TF_MESSAGE", "TF_STATIC", "camera_of", "colour_image", "depth_image",
    "import_bag", "odometry_at", "planar_odometry", "select_by_motion", "static_transform",
]
