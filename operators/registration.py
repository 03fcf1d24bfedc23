"""registration: relative pose of each frame to the keyframe the planner names.

The planner asks, per frame ``seq``, on ``planner/keyframe``: either one keyframe
(-> ``perception/registration``) or a list of candidates for localization
(-> ``perception/localization``). Keyframe images come from the ``map/**``
queryable, once each; their local features are extracted once and cached, so a
step costs one extraction and one match.
"""

from __future__ import annotations

import logging
import queue
import sys

import numpy as np

from topnav.bus import MessageError, fetch
from topnav.features import DEFAULT_BACKEND
from topnav.runtime import operator_context

log = logging.getLogger("topnav.registration")

# Two torch threads: registration is the loop's longest stage, and the embedding operator
# (one thread) is done long before it. Measured on 2 cores, `topnav bench loop --env room`:
# DISK + LightGlue registration median 267 ms with one thread, 200 ms with two.
PARAMS = {"backend": DEFAULT_BACKEND, "mode": "robust", "seed": 0, "frame_timeout_s": 5.0,
          "threads": 2}


def finite_rmse(pose) -> float:
    """The bus carries finite numbers only; a failed pose (``ok`` False) says 0."""
    return float(pose.rmse) if pose.ok else 0.0


def main(argv: list[str] | None = None) -> int:
    import torch

    from topnav.registration import Registrar

    with operator_context("registration", PARAMS, argv) as ctx:
        p = ctx.params
        if p["threads"]:
            torch.set_num_threads(p["threads"])
        registrar = Registrar(p["backend"], mode=p["mode"], seed=p["seed"])
        keyframes: dict[tuple[str, int], tuple] = {}

        def keyframe(memory: str, kid: int) -> tuple:
            if (memory, kid) not in keyframes:
                data = fetch(ctx.session, ctx.key(f"map/{memory}/keyframe/{kid}"),
                             "topnav.KeyframeData")
                keyframes[memory, kid] = (registrar.features(data["rgb"]), data["depth"])
            return keyframes[memory, kid]

        # Requests are served in arrival order, each once: a localization and the first
        # registration both ask about the same frame.
        requests: queue.Queue = queue.Queue()
        ctx.inbox("planner/keyframe", "topnav.Keyframe", on_message=requests.put)
        frames = ctx.inbox("camera/rgbd", "topnav.RGBD", keep=8)
        ctx.ready()
        while not ctx.stop.is_set():
            try:
                req = requests.get(timeout=0.2)
            except queue.Empty:
                continue
            seq = req["seq"]
            frame = frames.wait_for(seq, timeout=p["frame_timeout_s"])
            if frame is None:
                log.warning("frame %d did not arrive within %.1f s", seq, p["frame_timeout_s"])
                continue
            ids = [int(k) for k in req["candidates"] or []] or [req["keyframe"]]
            try:
                keys = [keyframe(req["memory"], kid) for kid in ids]
            except MessageError as exc:  # a keyframe nobody serves: answer nothing
                log.warning("frame %d: %s", seq, exc)
                continue
            feats = registrar.features(frame["rgb"])
            poses = [registrar.register(feats, frame["depth"], key_feats, key_depth, frame["K"])
                     for key_feats, key_depth in keys]
            if req["candidates"]:
                ctx.publish("perception/localization", "topnav.Localization", seq=seq,
                            answers=frame,
                            keyframes=np.array(ids, np.int64),
                            t=np.array([r.t for r in poses]), q=np.array([r.q for r in poses]),
                            rmse=np.array([finite_rmse(r) for r in poses]),
                            ok=np.array([r.ok for r in poses]))
                continue
            pose = poses[0]
            ctx.publish("perception/registration", "topnav.Registration", seq=seq,
                        answers=frame,
                        keyframe=ids[0], t=pose.t, q=pose.q, rmse=finite_rmse(pose),
                        matches=pose.matches, inliers=pose.inliers, ok=pose.ok,
                        reason=pose.reason)
    return 0


if __name__ == "__main__":
    sys.exit(main())
