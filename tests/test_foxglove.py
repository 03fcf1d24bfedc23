"""What the robot sees, in Foxglove (topnav.viewers.foxglove_view): `topnav view` on a real teach
and navigate run, read by a client speaking the Foxglove WebSocket protocol; `topnav export
--foxglove` read back by the official MCAP reader; `topnav play --foxglove` seeking."""

from __future__ import annotations

import contextlib
import json
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from conftest import free_endpoint, free_port, project_flow, wait_until
from mcap.reader import make_reader
from websockets.sync.client import connect

from topnav.tasks import build_map, navigate, teach
from topnav.transport.recording import recorded_frames, summarize

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "navigator.npz"
SUBPROTOCOL = "foxglove.sdk.v1"  # the 0.30 SDK's server refuses the older foxglove.websocket.v1
SIDE = 256
OBSTACLE = (3.75, 0.9, 0.3)  # in the room, away from the taught route

# Field numbers of the Foxglove protobuf schemas read here.
RAW_IMAGE = {"width": 2, "height": 3, "encoding": 4, "step": 5, "data": 6, "frame_id": 7}
SCENE_UPDATE_ENTITIES, SCENE_ENTITY_ID = 2, 3
LOG_MESSAGE = 3
FRAME_TRANSFORMS, CHILD_FRAME = 1, 3


def proto_fields(data: bytes) -> dict[int, list]:
    """A protobuf message's fields by number (varints and fixed32 as ints, the rest bytes)."""

    def varint(i: int) -> tuple[int, int]:
        value = shift = 0
        while True:
            byte = data[i]
            i += 1
            value |= (byte & 0x7F) << shift
            shift += 7
            if byte < 0x80:
                return value, i

    out: dict[int, list] = {}
    i = 0
    while i < len(data):
        key, i = varint(i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = varint(i)
        elif wire == 2:
            n, i = varint(i)
            value, i = data[i:i + n], i + n
        elif wire == 5:
            value, i = struct.unpack_from("<I", data, i)[0], i + 4
        elif wire == 1:
            value, i = struct.unpack_from("<Q", data, i)[0], i + 8
        else:
            raise ValueError(f"wire type {wire}")
        out.setdefault(number, []).append(value)
    return out


def entity_ids(scene_update: bytes) -> set[str]:
    return {proto_fields(e)[SCENE_ENTITY_ID][0].decode()
            for e in proto_fields(scene_update).get(SCENE_UPDATE_ENTITIES, [])}


class FoxgloveClient:
    """A client of the Foxglove WebSocket protocol: channels from ``advertise``, subscriptions,
    and every message received per topic (on a thread of its own)."""

    def __init__(self, port: int, timeout: float = 30.0) -> None:
        deadline = time.monotonic() + timeout
        # Entered as a context manager, as websockets (17.1 on) asks; left in close().
        self._connection = contextlib.ExitStack()
        while True:
            try:
                self.ws = self._connection.enter_context(connect(
                    f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None))
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        self.server_info: dict = {}
        self.channels: dict[str, dict] = {}
        self.messages: dict[str, list[tuple[int, bytes]]] = {}
        self.states: list[tuple[int, int, float, bool, str]] = []
        self._topic_of: dict[int, str] = {}
        self._next_id = 1
        self._thread = threading.Thread(target=self._receive, daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        try:
            while True:
                m = self.ws.recv()
                if isinstance(m, str):
                    doc = json.loads(m)
                    if doc["op"] == "serverInfo":
                        self.server_info = doc
                    elif doc["op"] == "advertise":
                        self.channels.update({c["topic"]: c for c in doc["channels"]})
                elif m[0] == 0x01:  # message data: subscription id, log time, payload
                    sub, stamp = struct.unpack_from("<IQ", m, 1)
                    self.messages.setdefault(self._topic_of[sub], []).append((stamp, m[13:]))
                elif m[0] == 0x05:  # playback state
                    status, now, speed, seeked, n = struct.unpack_from("<BQfBI", m, 1)
                    self.states.append((status, now, speed, bool(seeked), m[19:19 + n].decode()))
        except Exception:  # the server went away: the test's waits say what is missing
            return

    def subscribe(self, topic: str, timeout: float = 30.0) -> None:
        assert wait_until(lambda: topic in self.channels, timeout), sorted(self.channels)
        sub, self._next_id = self._next_id, self._next_id + 1
        self._topic_of[sub] = topic
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": sub, "channelId": self.channels[topic]["id"]}]}))

    def control(self, play: bool, speed: float, seek_ns: int | None, request: str) -> None:
        rid = request.encode()
        self.ws.send(bytes([0x03]) + struct.pack("<BfBQI", 0 if play else 1, speed,
                                                 seek_ns is not None, seek_ns or 0, len(rid))
                     + rid)

    def close(self) -> None:
        self._connection.close()
        self._thread.join(timeout=5)


def topnav_process(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "topnav", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def stop(proc: subprocess.Popen) -> str:
    proc.terminate()
    out, _ = proc.communicate(timeout=20)
    return out


def port_open(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


@pytest.fixture(scope="module")
def flow():
    return project_flow({
        "zenoh.endpoint": free_endpoint(), "registration.backend": "sift",
        "policy.model": str(MODEL)})


@pytest.fixture(scope="module")
def live(flow, tmp_path_factory) -> dict:
    """A short teach of the room, a map of it and a short navigation on it, all watched by
    `topnav view` and a Foxglove client subscribed to the colour image and the map."""
    out = tmp_path_factory.mktemp("foxglove")
    hub_port = int(flow.endpoint.rsplit(":", 1)[1])
    taught: dict = {}
    teaching = threading.Thread(target=lambda: taught.update(
        teach(flow, "room", "left", out / "teach.mcap")), daemon=True)
    teaching.start()
    # The view connects once the launcher's hub listens, before the camera's first frame
    # (the camera waits for the recorder and the expert to start).
    assert wait_until(lambda: port_open(hub_port), 60, 0.05)
    ws_port = free_port()
    view = topnav_process("view", "--endpoint", flow.endpoint, "--prefix", flow.prefix,
                          "--port", str(ws_port))
    try:
        client = FoxgloveClient(ws_port)
        client.subscribe("/camera/color")
        client.subscribe("/map")
        teaching.join(timeout=300)
        frames_seen = len(client.messages.get("/camera/color", []))
        recording = Path(taught["recording"])
        nodes = build_map([recording], out / "map", eps_select=0.94, backend="sift")["nodes"]
        start = next(recorded_frames(recording))["pose_gt"]
        nav = navigate(flow, "room", out / "map", goal=nodes - 1, start=tuple(start),
                       max_steps=20, recording=out / "navigate.mcap",
                       edits={"obstacles": [list(OBSTACLE)]})
        assert wait_until(lambda: "/map" in client.messages, 10)
        return {"client": client, "frames_seen": frames_seen, "navigate": nav,
                "navigate_recording": out / "navigate.mcap", "out": out}
    finally:
        print(stop(view))


def test_the_live_view_shows_the_camera_image_of_a_teach_run(live) -> None:
    assert live["frames_seen"] >= 1
    _stamp, payload = live["client"].messages["/camera/color"][0]
    image = proto_fields(payload)
    assert image[RAW_IMAGE["width"]] == [SIDE] and image[RAW_IMAGE["height"]] == [SIDE]
    assert image[RAW_IMAGE["encoding"]] == [b"rgb8"]
    assert image[RAW_IMAGE["step"]] == [SIDE * 3]
    assert len(image[RAW_IMAGE["data"]][0]) == SIDE * SIDE * 3
    assert image[RAW_IMAGE["frame_id"]] == [b"camera"]


def test_the_live_view_draws_the_map_of_a_navigate_run(live) -> None:
    updates = [entity_ids(p) for _t, p in live["client"].messages["/map"]]
    assert {"map/nodes", "map/edges", "map/path", "map/removed_edges"} <= set().union(*updates)


def test_export_writes_foxglove_channels_and_keeps_every_raw_one(live, tmp_path) -> None:
    src = live["navigate_recording"]
    out = tmp_path / "foxglove.mcap"
    done = subprocess.run([sys.executable, "-m", "topnav", "export", str(src), "--foxglove",
                           str(out), "--json"], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["map"] == "map"
    assert not (tmp_path / "foxglove.mcap.part").exists()
    with open(out, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = summary.statistics.channel_message_counts
        schema_of = {c.topic: summary.schemas[c.schema_id].name if c.schema_id else ""
                     for c in summary.channels.values()}
        by_topic = {c.topic: counts.get(c.id, 0) for c in summary.channels.values()}
        first: dict[str, bytes] = {}
        for _schema, channel, message in reader.iter_messages():
            first.setdefault(channel.topic, message.data)
    for topic, schema in {"/camera/color": "foxglove.RawImage",
                          "/camera/depth": "foxglove.RawImage",
                          "/tf": "foxglove.FrameTransforms", "/map": "foxglove.SceneUpdate",
                          "/events": "foxglove.Log",
                          "/obstacles": "foxglove.SceneUpdate"}.items():
        assert schema_of[topic] == schema and by_topic[topic] > 0, topic
    depth = proto_fields(first["/camera/depth"])
    assert depth[RAW_IMAGE["encoding"]] == [b"32FC1"]
    assert len(depth[RAW_IMAGE["data"]][0]) == SIDE * SIDE * 4
    children = {proto_fields(t)[CHILD_FRAME][0] for t in
                proto_fields(first["/tf"])[FRAME_TRANSFORMS]}
    assert children == {b"camera", b"base_link"}
    assert "map/nodes" in entity_ids(first["/map"])
    assert b"started" in proto_fields(first["/events"])[LOG_MESSAGE][0]
    layout = json.loads((ROOT / "docs" / "foxglove-layout.json").read_text())
    panels = layout["configById"].values()
    shown = {p["imageMode"][k] for p in panels if "imageMode" in p
             for k in ("imageTopic", "calibrationTopic")}
    shown |= {path["value"].split(".")[0] for p in panels for path in p.get("paths", [])}
    shown |= {p["topicToRender"] for p in panels if "topicToRender" in p}
    shown |= {t for p in panels for t in p.get("topics", {})}
    assert shown <= set(by_topic), shown - set(by_topic)  # the shipped layout shows our topics
    recorded = {c["topic"]: c["message_count"] for c in summarize(src)["channels"]}
    assert {t: by_topic[t] for t in recorded} == recorded
    assert all(schema_of[t].startswith("topnav.") for t in recorded)


def test_export_of_a_file_that_is_not_mcap_says_so_in_one_line(tmp_path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file")
    done = subprocess.run([sys.executable, "-m", "topnav", "export", str(bad), "--foxglove",
                           str(tmp_path / "out.mcap")], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and str(bad) in done.stderr
    assert "not an MCAP file" in done.stderr and not (tmp_path / "out.mcap").exists()


def test_play_foxglove_seeks_to_the_requested_time(live) -> None:
    src = live["navigate_recording"]
    info = summarize(src)
    first, last = info["first_stamp_ns"], info["last_stamp_ns"]
    frame_times = sorted(t for t in (m.log_time for m in _messages(src, "camera/rgbd")))
    port = free_port()
    player = topnav_process("play", str(src), "--foxglove", "--port", str(port))
    try:
        client = FoxgloveClient(port)
        assert wait_until(lambda: client.server_info, 10)
        assert "playbackControl" in client.server_info["capabilities"]
        client.subscribe("/camera/color")
        target = first + (last - first) // 2
        client.control(play=False, speed=1.0, seek_ns=target, request="seek-1")
        assert wait_until(lambda: any(s[4] == "seek-1" for s in client.states), 10)
        status, now, _speed, seeked, _rid = next(s for s in client.states if s[4] == "seek-1")
        assert (status, now, seeked) == (1, target, True)  # paused, at the target, a seek
        # A paused seek shows the newest frame at or before the target.
        assert wait_until(lambda: client.messages.get("/camera/color"), 10)
        shown = client.messages["/camera/color"][-1][0]
        assert shown == max(t for t in frame_times if t <= target)
        client.control(play=True, speed=4.0, seek_ns=None, request="play-1")
        assert wait_until(lambda: len(client.messages["/camera/color"]) >= 3, 20)
        later = [t for t, _p in client.messages["/camera/color"][1:]]
        assert min(later) > target and later == sorted(later)
        client.close()
    finally:
        stop(player)


def _messages(path: Path, suffix: str):
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.topic.endswith("/" + suffix):
                yield message
