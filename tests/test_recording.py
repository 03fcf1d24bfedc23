"""Record -> info -> play over real Zenoh, with the recorder as its own process."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from conftest import free_endpoint, wait_until
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader

from topnav.cli import info as info_cli
from topnav.transport.bus import declare_publisher, decode, encode, open_session
from topnav.transport.recording import (
    McapRecorder,
    QueuedRecorder,
    RecordingError,
    iter_messages,
    play,
    summarize,
    topics_of,
)

PREFIX = "topnav/rt"
STEP_S = 0.04
STEPS = 25






def start_recorder(endpoint: str, out: Path, *extra: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "topnav.operators.recorder", "--endpoint", endpoint,
         "--prefix", PREFIX, "--out", str(out), "--log-level", "WARNING", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )


def publishers(session: Any, keys: list[str], proc: subprocess.Popen) -> dict[str, Any]:
    """One publisher per key, returned once the recorder's subscription reaches each."""
    pubs = {k: session.declare_publisher(
        k, congestion_control=zenoh.CongestionControl.BLOCK) for k in keys}
    ok = wait_until(lambda: proc.poll() is not None
                    or all(p.matching_status.matching for p in pubs.values()), timeout=30.0)
    assert ok and proc.poll() is None, f"recorder not subscribed: {proc.communicate()[0]}"
    return pubs


def frame(seq: int) -> bytes:
    rng = np.random.default_rng(seq)
    return encode("topnav.RGBD", seq=seq, rgb=rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
                  depth=rng.random((32, 32), dtype=np.float32), K=np.eye(3),
                  pose_gt=np.array([seq * 0.25, 0.0, 0.0]), blocked=False)


def traffic() -> list[list[tuple[str, bytes]]]:
    """What the robot 'sends', step by step: frames, commands, events, a malformed frame
    and keys no schema knows."""
    steps = []
    for seq in range(STEPS):
        step = [(f"{PREFIX}/camera/rgbd", frame(seq))]
        if seq % 2 == 0:
            step.append((f"{PREFIX}/cmd/action",
                         encode("topnav.Command", seq=seq, action="forward", source="test")))
        if seq % 5 == 0:
            step.append((f"{PREFIX}/planner/event",
                         encode("topnav.Event", seq=seq, event="keyframe", detail={"k": seq})))
        if seq == 7:
            step.append((f"{PREFIX}/camera/rgbd", b"\x00not msgpack at all"))
            step.append((f"{PREFIX}/custom/raw", bytes(range(256))))
            step.append((f"{PREFIX}/extra/event",
                         encode("topnav.Event", seq=seq, event="started", detail={})))
        steps.append(step)
    return steps


def by_topic(items) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = defaultdict(list)
    for topic, payload, *_ in items:
        out[topic].append(payload)
    return dict(out)


@pytest.fixture(scope="module")
def hub():
    endpoint = free_endpoint()
    session = open_session(connect=[], listen=[endpoint])
    try:
        yield endpoint, session
    finally:
        session.close()


@pytest.fixture(scope="module")
def recording(hub, tmp_path_factory) -> dict[str, Any]:
    """Record the traffic with a real recorder process, stopped by SIGINT."""
    endpoint, _ = hub
    out = tmp_path_factory.mktemp("rec") / "run.mcap"
    proc = start_recorder(endpoint, out, "--set", "flush_s=0.2")
    steps = traffic()
    sent = [item for step in steps for item in step]
    sender = open_session(connect=[endpoint])
    try:
        pubs = publishers(sender, sorted({k for k, _ in sent}), proc)
        t0 = time.monotonic()
        for i, step in enumerate(steps):
            delay = t0 + i * STEP_S - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            for key, payload in step:
                pubs[key].put(payload)
        time.sleep(0.3)  # let the last samples arrive before stopping
    finally:
        sender.close()
    proc.send_signal(signal.SIGINT)
    output, _ = proc.communicate(timeout=20)
    assert proc.returncode == 0, output
    return {"path": out, "sent": sent, "output": output}


def test_recorder_finalises_on_sigint(recording) -> None:
    path: Path = recording["path"]
    assert path.exists() and not Path(str(path) + ".part").exists()
    assert str(path) in recording["output"] and "messages" in recording["output"]


def test_recording_holds_every_payload_unchanged_in_order(recording) -> None:
    got = list(iter_messages(recording["path"]))
    assert by_topic(got) == by_topic(recording["sent"])
    times = [t for _, _, t in got]
    assert times == sorted(times)


def test_official_reader_reads_the_file(recording) -> None:
    with open(recording["path"], "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == len(recording["sent"])
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == {k for k, _ in recording["sent"]}
        assert {c.message_encoding for c in channels.values()} == {"msgpack"}

        def schema(topic: str) -> str:
            sid = channels[topic].schema_id
            return summary.schemas[sid].name if sid else ""

        assert schema(f"{PREFIX}/camera/rgbd") == "topnav.RGBD"
        assert schema(f"{PREFIX}/cmd/action") == "topnav.Command"
        assert schema(f"{PREFIX}/extra/event") == "topnav.Event"  # by the payload's kind
        assert schema(f"{PREFIX}/custom/raw") == ""  # unknown: schema-less channel
        rgbd = summary.schemas[channels[f"{PREFIX}/camera/rgbd"].schema_id]
        doc = json.loads(rgbd.data)
        assert rgbd.encoding == "jsonschema" and "rgb" in doc["required"]
        assert doc["properties"]["K"]["properties"]["shape"]["prefixItems"] == [
            {"const": 3}, {"const": 3}]
        messages = [(c.topic, m.data, m.log_time, m.publish_time)
                    for _, c, m in reader.iter_messages(log_time_order=True)]
        assert by_topic(messages) == by_topic(recording["sent"])
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["topnav"]["prefix"] == PREFIX
    # publish_time is the sample's Zenoh timestamp (the publisher's clock): a little before
    # the recorder received it, also for a payload without a stamp of its own.
    for topic in (f"{PREFIX}/camera/rgbd", f"{PREFIX}/custom/raw"):
        _, _, log_time, publish_time = next(m for m in messages if m[0] == topic)
        assert 0 < log_time - publish_time < 10**9


def test_info_numbers_are_right(recording, capsys) -> None:
    path = recording["path"]
    s = summarize(path)
    with open(path, "rb") as f:
        logged = [(c.topic, m.log_time) for _, c, m in make_reader(f).iter_messages()]
    times = [t for _, t in logged]
    assert s["finalized"] and not s["truncated"]
    assert s["message_count"] == len(recording["sent"]) and s["channel_count"] == 5
    assert (s["first_stamp_ns"], s["last_stamp_ns"]) == (min(times), max(times))
    assert s["duration_s"] == pytest.approx((max(times) - min(times)) / 1e9)
    assert s["duration_s"] == pytest.approx((STEPS - 1) * STEP_S, abs=0.2)
    counts = {k: len(v) for k, v in by_topic(recording["sent"]).items()}
    for c in s["channels"]:
        assert c["message_count"] == counts[c["topic"]]
        ts = [t for topic, t in logged if topic == c["topic"]]
        if len(ts) > 1:
            assert c["rate_hz"] == pytest.approx((len(ts) - 1) / ((max(ts) - min(ts)) / 1e9))
    cam = next(c for c in s["channels"] if c["topic"].endswith("camera/rgbd"))
    assert cam["rate_hz"] == pytest.approx(1 / STEP_S, rel=0.35)

    assert info_cli.main([str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out) == json.loads(json.dumps(s))
    assert info_cli.main([str(path)]) == 0
    table = capsys.readouterr().out
    assert "finalized" in table and f"{PREFIX}/camera/rgbd" in table and "topnav.RGBD" in table
    # The recorder's writer thread kept up: it says so in the file, and info shows it.
    assert json.loads(s["metadata"]["topnav.end"]["dropped"]) == {}
    assert "dropped   0 (none" in table


def test_info_refuses_bad_files(tmp_path, capsys) -> None:
    missing, junk = tmp_path / "missing.mcap", tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not mcap")
    for bad in (missing, junk, tmp_path):
        assert info_cli.main([str(bad)]) == 2
        assert str(bad) in capsys.readouterr().err
    with pytest.raises(RecordingError, match="no such file"):
        summarize(missing)


@pytest.fixture
def listener(hub):
    """A subscriber on the whole prefix, collecting (topic, payload, arrival time)."""
    endpoint, _ = hub
    session = open_session(connect=[endpoint])
    got: list[tuple[str, bytes, float]] = []
    lock = threading.Lock()

    def on_sample(sample: Any) -> None:
        with lock:
            got.append((str(sample.key_expr), sample.payload.to_bytes(), time.monotonic()))

    sub = session.declare_subscriber(f"{PREFIX}/**", on_sample)
    try:
        yield got
    finally:
        sub.undeclare()
        session.close()


@pytest.fixture
def player(hub):
    endpoint, _ = hub
    session = open_session(connect=[endpoint])
    try:
        yield session
    finally:
        session.close()


def settle(got: list, expected: int) -> None:
    assert wait_until(lambda: len(got) >= expected, timeout=10.0), (len(got), expected)
    time.sleep(0.1)


def test_topnav_play_republishes_byte_identical(recording, hub, listener) -> None:
    endpoint, _ = hub
    path = recording["path"]
    done = subprocess.run(
        [sys.executable, "-m", "topnav", "play", str(path), "--endpoint", endpoint,
         "--rate", "4", "--wait", "10", "--json"],
        capture_output=True, text=True, timeout=60,
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["messages"] == len(recording["sent"]) and result["loops"] == 1
    settle(listener, len(recording["sent"]))
    assert by_topic(listener) == by_topic(iter_messages(path))


def test_topnav_play_refuses_a_live_prefix_and_replays_under_another(recording, hub,
                                                                    listener) -> None:
    endpoint, _ = hub
    path = recording["path"]
    live = open_session(connect=[endpoint])
    token = live.liveliness().declare_token(f"{PREFIX}/alive/planner")  # a live run's operator
    replayed: list[str] = []
    sub = live.declare_subscriber("topnav/replay/**", lambda s: replayed.append(str(s.key_expr)))
    try:
        play_cmd = [sys.executable, "-m", "topnav", "play", str(path), "--endpoint", endpoint,
                    "--rate", "inf", "--wait", "5"]
        done = subprocess.run(play_cmd, capture_output=True, text=True, timeout=60)
        assert done.returncode == 2
        assert f"operators are live on {PREFIX} (planner)" in done.stderr
        assert "--prefix" in done.stderr and "--into-live" in done.stderr
        done = subprocess.run([*play_cmd, "--prefix", "topnav/replay"], capture_output=True,
                              text=True, timeout=60)
        assert done.returncode == 0, done.stderr
        assert wait_until(lambda: len(replayed) >= len(recording["sent"]), timeout=10.0)
        assert {k.split("/", 2)[2] for k in replayed} == {
            k.split("/", 2)[2] for k, _ in recording["sent"]}
        assert not listener  # nothing reached the live prefix
    finally:
        sub.undeclare()
        token.undeclare()
        live.close()


def test_play_keeps_timing_scaled_by_rate(recording, player, listener) -> None:
    path = recording["path"]
    span = summarize(path)["duration_s"]
    fast = play(player, path, rate=4.0, wait_s=10)
    slow = play(player, path, rate=1.0)
    # Playback never runs ahead of the schedule (lower bounds); on a busy machine it may
    # lag behind it, so the upper bounds are loose.
    assert span / 4 - 0.02 <= fast["elapsed_s"] < span / 4 + 3.0
    assert span - 0.02 <= slow["elapsed_s"] < span + 3.0
    assert fast["elapsed_s"] < slow["elapsed_s"]
    settle(listener, 2 * len(recording["sent"]))
    cams = [t for topic, _, t in listener if topic.endswith("camera/rgbd")]
    second = cams[len(cams) // 2:]
    assert second[-1] - second[0] >= span * 0.8  # the 1x pass spreads frames over the span


def test_play_topic_filter(recording, player, listener) -> None:
    path = recording["path"]
    result = play(player, path, rate=float("inf"), topics="*/cmd/action,*/custom/*", wait_s=10)
    wanted = {f"{PREFIX}/cmd/action", f"{PREFIX}/custom/raw"}
    expected = {k: v for k, v in by_topic(recording["sent"]).items() if k in wanted}
    assert result["messages"] == sum(map(len, expected.values()))
    settle(listener, result["messages"])
    assert by_topic(listener) == expected
    assert topics_of(path) == sorted(by_topic(recording["sent"]))


def test_play_start_end_window(recording, player, listener) -> None:
    path = recording["path"]
    with open(path, "rb") as f:
        logged = [(c.topic, m.data, m.log_time) for _, c, m in make_reader(f).iter_messages()]
    t0 = logged[0][2]
    expected = [(k, p) for k, p, t in logged if 0.3 <= (t - t0) / 1e9 < 0.7]
    assert 0 < len(expected) < len(logged)
    result = play(player, path, rate=float("inf"), start_s=0.3, end_s=0.7, wait_s=10)
    assert result["messages"] == len(expected)
    settle(listener, len(expected))
    assert by_topic(listener) == by_topic(expected)
    with pytest.raises(ValueError, match="before start"):
        play(player, path, start_s=0.5, end_s=0.2)
    with pytest.raises(ValueError, match="rate"):
        play(player, path, rate=0)


def test_play_loops_and_stops(recording, player, listener) -> None:
    path = recording["path"]
    n = len(recording["sent"])
    result = play(player, path, rate=float("inf"), max_loops=2, wait_s=10)
    assert result == {**result, "messages": 2 * n, "loops": 2, "stopped": False}
    settle(listener, 2 * n)
    assert by_topic(listener) == {k: v + v for k, v in by_topic(iter_messages(path)).items()}
    stop = threading.Event()
    timer = threading.Timer(0.3, stop.set)
    timer.start()
    endless = play(player, path, rate=2.0, loop=True, stop=stop)
    timer.join()
    assert endless["stopped"] and endless["elapsed_s"] < 5.0
    assert 0 < endless["messages"] < n


def test_killed_recorder_leaves_a_file_readable_to_its_last_chunk(hub, tmp_path) -> None:
    endpoint, _ = hub
    out = tmp_path / "killed.mcap"
    proc = start_recorder(endpoint, out, "--set", "flush_s=0.2")
    sender = open_session(connect=[endpoint])
    key = f"{PREFIX}/camera/rgbd"
    try:
        pub = publishers(sender, [key], proc)[key]
        early = [frame(i) for i in range(10)]
        for payload in early:
            pub.put(payload)
        part = Path(str(out) + ".part")
        # The chunk is flushed once it is flush_s old; wait until those frames are on disk.
        assert wait_until(lambda: part.exists() and summarize(part)["message_count"] == 10)
        for i in range(10, 13):
            pub.put(frame(i))  # may or may not reach the disk before the kill
        time.sleep(0.05)
    finally:
        sender.close()
    proc.kill()
    proc.communicate(timeout=10)
    assert not out.exists() and part.exists()
    with pytest.raises(RecordingError, match=r"\.part' exists"):
        summarize(out)
    s = summarize(part)
    assert not s["finalized"] and s["truncated"]
    assert s["message_count"] >= 10
    got = [p for _, p, _ in iter_messages(part)]
    assert got[:10] == early
    # The official reader reads it linearly, up to the torn tail.
    with open(part, "rb") as f:
        seen = []
        with pytest.raises(EndOfFile):
            for _, _, m in NonSeekingReader(f).iter_messages(log_time_order=False):
                seen.append(m.data)
    assert seen[:10] == early


def test_a_restarted_recorder_keeps_what_the_killed_one_wrote(hub, tmp_path, capsys) -> None:
    # The supervisor restarts a crashed recorder with the same `out`: it used to reopen
    # PATH.part for writing (143 recorded messages became 7).
    endpoint, _ = hub
    out = tmp_path / "restarted.mcap"
    key = f"{PREFIX}/camera/rgbd"
    sender = open_session(connect=[endpoint])
    try:
        proc = start_recorder(endpoint, out, "--set", "flush_s=0.2")
        pub = publishers(sender, [key], proc)[key]
        for i in range(10):
            pub.put(frame(i))
        part = Path(str(out) + ".part")
        assert wait_until(lambda: part.exists() and summarize(part)["message_count"] == 10)
        proc.kill()
        proc.communicate(timeout=10)
        # The killed recorder's subscription must be gone, or "matching" below would be its.
        assert wait_until(lambda: not pub.matching_status.matching, timeout=10.0)
        proc = start_recorder(endpoint, out, "--set", "flush_s=0.2")
        pub = publishers(sender, [key], proc)[key]
        for i in range(10, 15):
            pub.put(frame(i))
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        log = proc.communicate(timeout=20)[0]
    finally:
        sender.close()
    kept = tmp_path / "restarted.seg1.mcap"
    assert "kept as" in log and str(kept) in log
    assert [decode(p)["seq"] for _, p, _ in iter_messages(kept)] == list(range(10))
    assert summarize(out)["finalized"] and summarize(out)["message_count"] >= 5
    assert info_cli.main([str(out), "--json"]) == 0
    both = json.loads(capsys.readouterr().out)
    assert [s["path"] for s in both["segments"]] == [str(kept), str(out)]
    assert both["message_count"] == 10 + summarize(out)["message_count"]


def test_a_recorder_killed_mid_run_loses_nothing_once_restarted(hub, tmp_path, capsys) -> None:
    # What the killed recorder had not flushed (flush_s 1 s) and what was published while none
    # ran come back from the publishers' histories; what its segment holds is not repeated.
    endpoint, _ = hub
    out = tmp_path / "gap.mcap"
    key = f"{PREFIX}/camera/rgbd"
    sender = open_session(connect=[endpoint])
    sent: list[bytes] = []
    stop = threading.Event()
    try:
        proc = start_recorder(endpoint, out)
        pub = declare_publisher(sender, key)
        assert wait_until(lambda: Path(str(out) + ".part").exists(), timeout=30.0)
        time.sleep(0.5)  # the recorder's subscription reaches this publisher

        def publish() -> None:
            for seq in range(100):  # 5 s at 20 Hz, bounded
                if stop.is_set():
                    return
                sent.append(frame(seq))
                pub.put(sent[-1])
                time.sleep(0.05)

        thread = threading.Thread(target=publish)
        thread.start()
        assert wait_until(lambda: len(sent) >= 30, timeout=20.0)
        proc.kill()
        proc.communicate(timeout=10)
        killed_at = len(sent)
        time.sleep(0.5)  # published while no recorder runs
        proc = start_recorder(endpoint, out)
        thread.join(timeout=30)
        time.sleep(1.0)
        proc.send_signal(signal.SIGINT)
        log = proc.communicate(timeout=30)[0]
    finally:
        stop.set()
        sender.close()
    kept = tmp_path / "gap.seg1.mcap"
    before_kill = [p for _, p, _ in iter_messages(kept)]
    assert 0 < len(before_kill) < killed_at, "the killed one's last second was not on disk"
    after = [p for _, p, _ in iter_messages(out)]
    assert sorted(before_kill + after) == sorted(sent), log  # every frame, each once
    assert "already in earlier segments" in log  # the history repeated them; not written
    assert info_cli.main([str(out)]) == 0
    assert "missed    0 (none" in capsys.readouterr().out


def test_recorder_class_direct(tmp_path) -> None:
    path = tmp_path / "sub" / "direct.mcap"
    with McapRecorder.open(path, chunk_bytes=1000, compression="lz4") as rec:
        assert os.path.exists(str(path) + ".part")
        for i in range(5):
            assert rec.write(f"{PREFIX}/watchdog/obstacle",
                             encode("topnav.Obstacle", seq=i, blocked=False, nearest_m=1.0),
                             log_time_ns=1_000_000_000 + i * 500_000_000)
        rec.write(f"{PREFIX}/custom/raw", b"late clock", log_time_ns=5)  # clock stepped back
    assert not rec.write(f"{PREFIX}/custom/raw", b"after close")
    s = summarize(path)
    assert s["message_count"] == 6 and s["duration_s"] == pytest.approx(2.0)
    obstacle = next(c for c in s["channels"] if c["topic"].endswith("obstacle"))
    assert obstacle["rate_hz"] == pytest.approx(2.0)
    times = [t for _, _, t in iter_messages(path)]
    assert times == sorted(times)  # log times never go back
    with pytest.raises(ValueError, match="chunk_bytes"):
        McapRecorder(tmp_path / "x.mcap", chunk_bytes=0)


def test_a_full_writer_queue_drops_counts_and_says_so_in_the_file(tmp_path, capsys) -> None:
    # The writer thread is held on its first sample (a slow disk): a queue of 3 takes three
    # more, the callback never blocks, and the rest are counted per key into the file.
    path = tmp_path / "queued.mcap"
    recorder = McapRecorder(path)
    gate, write = threading.Event(), recorder.write
    recorder.write = lambda *args: (gate.wait(), write(*args))[1]
    queued = QueuedRecorder(recorder, max_samples=3)
    key = f"{PREFIX}/watchdog/obstacle"
    t0 = time.monotonic()
    for i in range(10):
        queued.put(key, encode("topnav.Obstacle", seq=i, blocked=False, nearest_m=1.0))
    assert time.monotonic() - t0 < 1.0  # put never waited for the writer
    dropped = queued.dropped[key]
    assert 6 <= dropped <= 7
    gate.set()
    queued.close()
    s = summarize(path)
    assert s["finalized"] and s["message_count"] == 10 - dropped
    assert json.loads(s["metadata"]["topnav.end"]["dropped"]) == {key: dropped}
    assert info_cli.main([str(path)]) == 0
    assert f"dropped   {dropped} ({key}: {dropped})" in capsys.readouterr().out
    with McapRecorder(tmp_path / "y.mcap") as other, pytest.raises(ValueError,
                                                                   match="max_samples"):
        QueuedRecorder(other, max_samples=0)


def test_a_folder_the_run_named_is_found_as_its_launcher_saw_it(tmp_path, monkeypatch) -> None:
    from topnav.transport.recording import recorded_folder

    (tmp_path / "maps" / "room").mkdir(parents=True)
    recording = tmp_path / "out" / "runs" / "nav.mcap"
    recording.parent.mkdir(parents=True)
    described = {"operators": {"recorder": {"params": {"out": "out/runs/nav.mcap"}}}}
    monkeypatch.chdir(recording.parent)  # not where the run was started
    assert recorded_folder(recording, described, "maps/room") == tmp_path / "maps" / "room"
    assert recorded_folder(recording, {"operators": {}}, "maps/room") == (
        tmp_path / "maps" / "room")  # found from a folder above the recording
    assert recorded_folder(recording, described, "maps/gone") is None
    assert recorded_folder(recording, described, str(tmp_path / "maps" / "room")) == (
        tmp_path / "maps" / "room")
