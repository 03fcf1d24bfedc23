"""Imported RGB-D frames written as a topnav recording: what every importer shares.

An importer (``tum``, ``7scenes``, ``bag``) reads its format into :class:`RGBDFrame` values,
one at a time, and :func:`write_recording` encodes them as ``topnav.RGBD`` messages on
``camera/rgbd`` into an MCAP file that appears only once complete. Where colour and depth come
from two cameras, :func:`register_depth` maps depth into the colour camera first.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from topnav.files import atomic_output
from topnav.progress import QUIET, Progress
from topnav.transport import bus
from topnav.transport.recording import McapRecorder

# Lossless on the wire and in the file: a 640 x 480 frame is 2.1 MB raw.
FRAME_CODECS = {"rgb": "png", "depth": "zstd"}


class DatasetError(ValueError):
    """Input that is not what its format says (a folder, a file, a bag, a topic, a message);
    the text names it and what was expected."""


@dataclass(frozen=True)
class RGBDFrame:
    """One imported frame, as the recording keeps it."""

    stamp_ns: int
    rgb: np.ndarray  # (H, W, 3) uint8, RGB order
    depth: np.ndarray  # (H, W) float32 metres, 0 invalid
    K: np.ndarray  # (3, 3) pinhole intrinsics of the colour camera
    pose_gt: np.ndarray | None = None  # (x, y, yaw) from ground truth, never from odometry
    pose_gt_3d: np.ndarray | None = None  # (4, 4) T_world_cam from ground truth


def write_recording(out: str | Path, frames: Iterable[RGBDFrame], source: dict[str, Any],
                    total: int, name: str, robot: str = bus.DEFAULT_ROBOT,
                    progress: Progress = QUIET) -> dict[str, int]:
    """Write ``frames`` (``seq`` 0, 1, ... in the order given) to the recording ``out``, with
    ``source`` (what was imported, how) as JSON in its metadata; ``total`` and ``name`` are
    for the progress bar. An error raised by ``frames`` on the way leaves no file. Returns
    the number of frames and the size of the first (``frames``, ``width``, ``height``)."""
    prefix = bus.prefix_for(robot)
    key = f"{prefix}/{bus.FRAME_KEY}"
    written, size = 0, (0, 0)
    with (atomic_output(out) as tmp,
          McapRecorder(tmp, metadata={"prefix": prefix, "source": json.dumps(source)}) as rec,
          progress.bar(f"import: {name}", total=total, unit="frame") as bar):
        for seq, frame in enumerate(frames):
            if not seq:
                size = (frame.rgb.shape[1], frame.rgb.shape[0])
            rec.write(key, bus.encode(
                "topnav.RGBD", seq, stamp_ns=frame.stamp_ns, codecs=FRAME_CODECS, rgb=frame.rgb,
                depth=frame.depth, K=frame.K, blocked=False, pose_gt=frame.pose_gt,
                pose_gt_3d=frame.pose_gt_3d),
                log_time_ns=frame.stamp_ns, publish_time_ns=frame.stamp_ns)
            written += 1
            bar.update()
    return {"frames": written, "width": size[0], "height": size[1]}


def register_depth(depth: np.ndarray, K_depth: np.ndarray, K_colour: np.ndarray,
                   size: tuple[int, int] | None = None,
                   T_colour_depth: np.ndarray | None = None) -> np.ndarray:
    """``depth`` (float32 metres, 0 or NaN invalid) of the depth camera, seen by the colour
    camera: an image of ``size`` (width, height; default the depth's) in the colour camera,
    as REP 118's registered depth. Each valid depth pixel is back-projected with ``K_depth``,
    moved by ``T_colour_depth`` (p_colour = T @ p_depth; identity: the cameras share one pose)
    and projected with ``K_colour`` to its nearest colour pixel; where several land on one,
    the nearest surface is kept (a z-buffer). Colour pixels nothing lands on are 0."""
    height, width = depth.shape
    out_w, out_h = size or (width, height)
    v, u = np.nonzero(np.isfinite(depth) & (depth > 0))
    z = depth[v, u].astype(np.float64)
    points = np.stack([(u - K_depth[0, 2]) / K_depth[0, 0] * z,
                       (v - K_depth[1, 2]) / K_depth[1, 1] * z, z])
    if T_colour_depth is not None:
        points = T_colour_depth[:3, :3] @ points + T_colour_depth[:3, 3:4]
    z = points[2]
    ahead = z > 0
    points, z = points[:, ahead], z[ahead]
    cu = np.rint(K_colour[0, 0] * points[0] / z + K_colour[0, 2]).astype(np.int64)
    cv = np.rint(K_colour[1, 1] * points[1] / z + K_colour[1, 2]).astype(np.int64)
    inside = (cu >= 0) & (cu < out_w) & (cv >= 0) & (cv < out_h)
    target, z = cv[inside] * out_w + cu[inside], z[inside]
    # Sorted by pixel, then by depth: the first of each pixel's run is its nearest surface.
    order = np.lexsort((z, target))
    target, z = target[order], z[order]
    first = np.ones(len(target), dtype=bool)
    first[1:] = target[1:] != target[:-1]
    registered = np.zeros(out_h * out_w, dtype=np.float32)
    registered[target[first]] = z[first]
    return registered.reshape(out_h, out_w)


__all__ = ["FRAME_CODECS", "DatasetError", "RGBDFrame", "register_depth", "write_recording"]
