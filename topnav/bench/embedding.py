"""`topnav bench embedding`: embedding speed, place recall and keyframe density per scene.

For each scene, every teach route is driven by the expert (the teach pass); a
second pass renders each teach pose again with a seeded offset (uniform within
``+-offset_m`` in x and y and ``+-offset_deg`` in yaw). Per second-pass frame,
the most similar teach frame (cosine of embeddings) is compared with the nearest
teach frame by ground truth, cost ``|dxy| / d_step + |dyaw| / theta_step`` (the
paper's localisation cost):

- ``recall_at_1``: the most similar frame *is* the nearest one;
- ``recall_at_1_within_step``: its cost is at most one step (1.0) above the nearest's.

Also reported per scene: ``adjacent_beats_other_room``, the share of teach frames
whose embedding is closer to the next frame of the route than to a random teach
frame taken in another room (of any scene; rooms are the scenes' floor
rectangles), ``adjacent_beats_other_room_same_scene`` (the other room in the same
scene; None for one-room scenes), and per route the number of keyframes
Algorithm A2 keeps at eps_select 0.90, 0.92 and 0.95 (``frames_per_keyframe``:
the paper's order is one keyframe every 1-13 frames).
Timing: median ms per image at batch 1 and at ``--batch``, on rendered frames, with the
runtime, precision and threads given (default: as the embedding operator runs); and the
cosine of those embeddings to eager PyTorch float32's (``cosine_to_eager_fp32_min``).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

import numpy as np

from topnav.bench import with_machine
from topnav.cli.common import OneLineArgumentParser
from topnav.params import D_STEP_M, THETA_STEP_RAD
from topnav.progress import Progress

EPS_SELECT_GRID = (0.90, 0.92, 0.95)


PROGRESS = Progress()  # this bench's lines on stderr


def log(msg: str) -> None:
    PROGRESS(f"[bench embedding] {msg}")


def pose_cost(pose: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Localisation cost |dxy| / d_step + |dyaw| / theta_step of ``pose`` to each of ``poses``."""
    dxy = np.linalg.norm(poses[:, :2] - pose[:2], axis=1)
    dyaw = np.abs((poses[:, 2] - pose[2] + math.pi) % (2.0 * math.pi) - math.pi)
    return dxy / D_STEP_M + dyaw / THETA_STEP_RAD


def room_of(spec: Any, x: float, y: float) -> str | None:
    """The room whose floor rectangle holds (x, y), or None (in a wall or outside)."""
    for part in spec.parts:
        if part.role != "floor":
            continue
        (cx, cy, hx, hy, yaw) = part.footprint()
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dy = x - cx, y - cy
        if abs(c * dx + s * dy) <= hx and abs(-s * dx + c * dy) <= hy:
            return part.name.removesuffix("-floor")
    return None


def adjacent_vs_other_room(emb: np.ndarray, rooms: list[Any], pool: np.ndarray,
                           pool_rooms: list[Any], rng: np.random.Generator) -> tuple[int, int]:
    """(wins, trials): cos(e_i, e_i+1) > cos(e_i, random pool frame of another room)."""
    labels = np.array([str(r) for r in pool_rooms])
    wins = trials = 0
    for i in range(len(emb) - 1):
        if rooms[i] is None:
            continue
        candidates = np.flatnonzero((labels != str(rooms[i])) & (labels != "None"))
        if len(candidates) == 0:
            continue
        j = int(rng.choice(candidates))
        wins += int(float(emb[i] @ emb[i + 1]) > float(emb[i] @ pool[j]))
        trials += 1
    return wins, trials


def time_embedder(embedder: Any, frames: np.ndarray, batch: int, reps: int = 20) -> dict[str, Any]:
    """Median ms per image at batch 1 and at ``batch`` (after a warm-up)."""
    embedder.embed(frames[:batch])
    singles = []
    for i in range(reps):
        t0 = time.perf_counter()
        embedder.embed(frames[i % len(frames)])
        singles.append(time.perf_counter() - t0)
    batched = []
    chunk = np.resize(frames, (batch, *frames.shape[1:])) if len(frames) < batch else frames[:batch]
    for _ in range(max(3, reps // 4)):
        t0 = time.perf_counter()
        embedder.embed(chunk)
        batched.append((time.perf_counter() - t0) / batch)
    return {"ms_per_image_batch1": 1e3 * float(np.median(singles)),
            "ms_per_image_batched": 1e3 * float(np.median(batched)), "batch": batch}


def teach_pass(env: Any, route: Any) -> tuple[np.ndarray, np.ndarray]:
    """RGB frames (N, H, W, 3) and ground-truth poses (N, 3) of the expert driving ``route``."""
    from topnav.sim import drive_route

    steps = drive_route(env, route)
    rgb = np.stack([np.asarray(s.obs.rgb) for s in steps])
    poses = np.array([np.asarray(s.obs.pose, dtype=np.float64) for s in steps])
    return rgb, poses


def second_pass(env: Any, poses: np.ndarray, rng: np.random.Generator, offset_m: float,
                offset_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """Re-render each pose with a random offset; returns (rgb, perturbed poses)."""
    noise = np.column_stack([
        rng.uniform(-offset_m, offset_m, (len(poses), 2)),
        np.radians(rng.uniform(-offset_deg, offset_deg, len(poses))),
    ])
    shifted = poses + noise
    frames = []
    for pose in shifted:
        env.reset(tuple(float(x) for x in pose))
        frames.append(np.asarray(env.observe().rgb))
    return np.stack(frames), shifted


def cosine_to_eager(args: argparse.Namespace, emb: np.ndarray, rgb: np.ndarray
                    ) -> dict[str, float]:
    """How close ``emb`` (the benched embedder's vectors of ``rgb``) is to eager PyTorch in
    float32, the embedding every runtime and precision must keep."""
    from topnav.perception.embedding import make_embedder

    eager = make_embedder(args.model, device=args.device, weights=args.weights,
                          runtime="torch", precision="fp32").embed(rgb)
    cos = np.sum(emb * eager, axis=1)
    return {"cosine_to_eager_fp32_min": float(cos.min()),
            "cosine_to_eager_fp32_median": float(np.median(cos))}


def main(argv: list[str]) -> int:
    from topnav.perception.embedding import EMBEDDERS, PRECISION, RUNTIME
    from topnav.perception.inference import PRECISIONS, RUNTIMES

    parser = OneLineArgumentParser(prog="topnav bench embedding", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--model", default="efficientnet-lite0", choices=EMBEDDERS)
    parser.add_argument("--weights", default=None, help="explicit weights file for --model")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=1,
                        help="threads (1: as the embedding operator runs it)")
    parser.add_argument("--runtime", default=RUNTIME, choices=RUNTIMES,
                        help="topnav.perception.inference runtime (auto: openvino on a CPU)")
    parser.add_argument("--precision", default=PRECISION, choices=PRECISIONS)
    parser.add_argument("--batch", type=int, default=16, help="batch size of the batched timing")
    parser.add_argument("--scenes", nargs="+", default=None, help="default: all four")
    parser.add_argument("--offset-m", type=float, default=0.1, help="second-pass offset, metres")
    parser.add_argument("--offset-deg", type=float, default=5.0, help="second-pass offset, deg")
    args = parser.parse_args(argv)

    import torch

    from topnav.mapping.memory import select_keyframes
    from topnav.perception.embedding import cosine_similarity, make_embedder
    from topnav.sim import SCENES, make_env

    torch.set_num_threads(args.threads)
    scenes = list(args.scenes or SCENES)
    unknown = set(scenes) - set(SCENES)
    if unknown:
        parser.error(f"unknown scenes {sorted(unknown)}; one of {', '.join(SCENES)}")
    rng = np.random.default_rng(args.seed)
    start = time.perf_counter()
    try:
        embedder = make_embedder(args.model, device=args.device, weights=args.weights,
                                 batch_size=args.batch, runtime=args.runtime,
                                 precision=args.precision, threads=args.threads)
    except ValueError as exc:
        parser.error(str(exc))

    teach: dict[str, dict[str, tuple[np.ndarray, list[Any], np.ndarray]]] = {}
    per_scene: dict[str, dict[str, Any]] = {}
    timing: dict[str, Any] | None = None
    for scene in scenes:
        env = make_env(scene)
        try:
            teach[scene] = {}
            hits = near = total = 0
            for name, route in env.routes.items():
                rgb, poses = teach_pass(env, route)
                emb = embedder.embed(rgb)
                rooms = [(scene, room_of(env.spec, p[0], p[1])) for p in poses]
                teach[scene][name] = (poses, [r if r[1] else None for r in rooms], emb)
                if timing is None:
                    timing = time_embedder(embedder, rgb, args.batch)
                    timing.update(cosine_to_eager(args, emb, rgb))
                    log(f"{timing['ms_per_image_batch1']:.1f} ms per image at batch 1, cosine "
                        f"to eager float32 at least {timing['cosine_to_eager_fp32_min']:.7f}")
                q_rgb, q_poses = second_pass(env, poses, rng, args.offset_m, args.offset_deg)
                sims = cosine_similarity(embedder.embed(q_rgb), emb)
                for q_pose, row in zip(q_poses, sims, strict=True):
                    cost = pose_cost(q_pose, poses)
                    best = int(np.argmax(row))
                    hits += int(best == int(np.argmin(cost)))
                    near += int(cost[best] <= cost.min() + 1.0)
                total += len(q_poses)
                log(f"{scene}/{name}: {len(rgb)} frames")
        finally:
            env.close()
        per_scene[scene] = {"recall_at_1": hits / total, "recall_at_1_within_step": near / total,
                            "queries": total}

    # Adjacent frame versus a frame of another room (any scene, then the same scene).
    pool = np.concatenate([emb for s in scenes for (_, _, emb) in teach[s].values()])
    pool_rooms = [r for s in scenes for (_, rooms, _) in teach[s].values() for r in rooms]
    for scene in scenes:
        same = [i for i, r in enumerate(pool_rooms) if r is not None and r[0] == scene]
        several = len({pool_rooms[i] for i in same}) > 1
        wins = trials = wins_same = trials_same = 0
        for _, rooms, emb in teach[scene].values():
            w, t = adjacent_vs_other_room(emb, rooms, pool, pool_rooms, rng)
            wins, trials = wins + w, trials + t
            if several:
                w, t = adjacent_vs_other_room(emb, rooms, pool[same],
                                              [pool_rooms[i] for i in same], rng)
                wins_same, trials_same = wins_same + w, trials_same + t
        per_scene[scene]["adjacent_beats_other_room"] = wins / trials if trials else None
        per_scene[scene]["adjacent_beats_other_room_same_scene"] = (
            wins_same / trials_same if trials_same else None)
        per_scene[scene]["rooms_visited"] = sorted({pool_rooms[i][1] for i in same})
        routes = {}
        for name, (_, _, emb) in teach[scene].items():
            counts = {f"{eps:.2f}": len(select_keyframes(emb, eps)) for eps in EPS_SELECT_GRID}
            routes[name] = {
                "frames": len(emb),
                "keyframes": counts,
                "frames_per_keyframe": {k: len(emb) / v for k, v in counts.items()},
            }
        per_scene[scene]["routes"] = routes

    report = {
        "model": embedder.name,
        "dim": embedder.dim,
        "runtime": embedder.runtime,
        "precision": embedder.precision,
        "threads": args.threads,
        "seed": args.seed,
        "offset_m": args.offset_m,
        "offset_deg": args.offset_deg,
        **(timing or {}),
        "scenes": per_scene,
        "wall_s": time.perf_counter() - start,
    }
    if args.json:
        print(json.dumps(with_machine(report)))
    else:
        print(f"{embedder.name} ({embedder.runtime}, {embedder.precision}, {args.threads} "
              f"thread(s)): {report['ms_per_image_batch1']:.1f} ms per image, cosine to eager "
              f"float32 {report['cosine_to_eager_fp32_min']:.7f} at least")
        for scene, r in per_scene.items():
            beats = r["adjacent_beats_other_room"]
            print(f"  {scene:10s} recall@1 {r['recall_at_1']:.2f}, within a step "
                  f"{r['recall_at_1_within_step']:.2f}, adjacent beats another room "
                  f"{'-' if beats is None else f'{beats:.2f}'}")
    return 0
