"""registration: relative pose of each frame to the keyframe the planner names.

The planner asks, per frame ``seq``, on ``planner/keyframe``: either one keyframe
(-> ``perception/registration``) or a list of candidates for localization
(-> ``perception/localization``). Keyframe images come from the ``map/**``
queryable, once each; their local features are extracted once and cached, so a
step costs one extraction and one match.
"""

from __future__ import annotations

import logging
import sys

import numpy as np

from topnav.bus import Inbox, fetch
from topnav.runtime import operator_context

log = logging.getLogger("topnav.registration")

PARAMS = {"backend": "disk+lightglue", "mode": "robust", "seed": 0, "frame_timeout_s": 5.0,
          "threads": 0}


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

        requests = Inbox(ctx.session, ctx.key("planner/keyframe"), "topnav.Keyframe", keep=8)
        frames = Inbox(ctx.session, ctx.key("camera/rgbd"), "topnav.RGBD", keep=8)
        ctx.ready()
        done = -1
        while not ctx.stop.is_set():
            req = requests.wait_next(done, timeout=0.2)
            if req is None:
                continue
            done = seq = req["seq"]
            frame = frames.wait_for(seq, timeout=p["frame_timeout_s"])
            if frame is None:
                log.warning("frame %d did not arrive within %.1f s", seq, p["frame_timeout_s"])
                continue
            feats = registrar.features(frame["rgb"])
            ids = [int(k) for k in req["candidates"] or []] or [req["keyframe"]]
            poses = []
            for kid in ids:
                key_feats, key_depth = keyframe(req["memory"], kid)
                poses.append(registrar.register(feats, frame["depth"], key_feats, key_depth,
                                                frame["K"]))
            if req["candidates"]:
                ctx.publish("perception/localization", "topnav.Localization", seq=seq,
                            keyframes=np.array(ids, np.int64),
                            t=np.array([r.t for r in poses]), q=np.array([r.q for r in poses]),
                            rmse=np.array([r.rmse for r in poses]),
                            ok=np.array([r.ok for r in poses]))
                continue
            pose = poses[0]
            ctx.publish("perception/registration", "topnav.Registration", seq=seq,
                        keyframe=ids[0], t=pose.t, q=pose.q, rmse=pose.rmse,
                        matches=pose.matches, inliers=pose.inliers, ok=pose.ok,
                        reason=pose.reason)
        requests.close()
        frames.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
