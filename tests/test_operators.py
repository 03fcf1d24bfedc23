"""Each operator as its own process over real Zenoh: malformed input is dropped and
counted, and the operator keeps answering good input."""

from __future__ import annotations

import ast
import queue
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import networkx as nx
import numpy as np
import pytest
from conftest import stop, wait_until

from topnav.mapping.memory import VisualMemory
from topnav.mapping.topomap import TopologicalMap
from topnav.navigation.policy import PolicyMLP
from topnav.navigation.routing import graph_from_edges
from topnav.params import IMAGE_SIZE
from topnav.sim import intrinsics, make_env
from topnav.transport.bus import Inbox, MessageError, declare_publisher, encode, fetch, map_name

ROOT = Path(__file__).resolve().parents[1]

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
    # Blocking, as the operators publish: a dropped frame would make the counts flaky.
    pub = declare_publisher(hub.session, f"{PREFIX}/{key}", history=False)
    for payload in [*MALFORMED, bad_frame]:
        pub.put(payload)
    return len(MALFORMED) + 1


def expect(hub, key: str, kind: str, send, seq: int, timeout: float = 60.0,
           prefix: str = PREFIX) -> dict:
    """Call ``send()`` until a ``kind`` message with ``seq`` arrives on ``prefix/key``."""
    got: queue.Queue = queue.Queue()
    inbox = Inbox(hub.session, f"{prefix}/{key}", kind, on_message=got.put)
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
    return lambda: hub.put(f"{PREFIX}/{key}", payload)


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
    model = PolicyMLP(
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


def test_a_camera_nobody_answers_stops_resending_its_frame(hub):
    # A run whose planner has ended: the frame is re-sent for resend_for_s, then the bus (and
    # the recording) stays quiet.
    frames: queue.Queue = queue.Queue()
    inbox = Inbox(hub.session, f"{PREFIX}/camera/rgbd", "topnav.RGBD", on_message=frames.put)
    proc = hub.start_operator("camera", PREFIX, {"scene": "room", "heartbeat_s": 0.1,
                                                 "resend_for_s": 1.0})
    try:
        frames.get(timeout=30)
        time.sleep(1.5)
        resent = frames.qsize()
        time.sleep(1.5)
        assert 3 <= resent <= 11 and frames.qsize() == resent  # then nothing more
    finally:
        stop(proc)
        inbox.close()


def test_registration_serves_keyframe_requests_and_drops_malformed(hub, frame):
    def on_query(query):
        if not str(query.key_expr).endswith("/0"):
            query.reply_err(b"no such keyframe")
            return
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
        # A keyframe that is not served (used to kill the operator), then a good request.
        hub.put(f"{PREFIX}/camera/rgbd", rgbd(frame, 8))
        hub.put(f"{PREFIX}/planner/keyframe", encode(
            "topnav.Keyframe", seq=8, keyframe=7, memory="test"))
        hub.put(f"{PREFIX}/camera/rgbd", rgbd(frame, 9))
        expect(hub, "perception/registration", "topnav.Registration",
               put(hub, "planner/keyframe", encode("topnav.Keyframe", seq=9, keyframe=0,
                                                   memory="test")), seq=9)
        reg = [m for m in list(got.queue) if m["seq"] == 9][0]
        # The frame against itself: identity, exactly enough.
        assert reg["ok"] and np.linalg.norm(reg["t"]) < 1e-3 and reg["q"][0] > 0.9999
        # Its inlier matches for a viewer: pixels of the frame, each at itself in the keyframe.
        uv = reg["inliers_uv"]
        assert 8 <= len(uv) <= min(100, reg["inliers"]) and uv.shape[1] == 4
        assert np.all((uv >= 0) & (uv < 256)) and np.allclose(uv[:, :2], uv[:, 2:], atol=1.0)
        stats = hub.stats(PREFIX, "registration")[f"{PREFIX}/planner/keyframe"]
        assert stats["dropped"] == sent
    finally:
        stop(proc)
        inbox.close()
        queryable.undeclare()


def tiny_map(tmp_path: Path, n: int = 5, side: int = 8) -> TopologicalMap:
    """A saved map of ``n`` keyframes of a ``side`` x ``side`` sim camera (a planner given
    frames of another camera stops) with edges in a deliberate, unsorted order."""
    rng = np.random.default_rng(3)
    emb = rng.normal(size=(n, 16)).astype(np.float32)
    keyframes = VisualMemory(
        rgb=rng.integers(0, 255, size=(n, side, side, 3), dtype=np.uint8),
        depth=np.ones((n, side, side), np.float32), K_cam=intrinsics(side),
        embeddings=emb / np.linalg.norm(emb, axis=1, keepdims=True),
        frame_indices=np.arange(n), poses_gt=np.array([[0.5 * i, 0.0, 0.0] for i in range(n)]))
    G = nx.DiGraph(memories=[{"source": "a", "first_node": 0, "last_node": 2},
                             {"source": "b", "first_node": 3, "last_node": n - 1}])
    G.add_nodes_from(range(n), memory=0)
    for u, v in ((0, 3), (0, 1), (1, 2), (3, 4), (2, 4)):
        G.add_edge(u, v, kind="teach", similarity=0.9)
    topo = TopologicalMap(G, keyframes)
    topo.save(tmp_path / "tiny map")
    return topo


def test_map_operator_serves_the_graph_and_each_keyframe(hub, tmp_path: Path):
    topo = tiny_map(tmp_path)
    name = map_name(str(tmp_path / "tiny map"))
    assert name == "tiny_map"
    proc = hub.start_operator("map", PREFIX, {"path": str(tmp_path / "tiny map")})
    try:
        graph = None

        def served() -> bool:
            nonlocal graph
            try:
                graph = fetch(hub.session, f"{PREFIX}/map/{name}/graph", "topnav.MapGraph",
                              timeout=1.0)
            except MessageError:
                return False
            return True

        assert wait_until(served, timeout=30, interval=0.2)
        assert graph["layout"] == "graph" and graph["name"] == name
        np.testing.assert_array_equal(graph["embeddings"], topo.keyframes.embeddings)
        # Rebuilt in the map's edge order, Dijkstra breaks its ties as on the map itself.
        G = graph_from_edges(len(graph["embeddings"]), graph["edges"], graph["memories"])
        assert [list(G.adj[u]) for u in G] == [list(topo.graph.adj[u]) for u in topo.graph]
        assert G.graph["memories"] == [{"first_node": 0, "last_node": 2},
                                       {"first_node": 3, "last_node": 4}]
        key = fetch(hub.session, f"{PREFIX}/map/{name}/keyframe/2", "topnav.KeyframeData")
        np.testing.assert_array_equal(key["rgb"], topo.keyframes.rgb[2])
        with pytest.raises(MessageError, match="no keyframe '9' in map 'tiny_map'"):
            fetch(hub.session, f"{PREFIX}/map/{name}/keyframe/9", "topnav.KeyframeData")
        assert "poses_gt" not in graph  # ground truth stays with the files
    finally:
        stop(proc)
    # A map folder served as one route (a repeat over a map of one traversal): no edges.
    proc = hub.start_operator("map", PREFIX, {"path": str(tmp_path / "tiny map"),
                                              "name": "as_route", "route": True})
    try:
        graph = fetch(hub.session, f"{PREFIX}/map/as_route/graph", "topnav.MapGraph",
                      timeout=10.0)
        assert graph["layout"] == "route" and graph["edges"].shape == (0, 2)
        assert graph["memories"] is None
    finally:
        stop(proc)


def test_graph_from_edges_refuses_an_edge_outside_the_nodes():
    with pytest.raises(ValueError, match="edge 1 -> 7: expected two different node ids in 0..2"):
        graph_from_edges(3, np.array([[0, 1], [1, 7]]))


def test_expert_labels_each_frame_against_the_keyframe_the_planner_asks_for(hub, frame,
                                                                            tmp_path: Path):
    from topnav.sim import retrace_action

    topo = tiny_map(tmp_path)
    proc = hub.start_operator("expert", PREFIX, {"memory": str(tmp_path / "tiny map")})
    try:
        got: queue.Queue = queue.Queue()
        inbox = Inbox(hub.session, f"{PREFIX}/expert/label", "topnav.Label",
                      on_message=got.put)
        try:
            hub.put(f"{PREFIX}/camera/rgbd", rgbd(frame, 4))
            expect(hub, "expert/label", "topnav.Label",
                   put(hub, "planner/keyframe", encode("topnav.Keyframe", seq=4, keyframe=3,
                                                       memory="tiny_map")), seq=4)
            label = [m for m in list(got.queue) if m["seq"] == 4][0]
        finally:
            inbox.close()
        assert label["source"] == "expert"
        assert label["action"] == retrace_action(frame["pose_gt"], topo.keyframes.poses_gt[3])
    finally:
        stop(proc)


def test_the_planner_needs_no_simulator():
    # The planner decides; ground truth reaches it only as the expert's labels. Neither its
    # module (function-level imports included) nor what it loads to decide imports the sim.
    tree = ast.parse((ROOT / "operators" / "planner.py").read_text())
    imported = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import)
                for alias in node.names}
    imported |= {node.module for node in ast.walk(tree)
                 if isinstance(node, ast.ImportFrom) and node.module}
    assert not {m for m in imported if m.startswith(("topnav.sim", "pybullet", "sim"))}
    code = ("import sys, topnav.operators.planner as p, topnav.navigation.mission, "
            "topnav.perception.registration, topnav.navigation.retrace, "
            "topnav.navigation.policy, topnav.navigation.routing\n"
            "print(sorted(m for m in sys.modules if m.startswith(('topnav.sim', 'pybullet'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120)
    assert out.stdout.strip() == "[]"


def test_a_far_off_seq_and_a_flood_of_bad_payloads_wedge_nothing(hub, frame):
    # One valid frame with seq 10**12 used to make every later frame look old to the
    # watchdog (alive, answering nothing); 300 bad payloads used to write 300 log lines.
    proc = hub.start_operator("watchdog", PREFIX, {})
    try:
        expect(hub, "watchdog/obstacle", "topnav.Obstacle",
               put(hub, "camera/rgbd", rgbd(frame, 10**12)), seq=10**12)
        pub = declare_publisher(hub.session, f"{PREFIX}/camera/rgbd", history=False)
        for k in range(300):
            pub.put(MALFORMED[k % len(MALFORMED)])
        expect(hub, "watchdog/obstacle", "topnav.Obstacle",
               put(hub, "camera/rgbd", rgbd(frame, 6)), seq=6)
        assert hub.stats(PREFIX, "watchdog")[f"{PREFIX}/camera/rgbd"]["dropped"] == 300
    finally:
        out = stop(proc)
    assert out.count("dropped message") == 1, out


def test_an_operator_takes_only_its_runs_frames_and_one_elsewhere_answers_any(hub, frame):
    # Under a launcher (run id "ours"): frames of another run, or of none (a recording
    # played into the bus, a second camera), are counted as foreign and never answered.
    # Started without one (another machine's operators): it answers each frame in its run.
    replies: queue.Queue = queue.Queue()
    inbox = Inbox(hub.session, f"{PREFIX}/watchdog/obstacle", "topnav.Obstacle",
                  on_message=replies.put)
    ours = hub.start_operator("watchdog", PREFIX, {}, run="ours")
    try:
        pub = declare_publisher(hub.session, f"{PREFIX}/camera/rgbd", history=False)
        for seq in range(3):
            pub.put(encode("topnav.RGBD", seq=seq, run="theirs", blocked=False, **frame))
        pub.put(encode("topnav.RGBD", seq=3, blocked=False, **frame))
        expect(hub, "watchdog/obstacle", "topnav.Obstacle",
               put(hub, "camera/rgbd", encode("topnav.RGBD", seq=4, run="ours", blocked=False,
                                              **frame)), seq=4)
        key = f"{PREFIX}/camera/rgbd"
        assert wait_until(lambda: hub.stats(PREFIX, "watchdog")[key]["foreign"] == 4, 10.0)
        assert hub.stats(PREFIX, "watchdog")[key]["dropped"] == 0
        answered = list(replies.queue)
        assert {m["seq"] for m in answered} == {4} and {m["run"] for m in answered} == {"ours"}
    finally:
        stop(ours)
    anyone = hub.start_operator("watchdog", PREFIX, {})
    try:
        expect(hub, "watchdog/obstacle", "topnav.Obstacle",
               put(hub, "camera/rgbd", encode("topnav.RGBD", seq=7, run="theirs",
                                              blocked=False, **frame)), seq=7)
        assert {m["run"] for m in list(replies.queue) if m["seq"] == 7} == {"theirs"}
    finally:
        stop(anyone)
        inbox.close()


def test_a_planner_that_stops_short_exits_non_zero(hub, tmp_path: Path):
    # Exit 0 would tell the supervisor the job is done; a stop is not.
    tiny_map(tmp_path)
    served = hub.start_operator("map", PREFIX, {"path": str(tmp_path / "tiny map")})
    try:
        planner = hub.start_operator("planner", PREFIX, {"goal": 4, "startup_timeout_s": 2.0})
        planner.wait(timeout=60)
        assert planner.returncode == 3, planner.communicate()[0][-2000:]
    finally:
        stop(served)


def watch_planner(hub) -> tuple[queue.Queue, queue.Queue, list[Inbox]]:
    """The planner's events, and what it says (("keyframe" | "command", message)) in order."""
    events: queue.Queue = queue.Queue()
    said: queue.Queue = queue.Queue()
    inboxes = [Inbox(hub.session, f"{PREFIX}/planner/event", "topnav.Event",
                     on_message=events.put),
               Inbox(hub.session, f"{PREFIX}/planner/keyframe", "topnav.Keyframe",
                     on_message=lambda m: said.put(("keyframe", m))),
               Inbox(hub.session, f"{PREFIX}/cmd/action", "topnav.Command",
                     on_message=lambda m: said.put(("command", m)))]
    return events, said, inboxes


def test_a_late_input_holds_the_planner_still_until_it_comes(hub, frame, tmp_path: Path):
    # The watchdog's report of frame 0 is late: the planner says so (stale), sends neither a
    # request nor a command, asks again, and goes on by itself once the report comes.
    topo = tiny_map(tmp_path, side=IMAGE_SIZE)
    events, said, inboxes = watch_planner(hub)
    served = hub.start_operator("map", PREFIX, {"path": str(tmp_path / "tiny map")})
    # Frame 0 is the planner's first wait: deadline_first_s is its deadline.
    planner = hub.start_operator("planner", PREFIX, {"goal": 4, "deadline_first_s": 0.2,
                                                    "stale_timeout_s": 30.0, "eps_nav": 0.84})
    try:
        hub.put(f"{PREFIX}/camera/rgbd", rgbd(frame, 0))
        hub.put(f"{PREFIX}/perception/embedding", encode(
            "topnav.Embedding", seq=0, vector=topo.keyframes.embeddings[0], model="test"))

        def seen(what: str) -> dict | None:
            while not events.empty():
                ev = events.get()
                if ev["event"] == what:
                    return ev
            return None

        stale: list[dict] = []
        assert wait_until(lambda: stale.append(seen("stale")) or stale[-1] is not None, 30.0)
        assert stale[-1]["detail"]["inputs"] == ["obstacle"]
        assert stale[-1]["detail"]["deadline_s"] == 0.2  # the one missed, nothing measured yet
        assert stale[-1]["detail"]["median_s"] is None
        time.sleep(1.0)  # five deadlines: still nothing asked, nothing driven
        assert said.empty() and planner.poll() is None
        hub.put(f"{PREFIX}/watchdog/obstacle", encode(
            "topnav.Obstacle", seq=0, blocked=False, nearest_m=2.0))
        assert wait_until(lambda: seen("resumed") is not None, 30.0)
        assert wait_until(lambda: not said.empty(), 30.0)
        what, msg = said.get()
        assert what == "keyframe" and msg["seq"] == 0 and msg["candidates"]  # localizing
    finally:
        stop(planner)
        stop(served)
        for inbox in inboxes:
            inbox.close()


def test_a_black_frame_holds_the_planner_still_and_a_good_one_goes_on(hub, frame,
                                                                       tmp_path: Path):
    topo = tiny_map(tmp_path, side=IMAGE_SIZE)
    events, said, inboxes = watch_planner(hub)
    served = hub.start_operator("map", PREFIX, {"path": str(tmp_path / "tiny map")})
    planner = hub.start_operator("planner", PREFIX, {"goal": 4, "eps_nav": 0.84})
    vector = topo.keyframes.embeddings[0]

    def send(seq: int, rgb: np.ndarray, action: str) -> None:
        hub.put(f"{PREFIX}/camera/rgbd", encode(
            "topnav.RGBD", seq=seq, blocked=False, action=action, **{**frame, "rgb": rgb}))
        hub.put(f"{PREFIX}/perception/embedding", encode(
            "topnav.Embedding", seq=seq, vector=vector, model="test"))
        hub.put(f"{PREFIX}/watchdog/obstacle", encode(
            "topnav.Obstacle", seq=seq, blocked=False, nearest_m=2.0))

    try:
        send(0, np.zeros_like(frame["rgb"]), "reset")
        assert wait_until(lambda: not said.empty(), 30.0)
        what, msg = said.get()
        assert (what, msg["seq"], msg["action"]) == ("command", 0, "update")  # no motion
        names = [e["event"] for e in list(events.queue)]
        assert "sensor_fault" in names
        send(1, frame["rgb"], "update")
        assert wait_until(lambda: not said.empty(), 30.0)
        what, msg = said.get()
        assert what == "keyframe" and msg["seq"] == 1 and msg["candidates"]  # localizing
        assert wait_until(lambda: "resumed" in [e["event"] for e in list(events.queue)], 10.0)
    finally:
        stop(planner)
        stop(served)
        for inbox in inboxes:
            inbox.close()



def test_a_planner_stops_at_start_on_a_camera_other_than_the_maps(hub, frame, tmp_path: Path):
    # The map's keyframes are of an 8 x 8 camera, the frame of the sim's 256 x 256 one.
    tiny_map(tmp_path)
    events, said, inboxes = watch_planner(hub)
    served = hub.start_operator("map", PREFIX, {"path": str(tmp_path / "tiny map")})
    planner = allowed = None
    try:
        planner = hub.start_operator("planner", PREFIX, {"goal": 4})
        hub.put(f"{PREFIX}/camera/rgbd", rgbd(frame, 0))
        planner.wait(timeout=60)
        assert planner.returncode == 3, planner.communicate()[0][-2000:]
        stopped = [e["detail"] for e in list(events.queue) if e["event"] == "stopped"]
        assert len(stopped) == 1 and stopped[0]["cause"] == "camera_change"
        assert "256x256" in stopped[0]["reason"] and "is not the map's 8x8" in stopped[0]["reason"]
        assert said.empty()  # no request, no motion
        allowed = hub.start_operator("planner", PREFIX, {"goal": 4, "allow_camera_change": True,
                                                        "eps_nav": 0.84})
        hub.put(f"{PREFIX}/camera/rgbd", rgbd(frame, 0))
        assert wait_until(lambda: any(e["event"] == "started" for e in list(events.queue)), 30)
        started = next(e["detail"] for e in list(events.queue) if e["event"] == "started")
        assert started["camera_change"] == stopped[0]["reason"]
        assert allowed.poll() is None
    finally:
        for proc in (planner, allowed, served):
            if proc is not None:
                stop(proc)
        for inbox in inboxes:
            inbox.close()

def test_a_planner_takes_the_eps_nav_of_the_embedder_its_embeddings_name(hub, frame,
                                                                         tmp_path: Path):
    # The paper's 0.84 is ResNet50's; EfficientNet-Lite0's cosines are compressed (0.75).
    topo = tiny_map(tmp_path, side=IMAGE_SIZE)
    events, said, inboxes = watch_planner(hub)
    served = hub.start_operator("map", PREFIX, {"path": str(tmp_path / "tiny map")})
    planner = other = None
    try:
        for model, wanted in (("efficientnet-lite0", 0.75), ("resnet50", 0.84)):
            planner = hub.start_operator("planner", PREFIX, {"goal": 4})
            hub.put(f"{PREFIX}/camera/rgbd", rgbd(frame, 0))
            hub.put(f"{PREFIX}/perception/embedding", encode(
                "topnav.Embedding", seq=0, vector=topo.keyframes.embeddings[0], model=model))
            assert wait_until(lambda: any(e["event"] == "started" for e in list(events.queue)),
                              30)
            started = next(e["detail"] for e in list(events.queue) if e["event"] == "started")
            assert started["eps_nav"] == wanted, model
            stop(planner)
            planner = None
            while not events.empty():
                events.get()
        other = hub.start_operator("planner", PREFIX, {"goal": 4})
        hub.put(f"{PREFIX}/camera/rgbd", rgbd(frame, 0))
        hub.put(f"{PREFIX}/perception/embedding", encode(
            "topnav.Embedding", seq=0, vector=topo.keyframes.embeddings[0], model="my-net"))
        other.wait(timeout=60)
        assert other.returncode == 3, other.communicate()[0][-2000:]
        stopped = [e["detail"]["reason"] for e in list(events.queue) if e["event"] == "stopped"]
        assert any("'my-net'" in r and "eps_nav" in r for r in stopped), stopped
    finally:
        for proc in (planner, other, served):
            if proc is not None:
                stop(proc)
        for inbox in inboxes:
            inbox.close()


def test_a_planner_refuses_to_start_a_map_on_a_first_keyframe(hub, tmp_path: Path):
    # localize false follows a memory from its first keyframe; a map has none (it was a
    # traceback from the mission's constructor).
    tiny_map(tmp_path)
    served = hub.start_operator("map", PREFIX, {"path": str(tmp_path / "tiny map")})
    try:
        out = subprocess.run(
            [sys.executable, "-m", "topnav.operators.planner", "--endpoint", hub.endpoint,
             "--prefix", PREFIX, "--params", '{"goal": 4, "localize": false}'],
            capture_output=True, text=True, timeout=120)
    finally:
        stop(served)
    assert out.returncode != 0 and "Traceback" not in out.stderr
    assert "localize false starts on a memory's first keyframe" in out.stderr


def test_requests_keep_the_newest_and_answer_a_repeat_once_more():
    from topnav.transport.runtime import Requests

    dropped: list[int] = []
    reqs = Requests(2, on_overflow=dropped.append)
    ask = [{"seq": s, "memory": "m", "keyframe": 0, "candidates": None} for s in range(3)]
    for r in [*ask, ask[2]]:  # the repeat of a pending request is not queued
        reqs.add(r)
    assert dropped == [2]
    first, more = reqs.next(0.0)
    assert first["seq"] == 1 and more
    reqs.add(ask[1])  # being answered: not queued again
    reqs.answered(first, "perception/registration", b"answer")
    second, more = reqs.next(0.0)
    assert second["seq"] == 2 and not more and reqs.next(0.0) == (None, False)
    reqs.add(ask[1])  # answered already: queued, and its answer is kept to send again
    again, _ = reqs.next(0.0)
    assert reqs.answer_of(again) == ("perception/registration", b"answer")
