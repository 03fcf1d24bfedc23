"""Every input of every operator, 10,000 bad (or oddly valid) payloads each (tests/fuzzing.py),
through real processes on a real Zenoh hub: nothing crashes or wedges, every payload is
accounted for (taken, dropped as malformed, or foreign), the log says so a few times rather
than 10,000, and valid traffic that follows is still answered."""

from __future__ import annotations

import queue
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import stop, wait_until
from fuzzing import payloads
from test_operators import expect, tiny_map

from topnav.perception.geometry import quat_from_matrix
from topnav.sim import intrinsics
from topnav.transport.bus import Inbox, declare_publisher, encode

PREFIX = "topnav/fuzz"
N = 10_000
SMALL = 32  # fuzzed frames are small: 10,000 of them stay a few tens of MB


def small_frame(seq_shift: int = 0) -> dict[str, Any]:
    rng = np.random.default_rng(seq_shift)
    return {"rgb": rng.integers(0, 255, (SMALL, SMALL, 3), dtype=np.uint8),
            "depth": np.full((SMALL, SMALL), 2.0, np.float32), "K": intrinsics(SMALL),
            "pose_gt": np.zeros(3), "blocked": False, "action": "forward"}


REGISTRATION = {"keyframe": 0, "t": np.zeros(3), "q": quat_from_matrix(np.eye(3)),
                "rmse": 0.01, "matches": 40, "inliers": 30, "ok": True, "reason": ""}


def flood(hub, key: str, kind: str, fields: dict[str, Any], seed: int, seq: int = 1,
          **options: Any) -> int:
    pub = declare_publisher(hub.session, f"{PREFIX}/{key}")
    for payload in payloads(kind, fields, N, seed=seed, seq=seq, **options):
        pub.put(payload)
    pub.undeclare()
    return N


def answered(hub, key: str, kind: str, send, seq: int, timeout: float = 60.0) -> None:
    expect(hub, key, kind, send, seq, timeout=timeout, prefix=PREFIX)


def put(hub, key: str, kind: str, seq: int, **fields: Any):
    return lambda: hub.put(f"{PREFIX}/{key}", encode(kind, seq=seq, **fields))


def accounted(hub, name: str, key: str, sent: int) -> None:
    """Every payload sent to ``key`` was taken, dropped or found foreign by ``name``."""
    full = f"{PREFIX}/{key}"

    def counts() -> dict[str, int]:
        return hub.stats(PREFIX, name)[full]

    assert wait_until(lambda: sum(counts().values()) >= sent, timeout=60.0), counts()
    assert counts()["dropped"] > sent // 3, counts()  # most mutations are malformed


def quiet(out: str) -> None:
    """A flood of bad payloads writes a few log lines, not one per payload."""
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) < 60, "\n".join(lines[:80])


FRAME_OPERATORS = [  # (operator, params, what it answers a frame with)
    ("watchdog", {}, "watchdog/obstacle", "topnav.Obstacle"),
    ("embedding", {}, "perception/embedding", "topnav.Embedding"),
]


@pytest.mark.parametrize("name,params,output,kind", FRAME_OPERATORS)
def test_frame_operators_survive_a_fuzzed_camera(hub, name, params, output, kind):
    proc = hub.start_operator(name, PREFIX, params)
    try:
        sent = flood(hub, "camera/rgbd", "topnav.RGBD", small_frame(), seed=1)
        accounted(hub, name, "camera/rgbd", sent)
        answered(hub, output, kind, put(hub, "camera/rgbd", "topnav.RGBD", 777,
                                        **small_frame()), seq=777)
        assert proc.poll() is None
    finally:
        out = stop(proc)
    quiet(out)


def test_policy_survives_fuzzed_registrations(hub):
    proc = hub.start_operator("policy", PREFIX, {})
    try:
        sent = flood(hub, "perception/registration", "topnav.Registration", REGISTRATION, 2)
        accounted(hub, "policy", "perception/registration", sent)
        answered(hub, "policy/action", "topnav.PolicyAction",
                 put(hub, "perception/registration", "topnav.Registration", 777,
                     **REGISTRATION), seq=777)
        assert proc.poll() is None
    finally:
        out = stop(proc)
    quiet(out)


def test_camera_survives_fuzzed_commands(hub):
    proc = hub.start_operator("camera", PREFIX, {"scene": "room", "heartbeat_s": 0.2})
    try:
        sent = flood(hub, "cmd/action", "topnav.Command",
                     {"action": "left", "source": "fuzz"}, 3)
        accounted(hub, "camera", "cmd/action", sent)
        frames: queue.Queue = queue.Queue()
        inbox = Inbox(hub.session, f"{PREFIX}/camera/rgbd", "topnav.RGBD",
                      on_message=frames.put)
        try:
            assert wait_until(lambda: not frames.empty(), timeout=30.0)
            current = inbox.latest["seq"]
            answered(hub, "camera/rgbd", "topnav.RGBD",
                     put(hub, "cmd/action", "topnav.Command", current, action="left",
                         source="fuzz"), seq=current + 1)
        finally:
            inbox.close()
        assert proc.poll() is None
    finally:
        out = stop(proc)
    quiet(out)


def test_registration_survives_fuzzed_frames_and_requests(hub, tmp_path: Path):
    tiny_map(tmp_path)
    served = hub.start_operator("map", PREFIX, {"path": str(tmp_path / "tiny map")})
    proc = hub.start_operator("registration", PREFIX, {"backend": "sift"})
    try:
        sent = flood(hub, "camera/rgbd", "topnav.RGBD", small_frame(), seed=4)
        accounted(hub, "registration", "camera/rgbd", sent)
        sent = flood(hub, "planner/keyframe", "topnav.Keyframe",
                     {"keyframe": 0, "memory": "tiny_map"}, seed=5)
        accounted(hub, "registration", "planner/keyframe", sent)
        frame = small_frame()

        def ask() -> None:
            hub.put(f"{PREFIX}/camera/rgbd", encode("topnav.RGBD", seq=777, **frame))
            hub.put(f"{PREFIX}/planner/keyframe", encode(
                "topnav.Keyframe", seq=777, keyframe=0, memory="tiny_map"))

        answered(hub, "perception/registration", "topnav.Registration", ask, seq=777,
                 timeout=120.0)
        # Asked again (a stale planner, a restarted policy that missed it): answered again.
        answered(hub, "perception/registration", "topnav.Registration", lambda: hub.put(
            f"{PREFIX}/planner/keyframe", encode("topnav.Keyframe", seq=777, keyframe=0,
                                                 memory="tiny_map")), seq=777, timeout=30.0)
        assert proc.poll() is None and served.poll() is None
    finally:
        out = stop(proc)
        stop(served)
    quiet(out)


def test_the_recorder_writes_a_fuzzed_flood_and_finalises(hub, tmp_path: Path):
    from topnav.transport.recording import summarize

    path = tmp_path / "fuzz.mcap"
    proc = hub.start_operator("recorder", PREFIX, {"out": str(path)})
    try:
        sent = flood(hub, "camera/rgbd", "topnav.RGBD", small_frame(), seed=6)
        time.sleep(1.0)
        assert proc.poll() is None
    finally:
        out = stop(proc, timeout=60.0)
    info = summarize(path)
    dropped = sum(__import__("json").loads(info["metadata"]["topnav.end"]["dropped"]).values())
    assert info["finalized"] and info["message_count"] + dropped == sent, out[-2000:]
    quiet(out)


def test_the_planner_survives_every_input_fuzzed(hub, tmp_path: Path):
    # The planner is localizing frame 0: it waits for that frame's embedding and obstacle
    # report. Each input gets its flood (whose valid messages are of other frames), then
    # messages of frame 0 that are well formed but wrong for this map (an embedding of
    # another length, keyframes it does not have); the planner is still waiting, and the
    # valid pair that follows gets its localization request.
    topo = tiny_map(tmp_path, side=SMALL)
    served = hub.start_operator("map", PREFIX, {"path": str(tmp_path / "tiny map")})
    planner = hub.start_operator("planner", PREFIX, {"goal": 4, "deadline_first_s": 0.2,
                                                    "stale_timeout_s": 600.0, "eps_nav": 0.84})
    asked: queue.Queue = queue.Queue()
    requests = Inbox(hub.session, f"{PREFIX}/planner/keyframe", "topnav.Keyframe",
                     on_message=asked.put)
    events = Inbox(hub.session, f"{PREFIX}/planner/event", "topnav.Event")
    try:
        hub.put(f"{PREFIX}/camera/rgbd", encode("topnav.RGBD", seq=0, **small_frame()))
        assert events.wait_for(0, timeout=30.0) is not None  # started on frame 0
        vector = topo.keyframes.embeddings[0]
        inputs = [
            ("camera/rgbd", "topnav.RGBD", small_frame()),
            ("perception/embedding", "topnav.Embedding", {"vector": vector, "model": "m"}),
            ("perception/registration", "topnav.Registration", REGISTRATION),
            ("perception/localization", "topnav.Localization", {
                "keyframes": np.array([0, 1]), "t": np.zeros((2, 3)),
                "q": np.tile(quat_from_matrix(np.eye(3)), (2, 1)), "rmse": np.zeros(2),
                "ok": np.array([True, False])}),
            ("policy/action", "topnav.PolicyAction", {
                "action": "forward", "probs": np.full(4, 0.25, np.float32),
                "classes": ["forward", "left", "right", "update"]}),
            ("watchdog/obstacle", "topnav.Obstacle", {"blocked": False, "nearest_m": 2.0}),
        ]
        for k, (key, kind, fields) in enumerate(inputs):
            sent = flood(hub, key, kind, fields, seed=10 + k, seq=3, odd_seqs=(5, 2**32))
            accounted(hub, "planner", key, sent)
        wrong = [("perception/embedding", encode("topnav.Embedding", seq=0, model="m",
                                                 vector=np.ones(3, np.float32))),
                 ("perception/localization", encode(
                     "topnav.Localization", seq=0, keyframes=np.array([10**9]),
                     t=np.zeros((1, 3)), q=quat_from_matrix(np.eye(3))[None],
                     rmse=np.zeros(1), ok=np.array([True]))),
                 ("perception/registration", encode("topnav.Registration", seq=0,
                                                    **{**REGISTRATION, "keyframe": 10**9}))]
        for key, payload in wrong:
            hub.put(f"{PREFIX}/{key}", payload)
        hub.put(f"{PREFIX}/watchdog/obstacle", encode(
            "topnav.Obstacle", seq=0, blocked=False, nearest_m=2.0))
        time.sleep(1.0)
        assert asked.empty() and planner.poll() is None  # still waiting for an embedding
        hub.put(f"{PREFIX}/perception/embedding", encode(
            "topnav.Embedding", seq=0, vector=vector, model="m"))
        assert wait_until(lambda: not asked.empty(), timeout=30.0)
        request = asked.get()
        assert request["seq"] == 0 and request["candidates"]
        assert planner.poll() is None
    finally:
        requests.close()
        events.close()
        out = stop(planner)
        stop(served)
    quiet(out)


def test_the_expert_survives_fuzzed_frames(hub):
    proc = hub.start_operator("expert", PREFIX, {"scene": "room", "route": "left"})
    try:
        sent = flood(hub, "camera/rgbd", "topnav.RGBD", small_frame(), seed=20)
        accounted(hub, "expert", "camera/rgbd", sent)
        with __import__("topnav.sim", fromlist=["make_env"]).make_env("room") as env:
            start = env.routes["left"].start
        frame = {**small_frame(), "pose_gt": np.array(start, float)}
        answered(hub, "cmd/action", "topnav.Command",
                 put(hub, "camera/rgbd", "topnav.RGBD", 777, **frame), seq=777)
        assert proc.poll() is None
    finally:
        out = stop(proc)
    quiet(out)


def test_the_map_operator_survives_fuzzed_queries(hub, tmp_path: Path):
    # Its input is queries: 10,000 selectors with ids that are not numbers, do not exist, or
    # name other maps; each is answered (an error reply) or matches nothing, and the map still
    # serves its keyframes after.
    from topnav.transport.bus import fetch

    tiny_map(tmp_path)
    proc = hub.start_operator("map", PREFIX, {"path": str(tmp_path / "tiny map")})
    rng = np.random.default_rng(30)
    junk = ["-1", "x", "1e9", "5", str(10**30), "0x1", "..", "%00", "é"]
    try:
        for k in range(N):
            what = junk[k % len(junk)] if k % 3 else str(int(rng.integers(5, 2**62)))
            for reply in hub.session.get(f"{PREFIX}/map/tiny_map/keyframe/{what}",
                                         timeout=2.0):
                assert reply.ok is None  # an error reply, never a keyframe
        key = fetch(hub.session, f"{PREFIX}/map/tiny_map/keyframe/3", "topnav.KeyframeData")
        assert key["rgb"].shape == (8, 8, 3) and proc.poll() is None
    finally:
        out = stop(proc)
    quiet(out)
