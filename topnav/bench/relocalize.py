"""`topnav bench relocalize --teach REC --repeat REC`: does a second pass through a place
localize against a visual memory of the first?

Both recordings (MCAP, as `topnav import tum`, `import 7scenes` or `teach` write them) need
the ground-truth camera pose ``pose_gt_3d`` (T_world_cam) on every frame; a recording
without it is refused. The teach pass becomes a visual memory (Algorithm A2) exactly as
`topnav memory build` makes it (topnav.tasks.memory_from_recording: embedder
efficientnet-lite0, EPS_SELECT, MAX_KEYFRAME_GAP), with each backend's keyframe features
cached in it as navigation has them.

Every frame of the repeat pass is localized as a navigation start does: the LOCALIZE_TOP_K
keyframes most similar by embedding (candidate_keyframes), each registered by the backend
(Registrar, T_key_obs), then the placement (place: A4 with the keyframes passed, see
topnav.navigation.localize). A frame *revisits* a taught place when
some teach frame (any, not only a keyframe) lies within REVISIT_M and REVISIT_DEG of it by
ground truth; it is *correct* when the chosen keyframe lies within REVISIT_M and REVISIT_DEG
of it (only a revisiting frame can be). Per backend (``--backends``, default ``auto``):
``frames``, ``revisiting``, ``localized`` (a keyframe chosen at all), ``no_keyframe``,
``correct`` and ``correct_rate`` (over the revisiting frames); over the correctly localized
frames, the registration to the chosen keyframe against the ground truth's T_key_obs:
``t_err_median_m``/``_p90_m``, ``rot_err_median_deg``/``_p90_deg``; ``within_5cm_5deg``: the
share of the revisiting frames that are correct with that registration within WITHIN_M and
WITHIN_DEG; ``failures``: chosen registrations not ok (A4 chooses only ok ones, so 0 by
construction: ``candidates_failed`` counts the candidates' failed registrations instead);
``ms_per_frame_median``: from the frame's image to the chosen keyframe (its embedding, its
features, the registrations, A4; the keyframes' features are the memory's).

Peers in the same run: ``seqslam``, a global-descriptor localization that is not topnav's
embedding: each image to grayscale, resized to 64 x 48 (THUMB_SIZE) and each non-overlapping
8 x 8 patch normalised to zero mean and unit variance, as SeqSLAM compares images (its
single-image match, no sequence search); the keyframe with the smallest sum of absolute
differences is the pick (``correct``, ``correct_rate`` as above; no registration; ms from the
image to the pick, the keyframes' thumbnails made beforehand). ``opencv_odometry``: OpenCV's
dense RGB-D odometry (topnav.bench.real.odometry_pairs) on the (repeat frame, chosen
keyframe) pairs of the first backend, scored as the backends are (errors over the correct
pairs whose odometry did not fail, ``within_5cm_5deg`` over the revisiting frames,
``failures``: odometry returned false, ``ms_per_pair_median``). Diagnostic:
``embedding_top1``, the keyframe most similar by embedding alone taken as the pick.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from topnav.bench import with_machine
from topnav.bench.real import CORRECT_DEG, CORRECT_M, odometry_pairs, pose_errors, summary
from topnav.cli.common import OneLineArgumentParser, add_progress_args, fail, progress_of
from topnav.datasets.tum import relative_truth
from topnav.perception.geometry import homogeneous
from topnav.progress import QUIET, Progress, advance

PROG = "topnav bench relocalize"
BACKENDS = ("auto",)
# A revisit is what real.py's localization calls correct: the same place for A4's purpose.
REVISIT_M, REVISIT_DEG = CORRECT_M, CORRECT_DEG
WITHIN_M, WITHIN_DEG = 0.05, 5.0
# 64 x 48 keeps the 4:3 of the cameras (640 x 480) in whole 8 x 8 patches (8 x 6 of them).
THUMB_SIZE = (64, 48)  # width, height
PATCH = 8
ERROR_KEYS = ("t_err_median_m", "t_err_p90_m", "rot_err_median_deg", "rot_err_p90_deg")


class RelocalizeError(ValueError):
    """A recording the bench cannot score (no frames, no ground truth); the text names it."""


@dataclass
class Pick:
    """One repeat frame as one method localized it."""

    revisit: bool
    chosen: bool  # a keyframe was picked at all
    correct: bool  # the picked keyframe lies within REVISIT_M / REVISIT_DEG
    ok: bool = False  # the pose to the picked keyframe (registration, odometry) succeeded
    rot: float = math.nan  # its errors against the ground truth, degrees / metres
    t: float = math.nan
    seconds: float = math.nan
    candidates_failed: int = 0
    keyframe: int | None = None  # the memory's index of the picked keyframe


def ground_truth(recording: Path, role: str) -> np.ndarray:
    """The ``pose_gt_3d`` of every frame of ``recording``, (N, 4, 4); RelocalizeError naming
    it (``role``: --teach / --repeat) when it has no frames or a frame has no ground truth."""
    from topnav.transport.recording import RecordingError, recorded_frames

    poses = []
    try:
        for frame in recorded_frames(recording):
            pose = frame.get("pose_gt_3d")
            if pose is None:
                raise RelocalizeError(f"{role} {recording}: frame {frame['seq']} has no ground "
                                      "truth (pose_gt_3d); the bench scores against it")
            poses.append(pose)
    except RecordingError as exc:
        raise RelocalizeError(f"{role}: {exc}") from None
    if not poses:
        raise RelocalizeError(f"{role} {recording}: no camera/rgbd frames in this recording")
    return np.stack(poses)


def near(T_world: np.ndarray, poses: np.ndarray, max_m: float = REVISIT_M,
         max_deg: float = REVISIT_DEG) -> np.ndarray:
    """Which of ``poses`` (N, 4, 4) lie within ``max_m`` and ``max_deg`` of ``T_world``: the
    test of pose_errors, for all teach frames at once (a long teach has thousands)."""
    dist = np.linalg.norm(poses[:, :3, 3] - T_world[:3, 3], axis=1)
    # trace(A.T @ B) is the sum of A * B: the geodesic angle without N matrix products.
    cos = (np.einsum("nij,ij->n", poses[:, :3, :3], T_world[:3, :3]) - 1.0) / 2.0
    return (dist <= max_m) & (np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) <= max_deg)


def is_correct(T_world_key: np.ndarray, T_world_obs: np.ndarray) -> bool:
    rot, dist = pose_errors(T_world_key, T_world_obs)
    return dist <= REVISIT_M and rot <= REVISIT_DEG


def patch_normalised(image: np.ndarray, size: tuple[int, int] = THUMB_SIZE,
                     patch: int = PATCH) -> np.ndarray:
    """SeqSLAM's image: grayscale, resized to ``size`` (width, height), each non-overlapping
    ``patch`` x ``patch`` block at zero mean and unit variance; float32 (height, width)."""
    import cv2

    if size[0] % patch or size[1] % patch:
        raise ValueError(f"thumbnail {size}: expected whole {patch} x {patch} patches")
    gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
    # INTER_AREA averages the pixels a thumbnail pixel covers (no aliasing of fine texture).
    small = cv2.resize(gray, size, interpolation=cv2.INTER_AREA).astype(np.float32)
    h, w = small.shape
    blocks = small.reshape(h // patch, patch, w // patch, patch)
    mean = blocks.mean(axis=(1, 3), keepdims=True)
    std = blocks.std(axis=(1, 3), keepdims=True)
    # A flat patch says nothing about the place: it becomes zeros rather than noise / 0.
    out = (blocks - mean) / np.where(std > 1e-6, std, np.inf)
    return out.reshape(h, w)


def seqslam_pick(thumb: np.ndarray, keyframe_thumbs: np.ndarray) -> int:
    """The keyframe whose thumbnail has the smallest sum of absolute differences (ties: the
    lowest index)."""
    return int(np.argmin(np.abs(keyframe_thumbs - thumb).sum(axis=(1, 2))))


def scored(picks: list[Pick]) -> dict[str, Any]:
    """The figures of one method over the repeat frames (see the module text)."""
    revisiting = sum(p.revisit for p in picks)
    correct = [p for p in picks if p.correct]
    within = sum(p.ok and p.t <= WITHIN_M and p.rot <= WITHIN_DEG for p in correct)
    errors = summary([(p.ok, p.rot, p.t, p.seconds) for p in correct])

    def rate(count: int) -> float | None:
        return round(count / revisiting, 4) if revisiting else None

    return {"frames": len(picks), "revisiting": revisiting,
            "localized": sum(p.chosen for p in picks),
            "no_keyframe": sum(not p.chosen for p in picks),
            "correct": len(correct), "correct_rate": rate(len(correct)),
            **{k: errors[k] for k in ERROR_KEYS}, "within_5cm_5deg": rate(within),
            "failures": sum(p.chosen and not p.ok for p in picks),
            "candidates_failed": sum(p.candidates_failed for p in picks),
            "ms_per_frame_median": round(1000 * float(np.median([p.seconds for p in picks])), 1)
            if picks else None}


class BackendLocalizer:
    """A navigation start's localization with one backend against the memory."""

    def __init__(self, backend: str, memory: Any) -> None:
        from topnav.perception.backends import resolve_backend
        from topnav.perception.registration import Registrar

        self.name = resolve_backend(backend)
        self.registrar = Registrar(backend)
        self.memory = memory
        # The memory's cached features, as the planner reads them from a saved memory.
        self.key_features = memory.keyframe_features(self.name)

    def pick(self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray,
             embedding: np.ndarray) -> tuple[int | None, Any, int]:
        """(chosen keyframe or None, its registration, failed registrations)."""
        from topnav.navigation.localize import LOCALIZE_TOP_K, candidate_keyframes, place

        features = self.registrar.features(rgb)
        ids = candidate_keyframes(embedding, self.memory.embeddings, LOCALIZE_TOP_K)
        poses = {k: self.registrar.register(features, depth, self.key_features[k],
                                            self.memory.depth[k], K, key_K=self.memory.K_cam)
                 for k in ids}
        placed = place(poses)
        picked = None if placed is None else placed.keyframe
        return picked, None if picked is None else poses[picked], sum(
            not p.ok for p in poses.values())


def odometry_pick(memory: Any, first: Pick, rgb: np.ndarray, depth: np.ndarray,
                  K: np.ndarray, key_poses: np.ndarray, T_world_obs: np.ndarray) -> Pick:
    """The peer on the first backend's (repeat frame, chosen keyframe) pair, scored alike."""
    key = int(first.keyframe)
    # OpenCV's odometry reads 0 as no depth; a NaN (7-Scenes' holes) would poison its sums.
    images = [(memory.rgb[key], np.nan_to_num(memory.depth[key], nan=0.0)),
              (rgb, np.nan_to_num(depth, nan=0.0))]
    truth = relative_truth(key_poses[key], T_world_obs)
    (ok, rot, t, seconds), = odometry_pairs(images, K, [(0, 1)], lambda *_: truth)
    return Pick(first.revisit, True, first.correct, ok, rot, t, seconds, keyframe=key)


def run(teach: Path, repeat: Path, backends: tuple[str, ...] = BACKENDS,
        progress: Progress = QUIET) -> dict[str, Any]:
    """The benchmark as a JSON-ready dict (see the module text)."""
    from topnav.navigation.localize import candidate_keyframes
    from topnav.params import EPS_SELECT, MAX_KEYFRAME_GAP
    from topnav.perception.embedding import make_embedder
    from topnav.tasks import memory_from_recording
    from topnav.transport.recording import recorded_frames

    # Ground truth of both first: a recording the bench cannot score fails before the memory.
    teach_poses = ground_truth(teach, "--teach")
    repeat_poses = ground_truth(repeat, "--repeat")
    memory = memory_from_recording(teach, EPS_SELECT, "efficientnet-lite0", backends,
                                   progress, MAX_KEYFRAME_GAP)
    key_poses = teach_poses[memory.frame_indices]
    progress(f"relocalize: {len(memory)} keyframes of {len(teach_poses)} teach frames; "
             f"localizing {len(repeat_poses)} repeat frames")
    embedder = make_embedder("efficientnet-lite0")
    localizers = [BackendLocalizer(b, memory) for b in backends]
    thumbs = np.stack([patch_normalised(rgb) for rgb in memory.rgb])
    picks: dict[str, list[Pick]] = {b: [] for b in backends}
    seqslam, odometry, top1 = [], [], []
    with progress.bar("relocalize: repeat frames", total=len(repeat_poses), unit="frame") as bar:
        for n, frame in enumerate(recorded_frames(repeat), 1):
            rgb, depth, K, T = frame["rgb"], frame["depth"], frame["K"], frame["pose_gt_3d"]
            revisit = bool(near(T, teach_poses).any())
            t0 = time.perf_counter()
            embedding = embedder.embed(rgb)[0]
            # One embedding serves every backend; each backend's time includes it.
            embed_s = time.perf_counter() - t0
            for backend, localizer in zip(backends, localizers, strict=True):
                t0 = time.perf_counter()
                picked, pose, failed = localizer.pick(rgb, depth, K, embedding)
                seconds = embed_s + time.perf_counter() - t0
                pick = Pick(revisit, picked is not None, False, seconds=seconds,
                            candidates_failed=failed, keyframe=picked)
                if picked is not None:
                    truth = relative_truth(key_poses[picked], T)
                    pick.correct = is_correct(key_poses[picked], T)
                    pick.ok = pose.ok
                    pick.rot, pick.t = pose_errors(homogeneous(pose.R, pose.t), truth)
                picks[backend].append(pick)
            first = picks[backends[0]][-1]
            if first.keyframe is not None:
                odometry.append(odometry_pick(memory, first, rgb, depth, K, key_poses, T))
            t0 = time.perf_counter()
            best = seqslam_pick(patch_normalised(rgb), thumbs)
            seqslam.append(Pick(revisit, True, is_correct(key_poses[best], T),
                                seconds=time.perf_counter() - t0))
            best = candidate_keyframes(embedding, memory.embeddings, 1)[0]
            top1.append(Pick(revisit, True, is_correct(key_poses[best], T)))
            advance(bar, n, correct=sum(p.correct for p in picks[backends[0]]))
    report: dict[str, Any] = {
        "teach": Path(teach).name, "repeat": Path(repeat).name,
        "teach_frames": len(teach_poses), "repeat_frames": len(repeat_poses),
        "revisiting": sum(p.revisit for p in seqslam),
        "revisit_m": REVISIT_M, "revisit_deg": REVISIT_DEG,
        "within_m": WITHIN_M, "within_deg": WITHIN_DEG,
        "memory": {"keyframes": len(memory), "embedder": memory.meta.get("embedder"),
                   "eps_select": EPS_SELECT, "max_gap": MAX_KEYFRAME_GAP},
        "backends": {b: {"resolved": loc.name, **scored(picks[b])}
                     for b, loc in zip(backends, localizers, strict=True)},
    }
    revisiting = report["revisiting"]
    odo = scored(odometry)
    report["peers"] = {
        "seqslam": {"thumbnail": list(THUMB_SIZE), "patch": PATCH,
                    **{k: v for k, v in scored(seqslam).items()
                       if k in ("frames", "revisiting", "correct", "correct_rate",
                                "ms_per_frame_median")}},
        "opencv_odometry": {
            "pairs_of": backends[0], "pairs": len(odometry),
            **{k: odo[k] for k in ERROR_KEYS}, "failures": odo["failures"],
            # Over all revisiting frames, as the backends' share: a frame without a pair
            # counts as not within.
            "within_5cm_5deg": round(sum(p.correct and p.ok and p.t <= WITHIN_M
                                         and p.rot <= WITHIN_DEG for p in odometry)
                                     / revisiting, 4) if revisiting else None,
            "ms_per_pair_median": odo["ms_per_frame_median"]},
    }
    top = scored(top1)
    report["diagnostic"] = {"embedding_top1": {"correct": top["correct"],
                                               "correct_rate": top["correct_rate"]}}
    return report


def describe(r: dict[str, Any]) -> str:
    """The report in a few lines of words and numbers (without ``--json``)."""
    def n(value: Any, unit: str = "") -> str:
        return "-" if value is None else f"{value:g}{unit}"

    lines = [f"teach {r['teach']}: {r['teach_frames']} frames, {r['memory']['keyframes']} "
             f"keyframes; repeat {r['repeat']}: {r['repeat_frames']} frames, "
             f"{r['revisiting']} revisit a taught place (a teach frame "
             f"within {r['revisit_m']:g} m and {r['revisit_deg']:g} deg)"]
    for name, b in r["backends"].items():
        lines.append(
            f"{name} ({b['resolved']}): correct {b['correct']} of {b['revisiting']} "
            f"({n(b['correct_rate'])}), no keyframe {b['no_keyframe']}; registration error "
            f"median {n(b['t_err_median_m'], ' m')} (p90 {n(b['t_err_p90_m'], ' m')}), "
            f"{n(b['rot_err_median_deg'], ' deg')} (p90 {n(b['rot_err_p90_deg'], ' deg')}); "
            f"within 5 cm / 5 deg {n(b['within_5cm_5deg'])}; {b['failures']} failures; "
            f"{n(b['ms_per_frame_median'], ' ms')} per frame")
    s, o = r["peers"]["seqslam"], r["peers"]["opencv_odometry"]
    lines.append(f"peer seqslam ({s['thumbnail'][0]} x {s['thumbnail'][1]}, patch-normalised): "
                 f"correct {s['correct']} of {s['revisiting']} ({n(s['correct_rate'])}); "
                 f"{n(s['ms_per_frame_median'], ' ms')} per frame")
    lines.append(f"peer opencv odometry on {o['pairs_of']}'s {o['pairs']} pairs: error median "
                 f"{n(o['t_err_median_m'], ' m')}, {n(o['rot_err_median_deg'], ' deg')}; "
                 f"within 5 cm / 5 deg {n(o['within_5cm_5deg'])}; {o['failures']} failures; "
                 f"{n(o['ms_per_pair_median'], ' ms')} per pair")
    e = r["diagnostic"]["embedding_top1"]
    lines.append(f"embedding top-1 alone: correct {e['correct']} of {r['revisiting']} "
                 f"({n(e['correct_rate'])})")
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    from topnav.perception.backends import AUTO
    from topnav.perception.backends import BACKENDS as KNOWN
    from topnav.tasks import TaskError

    parser = OneLineArgumentParser(prog=PROG, description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--teach", type=Path, required=True,
                        help="the first pass (MCAP with ground truth): the memory")
    parser.add_argument("--repeat", type=Path, required=True,
                        help="the second pass (MCAP with ground truth): localized frame by frame")
    parser.add_argument("--backends", default=",".join(BACKENDS),
                        help="comma-separated feature backends; the first one's pairs are "
                             "the odometry peer's (default auto)")
    parser.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    add_progress_args(parser)
    args = parser.parse_args(argv)
    backends = tuple(dict.fromkeys(b for b in args.backends.split(",") if b))
    unknown = [b for b in backends if b not in (AUTO, *KNOWN)]
    if unknown or not backends:
        parser.error(f"--backends: unknown {unknown}; known: {AUTO}, {', '.join(KNOWN)}")
    try:
        out = with_machine(run(args.teach, args.repeat, backends, progress_of(args)))
    except (RelocalizeError, TaskError) as exc:
        return fail(PROG, str(exc))
    print(json.dumps(out) if args.json else describe(out))
    return 0
