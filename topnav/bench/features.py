"""`topnav bench features`: the paper's Table 1 study on a pybullet illumination grid.

N fixed viewpoints are drawn (seeded) from the route frames of the four scenes; at
each, the scene is rendered under L lights (below). For every viewpoint and each of
the L x L ordered lighting pairs the two images are matched; the camera did not move,
so a match is a true positive when its keypoints lie less than ``--tp-px`` (10) pixels
apart. The viewpoints are summed into one L x L TP/FP matrix per algorithm and
scored with :func:`topnav.perception.infotheory.table1_scores`. Every backend of
:data:`topnav.perception.backends.BACKENDS` is studied unless ``--algorithms`` names fewer.

Lighting, as the paper's flash directions (the Multi-Illumination dataset: one flash
turned to 25 directions, the scene otherwise dark):

- directions in the camera's frame, spread uniformly (a Fibonacci lattice) over the
  cap within ``--cone-deg`` (85) of the axis pointing back at the camera: a flash moved
  around the camera, so every light reaches the surfaces in view, from in front, from
  a side, from above or below. World-fixed directions over the upper hemisphere (this
  bench before) mostly grazed the walls in view;
- little ambient, strong diffuse and specular (``--ambient 0.05 --diffuse 0.9
  --specular 0.3``; navigation renders with 0.6 / 0.35 / 0.05), so a surface turned
  away from the light goes dark and loses its texture, and one facing it saturates;
- shadows (``--no-shadows`` turns them off): TinyRenderer's shadow map looks from
  the light to the world origin through the camera's field of view, so the sim
  moves the world to put the surface at the image centre there (:func:`flash_target`)
  and the light on the camera's sphere around it, nearer where that would leave the
  room (:func:`flash_distance`). TinyRenderer dims shadowed direct light to 0.8 only,
  and its specular term follows the world's z axis, not the viewer: no highlights.

``image_change`` in the report says how much the images of a viewpoint differ between
lights (:func:`image_change`; means over all pairs and viewpoints). The navigation
renders are unchanged: the study's light is set only here (``Env.set_light``).

Cost control, so that 30 x 625 pairs x 5 algorithms fit in about 20 minutes on 2 cores:

- each image's features are extracted once per algorithm and only pairs are matched;
- every algorithm gets the same keypoint budget, ``--max-keypoints`` (default 256;
  the navigation configuration is 1000-1024, which takes hours here for LightGlue);
- LightGlue treats its two inputs identically (same weights, symmetric cross
  attention, dual softmax, mutual check), so ``match(b, a)`` is ``match(a, b)``
  swapped: every ``+lightglue`` backend is run once per unordered pair and mirrored.
  The OpenCV matchers (ratio test on the query side) are run for every ordered pair;
- the viewpoints are split over ``--workers`` processes (default 2), each with one
  torch thread (two-thread torch on a shared 2-core machine stalls badly).

``mean_time_s`` is the cost of one pair from raw images: the mean matching time of
a pair plus the mean extraction time of its two images (``mean_match_s + 2 *
mean_extract_s``, both also reported), in CPU seconds (the cost on one core; see
:func:`count_pairs`).

The PNG (``--png``) shows the first viewpoint under a few of its lights above each
algorithm's L x L success probabilities.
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

from topnav.bench import with_machine
from topnav.cli.common import OneLineArgumentParser
from topnav.perception.infotheory import success_probability, table1_scores
from topnav.progress import Progress
from topnav.viewers.plots import save_figure

DEFAULT_PNG = "out/bench_features.png"
# Matchers whose result for (b, a) is exactly that of (a, b) with the sides swapped.
# The study's light: little ambient, strong diffuse and specular, as a flash in a dark room.
STUDY_LIGHT = {"ambient": 0.05, "diffuse": 0.9, "specular": 0.3}
FLASH_CONE_DEG = 85.0
FLASH_STEP_M = 0.1
FLASH_MARGIN_M = 0.15
PNG_SAMPLES = 5  # images of the first viewpoint shown in the figure


PROGRESS = Progress()  # this bench's lines on stderr


def log(msg: str) -> None:
    PROGRESS(f"[bench features] {msg}")


def flash_directions(n: int, cone_deg: float = FLASH_CONE_DEG) -> np.ndarray:
    """n unit vectors towards the light in the camera frame (x right, y down, z forward), (n, 3).

    Spread uniformly over the cap of half-angle ``cone_deg`` around -z, the side of the
    scene the camera is on: a flash moved around the camera. A Fibonacci lattice:
    equal-area bands along the axis, azimuths advancing by the golden angle.
    """
    if n < 1:
        raise ValueError(f"flash_directions: need n >= 1, got {n}")
    if not 0.0 < cone_deg < 90.0:
        # 90 would reach straight up and down, where a shadowing light has no view up.
        raise ValueError(f"flash_directions: need 0 < cone_deg < 90, got {cone_deg}")
    k = np.arange(n, dtype=np.float64)
    axial = 1.0 - (k + 0.5) / n * (1.0 - math.cos(math.radians(cone_deg)))
    r = np.sqrt(1.0 - axial * axial)
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), -axial], axis=1)


def flash_target(pose: list[float], depth: np.ndarray) -> tuple[np.ndarray, float]:
    """Where the flash aims at ``pose``: the surface at the image centre, and its distance.

    The median depth of the central eighth of the image, clamped to 0.5-5 m (5 m when
    nothing is seen there); the target is that far along the viewing direction.
    """
    from topnav.sim.world import camera_pose_world

    h, w = depth.shape
    centre = depth[h * 7 // 16:h * 9 // 16, w * 7 // 16:w * 9 // 16]
    seen = centre[centre > 0]
    r = float(np.clip(np.median(seen), 0.5, 5.0)) if seen.size else 5.0
    T = camera_pose_world(pose)
    return T[:3, 3] + r * T[:3, 2], r


def flash_distance(env: Any, target: np.ndarray, direction: np.ndarray, reach: float) -> float:
    """How far from ``target`` along ``direction`` the shadowing light stands.

    ``reach`` (the camera's distance from the target: the light on the sphere through the
    camera), or nearer where a wall, furniture, the floor or the ceiling comes first: a
    light outside the room would leave all of it in the shadow of a wall. Walked in
    FLASH_STEP_M steps from 0.3 m (off the target's own surface), FLASH_MARGIN_M from any
    surface; never under 0.5 m, so that the light's view still covers the target.
    """
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    for u in np.arange(0.3, reach + 1e-9, FLASH_STEP_M):
        x, y, z = target + u * d
        if (env.clearance(x, y) < FLASH_MARGIN_M or z < FLASH_MARGIN_M
                or z > env.spec.wall_height - FLASH_MARGIN_M):
            return max(u - FLASH_STEP_M, 0.5)
    return reach


def image_change(images: list[np.ndarray]) -> dict[str, float]:
    """How much the images of one viewpoint differ between lights: means over all pairs.

    - ``changed_16``: share of pixels whose grey level changes by more than 16 (of 255);
    - ``changed_x2``: share of pixels whose brightness changes by more than a factor 2;
    - ``texture_lost``: share of pixels with texture in one image (local 9 x 9 standard
      deviation >= 8 grey levels) and none in the other (< 2): what a matcher cannot see.
    """
    import cv2

    grey = [img.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
            for img in images]
    spread = []
    for g in grey:
        mean = cv2.blur(g, (9, 9))
        spread.append(np.sqrt(np.maximum(cv2.blur(g * g, (9, 9)) - mean * mean, 0.0)))
    sums = np.zeros(3)
    pairs = 0
    for a in range(len(grey)):
        for b in range(a + 1, len(grey)):
            ratio = (grey[a] + 4.0) / (grey[b] + 4.0)  # + 4: black pixels have no ratio
            lo, hi = np.minimum(spread[a], spread[b]), np.maximum(spread[a], spread[b])
            sums += (np.mean(np.abs(grey[a] - grey[b]) > 16.0),
                     np.mean((ratio > 2.0) | (ratio < 0.5)), np.mean((lo < 2.0) & (hi >= 8.0)))
            pairs += 1
    means = sums / max(pairs, 1)
    return {"changed_16": float(means[0]), "changed_x2": float(means[1]),
            "texture_lost": float(means[2])}


def is_symmetric(name: str) -> bool:
    """Whether ``match(b, a)`` is ``match(a, b)`` swapped: LightGlue's, whatever the keypoints
    (the module doc)."""
    return name.endswith("+lightglue")


def count_pairs(
    backend: Any, images: list[np.ndarray], tp_px: float, symmetric: bool = False
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Extract each image once, match every ordered pair; TP where keypoints < tp_px apart.

    With ``symmetric`` the pair (b, a) is taken from (a, b) (see the module doc).
    Returns TP (L, L), FP (L, L), per-image extraction times (L,) and per-pair
    matching times (L, L), in seconds of this process's CPU time: the cost on one core,
    whatever else the machine runs (a wall clock would also count other users' load and
    pauses; OpenCV's threads are summed).
    """
    n = len(images)
    feats, extract_s = [], np.zeros(n)
    for i, img in enumerate(images):
        t0 = time.process_time()
        feats.append(backend.extract(img))
        extract_s[i] = time.process_time() - t0
    tp = np.zeros((n, n), dtype=np.int64)
    fp = np.zeros((n, n), dtype=np.int64)
    match_s = np.zeros((n, n))
    for a in range(n):
        for b in range(a if symmetric else 0, n):
            t0 = time.process_time()
            m = backend.match(feats[a], feats[b])
            match_s[a, b] = time.process_time() - t0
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


def render_grid(viewpoints: list[tuple[str, list[float]]], lights: np.ndarray,
                light: dict[str, Any]) -> list[list[np.ndarray]]:
    """RGB images [viewpoint][light] rendered from the fixed poses.

    ``lights`` are camera-frame directions (:func:`flash_directions`), turned into the
    world frame at each pose; ``light`` holds the ``ambient``, ``diffuse`` and ``specular``
    coefficients and ``shadows`` (cast from a light placed by :func:`flash_target` and
    :func:`flash_distance`).
    """
    from topnav.sim import make_env
    from topnav.sim.world import camera_pose_world

    grids: list[list[np.ndarray]] = []
    envs: dict[str, Any] = {}
    try:
        for scene, pose in viewpoints:
            env = envs.get(scene)
            if env is None:
                env = envs[scene] = make_env(scene)
            env.set_light()  # the last viewpoint's shadows off: this render is for its depth
            target, reach = flash_target(pose, env.reset(pose).depth)
            row = []
            for d in lights @ camera_pose_world(pose)[:3, :3].T:
                shadow = ({"shadow_target": target,
                           "shadow_distance": flash_distance(env, target, d, reach)}
                          if light["shadows"] else {})
                env.set_light(direction=tuple(float(x) for x in d), ambient=light["ambient"],
                              diffuse=light["diffuse"], specular=light["specular"], **shadow)
                row.append(np.array(env.observe().rgb, copy=True))
            grids.append(row)
    finally:
        for env in envs.values():
            env.close()
    return grids


def run_worker(job: dict[str, Any]) -> dict[str, Any]:
    """Render and match the viewpoints of one job: per algorithm TP, FP and timings, and
    the image change (:func:`image_change`) of each viewpoint."""
    import torch

    from topnav.perception.backends import make_backend

    torch.set_num_threads(job["threads"])
    lights = np.asarray(job["lights"])
    grids = render_grid(job["viewpoints"], lights, job["light"])
    out: dict[str, Any] = {"image_change": [image_change(images) for images in grids],
                           "algorithms": {}}
    for name in job["algorithms"]:
        backend = make_backend(name, {"max_keypoints": job["max_keypoints"]})
        t0 = time.perf_counter()
        tp = np.zeros((len(lights), len(lights)), dtype=np.int64)
        fp = np.zeros_like(tp)
        extract, match = [], []
        for v, images in enumerate(grids):
            tp_v, fp_v, extract_s, match_s = count_pairs(backend, images, job["tp_px"],
                                                         symmetric=is_symmetric(name))
            tp += tp_v
            fp += fp_v
            extract.append(extract_s)
            match.append(match_s.ravel())
            log(f"worker {job['worker']}: {name} viewpoint {v + 1}/{len(grids)}, "
                f"{time.perf_counter() - t0:.0f} s")
        out["algorithms"][name] = {"tp": tp, "fp": fp, "extract_s": np.concatenate(extract),
                                   "match_s": np.concatenate(match)}
    return out


def light_label(d: np.ndarray) -> str:
    """A camera-frame light direction in words: degrees off the viewing axis and the side."""
    off = math.degrees(math.acos(float(np.clip(-d[2], -1.0, 1.0))))
    if off < 10.0:
        return f"{off:.0f} deg, on axis"
    sides = ("right", "upper right", "up", "upper left", "left", "lower left", "down",
             "lower right")
    sector = round(math.degrees(math.atan2(-d[1], d[0])) / 45.0) % 8  # camera y points down
    return f"{off:.0f} deg {sides[sector]}"


def write_png(path: str, results: dict[str, dict[str, Any]], probs: dict[str, np.ndarray],
              samples: list[np.ndarray], labels: list[str], caption: str) -> None:
    """Sample images of one viewpoint under a few lights (top) above each algorithm's
    per-pair success probabilities (bottom), written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(probs)
    width = max(3.2 * len(names) + 1.0, 2.6 * len(samples))
    # One row of square images, their titles and the caption; one of matrices.
    top_h, bottom_h = 0.8 * width / max(len(samples), 1) + 0.6, 3.6
    fig = plt.figure(figsize=(width, top_h + bottom_h), layout="constrained")
    top, bottom = fig.subfigures(2, 1, height_ratios=[top_h, bottom_h])
    top.suptitle(caption, fontsize=9)
    for ax, img, label in zip(top.subplots(1, len(samples), squeeze=False)[0], samples, labels,
                              strict=True):
        ax.imshow(img)
        ax.set_title(label, fontsize=8)
        ax.set_axis_off()
    axes = bottom.subplots(1, len(names), squeeze=False)[0]
    image = None
    for ax, name in zip(axes, names, strict=True):
        image = ax.imshow(probs[name], vmin=0.0, vmax=1.0, cmap="viridis")
        r = results[name]
        ax.set_title(f"{name}\nH={r['H_conf']:.3f} I={r['I_SZ']:.4f} IG/t={r['IG_per_s']:.1f}",
                     fontsize=8)
        ax.set_xlabel("light of image b")
    axes[0].set_ylabel("light of image a")
    if image is not None:
        bottom.colorbar(image, ax=axes.tolist(), label="p = TP / (TP + FP)", shrink=0.8)
    try:
        save_figure(fig, path)
    finally:
        plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    """The command's arguments; ``--algorithms`` defaults to every backend there is."""
    from topnav.perception.backends import BACKENDS

    parser = OneLineArgumentParser(prog="topnav bench features", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    parser.add_argument("--viewpoints", type=int, default=30,
                        help="fixed viewpoints (paper: 30; fewer only for quick checks)")
    parser.add_argument("--lights", type=int, default=25, help="light directions (paper: 25)")
    parser.add_argument("--algorithms", nargs="+", default=list(BACKENDS), choices=BACKENDS)
    parser.add_argument("--max-keypoints", type=int, default=256,
                        help="keypoint budget of every algorithm (default 256)")
    parser.add_argument("--tp-px", type=float, default=10.0, help="true-positive radius, pixels")
    parser.add_argument("--ambient", type=float, default=STUDY_LIGHT["ambient"],
                        help=f"ambient light coefficient (default {STUDY_LIGHT['ambient']}; "
                             "navigation 0.6)")
    parser.add_argument("--diffuse", type=float, default=STUDY_LIGHT["diffuse"],
                        help=f"directional light coefficient (default {STUDY_LIGHT['diffuse']}; "
                             "navigation 0.35)")
    parser.add_argument("--specular", type=float, default=STUDY_LIGHT["specular"],
                        help=f"specular coefficient (default {STUDY_LIGHT['specular']}; "
                             "navigation 0.05)")
    parser.add_argument("--shadows", action=argparse.BooleanOptionalAction, default=True,
                        help="cast shadows (default on)")
    parser.add_argument("--cone-deg", type=float, default=FLASH_CONE_DEG,
                        help="light directions within this angle of the camera's back-axis "
                             f"(default {FLASH_CONE_DEG:g}; below 90)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per worker")
    parser.add_argument("--scenes", nargs="+", default=None, help="default: all four")
    parser.add_argument("--png", default=DEFAULT_PNG, help=f"figure path (default {DEFAULT_PNG})")
    return parser


def main(argv: list[str]) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.viewpoints < 1 or args.lights < 2 or args.workers < 1 or args.max_keypoints < 8:
        parser.error("need --viewpoints >= 1, --lights >= 2, --workers >= 1, --max-keypoints >= 8")
    if not 0.0 < args.cone_deg < 90.0:
        parser.error(f"need 0 < --cone-deg < 90, got {args.cone_deg:g}")
    coefficients = {"ambient": args.ambient, "diffuse": args.diffuse, "specular": args.specular}
    bad = [k for k, v in coefficients.items() if not (math.isfinite(v) and v >= 0)]
    if bad:
        parser.error(f"need finite light coefficients >= 0, got {', '.join(bad)}")
    if args.viewpoints < 30:
        log(f"note: {args.viewpoints} viewpoints; the paper's study uses 30")

    from topnav.sim import SCENES

    scenes = list(args.scenes or SCENES)
    unknown = set(scenes) - set(SCENES)
    if unknown:
        parser.error(f"unknown scenes {sorted(unknown)}; one of {', '.join(SCENES)}")
    start = time.perf_counter()
    light = {**coefficients, "shadows": args.shadows}
    lights = flash_directions(args.lights, args.cone_deg)
    viewpoints = draw_viewpoints(args.viewpoints, args.seed, scenes)
    workers = min(args.workers, len(viewpoints))
    jobs = [{"worker": w, "viewpoints": viewpoints[w::workers], "lights": lights.tolist(),
             "light": light, "algorithms": args.algorithms,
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
        counts = [part["algorithms"][name] for part in parts]
        tp = sum(c["tp"] for c in counts)
        fp = sum(c["fp"] for c in counts)
        mean_extract = float(np.mean(np.concatenate([c["extract_s"] for c in counts])))
        match_s = np.concatenate([c["match_s"] for c in counts])
        scores = table1_scores(tp, fp, match_s + 2.0 * mean_extract)
        scores.update(mean_match_s=float(match_s.mean()), mean_extract_s=mean_extract)
        results[name] = scores
        probs[name] = success_probability(tp, fp)
        log(f"{name}: H_conf {scores['H_conf']:.3f} I(S;Z) {scores['I_SZ']:.4f} "
            f"IG/t {scores['IG_per_s']:.2f} bits/s")
    changes = [c for part in parts for c in part["image_change"]]
    change = {k: float(np.mean([c[k] for c in changes])) for k in changes[0]}
    log("image change between lights: " + ", ".join(f"{k} {v:.3f}" for k, v in change.items()))

    if args.png:
        shown = np.unique(np.linspace(0, args.lights - 1, min(PNG_SAMPLES, args.lights))
                          .round().astype(int))
        scene, pose = viewpoints[0]
        samples = render_grid([viewpoints[0]], lights[shown], light)[0]
        caption = (f"{scene} at ({pose[0]:.2f}, {pose[1]:.2f}), yaw {math.degrees(pose[2]):.0f} "
                   f"deg: {len(shown)} of its {args.lights} lights")
        write_png(args.png, results, probs, samples,
                  [f"light {k}: {light_label(lights[k])}" for k in shown], caption)
        log(f"wrote {args.png}")
    report = {
        "algorithms": results,
        "image_change": change,
        "viewpoints": len(viewpoints),
        "viewpoint_scenes": {s: sum(1 for v in viewpoints if v[0] == s) for s in scenes},
        "lights": args.lights,
        "cone_deg": args.cone_deg,
        "max_keypoints": args.max_keypoints,
        **light,
        "tp_px": args.tp_px,
        "seed": args.seed,
        "workers": workers,
        "threads": args.threads,
        "time_definition": "mean_time_s = mean per-pair match time + 2 x mean per-image "
                           "extraction time (features extracted once per image), in CPU "
                           "seconds of the worker process",
        "png": args.png or None,
        "wall_s": time.perf_counter() - start,
    }
    if args.json:
        print(json.dumps(with_machine(report)))
    else:
        for name, r in results.items():
            print(f"{name:15s} H_conf {r['H_conf']:.3f}  I(S;Z) {r['I_SZ']:.4f}  "
                  f"IG/t {r['IG_per_s']:8.2f} bits/s  t {r['mean_time_s'] * 1e3:7.2f} ms  "
                  f"TP {r['tp']} FP {r['fp']}")
        print("image change between lights: "
              + ", ".join(f"{k} {v:.3f}" for k, v in change.items()))
    return 0
