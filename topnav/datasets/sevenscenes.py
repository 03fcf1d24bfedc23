"""Microsoft 7-Scenes sequence folders as topnav recordings.

A sequence folder (``seq-01/`` of a scene's archive,
https://www.microsoft.com/en-us/research/project/rgb-d-dataset-7-scenes/) holds, per frame
number ``NNNNNN``: ``frame-NNNNNN.color.png`` (or ``.color.jpg`` in some copies; 8-bit colour,
640 x 480), ``frame-NNNNNN.depth.png`` (16-bit millimetres; 0 and 65535 are no depth) and
``frame-NNNNNN.pose.txt`` (the 4 x 4 camera-to-world pose, metres, OpenCV camera axes: x
right, y down, z forward). The dataset has no timestamps and no intrinsics file; a
``camera-intrinsics.txt`` (a 3 x 3 K) is read where a copy has one.

:func:`import_7scenes` writes one ``topnav.RGBD`` frame per selected frame number, as
:mod:`topnav.datasets.tum` does for TUM folders: ``K`` of the colour camera, depth in float32
metres (0 where there is none), ``pose_gt_3d`` the pose file's T_world_cam and ``pose_gt``
its planar part (:func:`~topnav.datasets.tum.planar_pose`). 7-Scenes' world frame is the
first KinectFusion camera's, not gravity-aligned: its x-y plane is not the floor, so
``pose_gt`` is only an approximate floor-plan pose; score against ``pose_gt_3d``. Stamps are
the frame number at the Kinect's 30 Hz.

Depth is the Kinect's raw depth, not registered to the colour camera. Without depth
intrinsics it is taken as already in the colour camera (each depth pixel at the same colour
pixel). With them, :func:`register_depth` maps it into the colour camera. 7-Scenes publishes
no depth-to-colour extrinsics, so the two cameras are taken as sharing one pose: only the
intrinsics differ.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from topnav.datasets.frames import DatasetError, RGBDFrame, register_depth, write_recording
from topnav.datasets.tum import TumFrame, camera_matrix, load_rgbd, parse_intrinsics, planar_pose
from topnav.progress import QUIET, Progress
from topnav.transport import bus

# fx, fy, cx, cy commonly used for 7-Scenes at 640 x 480 (the dataset's page gives them for
# the depth camera; the dataset itself carries no calibration).
DEFAULT_INTRINSICS = (585.0, 585.0, 320.0, 240.0)
INTRINSICS_FILE = "camera-intrinsics.txt"
DEPTH_FACTOR = 1000.0  # millimetres
INVALID_DEPTH = 65535  # 7-Scenes' "no depth", besides 0
FRAME_RATE_HZ = 30.0  # the Kinect v1's; frames carry no timestamps
RIGID_TOLERANCE = 1e-3
COLOUR_SUFFIXES = (".color.png", ".color.jpg")  # the dataset's own first, then other copies'
_FRAME_FILE = re.compile(r"frame-(\d+)\.(?:color\.png|color\.jpg|depth\.png|pose\.txt)")


@dataclass(frozen=True)
class SevenScenesFrame:
    """One frame number's files."""

    number: int
    rgb: Path
    depth: Path
    pose: Path


def parse_frames(text: str) -> list[tuple[int, int]]:
    """``"150-350,600-700"`` (inclusive ranges; ``"N"`` is ``N-N``) -> [(150, 350), (600, 700)];
    ValueError naming what is wrong."""
    ranges = []
    for part in text.split(","):
        found = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if found is None or int(found.group(2) or found.group(1)) < int(found.group(1)):
            raise ValueError(f"--frames {text!r}: expected inclusive ranges of frame numbers "
                             "A-B with A <= B, separated by commas (150-350,600-700)")
        ranges.append((int(found.group(1)), int(found.group(2) or found.group(1))))
    return ranges


def frame_numbers(folder: str | Path) -> list[int]:
    """The frame numbers of a sequence folder (any of its files counts), in order."""
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: not a folder; expected a 7-Scenes sequence folder "
                           "(frame-NNNNNN.color.png, .depth.png, .pose.txt)")
    numbers = sorted({int(found.group(1)) for path in folder.iterdir()
                      if (found := _FRAME_FILE.fullmatch(path.name))})
    if not numbers:
        raise DatasetError(f"{folder}: no frame-NNNNNN.color.png, .depth.png or .pose.txt "
                           "files; expected a 7-Scenes sequence folder")
    return numbers


def read_sequence(folder: str | Path, frames: list[tuple[int, int]] | None = None,
                  every: int = 1) -> list[SevenScenesFrame]:
    """The folder's frames within the ``frames`` ranges (all without), every ``every``-th of
    them; DatasetError for an empty selection or a selected frame missing one of its files."""
    folder = Path(folder)
    if every < 1:
        raise ValueError(f"every {every}: expected >= 1")
    numbers = frame_numbers(folder)
    selected = [n for n in numbers
                if frames is None or any(first <= n <= last for first, last in frames)]
    if not selected:
        wanted = ",".join(f"{a}-{b}" for a, b in frames or [])
        raise DatasetError(f"{folder}: no frame within --frames {wanted}; its frames are "
                           f"{numbers[0]}-{numbers[-1]} ({len(numbers)} of them)")
    out = []
    for n in selected[::every]:
        stem = folder / f"frame-{n:06d}"
        rgb = next((p for p in (Path(f"{stem}{s}") for s in COLOUR_SUFFIXES) if p.is_file()),
                   None)
        if rgb is None:
            raise DatasetError(f"{stem}.color.png: no such file (nor .color.jpg); expected "
                               "each frame's colour, depth and pose files")
        depth, pose = Path(f"{stem}.depth.png"), Path(f"{stem}.pose.txt")
        for path in (depth, pose):
            if not path.is_file():
                raise DatasetError(f"{path}: no such file; expected each frame's colour, "
                                   "depth and pose files")
        out.append(SevenScenesFrame(n, rgb, depth, pose))
    return out


def _matrix(path: Path) -> np.ndarray:
    """The numbers of a text file as a 2-D array; an empty one where it holds none or text."""
    try:
        # loadtxt warns of an empty file; the caller's one-line error says it instead.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError:
        return np.zeros((0, 0))


def read_pose(path: str | Path) -> np.ndarray:
    """A ``pose.txt``: T_world_cam (4, 4) as written; DatasetError for one that is not four
    rows of four numbers, or not finite and rigid (rotation orthonormal within
    RIGID_TOLERANCE, determinant +1, last row 0 0 0 1)."""
    T = _matrix(Path(path))
    if T.shape != (4, 4):
        raise DatasetError(f"{path}: expected a 4 x 4 camera-to-world matrix, four rows of four "
                           "numbers")
    R = T[:3, :3]
    if not (np.all(np.isfinite(T)) and np.allclose(R.T @ R, np.eye(3), atol=RIGID_TOLERANCE)
            and np.linalg.det(R) > 0
            and np.allclose(T[3], [0, 0, 0, 1], atol=RIGID_TOLERANCE)):
        raise DatasetError(f"{path}: not a finite rigid pose; expected a rotation orthonormal "
                           f"within {RIGID_TOLERANCE:g} and a last row 0 0 0 1")
    return T


def read_intrinsics(path: str | Path) -> np.ndarray:
    """A ``camera-intrinsics.txt``: the 3 x 3 pinhole K; DatasetError for another matrix."""
    K = _matrix(Path(path))
    # A pinhole K without skew: what every consumer of the recording assumes.
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or not np.allclose(
            K * [[0, 1, 0], [1, 0, 0], [1, 1, 1]], [[0, 0, 0], [0, 0, 0], [0, 0, 1]]):
        raise DatasetError(f"{path}: expected a 3 x 3 camera matrix fx 0 cx / 0 fy cy / 0 0 1")
    return K


def check_intrinsics(K: np.ndarray, size: tuple[int, int], source: str) -> None:
    """DatasetError naming ``source`` unless the focal lengths are > 0 and the principal point
    lies inside the ``size`` (width, height) image."""
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (fx > 0 and fy > 0 and 0 <= cx <= size[0] and 0 <= cy <= size[1]):
        raise DatasetError(f"{source}: fx {fx:g}, fy {fy:g}, cx {cx:g}, cy {cy:g}; expected "
                           f"fx, fy > 0 and the principal point inside the {size[0]} x "
                           f"{size[1]} image")


def import_7scenes(folder: str | Path, out: str | Path, K: np.ndarray | None = None,
                   K_depth: np.ndarray | None = None,
                   frames: list[tuple[int, int]] | None = None, every: int = 1,
                   robot: str = bus.DEFAULT_ROBOT, progress: Progress = QUIET) -> dict[str, Any]:
    """Write the sequence folder's frames to the recording ``out`` (see the module text).

    Intrinsics: ``K``, else the folder's camera-intrinsics.txt, else DEFAULT_INTRINSICS.
    ``K_depth``: the depth camera's, to register depth to the colour camera; None takes depth
    as registered already. ``frames``: inclusive ranges of frame numbers to keep (all
    without), of which every ``every``-th is kept. The recording appears only once complete:
    a bad file met on the way leaves no file. Returns what was written, as plain data.
    """
    folder = Path(folder)
    selected = read_sequence(folder, frames, every)
    # origin: what an error names; label: what the summary says.
    if K is not None:
        intrinsics, origin, label = np.asarray(K, dtype=np.float64), "--intrinsics", "given"
    elif (folder / INTRINSICS_FILE).is_file():
        intrinsics = read_intrinsics(folder / INTRINSICS_FILE)
        origin, label = str(folder / INTRINSICS_FILE), INTRINSICS_FILE
    else:
        intrinsics = camera_matrix(*DEFAULT_INTRINSICS)
        origin, label = "the 7-Scenes default intrinsics", "default"
    depth_K = None if K_depth is None else np.asarray(K_depth, dtype=np.float64)
    source = {"dataset": "7scenes", "folder": str(folder.resolve()), "intrinsics": label,
              "K": intrinsics.tolist(), "depth_registered": depth_K is not None,
              "K_depth": None if depth_K is None else depth_K.tolist(),
              "frame_ranges": None if frames is None else [list(r) for r in frames],
              "every": every, "frame_rate_hz": FRAME_RATE_HZ}
    written = write_recording(out, _recorded_frames(selected, intrinsics, origin, depth_K),
                              source, len(selected), folder.name, robot, progress)
    return {"recording": str(out), **written, "ground_truth": True,
            "first_frame": selected[0].number, "last_frame": selected[-1].number, **source}


def _recorded_frames(frames: list[SevenScenesFrame], K: np.ndarray, origin: str,
                     K_depth: np.ndarray | None) -> Iterator[RGBDFrame]:
    """The frames' images loaded, all of one size, the intrinsics checked against it."""
    size = None
    for frame in frames:
        pose = read_pose(frame.pose)
        # tum's loader checks what 7-Scenes needs too: 8-bit colour, 16-bit depth of its size.
        rgb, depth = load_rgbd(TumFrame(0.0, frame.rgb, frame.depth, None), DEPTH_FACTOR, size)
        if size is None:
            size = (rgb.shape[1], rgb.shape[0])
            check_intrinsics(K, size, origin)
            if K_depth is not None:
                check_intrinsics(K_depth, size, "--depth-intrinsics")
        # 65535 is the largest a 16-bit PNG holds: compare as the loader computed it.
        depth[depth >= np.float32(INVALID_DEPTH) / np.float32(DEPTH_FACTOR)] = 0.0
        if K_depth is not None:
            depth = register_depth(depth, K_depth, K, size)
        yield RGBDFrame(round(frame.number * 1e9 / FRAME_RATE_HZ), rgb, depth, K,
                        pose_gt=planar_pose(pose), pose_gt_3d=pose)


def parse_depth_intrinsics(text: str) -> np.ndarray:
    """``"fx,fy,cx,cy"`` of the depth camera -> K; ValueError naming ``--depth-intrinsics``."""
    try:
        return parse_intrinsics(text)
    except ValueError as exc:
        # The shared parser names --intrinsics; this option is another.
        raise ValueError(str(exc).replace("--intrinsics", "--depth-intrinsics", 1)) from None


__all__ = [
    "DEFAULT_INTRINSICS", "DEPTH_FACTOR", "FRAME_RATE_HZ", "INVALID_DEPTH", "SevenScenesFrame",
    "check_intrinsics", "frame_numbers", "import_7scenes", "parse_depth_intrinsics",
    "parse_frames", "read_intrinsics", "read_pose", "read_sequence",
]
