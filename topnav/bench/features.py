"""`topnav bench features`: the paper's Table 1 study on a pybullet illumination grid.

N fixed viewpoints are drawn (seeded) from the route frames of the four scenes; at
each, the scene is rendered under L light directions spread uniformly over the
upper hemisphere (a Fibonacci lattice). For every viewpoint and each of the L x L
ordered lighting pairs the two images are matched; the camera did not move, so a
match is a true positive when its keypoints lie less than ``--tp-px`` (10) pixels
apart. The viewpoints are summed into one L x L TP/FP matrix per algorithm and
scored with :func:`topnav.infotheory.table1_scores`.

Cost control, so that 30 x 625 pairs x 5 algorithms fit in 20 minutes on 2 cores:

- each image's features are extracted once per algorithm and only pairs are matched;
- every algorithm gets the same keypoint budget, ``--max-keypoints`` (default 256;
  the navigation configuration is 1000-1024, which takes hours here for LightGlue);
- LightGlue treats its two inputs identically (same weights, symmetric cross
  attention, dual softmax, mutual check), so ``match(b, a)`` is ``match(a, b)``
  swapped: it is run once per unordered pair and mirrored. The OpenCV matchers
  (ratio test on the query side) are run for every ordered pair;
- the viewpoints are split over ``--workers`` processes (default 2), each with one
  torch thread (two-thread torch on a shared 2-core machine stalls badly).

``mean_time_s`` is the cost of one pair from raw images: the mean matching time of
a pair plus the mean extraction time of its two images (``mean_match_s + 2 *
mean_extract_s``, both also reported), as measured on one core.

Lighting: the paper's grid is flash-lit (the Multi-Illumination dataset), so the
moving light dominates. The sim's default light is mostly ambient (0.6 ambient,
0.35 diffuse), so the bench defaults to ``--ambient 0.3 --diffuse 0.7``. The
renderer casts no shadows: a light change re-shades each flat surface as a whole.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any

import numpy as np

from topnav.infotheory import success_probability, table1_scores
from topnav.plots import save_figure
from topnav.progress import Progress

DEFAULT_PNG = "out/bench_features.png"
# Matchers whose result for (b, a) is exactly that of (a, b) with the sides swapped.
SYMMETRIC = frozenset({"disk+lightglue"})


PROGRESS = Progress()  # this bench's lines on stderr


def log(msg: str) -> None:
    PROGRESS(f"[bench features] {msg}")


def light_directions(n: int) -> np.ndarray:
    """n unit vectors spread uniformly over the upper hemisphere (z > 0), (n, 3).

    A Fibonacci lattice: equal-area bands in z (uniform on the hemisphere), azimuths
    advancing by the golden angle.
    """
    if n < 1:
        raise ValueError(f"light_directions: need n >= 1, got {n}")
    k = np.arange(n, dtype=np.float64)
    z = 1.0 - (k + 0.5) / n
    r = np.sqrt(1.0 - z * z)
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def count_pairs(
    backend: Any, images: list[np.ndarray], tp_px: float, symmetric: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Extract each image once, match every ordered pair; TP where keypoints < tp_px apart.

    With ``symmetric`` the pair (b, a) is taken from (a, b) (see the module doc).
    Returns TP (L, L), FP (L, L), per-image extraction times (L,) and per-pair
    matching times (L, L), in seconds.
    """
    n = len(images)
    feats, extract_s = [], np.zeros(n)
    for i, img in enumerate(images):
        t0 = time.perf_counter()
        feats.append(backend.extract(img))
        extract_s[i] = time.perf_counter() - t0
    tp = np.zeros((n, n), dtype=np.int64)
    fp = np.zeros((n, n), dtype=np.int64)
    match_s = np.zeros((n, n))
    for a in range(n):
        for b in range(a if symmetric else 0, n):
            t0 = time.perf_counter()
            m = backend.match(feats[a], feats[b])
            match_s[a, b] = time.perf_counter() - t0
            uv_a, uv_b = m.points(feats[a], feats[b])
            good = int(np.count_nonzero(np.linalg.norm(uv_a - uv_b, axis=1) < tp_px))
            tp[a, b], fp[a, b] = good, len(m) - good
            if symmetric:
                tp[b, a], fp[b, a], match_s[b, a] = tp[a, b], fp[a, b], match_s[a, b]
    return tp, fp, extract_s, match_s


def draw_viewpoints(n: int, seed: int, scene_names: list[str]) -> list[tuple[str, list[float]]]:
    """n (scene, pose) viewpoints drawn from route frames, spread evenly over the scenes."""
    from topnav.sim import make_env, plan_route

    rng = np.random.default_rng(seed)
    k = len(scene_names)
    per_scene = [n // k + (i < n % k) for i in range(k)]
    out: list[tuple[str, list[float]]] = []
    for scene, count in zip(scene_names, per_scene, strict=True):
        if count == 0:
            continue
        with make_env(scene) as env:
            # The expert's poses along each route, without rendering every frame.
            poses = [pose for route in env.routes.values() for _, pose in plan_route(env, route)]
        if len(poses) < count:
            raise RuntimeError(f"scene {scene!r} has {len(poses)} route frames, need {count}")
        for i in sorted(rng.choice(len(poses), size=count, replace=False)):
            out.append((scene, [float(x) for x in poses[i]]))
    return out


def render_grid(viewpoints: list[tuple[str, list[float]]], lights: np.ndarray, ambient: float,
                diffuse: float) -> list[list[np.ndarray]]:
    """RGB images [viewpoint][light] rendered from the fixed poses."""
    from topnav.sim import make_env

    grids: list[list[np.ndarray]] = []
    envs: dict[str, Any] = {}
    try:
        for scene, pose in viewpoints:
            env = envs.get(scene)
            if env is None:
                env = envs[scene] = make_env(scene)
            env.reset(pose)
            row = []
            for d in lights:
                env.set_light(direction=tuple(float(x) for x in d), ambient=ambient,
                              diffuse=diffuse)
                row.append(np.array(env.observe().rgb, copy=True))
            grids.append(row)
    finally:
        for env in envs.values():
            env.close()
    return grids


def run_worker(job: dict[str, Any]) -> dict[str, dict[str, np.ndarray]]:
    """Render and match the viewpoints of one job: per algorithm TP, FP and timings."""
    import torch

    from topnav.features import make_backend

    torch.set_num_threads(job["threads"])
    lights = np.asarray(job["lights"])
    grids = render_grid(job["viewpoints"], lights, job["ambient"], job["diffuse"])
    out: dict[str, dict[str, np.ndarray]] = {}
    for name in job["algorithms"]:
        backend = make_backend(name, {"max_keypoints": job["max_keypoints"]})
        t0 = time.perf_counter()
        tp = np.zeros((len(lights), len(lights)), dtype=np.int64)
        fp = np.zeros_like(tp)
        extract, match = [], []
        for v, images in enumerate(grids):
            tp_v, fp_v, extract_s, match_s = count_pairs(backend, images, job["tp_px"],
                                                         symmetric=name in SYMMETRIC)
            tp += tp_v
            fp += fp_v
            extract.append(extract_s)
            match.append(match_s.ravel())
            log(f"worker {job['worker']}: {name} viewpoint {v + 1}/{len(grids)}, "
                f"{time.perf_counter() - t0:.0f} s")
        out[name] = {"tp": tp, "fp": fp, "extract_s": np.concatenate(extract),
                     "match_s": np.concatenate(match)}
    return out


def write_png(path: str, results: dict[str, dict[str, Any]], probs: dict[str, np.ndarray]) -> None:
    """The per-pair success probabilities of each algorithm, side by side, written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(probs)
    fig, axes = plt.subplots(1, len(names), figsize=(3.2 * len(names) + 1.0, 3.6), squeeze=False)
    image = None
    for ax, name in zip(axes[0], names, strict=True):
        image = ax.imshow(probs[name], vmin=0.0, vmax=1.0, cmap="viridis")
        r = results[name]
        ax.set_title(f"{name}\nH={r['H_conf']:.3f} I={r['I_SZ']:.3f} IG/t={r['IG_per_s']:.1f}",
                     fontsize=8)
        ax.set_xlabel("light of image b")
    axes[0][0].set_ylabel("light of image a")
    if image is not None:
        fig.colorbar(image, ax=axes[0].tolist(), label="p = TP / (TP + FP)", shrink=0.8)
    try:
        save_figure(fig, path)
    finally:
        plt.close(fig)


def main(argv: list[str]) -> int:
    from topnav.features import BACKENDS

    parser = argparse.ArgumentParser(prog="topnav bench features", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    parser.add_argument("--viewpoints", type=int, default=30,
                        help="fixed viewpoints (paper: 30; fewer only for quick checks)")
    parser.add_argument("--lights", type=int, default=25, help="light directions (paper: 25)")
    parser.add_argument("--algorithms", nargs="+", default=list(BACKENDS), choices=BACKENDS)
    parser.add_argument("--max-keypoints", type=int, default=256,
                        help="keypoint budget of every algorithm (default 256)")
    parser.add_argument("--tp-px", type=float, default=10.0, help="true-positive radius, pixels")
    parser.add_argument("--ambient", type=float, default=0.3,
                        help="ambient light coefficient (sim default 0.6)")
    parser.add_argument("--diffuse", type=float, default=0.7,
                        help="directional light coefficient (sim default 0.35)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per worker")
    parser.add_argument("--scenes", nargs="+", default=None, help="default: all four")
    parser.add_argument("--png", default=DEFAULT_PNG, help=f"figure path (default {DEFAULT_PNG})")
    args = parser.parse_args(argv)
    if args.viewpoints < 1 or args.lights < 2 or args.workers < 1 or args.max_keypoints < 8:
        parser.error("need --viewpoints >= 1, --lights >= 2, --workers >= 1, --max-keypoints >= 8")
    if args.viewpoints < 30:
        log(f"note: {args.viewpoints} viewpoints; the paper's study uses 30")

    from topnav.sim import SCENES

    scenes = list(args.scenes or SCENES)
    unknown = set(scenes) - set(SCENES)
    if unknown:
        parser.error(f"unknown scenes {sorted(unknown)}; one of {', '.join(SCENES)}")
    start = time.perf_counter()
    lights = light_directions(args.lights)
    viewpoints = draw_viewpoints(args.viewpoints, args.seed, scenes)
    workers = min(args.workers, len(viewpoints))
    jobs = [{"worker": w, "viewpoints": viewpoints[w::workers], "lights": lights.tolist(),
             "ambient": args.ambient, "diffuse": args.diffuse, "algorithms": args.algorithms,
             "max_keypoints": args.max_keypoints, "tp_px": args.tp_px, "threads": args.threads}
            for w in range(workers)]
    log(f"{len(viewpoints)} viewpoints x {args.lights} lights, {len(args.algorithms)} "
        f"algorithms, {workers} workers")
    if workers == 1:
        parts = [run_worker(jobs[0])]
    else:
        # spawn: a clean interpreter per worker (no forked torch or pybullet state).
        with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
            parts = list(pool.map(run_worker, jobs))

    results: dict[str, dict[str, Any]] = {}
    probs: dict[str, np.ndarray] = {}
    for name in args.algorithms:
        tp = sum(part[name]["tp"] for part in parts)
        fp = sum(part[name]["fp"] for part in parts)
        mean_extract = float(np.mean(np.concatenate([part[name]["extract_s"] for part in parts])))
        match_s = np.concatenate([part[name]["match_s"] for part in parts])
        scores = table1_scores(tp, fp, match_s + 2.0 * mean_extract)
        scores.update(mean_match_s=float(match_s.mean()), mean_extract_s=mean_extract)
        results[name] = scores
        probs[name] = success_probability(tp, fp)
        log(f"{name}: H_conf {scores['H_conf']:.3f} I(S;Z) {scores['I_SZ']:.4f} "
            f"IG/t {scores['IG_per_s']:.2f} bits/s")

    if args.png:
        write_png(args.png, results, probs)
        log(f"wrote {args.png}")
    report = {
        "algorithms": results,
        "viewpoints": len(viewpoints),
        "viewpoint_scenes": {s: sum(1 for v in viewpoints if v[0] == s) for s in scenes},
        "lights": args.lights,
        "max_keypoints": args.max_keypoints,
        "ambient": args.ambient,
        "diffuse": args.diffuse,
        "tp_px": args.tp_px,
        "seed": args.seed,
        "workers": workers,
        "threads": args.threads,
        "time_definition": "mean_time_s = mean per-pair match time + 2 x mean per-image "
                           "extraction time (features extracted once per image, one core)",
        "png": args.png or None,
        "wall_s": time.perf_counter() - start,
    }
    if args.json:
        print(json.dumps(report))
    else:
        for name, r in results.items():
            print(f"{name:15s} H_conf {r['H_conf']:.3f}  I(S;Z) {r['I_SZ']:.4f}  "
                  f"IG/t {r['IG_per_s']:8.2f} bits/s  t {r['mean_time_s'] * 1e3:7.2f} ms  "
                  f"TP {r['tp']} FP {r['fp']}")
    return 0
