"""registration: relative pose of each frame to the keyframe the planner names.

The planner asks, per frame ``seq``, on ``planner/keyframe``: either one keyframe
(-> ``perception/registration``) or a list of candidates for localization
(-> ``perception/localization``). Keyframe images come from the ``map/**``
queryable, once each; their local features are extracted once and cached, so a
step costs one extraction and one match. Each side is back-projected with its own camera:
the frame's K, the keyframe's K (a run may use another camera than the map's, asked for).
"""

from __future__ import annotations

import logging
import sys
import time

import numpy as np

from topnav.perception.backends import (
    DEFAULT_BACKEND,
    LEARNED,
    backend_settings,
    describe_backend,
    resolve_backend,
)
from topnav.transport.bus import (
    FRAME_KEY,
    KEYFRAME_KEY,
    LOCALIZATION_KEY,
    REGISTRATION_KEY,
    MessageError,
    fetch,
    map_keyframe_key,
)
from topnav.transport.runtime import Requests, SetupError, operator_context

log = logging.getLogger("topnav.registration")

# Two threads: registration is the loop's longest stage, and the embedding operator (one
# thread) is done long before it. Measured on 2 cores, `topnav bench loop --env room`:
# DISK + LightGlue registration median 267 ms with one thread, 200 ms with two.
# runtime and precision go to a learned backend (topnav.perception.inference), max_keypoints
# to any (0: the backend's default), depth_confidence to LightGlue's early stop (0: the
# backend's default, -1: none); device cuda runs a learned one on a GPU (the OpenCV backends
# are CPU).
PARAMS = {"backend": DEFAULT_BACKEND, "mode": "robust", "seed": 0, "frame_timeout_s": 5.0,
          "threads": 2, "max_pending": 8, "device": "cpu", "runtime": "auto",
          "precision": "auto", "max_keypoints": 0, "depth_confidence": 0.0}


# Inlier matches sent with a registration, for viewers to draw (1.6 kB a frame).
PUBLISHED_MATCHES = 100


def finite_rmse(pose) -> float:
    """The bus carries finite numbers only; a failed pose (``ok`` False) says 0."""
    return float(pose.rmse) if pose.ok else 0.0


def backend_config(p: dict) -> dict | None:
    """The operator's settings that its backend takes; SetupError for one it does not."""
    try:
        p = {**p, "backend": resolve_backend(p["backend"])}
        settings = backend_settings(p["backend"], p["runtime"], p["precision"],
                                    p["max_keypoints"], p["device"], p["depth_confidence"])
    except ValueError as exc:
        raise SetupError(f"registration: {exc}") from None
    if p["backend"] in LEARNED:
        settings["threads"] = p["threads"]
    return settings or None


def main(argv: list[str] | None = None) -> int:
    import torch

    from topnav.perception.registration import Registrar, spread_matches

    with operator_context("registration", PARAMS, argv) as ctx:
        p = ctx.params
        if p["threads"]:
            torch.set_num_threads(p["threads"])
        try:
            registrar = Registrar(p["backend"], mode=p["mode"], seed=p["seed"],
                                  backend_config=backend_config(p))
        except (ValueError, OSError, RuntimeError) as exc:
            raise SetupError(f"registration: {exc}") from None
        backend = registrar.backend
        # One line at start (the run's log); each registration names its backend (the record).
        log.info("registration: %s", describe_backend(p["backend"], p["runtime"],
                                                      p["precision"], p["device"]))
        keyframes: dict[tuple[str, int], tuple] = {}

        def keyframe(memory: str, kid: int) -> tuple:
            if (memory, kid) not in keyframes:
                data = fetch(ctx.session, ctx.key(map_keyframe_key(memory, kid)),
                             "topnav.KeyframeData")
                keyframes[memory, kid] = (registrar.features(data["rgb"]), data["depth"],
                                          data["K"], data.get("T_place"))
            return keyframes[memory, kid]

        # Served in arrival order, each once (a localization and the first registration both
        # ask about one frame); see topnav.transport.runtime.Requests.
        requests = Requests(p["max_pending"], on_overflow=lambda n: ctx.complain(
            "backlog", f"more than {n} requests pending: the oldest dropped"))

        ctx.inbox(KEYFRAME_KEY, "topnav.Keyframe", on_message=requests.add)
        frames = ctx.inbox(FRAME_KEY, "topnav.RGBD", keep=8)
        ctx.ready()
        while not ctx.stop.is_set():
            req, more = requests.next()
            if req is None:
                continue
            again = requests.answer_of(req)
            if again is not None:
                ctx.publish_payload(*again)
                continue
            seq = req["seq"]
            wait_s = 0.0 if more else p["frame_timeout_s"]
            frame = frames.wait_for(seq, timeout=wait_s, stop=ctx.stop)
            if frame is None:
                ctx.complain("frame", f"frame {seq} is not here (waited {wait_s:g} s)")
                continue
            ids = [int(k) for k in req["candidates"] or []] or [req["keyframe"]]
            try:
                keys = [keyframe(req["memory"], kid) for kid in ids]
            except MessageError as exc:  # a keyframe nobody serves: answer nothing
                ctx.complain("keyframe", f"frame {seq}: {exc}")
                continue
            started = time.perf_counter()
            feats = registrar.features(frame["rgb"])
            timings = {"extraction": time.perf_counter() - started}
            # A learned view's registration, in its place's frame (topnav.mapping.views).
            fits = [(pose.seen_from(T_place), uv_obs, uv_key)
                    for (pose, uv_obs, uv_key), (*_, T_place) in zip(
                        (registrar.register_with_inliers(feats, frame["depth"], key_feats,
                                                         key_depth, frame["K"], key_K, timings)
                         for key_feats, key_depth, key_K, _ in keys), keys, strict=True)]
            poses = [pose for pose, _, _ in fits]
            if req["candidates"]:
                payload = ctx.publish(
                    LOCALIZATION_KEY, "topnav.Localization", seq=seq, answers=frame,
                    keyframes=np.array(ids, np.int64), t=np.array([r.t for r in poses]),
                    q=np.array([r.q for r in poses]),
                    rmse=np.array([finite_rmse(r) for r in poses]),
                    ok=np.array([r.ok for r in poses]))
                requests.answered(req, LOCALIZATION_KEY, payload)
                continue
            pose, uv_obs, uv_key = fits[0]
            payload = ctx.publish(
                REGISTRATION_KEY, "topnav.Registration", seq=seq, answers=frame,
                keyframe=ids[0], t=pose.t, q=pose.q, rmse=finite_rmse(pose),
                matches=pose.matches, inliers=pose.inliers, ok=pose.ok, reason=pose.reason,
                stage_ms={k: 1000.0 * v for k, v in timings.items()}, backend=backend.name,
                inliers_uv=spread_matches(uv_obs, uv_key, PUBLISHED_MATCHES))
            requests.answered(req, REGISTRATION_KEY, payload)
    return 0


if __name__ == "__main__":
    sys.exit(main())
