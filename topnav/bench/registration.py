"""`topnav bench registration`: relative-pose accuracy and speed per feature backend and mode.

Draws N observation/keyframe pairs from the route frames of the sim's scenes (spread evenly
over the scenes), 0-1 m apart and at most 40 degrees of yaw apart, with ground truth
T_key_obs = inv(camera_pose_world(key_pose)) @ camera_pose_world(obs_pose). For every backend
and mode it reports the median and 90th percentile translation error, the median rotation
error, the ok rate, and the time per pair with the keyframe's features cached (observation
extraction + matching + fit) and without (both extractions + matching + fit).

A pair whose registration is not ok is scored with the pose it returns (identity), so failures
count against the errors instead of being left out.

Configurations (``--backend``, ``--runtime``, ``--precision``, ``--max-keypoints``,
``--depth-confidence``, every combination; see :mod:`topnav.bench.configs`) are reported under
their labels. The reference, DISK + LightGlue in eager float32 with LightGlue's own early stop
(0.95), runs too (unless ``--no-reference``), and each robust entry gives ``vs_reference``: how
far its median and p90 translation errors and median rotation error are from the reference's
on the same pairs.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

import numpy as np

from topnav.bench import with_machine
from topnav.bench.configs import Config, add_config_args, configs_from_args
from topnav.cli.common import OneLineArgumentParser
from topnav.progress import Progress

MAX_DIST_M = 1.0
MAX_YAW_DEG = 40.0
# What a faster configuration's accuracy is checked against: the paper's matcher in float32, at
# LightGlue's own depth confidence (the navigation default stops earlier).
REFERENCE = Config("disk+lightglue", "torch", "fp32", depth_confidence=0.95)


_log = Progress()  # this bench's lines on stderr


def route_poses(scene: str, seed: int) -> list[np.ndarray]:
    """Every frame pose of every teach route of a scene."""
    from topnav.sim import drive_route, make_env

    env = make_env(scene, seed=seed)
    try:
        return [np.array(step.obs.pose, dtype=np.float64)
                for route in env.routes.values() for step in drive_route(env, route)]
    finally:
        env.close()


def draw_pairs(poses: list[np.ndarray], count: int, rng: np.random.Generator,
               max_dist_m: float = MAX_DIST_M,
               max_yaw_deg: float = MAX_YAW_DEG) -> list[tuple[int, int]]:
    """(obs index, key index) pairs of distinct poses within max_dist_m and max_yaw_deg."""
    P = np.asarray(poses)
    pairs: list[tuple[int, int]] = []
    for _ in range(100 * count):
        if len(pairs) == count:
            break
        key = int(rng.integers(len(P)))
        dist = np.hypot(P[:, 0] - P[key, 0], P[:, 1] - P[key, 1])
        dyaw = np.abs(np.degrees(np.angle(np.exp(1j * (P[:, 2] - P[key, 2])))))
        near = (dist <= max_dist_m) & (dyaw <= max_yaw_deg) & ((dist > 1e-6) | (dyaw > 1e-3))
        candidates = np.flatnonzero(near)
        if len(candidates):
            pairs.append((int(rng.choice(candidates)), key))
    if len(pairs) < count:
        raise RuntimeError(f"could draw only {len(pairs)} of {count} pairs")
    return pairs


def _torch_threads() -> int:
    import torch

    return int(torch.get_num_threads())


def _summary(t_err: list[float], r_err: list[float], ok: list[bool], cached_s: list[float],
             full_s: list[float]) -> dict[str, float]:
    return {
        "t_err_median_m": float(np.median(t_err)),
        "t_err_p90_m": float(np.percentile(t_err, 90)),
        "r_err_median_deg": float(np.median(r_err)),
        "ok_rate": float(np.mean(ok)),
        "ms_per_pair_cached": 1000.0 * float(np.mean(cached_s)),
        "ms_per_pair": 1000.0 * float(np.mean(full_s)),
    }


def run(pairs_n: int, seed: int, backends: list[str | Config], scenes: list[str],
        scene_seed: int = 0, backend_config: dict[str, dict[str, Any]] | None = None,
        registration_config: dict[str, Any] | None = None,
        reference: Config | None = None) -> dict[str, Any]:
    """The benchmark as a JSON-ready dict, one entry per configuration (a backend name is its
    defaults), keyed by label. ``backend_config`` adds settings per backend name. With
    ``reference``, each robust entry says how far its errors are from the reference's
    (``vs_reference``: the signed differences of the median and p90 translation errors and of
    the median rotation error)."""
    from topnav.perception import geometry
    from topnav.perception.backends import make_backend
    from topnav.perception.registration import DEFAULTS, MODES, relative_pose
    from topnav.sim import camera_pose_world, make_env

    rng = np.random.default_rng(seed)
    per_scene = [pairs_n // len(scenes) + (i < pairs_n % len(scenes)) for i in range(len(scenes))]
    # frames[i] = (scene, pose); pairs index into it.
    frames: list[tuple[str, np.ndarray]] = []
    pairs: list[tuple[int, int]] = []
    for scene, count in zip(scenes, per_scene, strict=True):
        if count == 0:
            continue
        poses = route_poses(scene, scene_seed)
        _log(f"{scene}: {len(poses)} route frames, drawing {count} pairs")
        used: dict[int, int] = {}
        for obs_i, key_i in draw_pairs(poses, count, rng):
            for i in (obs_i, key_i):
                if i not in used:
                    used[i] = len(frames)
                    frames.append((scene, poses[i]))
            pairs.append((used[obs_i], used[key_i]))

    # Render each needed frame once, scene by scene.
    images: list[Any] = [None] * len(frames)
    K = None
    for scene in scenes:
        idx = [i for i, (s, _) in enumerate(frames) if s == scene]
        if not idx:
            continue
        env = make_env(scene, seed=scene_seed)
        try:
            K = env.intrinsics
            for i in idx:
                obs = env.reset(tuple(float(v) for v in frames[i][1]))
                images[i] = (np.array(obs.rgb, copy=True), np.array(obs.depth, copy=True))
        finally:
            env.close()
    _log(f"rendered {len(frames)} frames for {len(pairs)} pairs")

    truth = []
    for obs_i, key_i in pairs:
        T = np.linalg.inv(camera_pose_world(frames[key_i][1])) @ camera_pose_world(frames[obs_i][1])
        truth.append((T[:3, :3], T[:3, 3]))

    configs = [Config(b) if isinstance(b, str) else b for b in backends]
    if reference is not None and reference not in configs:
        configs.insert(0, reference)
    results: dict[str, Any] = {}
    for config in configs:
        name = config.label
        backend = make_backend(config.backend, {**config.backend_config(),
                                                **(backend_config or {}).get(config.backend, {})})
        feats, extract_s = [], []
        for rgb, _ in images:
            t0 = time.perf_counter()
            feats.append(backend.extract(rgb))
            extract_s.append(time.perf_counter() - t0)
        _log(f"{name}: extracted {len(feats)} images, {1000 * np.mean(extract_s):.1f} ms/image, "
             f"{np.median([len(f) for f in feats]):.0f} keypoints median")
        per_mode: dict[str, Any] = {
            **config.as_dict(), "ms_per_image_extract": 1000.0 * float(np.mean(extract_s)),
            "keypoints_median": float(np.median([len(f) for f in feats]))}
        for setting in ("runtime", "precision"):  # what auto resolved to
            if hasattr(backend, setting):
                per_mode[f"{setting}_resolved"] = getattr(backend, setting)
        for mode in MODES:
            t_err, r_err, ok, cached, full, inliers = [], [], [], [], [], []
            for k, (obs_i, key_i) in enumerate(pairs):
                t0 = time.perf_counter()
                pose = relative_pose(feats[obs_i], images[obs_i][1], feats[key_i], images[key_i][1],
                                     K, backend, mode=mode, seed=seed + k,
                                     config=registration_config)
                reg_s = time.perf_counter() - t0
                R, t = truth[k]
                t_err.append(float(np.linalg.norm(pose.t - t)))
                r_err.append(geometry.rotation_angle_deg(pose.R.T @ R))
                ok.append(pose.ok)
                inliers.append(pose.inliers)
                cached.append(extract_s[obs_i] + reg_s)
                full.append(extract_s[obs_i] + extract_s[key_i] + reg_s)
            per_mode[mode] = _summary(t_err, r_err, ok, cached, full)
            per_mode[mode]["inliers_median"] = float(np.median(inliers))
            te = np.array(t_err)
            per_mode[mode]["per_scene"] = {
                scene: {"t_err_median_m": float(np.median(te[sel])),
                        "t_err_p90_m": float(np.percentile(te[sel], 90)),
                        "frac_t_err_gt_0.2m": float(np.mean(te[sel] > 0.2))}
                for scene in scenes
                if (sel := np.array([frames[o][0] == scene for o, _ in pairs])).any()
            }
            s = per_mode[mode]
            _log(f"{name} {mode}: t {s['t_err_median_m']:.3f} m (p90 {s['t_err_p90_m']:.3f}), "
                 f"r {s['r_err_median_deg']:.2f} deg, ok {s['ok_rate']:.2f}, "
                 f"{s['ms_per_pair_cached']:.0f} ms cached / {s['ms_per_pair']:.0f} ms")
        results[name] = per_mode
    if reference is not None:
        ref = results[reference.label]["robust"]
        for entry in results.values():
            robust = entry["robust"]
            robust["vs_reference"] = {
                "reference": reference.label,
                **{key: robust[key] - ref[key]
                   for key in ("t_err_median_m", "t_err_p90_m", "r_err_median_deg")}}

    dist = [math.hypot(*(frames[o][1][:2] - frames[k][1][:2])) for o, k in pairs]
    return {
        "pairs": len(pairs),
        "seed": seed,
        "scene_seed": scene_seed,
        "scenes": scenes,
        "pair_distance_m_median": float(np.median(dist)),
        "registration_config": {**DEFAULTS, **(registration_config or {})},
        "backend_config": backend_config or {},
        "torch_threads": _torch_threads(),
        "backends": results,
    }


def main(argv: list[str]) -> int:
    from topnav.perception.backends import BACKENDS
    from topnav.sim import SCENES

    parser = OneLineArgumentParser(prog="topnav bench registration", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    parser.add_argument("--pairs", type=int, default=200, help="observation/keyframe pairs")
    parser.add_argument("--seed", type=int, default=0, help="seed of the pair draw and RANSAC")
    add_config_args(parser, ",".join(BACKENDS))
    parser.add_argument("--no-reference", action="store_true",
                        help=f"leave out the reference ({REFERENCE.label}) the robust errors "
                             "are compared with")
    parser.add_argument("--scenes", default=",".join(SCENES),
                        help=f"comma-separated, of {', '.join(SCENES)}")
    parser.add_argument("--env-seed", type=int, default=0, help="seed of the scenes")
    parser.add_argument("--backend-config", type=json.loads, default={},
                        help='JSON {backend: {key: value}}, e.g. {"sift": {"ratio": 0.7}}')
    parser.add_argument("--registration-config", type=json.loads, default={},
                        help='JSON {key: value} for topnav.perception.registration, e.g. '
                             '{"inlier_threshold_m": 0.03}')
    parser.add_argument("--threads", type=int, default=0,
                        help="torch intra-op threads (0: torch's default)")
    args = parser.parse_args(argv)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    configs = configs_from_args(parser, args)
    scenes = [s for s in args.scenes.split(",") if s]
    bad = [s for s in scenes if s not in SCENES]
    if bad or not scenes or args.pairs < 1:
        parser.error(f"need --pairs >= 1 and known scenes; unknown: {bad}")
    out = run(args.pairs, args.seed, configs, scenes, args.env_seed, args.backend_config,
              args.registration_config, None if args.no_reference else REFERENCE)
    if args.json:
        print(json.dumps(with_machine(out)))
    else:
        for name, modes in out["backends"].items():
            for mode in ("paper", "robust"):
                s = modes[mode]
                print(f"{name:32s} {mode:6s} t_med {s['t_err_median_m']:.3f} m  "
                      f"t_p90 {s['t_err_p90_m']:.3f} m  r_med {s['r_err_median_deg']:.2f} deg  "
                      f"ok {s['ok_rate']:.2f}  {s['ms_per_pair_cached']:.0f} ms cached  "
                      f"{s['ms_per_pair']:.0f} ms")
    return 0
