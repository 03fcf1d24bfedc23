"""TUM RGB-D folders as topnav recordings.

The format (https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats): ``rgb.txt`` and
``depth.txt`` list ``timestamp filename`` per image (``#`` lines are comments), the colour
images are 8-bit PNGs, the depth images 16-bit PNGs of depth times ``depth_factor`` (5000:
one unit is 0.2 mm; 0 is no depth), and ``groundtruth.txt`` (optional) lists
``timestamp tx ty tz qx qy qz qw``: the colour camera's pose in the motion-capture world,
camera axes as OpenCV's (x right, y down, z forward).

:func:`import_tum` pairs each colour image with the depth image nearest in time within
``max_dt`` (as the benchmark's ``associate.py``: the closest pairs first, each image used
once), interpolates the ground truth at the colour timestamp (position linearly, rotation by
slerp, between the two samples around it) and writes one ``topnav.RGBD`` frame per pair:
``K`` of the camera, depth in metres, ``pose_gt`` the planar pose (x, y on the world's floor
plane, yaw of the optical axis; what the drawings use) and ``pose_gt_3d`` the whole camera
pose, for scoring. With ground truth, frames outside its time span are left out (every frame
of a recording has a ground-truth pose, or none has).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from topnav.datasets.frames import DatasetError, RGBDFrame, write_recording
from topnav.perception.geometry import homogeneous, matrix_from_quat
from topnav.progress import QUIET, Progress
from topnav.transport import bus

# fx, fy, cx, cy of the benchmark's Kinects at 640 x 480, as its page gives them; "ros-default"
# is the ROS OpenNI driver's default (the benchmark's page gives it too), for another Kinect.
CAMERAS: dict[str, tuple[float, float, float, float]] = {
    "tum-fr1": (517.3, 516.5, 318.6, 255.3),
    "tum-fr2": (520.9, 521.0, 325.1, 249.7),
    "tum-fr3": (535.4, 539.2, 320.1, 247.6),
    "ros-default": (525.0, 525.0, 319.5, 239.5),
}
CAMERA_SIZE = (640, 480)  # width, height the CAMERAS are calibrated for
DEPTH_FACTOR = 5000.0
MAX_DT_S = 0.02
# Ground truth is interpolated only between samples this close in time: the motion capture
# runs at 100 Hz, and across a longer dropout a straight line is no longer the motion.
MAX_GROUND_TRUTH_GAP_S = 0.1


@dataclass(frozen=True)
class TumFrame:
    """One associated colour and depth image, and the camera pose then (when known)."""

    stamp: float  # the colour image's, seconds
    rgb: Path
    depth: Path
    T_world_cam: np.ndarray | None  # (4, 4)


def camera_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """The 3 x 3 pinhole matrix."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def parse_intrinsics(text: str) -> np.ndarray:
    """``"fx,fy,cx,cy"`` -> K; ValueError naming what is wrong."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 4 or not all(math.isfinite(v) for v in values) or min(values[:2]) <= 0:
        raise ValueError(f"--intrinsics {text!r}: expected fx,fy,cx,cy in pixels, four numbers "
                         "with fx and fy > 0")
    return camera_matrix(*values)


def camera_of(folder: str | Path) -> str:
    """The benchmark camera a sequence folder's name says (``..._freiburg2_...``: tum-fr2),
    else ``ros-default``."""
    found = re.search(r"freiburg([123])", Path(folder).resolve().name)
    return f"tum-fr{found.group(1)}" if found else "ros-default"


def _rows(path: Path, columns: int) -> list[list[str]]:
    if not path.is_file():
        raise DatasetError(f"{path}: no such file; expected a TUM RGB-D folder (rgb.txt, "
                           "depth.txt, optional groundtruth.txt, and the images)")
    rows = []
    for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        try:
            ok = len(fields) == columns and math.isfinite(float(fields[0]))
        except ValueError:
            ok = False
        if not ok:
            raise DatasetError(f"{path}, line {number}: {line.strip()[:60]!r}; expected "
                               f"{columns} fields, the first a timestamp in seconds")
        rows.append(fields)
    if not rows:
        raise DatasetError(f"{path}: no entries")
    return rows


def read_list(path: str | Path) -> list[tuple[float, str]]:
    """``rgb.txt`` / ``depth.txt``: (timestamp, file name relative to the folder), in order."""
    return sorted((float(stamp), name) for stamp, name in _rows(Path(path), 2))


def read_groundtruth(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``groundtruth.txt``: timestamps (N,), positions (N, 3) and quaternions (N, 4) as
    (w, x, y, z), sorted by time."""
    path = Path(path)
    try:
        table = np.array(_rows(path, 8), dtype=np.float64)
    except ValueError:
        raise DatasetError(f"{path}: expected numbers: timestamp tx ty tz qx qy qz qw") from None
    if not np.all(np.isfinite(table)) or np.any(np.linalg.norm(table[:, 4:], axis=1) < 1e-9):
        raise DatasetError(f"{path}: a pose that is not finite or a zero quaternion")
    table = table[np.argsort(table[:, 0], kind="stable")]
    return table[:, 0], table[:, 1:4], table[:, [7, 4, 5, 6]]


def associate(first: Sequence[float], second: Sequence[float],
              max_dt: float = MAX_DT_S) -> list[tuple[int, int]]:
    """Index pairs (i, j) with ``|first[i] - second[j]| < max_dt``: the closest pairs first,
    each index used once (the benchmark's ``associate.py``), sorted by i."""
    a, b = np.asarray(first, dtype=np.float64), np.asarray(second, dtype=np.float64)
    order = np.argsort(b)
    b_sorted = b[order]
    candidates = []
    for i, stamp in enumerate(a):
        lo, hi = np.searchsorted(b_sorted, [stamp - max_dt, stamp + max_dt])
        candidates += [(abs(stamp - b_sorted[k]), i, int(order[k])) for k in range(lo, hi)
                       if abs(stamp - b_sorted[k]) < max_dt]
    used_a, used_b, pairs = set(), set(), []
    for _, i, j in sorted(candidates):
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            pairs.append((i, j))
    return sorted(pairs)


def _slerp(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    q0, q1 = q0 / np.linalg.norm(q0), q1 / np.linalg.norm(q1)
    dot = float(q0 @ q1)
    if dot < 0:  # the shorter way round
        q1, dot = -q1, -dot
    if dot > 0.9995:  # nearly equal: the straight line is as good and stable
        q = q0 + u * (q1 - q0)
        return q / np.linalg.norm(q)
    angle = math.acos(dot)
    return (math.sin((1 - u) * angle) * q0 + math.sin(u * angle) * q1) / math.sin(angle)


def interpolate_pose(stamps: np.ndarray, positions: np.ndarray, quats: np.ndarray,
                     at: float) -> np.ndarray | None:
    """T_world_cam (4, 4) at time ``at`` between the ground-truth samples around it; None
    outside their span or across a gap of more than MAX_GROUND_TRUTH_GAP_S."""
    j = int(np.searchsorted(stamps, at))
    if j < len(stamps) and stamps[j] == at:
        i = j
        u = 0.0
    elif 0 < j < len(stamps) and stamps[j] - stamps[j - 1] <= MAX_GROUND_TRUTH_GAP_S:
        i = j - 1
        u = (at - stamps[i]) / (stamps[j] - stamps[i])
    else:
        return None
    k = min(i + 1, len(stamps) - 1)
    return homogeneous(matrix_from_quat(_slerp(quats[i], quats[k], u)),
                       (1 - u) * positions[i] + u * positions[k])


def planar_pose(T_world_cam: np.ndarray) -> np.ndarray:
    """(x, y, yaw): the camera's place on the world's x-y plane and the heading of its optical
    axis there, counter-clockwise from x (the sim's ``pose_gt``, z up)."""
    forward = T_world_cam[:3, 2]
    return np.array([T_world_cam[0, 3], T_world_cam[1, 3],
                     math.atan2(forward[1], forward[0])])


def read_sequence(folder: str | Path, max_dt: float = MAX_DT_S,
                  every: int = 1) -> tuple[list[TumFrame], dict[str, int]]:
    """The associated frames of a TUM folder (every ``every``-th), and counts of what was
    left out: ``unpaired`` colour images, ``no_ground_truth`` frames outside its span."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: not a folder; expected a TUM RGB-D folder")
    if every < 1 or not max_dt > 0:
        raise ValueError(f"every {every}, max_dt {max_dt}: expected every >= 1, max_dt > 0")
    colour, depth = read_list(folder / "rgb.txt"), read_list(folder / "depth.txt")
    pairs = associate([s for s, _ in colour], [s for s, _ in depth], max_dt)
    if not pairs:
        raise DatasetError(f"{folder}: no colour image of rgb.txt has a depth image of "
                           f"depth.txt within {max_dt} s")
    truth = folder / "groundtruth.txt"
    gt = read_groundtruth(truth) if truth.exists() else None
    frames, no_truth = [], 0
    for i, j in pairs[::every]:
        stamp = colour[i][0]
        pose = None if gt is None else interpolate_pose(*gt, stamp)
        if gt is not None and pose is None:
            no_truth += 1
            continue
        frames.append(TumFrame(stamp, folder / colour[i][1], folder / depth[j][1], pose))
    if not frames:
        raise DatasetError(f"{truth}: no colour image lies within its time span")
    return frames, {"unpaired": len(colour) - len(pairs), "no_ground_truth": no_truth}


def load_rgbd(frame: TumFrame, depth_factor: float = DEPTH_FACTOR,
              size: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The frame's colour (uint8 RGB) and depth (float32 metres, 0 invalid); DatasetError for
    an image that is missing, not 8-bit colour / 16-bit depth, or of another size than its
    colour image or than ``size`` (width, height)."""
    bgr = cv2.imread(str(frame.rgb), cv2.IMREAD_UNCHANGED)
    if bgr is None:
        raise DatasetError(f"{frame.rgb}: missing or not an image; expected an 8-bit colour image")
    if bgr.dtype != np.uint8 or bgr.ndim not in (2, 3):
        raise DatasetError(f"{frame.rgb}: {bgr.dtype} image; expected 8-bit colour")
    code = cv2.COLOR_GRAY2RGB if bgr.ndim == 2 else (
        cv2.COLOR_BGRA2RGB if bgr.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    rgb = cv2.cvtColor(bgr, code)
    height, width = rgb.shape[:2]
    if size is not None and (width, height) != size:
        raise DatasetError(f"{frame.rgb}: {width} x {height}; expected {size[0]} x {size[1]} "
                           "as the frames before it")
    raw = cv2.imread(str(frame.depth), cv2.IMREAD_UNCHANGED)
    if raw is None:
        raise DatasetError(f"{frame.depth}: missing or not an image; expected a 16-bit depth PNG")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DatasetError(f"{frame.depth}: {raw.dtype} with {1 if raw.ndim == 2 else raw.shape[2]}"
                           " channels; expected a 16-bit single-channel depth PNG")
    if raw.shape != (height, width):
        raise DatasetError(f"{frame.depth}: {raw.shape[1]} x {raw.shape[0]}; expected {width} x "
                           f"{height} as its colour image {frame.rgb.name}")
    return rgb, (raw.astype(np.float32) / np.float32(depth_factor))


def import_tum(folder: str | Path, out: str | Path, K: np.ndarray | None = None,
               camera: str | None = None, depth_factor: float = DEPTH_FACTOR, every: int = 1,
               max_dt: float = MAX_DT_S, robot: str = bus.DEFAULT_ROBOT,
               progress: Progress = QUIET) -> dict[str, Any]:
    """Write the TUM folder's frames to the recording ``out`` (see the module text).

    Intrinsics: ``K``, else ``camera`` (a key of CAMERAS), else the camera the folder's name
    says (:func:`camera_of`). The recording appears only once complete: a bad image met on
    the way leaves no file. Returns what was written, as plain data.
    """
    if K is None:
        camera = camera or camera_of(folder)
        if camera not in CAMERAS:
            raise ValueError(f"camera {camera!r}: expected one of {', '.join(CAMERAS)}")
    if not depth_factor > 0:
        raise ValueError(f"depth factor {depth_factor}: expected > 0 (5000 for TUM's PNGs)")
    frames, left_out = read_sequence(folder, max_dt, every)
    intrinsics = np.asarray(K, dtype=np.float64) if K is not None else camera_matrix(
        *CAMERAS[camera])
    source = {"dataset": "tum-rgbd", "folder": str(Path(folder).resolve()),
              "camera": camera if K is None else "given", "K": intrinsics.tolist(),
              "depth_factor": depth_factor, "every": every, "max_dt_s": max_dt}
    written = write_recording(
        out, _recorded_frames(frames, intrinsics, depth_factor, camera if K is None else None),
        source, len(frames), Path(folder).name, robot, progress)
    return {"recording": str(out), **written, "ground_truth": frames[0].T_world_cam is not None,
            **left_out, **source}


def _recorded_frames(frames: list[TumFrame], K: np.ndarray, depth_factor: float,
                     camera: str | None) -> Iterator[RGBDFrame]:
    """The frames' images loaded, all of one size; ``camera``: the name of the known camera
    ``K`` is, whose calibration holds only at CAMERA_SIZE."""
    size = None
    for frame in frames:
        rgb, depth = load_rgbd(frame, depth_factor, size)
        if size is None:
            size = (rgb.shape[1], rgb.shape[0])
            if camera is not None and size != CAMERA_SIZE:
                raise DatasetError(
                    f"{frame.rgb}: {size[0]} x {size[1]}; the {camera} intrinsics are for "
                    f"{CAMERA_SIZE[0]} x {CAMERA_SIZE[1]}: give --intrinsics")
        pose = frame.T_world_cam
        yield RGBDFrame(round(frame.stamp * 1e9), rgb, depth, K,
                        pose_gt=None if pose is None else planar_pose(pose), pose_gt_3d=pose)


def relative_truth(T_world_key: np.ndarray, T_world_obs: np.ndarray) -> np.ndarray:
    """T_key_obs (4, 4), registration's convention (``p_key = R @ p_obs + t``), from two
    ground-truth camera poses."""
    return np.linalg.inv(T_world_key) @ T_world_obs


__all__ = [
    "CAMERAS", "DEPTH_FACTOR", "MAX_DT_S", "DatasetError", "TumFrame", "associate",
    "camera_matrix", "camera_of", "import_tum", "interpolate_pose", "load_rgbd",
    "parse_intrinsics", "planar_pose", "read_groundtruth", "read_list",
    "read_sequence", "relative_truth",
]
