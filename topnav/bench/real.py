"""`topnav bench real DIR`: registration, a visual memory and localization on a real sequence.

DIR is a TUM RGB-D folder with ground truth (topnav.datasets.tum reads it as `topnav import
tum` does). Frame pairs (i, i + gap) for each ``--gaps`` (at most ``--pairs-per-gap`` per gap,
spread evenly) are registered by each backend (``--backends``) with
topnav.perception.registration.Registrar, T_key_obs with frame i as the keyframe, and by the
peer, OpenCV's dense RGB-D odometry (``cv2.Odometry``, RGB_DEPTH), on the same pairs. Per
method: ``pairs``, ``failed`` (registration not ok; odometry returned false), and over the
pairs that did not fail the median and 90th percentile rotation and translation errors
against the ground truth; ``ms_per_pair`` is the whole registration of a pair from its two
images (both extractions, matching, the fit; the odometry's prepare and compute).

The memory: Algorithm A2 over every frame (embedder ``--embedder``, ``--eps-select``). The
localization: each frame that is not a keyframe (at most ``--queries``, spread evenly) is
localized against the memory as the planner does (A4 over the LOCALIZE_TOP_K keyframes most
similar by embedding, registered with the first backend), timed from its image to the
keyframe picked; it is correct when that keyframe lies within CORRECT_M and CORRECT_DEG of
the frame by ground truth.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from topnav.bench import with_machine
from topnav.cli.common import OneLineArgumentParser, add_progress_args, progress_of
from topnav.datasets.tum import (
    CAMERAS,
    DEPTH_FACTOR,
    MAX_DT_S,
    DatasetError,
    camera_matrix,
    camera_of,
    load_rgbd,
    read_sequence,
    relative_truth,
)
from topnav.params import EPS_SELECT
from topnav.perception.geometry import homogeneous, rotation_angle_deg
from topnav.progress import QUIET, Progress, advance

BACKENDS = ("disk+lightglue", "xfeat+lighterglue", "aliked+lightglue", "sift")
GAPS = (1, 2, 4)
PAIRS_PER_GAP = 40
QUERIES = 30
CORRECT_M = 0.3
CORRECT_DEG = 20.0


def pairs_at(frames: int, gaps: tuple[int, ...], per_gap: int) -> list[tuple[int, int]]:
    """(key, obs) index pairs ``gap`` frames apart, at most ``per_gap`` per gap, spread evenly."""
    pairs = []
    for gap in gaps:
        starts = np.arange(frames - gap)
        if len(starts) > per_gap:
            starts = starts[np.linspace(0, len(starts) - 1, per_gap).round().astype(int)]
        pairs += [(int(i), int(i) + gap) for i in starts]
    return pairs


def pose_errors(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """Rotation (degrees) and translation (metres) error of an estimated T_key_obs."""
    return (rotation_angle_deg(T_est[:3, :3].T @ T_true[:3, :3]),
            float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])))


def summary(results: list[tuple[bool, float, float, float]]) -> dict[str, Any]:
    """The issue's keys from (ok, rotation error deg, translation error m, seconds) per pair."""
    good = [(r, t) for ok, r, t, _ in results if ok]
    rot, trans = np.array([r for r, _ in good]), np.array([t for _, t in good])

    def stat(values: np.ndarray, q: float) -> float | None:
        return round(float(np.percentile(values, q)), 4) if len(values) else None

    return {"pairs": len(results), "failed": len(results) - len(good),
            "rot_err_median_deg": stat(rot, 50), "rot_err_p90_deg": stat(rot, 90),
            "t_err_median_m": stat(trans, 50), "t_err_p90_m": stat(trans, 90),
            "ms_per_pair": round(1000 * float(np.mean([s for *_, s in results])), 1)}


def register_pairs(backend: str, images: list[tuple[np.ndarray, np.ndarray]], K: np.ndarray,
                   pairs: list[tuple[int, int]], truth: Callable[[int, int], np.ndarray],
                   progress: Progress = QUIET) -> list[tuple[bool, float, float, float]]:
    """Each pair registered by ``backend`` from its two images: (ok, errors, seconds)."""
    from topnav.perception.registration import Registrar

    registrar = Registrar(backend)
    out = []
    with progress.bar(f"real: {backend}", total=len(pairs), unit="pair") as bar:
        for n, (key, obs) in enumerate(pairs, 1):
            t0 = time.perf_counter()
            pose = registrar.register(images[obs][0], images[obs][1],
                                      registrar.features(images[key][0]), images[key][1], K)
            seconds = time.perf_counter() - t0
            out.append((pose.ok, *pose_errors(homogeneous(pose.R, pose.t), truth(key, obs)),
                        seconds))
            advance(bar, n)
    return out


def odometry_pairs(images: list[tuple[np.ndarray, np.ndarray]], K: np.ndarray,
                   pairs: list[tuple[int, int]], truth: Callable[[int, int], np.ndarray],
                   progress: Progress = QUIET) -> list[tuple[bool, float, float, float]]:
    """The peer: OpenCV's dense RGB-D odometry, ``compute(obs, key)`` = T_key_obs."""
    import cv2

    settings = cv2.OdometrySettings()
    settings.setCameraMatrix(K.astype(np.float32))
    odometry = cv2.Odometry(cv2.OdometryType_RGB_DEPTH, settings, cv2.OdometryAlgoType_COMMON)
    out = []
    with progress.bar("real: opencv odometry", total=len(pairs), unit="pair") as bar:
        for n, (key, obs) in enumerate(pairs, 1):
            t0 = time.perf_counter()
            ok, Rt = odometry.compute(
                images[obs][1], cv2.cvtColor(images[obs][0], cv2.COLOR_RGB2GRAY),
                images[key][1], cv2.cvtColor(images[key][0], cv2.COLOR_RGB2GRAY))
            seconds = time.perf_counter() - t0
            out.append((bool(ok), *pose_errors(np.asarray(Rt, np.float64), truth(key, obs)),
                        seconds))
            advance(bar, n)
    return out


def localize_queries(backend: str, memory: Any, images: list[tuple[np.ndarray, np.ndarray]],
                     K: np.ndarray, queries: list[int], embedder: Any,
                     poses: list[np.ndarray], progress: Progress = QUIET) -> dict[str, Any]:
    """A4 of each query frame against the memory; correct rate and time."""
    from topnav.navigation.localize import LOCALIZE_TOP_K, candidate_keyframes, place
    from topnav.perception.registration import Registrar

    registrar = Registrar(backend)
    key_features = [registrar.features(rgb) for rgb in memory.rgb]
    correct, seconds = [], []
    with progress.bar("real: localization", total=len(queries), unit="query") as bar:
        for n, q in enumerate(queries, 1):
            t0 = time.perf_counter()
            rgb, depth = images[q]
            features = registrar.features(rgb)
            ids = candidate_keyframes(embedder.embed(rgb)[0], memory.embeddings, LOCALIZE_TOP_K)
            placed = place({k: registrar.register(features, depth, key_features[k],
                                                  memory.depth[k], K) for k in ids})
            picked = None if placed is None else placed.keyframe
            seconds.append(time.perf_counter() - t0)
            ok = False
            if picked is not None:
                frame = int(memory.frame_indices[picked])
                rot, dist = pose_errors(poses[frame], poses[q])
                ok = dist <= CORRECT_M and rot <= CORRECT_DEG
            correct.append(ok)
            advance(bar, n)
    return {"queries": len(queries), "correct_rate": round(float(np.mean(correct)), 4),
            "ms_median": round(1000 * float(np.median(seconds)), 1)}


def run(folder: Path, backends: tuple[str, ...] = BACKENDS, gaps: tuple[int, ...] = GAPS,
        pairs_per_gap: int = PAIRS_PER_GAP, queries: int = QUERIES, K: np.ndarray | None = None,
        depth_factor: float = DEPTH_FACTOR, every: int = 1, max_dt: float = MAX_DT_S,
        eps_select: float = EPS_SELECT, embedder: str = "efficientnet-lite0",
        progress: Progress = QUIET) -> dict[str, Any]:
    """The benchmark as a JSON-ready dict (see the module text)."""
    from topnav.mapping.memory import build_visual_memory
    from topnav.perception.embedding import make_embedder

    frames, _ = read_sequence(folder, max_dt, every)
    if frames[0].T_world_cam is None:
        raise DatasetError(f"{folder}: no groundtruth.txt; the benchmark scores against it")
    K = camera_matrix(*CAMERAS[camera_of(folder)]) if K is None else K
    images = []
    with progress.bar(f"real: reading {Path(folder).name}", total=len(frames), unit="frame") as bar:
        for n, frame in enumerate(frames, 1):
            images.append(load_rgbd(frame, depth_factor, images[0][0].shape[1::-1]
                                    if images else None))
            advance(bar, n)
    poses = [f.T_world_cam for f in frames]

    def truth(key: int, obs: int) -> np.ndarray:
        return relative_truth(poses[key], poses[obs])

    pairs = pairs_at(len(frames), gaps, pairs_per_gap)
    progress(f"real: {len(frames)} frames, {len(pairs)} pairs at gaps {list(gaps)}")
    report: dict[str, Any] = {"sequence": Path(folder).resolve().name, "frames": len(frames),
                              "backends": {}}
    for backend in backends:
        report["backends"][backend] = summary(register_pairs(backend, images, K, pairs, truth,
                                                             progress))
        progress(f"real: {backend}: {json.dumps(report['backends'][backend])}")
    report["peer"] = {"opencv_odometry": summary(odometry_pairs(images, K, pairs, truth,
                                                                progress))}
    model = make_embedder(embedder)
    rgb = np.stack([c for c, _ in images])
    memory = build_visual_memory(rgb=rgb, depth=np.stack([d for _, d in images]), K_cam=K,
                                 embeddings=model.embed(rgb), eps_select=eps_select)
    report["memory"] = {"keyframes": len(memory)}
    others = [i for i in range(len(frames)) if i not in set(memory.frame_indices.tolist())]
    if len(others) > queries:
        others = [others[i] for i in np.linspace(0, len(others) - 1, queries).round().astype(int)]
    report["localization"] = localize_queries(backends[0], memory, images, K, others, model,
                                              poses, progress)
    return report


def _ints(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        values = ()
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: expected frame gaps >= 1, e.g. 1,2,4")
    return values


def main(argv: list[str]) -> int:
    from topnav.datasets.tum import parse_intrinsics
    from topnav.perception.backends import BACKENDS as KNOWN

    parser = OneLineArgumentParser(prog="topnav bench real", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("folder", type=Path, help="a TUM RGB-D folder with groundtruth.txt")
    parser.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    parser.add_argument("--backends", default=",".join(BACKENDS),
                        help="comma-separated; the first also localizes")
    parser.add_argument("--gaps", type=_ints, default=GAPS, help="frame gaps of the pairs")
    parser.add_argument("--pairs-per-gap", type=int, default=PAIRS_PER_GAP)
    parser.add_argument("--queries", type=int, default=QUERIES,
                        help="non-keyframes localized at most")
    parser.add_argument("--intrinsics", metavar="FX,FY,CX,CY",
                        help="default: the camera the folder's name says")
    parser.add_argument("--depth-factor", type=float, default=DEPTH_FACTOR)
    parser.add_argument("--every", type=int, default=1, help="keep every N-th frame")
    parser.add_argument("--max-dt", type=float, default=MAX_DT_S)
    parser.add_argument("--eps-select", type=float, default=EPS_SELECT)
    parser.add_argument("--embedder", default="efficientnet-lite0")
    add_progress_args(parser)
    args = parser.parse_args(argv)
    backends = tuple(b for b in args.backends.split(",") if b)
    unknown = [b for b in backends if b not in KNOWN]
    if unknown or not backends:
        parser.error(f"--backends: unknown {unknown}; known: {', '.join(KNOWN)}")
    if args.pairs_per_gap < 1 or args.queries < 1 or args.every < 1:
        parser.error("--pairs-per-gap, --queries and --every: expected >= 1")
    try:
        K = None if args.intrinsics is None else parse_intrinsics(args.intrinsics)
    except ValueError as exc:
        parser.error(str(exc))
    out = with_machine(run(args.folder, backends, args.gaps, args.pairs_per_gap, args.queries,
                           K, args.depth_factor, args.every, args.max_dt, args.eps_select,
                           args.embedder, progress_of(args)))
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))
    return 0
