"""Each operator as its own process over real Zenoh: malformed input is dropped and
counted, and the operator keeps answering good input."""

from __future__ import annotations

import queue
from pathlib import Path

import msgpack
import numpy as np
import pytest
from conftest import stop, wait_until

from topnav.bus import Inbox, encode
from topnav.policy import NavigatorModel
from topnav.sim import make_env

PREFIX = "topnav/optest"

MALFORMED = [
    b"\xc1 not msgpack",
    msgpack.packb({"kind": "topnav.Nope", "v": 1, "seq": 1, "stamp_ns": 1}),
    msgpack.packb([1, 2, 3]),
]


@pytest.fixture(scope="module")
def frame() -> dict:
    with make_env("room", seed=0) as env:
        obs = env.reset(next(iter(env.routes.values())).start)
        return {"rgb": obs.rgb, "depth": obs.depth, "K": env.intrinsics, "pose_gt": obs.pose}


def rgbd(frame: dict, seq: int) -> bytes:
    return encode("topnav.RGBD", seq=seq, blocked=False, **frame)


def spam(hub, key: str, bad_frame: bytes) -> int:
    pub = hub.session.declare_publisher(f"{PREFIX}/{key}")
    for payload in [*MALFORMED, bad_frame]:
        pub.put(payload)
    return len(MALFORMED) + 1


def expect(hub, key: str, kind: str, send, seq: int, timeout: float = 60.0) -> dict:
    """Call ``send()`` until a ``kind`` message with ``seq`` arrives on ``key``."""
    got: queue.Queue = queue.Queue()
    inbox = Inbox(hub.session, f"{PREFIX}/{key}", kind, on_message=got.put)
    try:
        def arrived() -> bool:
            send()
            while not got.empty():
                if got.get()["seq"] == seq:
                    return True
            return False

        assert wait_until(arrived, timeout=timeout, interval=0.5), f"no {kind} for seq {seq}"
    finally:
        inbox.close()
    return {}


def bad_rgbd(frame: dict) -> bytes:
    """A frame whose depth has the wrong shape for its data (valid msgpack, bad array)."""
    m = msgpack.unpackb(rgbd(frame, 3))
    m["depth"]["shape"] = [7, 7]
    return msgpack.packb(m)


def put(hub, key: str, payload: bytes):
    return lambda: hub.session.put(f"{PREFIX}/{key}", payload)


@pytest.mark.parametrize("name,params,output,kind", [
    ("watchdog", {}, "watchdog/obstacle", "topnav.Obstacle"),
    ("embedding", {}, "perception/embedding", "topnav.Embedding"),
])
def test_frame_operators_drop_malformed_frames(hub, frame, name, params, output, kind):
    proc = hub.start_operator(name, PREFIX, params)
    try:
        sent = spam(hub, "camera/rgbd", bad_rgbd(frame))
        expect(hub, output, kind, put(hub, "camera/rgbd", rgbd(frame, 5)), seq=5)
        stats = hub.stats(PREFIX, name)[f"{PREFIX}/camera/rgbd"]
        assert stats["dropped"] == sent
        assert stats["received"] >= 1
        assert proc.poll() is None
    finally:
        stop(proc)


def test_policy_drops_malformed_registrations(hub, tmp_path: Path):
    rng = np.random.default_rng(0)
    model = NavigatorModel(
        mean=np.zeros(8), scale=np.ones(8),
        weights=[rng.normal(size=(8, 5)), rng.normal(size=(5, 4))],
        biases=[np.zeros(5), np.zeros(4)], activation="tanh", out_activation="softmax",
        classes=np.array(["forward", "left", "right", "update"]), meta={})
    model.save(tmp_path / "nav.npz")
    proc = hub.start_operator("policy", PREFIX, {"model": str(tmp_path / "nav.npz")})
    good = {"keyframe": 0, "t": np.array([0.0, 0.0, -1.0]), "q": np.array([1.0, 0, 0, 0]),
            "rmse": 0.01, "matches": 50, "inliers": 40, "ok": True, "reason": ""}
    nan_t = msgpack.unpackb(encode("topnav.Registration", seq=2, **good))
    nan_t["t"]["data"] = np.array([np.nan, 0, 0]).tobytes()
    try:
        sent = spam(hub, "perception/registration", msgpack.packb(nan_t))
        expect(hub, "policy/action", "topnav.PolicyAction",
               put(hub, "perception/registration",
                   encode("topnav.Registration", seq=4, **good)), seq=4)
        stats = hub.stats(PREFIX, "policy")[f"{PREFIX}/perception/registration"]
        assert stats["dropped"] == sent
    finally:
        stop(proc)


def test_camera_drops_malformed_commands_and_steps(hub):
    frames: queue.Queue = queue.Queue()
    inbox = Inbox(hub.session, f"{PREFIX}/camera/rgbd", "topnav.RGBD", on_message=frames.put)
    proc = hub.start_operator("camera", PREFIX, {"scene": "room", "heartbeat_s": 0.2})
    try:
        first = frames.get(timeout=30)
        assert first["seq"] == 0
        bad = msgpack.unpackb(encode("topnav.Command", seq=0, action="left", source="test"))
        bad["action"] = "jump"
        sent = spam(hub, "cmd/action", msgpack.packb(bad))
        expect(hub, "camera/rgbd", "topnav.RGBD",
               put(hub, "cmd/action", encode("topnav.Command", seq=0, action="forward",
                                             source="test")), seq=1)
        stats = hub.stats(PREFIX, "camera")[f"{PREFIX}/cmd/action"]
        assert stats["dropped"] == sent
        latest = inbox.latest
        moved = np.hypot(*(latest["pose_gt"][:2] - first["pose_gt"][:2]))
        assert latest["seq"] == 1 and abs(moved - 0.25) < 1e-6
    finally:
        stop(proc)
        inbox.close()


def test_registration_serves_keyframe_requests_and_drops_malformed(hub, frame):
    def on_query(query):
        query.reply(query.key_expr, encode("topnav.KeyframeData", seq=0, keyframe=0,
                                           rgb=frame["rgb"], depth=frame["depth"],
                                           K=frame["K"]))

    queryable = hub.session.declare_queryable(f"{PREFIX}/map/test/keyframe/*", on_query)
    proc = hub.start_operator("registration", PREFIX, {"backend": "sift"})
    got: queue.Queue = queue.Queue()
    inbox = Inbox(hub.session, f"{PREFIX}/perception/registration", "topnav.Registration",
                  on_message=got.put)
    try:
        sent = spam(hub, "planner/keyframe", msgpack.packb({"kind": "topnav.Keyframe"}))
        hub.session.put(f"{PREFIX}/camera/rgbd", rgbd(frame, 9))
        expect(hub, "perception/registration", "topnav.Registration",
               put(hub, "planner/keyframe", encode("topnav.Keyframe", seq=9, keyframe=0,
                                                   memory="test")), seq=9)
        reg = [m for m in list(got.queue) if m["seq"] == 9][0]
        # The frame against itself: identity, exactly enough.
        assert reg["ok"] and np.linalg.norm(reg["t"]) < 1e-3 and reg["q"][0] > 0.9999
        stats = hub.stats(PREFIX, "registration")[f"{PREFIX}/planner/keyframe"]
        assert stats["dropped"] == sent
    finally:
        stop(proc)
        inbox.close()
        queryable.undeclare()
