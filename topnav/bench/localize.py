"""`topnav bench localize`: localization time (Algorithm A4) against a large map.

The map: every teach route of the scene driven by the expert, every STRIDE-th frame kept;
a map of repeated traversals is made of further passes over the same routes, each a frame
further along (the same world: another scene seed would draw other textures), then of
those passes again as exact duplicates, until ``--keyframes`` keyframes. Each keyframe's
features are extracted once and its embedding computed in batches: that preparation is
not timed.

Queries: observations rendered at seeded random poses within QUERY_OFFSET_M and
QUERY_OFFSET_DEG of random keyframes. Each query is localized end to end, timed from its
image to the picked keyframe, in two modes:

- default: feature extraction, embedding, the ``--k`` keyframes most similar by cosine
  (topnav.navigation.localize.candidate_keyframes), their registrations, A4's pick among them;
- paper: feature extraction, registration against every keyframe, A4's pick (A4 has no
  embedding, so none is computed).

``correct_rate``: the share of queries where a mode picks the keyframe the paper mode picks
(1.0 for the paper mode by that definition). ``within_0_5m_rate``: the share whose picked
keyframe lies within 0.5 m of the query pose (ground truth: with repeated passes, a
neighbouring keyframe is as good a place as the paper's pick). ``stages_ms``: the median
time of each stage, for where the time goes. ``--sweep`` adds the default mode at other k,
at the cost of their registrations only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from topnav.bench import with_machine
from topnav.cli.common import OneLineArgumentParser, add_progress_args, progress_of
from topnav.navigation.localize import LOCALIZE_TOP_K
from topnav.perception.backends import DEFAULT_BACKEND
from topnav.progress import QUIET, Progress, advance

STRIDE = 3  # keep every 3rd frame of a drive: one keyframe per 0.75 m or 30 deg at most
QUERY_OFFSET_M = 0.3
QUERY_OFFSET_DEG = 15.0
NEAR_M = 0.5  # ground truth: a pick this close to the query pose is a right place
STAGES = ("extract", "embed", "select", "register", "localize")


@dataclass
class KeyframeMap:
    """What localization needs of each keyframe: features, depth, embedding; and its pose."""

    features: list[Any]
    depth: list[np.ndarray]
    embeddings: np.ndarray  # (N, D)
    poses: np.ndarray  # (N, 3) ground truth x, y, yaw
    distinct: int  # keyframes that are not exact duplicates of an earlier one


def map_frames(env: Any, n: int, stride: int = STRIDE) -> tuple[list[Any], list[int]]:
    """Frames of ``stride`` passes over every route (pass p keeps frames p, p + stride, ...),
    and the frame of each of the ``n`` keyframes (the passes again once exhausted)."""
    from topnav.sim import drive_route

    drives = [[step.obs for step in drive_route(env, route)] for route in env.routes.values()]
    frames = [obs for phase in range(stride) for drive in drives for obs in drive[phase::stride]]
    return frames, [i % len(frames) for i in range(n)]


def build_map(env: Any, n: int, registrar: Any, embedder: Any,
              progress: Progress = QUIET) -> KeyframeMap:
    """Drive the routes, then extract features and embeddings of each distinct frame once."""
    frames, index = map_frames(env, n)
    used = sorted(set(index))
    progress(f"map: {n} keyframes from {len(used)} distinct frames of {len(env.routes)} "
             "routes")
    feats: dict[int, Any] = {}
    with progress.bar("map: features", total=len(used), unit="frame") as bar:
        for i in used:
            feats[i] = registrar.features(frames[i].rgb)
            bar.update()
    emb = embedder.embed([frames[i].rgb for i in used])
    progress(f"map: {len(used)} embeddings")
    row = {i: r for r, i in enumerate(used)}
    return KeyframeMap(
        features=[feats[i] for i in index],
        depth=[frames[i].depth for i in index],
        embeddings=emb[[row[i] for i in index]],
        poses=np.array([frames[i].pose for i in index], dtype=np.float64),
        distinct=len(used),
    )


def draw_queries(env: Any, poses: np.ndarray, count: int, rng: np.random.Generator) -> list[Any]:
    """Observations at collision-free poses near random keyframes (uniform in a disc of
    QUERY_OFFSET_M and in +-QUERY_OFFSET_DEG of yaw)."""
    queries = []
    while len(queries) < count:
        x, y, yaw = poses[int(rng.integers(len(poses)))]
        r = QUERY_OFFSET_M * math.sqrt(rng.uniform())
        a = rng.uniform(-math.pi, math.pi)
        qx, qy = x + r * math.cos(a), y + r * math.sin(a)
        qyaw = yaw + math.radians(rng.uniform(-QUERY_OFFSET_DEG, QUERY_OFFSET_DEG))
        if not env.collides(qx, qy):
            queries.append(env.reset((qx, qy, qyaw)))
    return queries


def localize_query(obs: Any, keys: KeyframeMap, registrar: Any, embedder: Any, K: np.ndarray,
                   k: int, progress: Callable[[int], None] | None = None,
                   ) -> tuple[int | None, dict[str, float]]:
    """A4's pick for one observation and the seconds of each stage; k <= 0 is paper mode."""
    from topnav.navigation.localize import candidate_keyframes, localize

    t = [time.perf_counter()]
    feats = registrar.features(obs.rgb)
    t.append(time.perf_counter())
    if k > 0:
        embedding = embedder.embed(obs.rgb)[0]
        t.append(time.perf_counter())
        ids = candidate_keyframes(embedding, keys.embeddings, k)
    else:
        t.append(t[-1])
        ids = list(range(len(keys.features)))
    t.append(time.perf_counter())
    poses = {}
    for done, i in enumerate(ids, 1):
        poses[i] = registrar.register(feats, obs.depth, keys.features[i], keys.depth[i], K)
        if progress is not None:
            progress(done)
    t.append(time.perf_counter())
    pick = localize(poses)
    t.append(time.perf_counter())
    stages = dict(zip(STAGES, np.diff(t).tolist(), strict=True))
    return pick, {**stages, "registrations": len(ids)}


def _name(pick: int | None) -> str:
    return "none" if pick is None else f"keyframe {pick}"


def summarize(picks: list[int | None], reference: list[int | None], times: list[dict[str, float]],
              keys: KeyframeMap, query_poses: np.ndarray) -> dict[str, Any]:
    """ms_median, correct_rate (agreement with ``reference``), within_0_5m_rate, stages_ms."""
    near = [p is not None and float(np.hypot(*(keys.poses[p, :2] - q[:2]))) <= NEAR_M
            for p, q in zip(picks, query_poses, strict=True)]
    regs = [t["registrations"] for t in times]
    return {
        "ms_median": 1000.0 * float(np.median([sum(t[s] for s in STAGES) for t in times])),
        "correct_rate": float(np.mean([p == r for p, r in zip(picks, reference, strict=True)])),
        "within_0_5m_rate": float(np.mean(near)),
        "none_rate": float(np.mean([p is None for p in picks])),
        "registrations": int(np.median(regs)),
        "ms_per_registration_median": 1000.0 * float(np.median(
            [t["register"] / t["registrations"] for t in times])),
        "stages_ms": {s: 1000.0 * float(np.median([t[s] for t in times])) for s in STAGES},
    }


def run(n: int, queries: int, k: int, sweep: list[int], scene: str, seed: int,
        backend: str, progress: Progress = QUIET) -> dict[str, Any]:
    """The benchmark as a JSON-ready dict."""
    import torch

    from topnav.perception.embedding import make_embedder
    from topnav.perception.registration import Registrar
    from topnav.sim import make_env

    start = time.perf_counter()
    load_start = os.getloadavg()[0]
    registrar = Registrar(backend)
    embedder = make_embedder("efficientnet-lite0")
    env = make_env(scene, seed=seed)
    try:
        K = env.intrinsics
        keys = build_map(env, n, registrar, embedder, progress)
        obs = draw_queries(env, keys.poses, queries, np.random.default_rng(seed))
    finally:
        env.close()
    # Warm-up (first calls build kernels and caches): not part of any query's time.
    localize_query(obs[0], keys, registrar, embedder, K, 1)
    prepare_s = time.perf_counter() - start
    progress(f"prepared in {prepare_s:.0f} s; {queries} queries, default k={k}, paper all {n}")

    ks = sorted({k, *sweep})
    picks: dict[int, list[int | None]] = {kk: [] for kk in [*ks, 0]}
    times: dict[int, list[dict[str, float]]] = {kk: [] for kk in [*ks, 0]}
    bar = progress.bar("queries", total=queries, unit="query", leave=True)
    for q, o in enumerate(obs, 1):
        for kk in [*ks, 0]:  # 0: paper mode, last
            if kk:
                pick, t = localize_query(o, keys, registrar, embedder, K, kk)
            else:
                with progress.bar(f"query {q} paper", total=n, unit="pair") as paper_bar:
                    pick, t = localize_query(o, keys, registrar, embedder, K, kk,
                                             lambda done, b=paper_bar: advance(b, done))
            picks[kk].append(pick)
            times[kk].append(t)
        shown = ", ".join(f"k={kk} {1000 * sum(times[kk][-1][s] for s in STAGES):.0f} ms "
                          f"pick {_name(picks[kk][-1])}" for kk in ks)
        paper_s = sum(times[0][-1][s] for s in STAGES)
        progress(f"query {q}/{queries}: {shown}; paper {paper_s:.1f} s pick "
                 f"{_name(picks[0][-1])}")
        bar.update()
    bar.close()

    query_poses = np.array([o.pose for o in obs])
    summary = {kk: summarize(picks[kk], picks[0], times[kk], keys, query_poses)
               for kk in [*ks, 0]}
    paper = summary[0]
    return {
        "keyframes": n,
        "default": {"k": k, **summary[k]},
        "paper": paper,
        "sweep": [{"k": kk, **summary[kk]} for kk in sweep],
        "backend": backend,
        "queries": queries,
        "scene": scene,
        "seed": seed,
        "distinct_keyframes": keys.distinct,
        "torch_threads": int(torch.get_num_threads()),
        "load_average": [round(load_start, 2), round(os.getloadavg()[0], 2)],
        "prepare_s": prepare_s,
        "wall_s": time.perf_counter() - start,
    }


def _mode_lines(name: str, s: dict[str, Any]) -> list[str]:
    st = s["stages_ms"]
    return [
        f"{name}: {s['ms_median']:.0f} ms median per localization, picks the paper's "
        f"keyframe {100 * s['correct_rate']:.0f} % of the time, within {NEAR_M} m of the "
        f"query {100 * s['within_0_5m_rate']:.0f} %, no pick {100 * s['none_rate']:.0f} %",
        f"  median ms: extraction {st['extract']:.0f}, embedding {st['embed']:.0f}, selection "
        f"{st['select']:.1f}, registration {st['register']:.0f} ({s['registrations']} x "
        f"{s['ms_per_registration_median']:.0f}), A4 pick {st['localize']:.1f}",
    ]


def main(argv: list[str]) -> int:
    from topnav.perception.backends import AUTO, BACKENDS, resolve_backend
    from topnav.sim import SCENES

    parser = OneLineArgumentParser(prog="topnav bench localize", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print one JSON object to stdout")
    parser.add_argument("--keyframes", type=int, default=1000, help="keyframes in the map")
    parser.add_argument("--queries", type=int, default=10, help="observations to localize")
    parser.add_argument("--k", type=int, default=LOCALIZE_TOP_K,
                        help=f"keyframes registered in the default mode (default "
                             f"{LOCALIZE_TOP_K})")
    parser.add_argument("--sweep", default="",
                        help="comma-separated other k to time in the default mode too")
    parser.add_argument("--scene", default="castle", help=f"one of {', '.join(SCENES)}")
    parser.add_argument("--seed", type=int, default=0, help="scene variant and query draw")
    parser.add_argument("--backend", default=DEFAULT_BACKEND,
                        help=f"registration backend, one of {AUTO}, {', '.join(BACKENDS)}")
    parser.add_argument("--threads", type=int, default=0,
                        help="torch intra-op threads (0: torch's default)")
    add_progress_args(parser)
    args = parser.parse_args(argv)
    try:
        sweep = [int(v) for v in args.sweep.split(",") if v]
    except ValueError:
        parser.error(f"--sweep {args.sweep!r}: expected comma-separated integers")
    if args.keyframes < 1 or args.queries < 1 or args.k < 1 or any(v < 1 for v in sweep):
        parser.error("--keyframes, --queries, --k and --sweep values must be >= 1")
    if args.scene not in SCENES or args.backend not in (AUTO, *BACKENDS):
        parser.error(f"unknown scene {args.scene!r} or backend {args.backend!r}")
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    out = run(args.keyframes, args.queries, args.k, sweep, args.scene, args.seed,
              resolve_backend(args.backend),
              progress_of(args))
    if args.json:
        print(json.dumps(with_machine(out)))
        return 0
    print(f"localization in {out['scene']} against {out['keyframes']} keyframes "
          f"({out['distinct_keyframes']} distinct), {out['queries']} queries, {out['backend']}, "
          f"{out['torch_threads']} torch threads")
    print("\n".join(_mode_lines(f"default (top {out['default']['k']})", out["default"])))
    for s in out["sweep"]:
        print("\n".join(_mode_lines(f"top {s['k']}", s)))
    print("\n".join(_mode_lines(f"paper (all {out['keyframes']})", out["paper"])))
    print(f"prepared in {out['prepare_s']:.0f} s, {out['wall_s']:.0f} s in all; load average "
          f"{out['load_average'][0]} at the start, {out['load_average'][1]} at the end")
    return 0
