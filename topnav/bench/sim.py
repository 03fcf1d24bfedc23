"""`topnav bench sim`: render time and SIFT texture richness per scene.

Drives every route of each scene with the expert and, for every frame, times the
step (kinematics + collision check + RGB-D render, the render being nearly all
of it) and counts SIFT keypoints (OpenCV defaults, 256x256 grayscale). The step
is timed twice: wall clock (``render_ms_*``) and the CPU time of this thread
(``render_cpu_ms_*``), which on a machine busy with other work stays close to what
the wall clock gives on an idle one (rendering is single-threaded).

    topnav bench sim --json [--env NAME | --scan DIR] [--seed S] [--renderer tiny|egl]
"""

from __future__ import annotations

import json
import time

import numpy as np

from topnav.bench import with_machine
from topnav.cli.common import OneLineArgumentParser, add_scene_args, scene_of
from topnav.progress import QUIET, Progress

NEAR_WALL_M = 0.4  # a frame whose centre sees a surface this close shows little texture


def bench_scene(name: str, seed: int, renderer: str = "tiny",
                progress: Progress = QUIET) -> dict:
    """Per-scene figures: frames, render ms (median, p90), SIFT keypoints (median, p10, min,
    fraction >= 120), frames with pixels that see no surface, per route frames and length."""
    import cv2

    from topnav.sim import expert_action, make_env

    sift = cv2.SIFT_create()
    times, cpu, counts, routes, holes, near = [], [], [], {}, 0, 0
    with make_env(name, seed, renderer) as env:
        for route in env.routes.values():
            progress(f"bench sim: {env.name}/{route.name}")
            t0, c0 = time.perf_counter(), time.thread_time()
            obs = env.reset(route.start)
            times.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
            frames, index = [obs], 0
            while True:
                action, index = expert_action(env.pose, route.waypoints, index)
                t0, c0 = time.perf_counter(), time.thread_time()
                obs = env.step(action)
                times.append(time.perf_counter() - t0)
                cpu.append(time.thread_time() - c0)
                frames.append(obs)
                if obs.blocked:
                    raise RuntimeError(f"{env.name}/{route.name}: expert blocked at {obs.pose}")
                if action == "finish" or len(frames) > 5000:
                    break
            for f in frames:
                holes += int(np.any(f.depth <= 0))
                near += int(np.median(f.depth[96:160, 96:160]) < NEAR_WALL_M)
                gray = cv2.cvtColor(f.rgb, cv2.COLOR_RGB2GRAY)
                counts.append(len(sift.detect(gray, None)))
            routes[route.name] = {"frames": len(frames), "length_m": route.length_m}
    ms, cpu_ms = np.asarray(times) * 1000.0, np.asarray(cpu) * 1000.0
    c = np.asarray(counts)
    return {
        "frames": int(len(c)),
        "render_ms_median": round(float(np.median(ms)), 2),
        "render_ms_p90": round(float(np.percentile(ms, 90)), 2),
        "render_cpu_ms_median": round(float(np.median(cpu_ms)), 2),
        "render_cpu_ms_p90": round(float(np.percentile(cpu_ms, 90)), 2),
        "sift_median": float(np.median(c)),
        "sift_p10": float(np.percentile(c, 10)),
        "sift_min": int(c.min()),
        "sift_frac_ge_120": round(float(np.mean(c >= 120)), 4),
        "frames_with_depth_holes": holes,
        "frames_facing_surface_closer_than_0.4m": near,
        "routes": routes,
        "_counts": c,
    }


def main(argv: list[str]) -> int:
    from topnav.sim import SCENES, scene_name

    parser = OneLineArgumentParser(prog="topnav bench sim", description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    add_scene_args(parser, default=None)
    parser.add_argument("--renderer", choices=("tiny", "egl"), default="tiny")
    args = parser.parse_args(argv)
    try:
        scene = scene_of(args)
    except ValueError as exc:
        parser.error(str(exc))
    scenes, all_counts = {}, []
    for ref in [scene] if scene else SCENES:
        result = bench_scene(ref, args.seed, args.renderer, Progress())
        all_counts.append(result.pop("_counts"))
        scenes[scene_name(ref)] = result
    c = np.concatenate(all_counts)
    out = {"seed": args.seed, "renderer": args.renderer, "scenes": scenes,
           "all": {"frames": int(len(c)), "sift_median": float(np.median(c)),
                   "sift_frac_ge_120": round(float(np.mean(c >= 120)), 4)}}
    if args.json:
        print(json.dumps(with_machine(out)))
    else:
        for name, r in scenes.items():
            print(f"{name:<10} {r['frames']:5d} frames  render {r['render_ms_median']:6.2f} ms "
                  f"(p90 {r['render_ms_p90']:.2f}, cpu {r['render_cpu_ms_median']:.2f})  "
                  f"SIFT median {r['sift_median']:.0f}  >=120: {100 * r['sift_frac_ge_120']:.1f}%")
    return 0
