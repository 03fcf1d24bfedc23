"""The Zenoh bus: codec round trips, malformed payloads, Inbox drops, outside clients."""

from __future__ import annotations

import json
import math
import textwrap
import threading
from typing import Any

import msgpack
import numpy as np
import pytest
import zenoh
from conftest import free_endpoint, wait_until

from topnav.transport import bus
from topnav.transport.bus import SCHEMAS, Array, Inbox, MessageError, decode, encode, open_session

# --------------------------------------------------------------------------- codec


def example_value(name: str, field: bus.Field, rng: np.random.Generator) -> Any:
    """A valid value for any field spec, so new schemas are covered without edits here."""
    kind = field.type
    if isinstance(kind, Array):
        shape = tuple(4 if n is None else n for n in kind.shape)
        dtype = np.dtype(kind.dtype)
        if dtype == np.bool_:
            return rng.random(shape) > 0.5
        if dtype.kind in "iu":
            return rng.integers(0, 200, size=shape).astype(dtype)
        value = rng.standard_normal(shape).astype(dtype)
        if kind.unit_rows:
            value /= np.linalg.norm(value, axis=-1, keepdims=True)
        return value
    if field.choices is not None:
        return field.choices[-1]
    if kind is bool:
        return True
    if kind is int:
        return 3 if field.low is None else int(field.low) + 3
    if kind is float:
        low = 0.0 if field.low is None else float(field.low)
        return low + 0.5 if field.high is None else (low + float(field.high)) / 2
    if kind is str:
        return f"{name}-text"
    if kind is dict:
        return {"why": "test", "n": 2}
    if kind is list:
        return [2, 5] if field.items is int else ["a", "b"]
    raise AssertionError(f"no example for {name}: {kind}")


def example_fields(kind: str, seed: int = 0, optional: bool = True) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    fields = {name: example_value(name, f, rng) for name, f in SCHEMAS[kind].fields.items()
              if optional or not f.optional}
    if "K" in fields:  # the frame's check across fields wants a camera matrix
        fields["K"] = np.diag([100.0, 100.0, 1.0])
    return fields


@pytest.mark.parametrize("kind", sorted(SCHEMAS))
def test_round_trip_every_schema(kind: str) -> None:
    fields = example_fields(kind)
    payload = encode(kind, seq=7, stamp_ns=123_456_789, **fields)
    msg = decode(payload, kind)
    assert (msg["kind"], msg["seq"], msg["stamp_ns"]) == (kind, 7, 123_456_789)
    for name, value in fields.items():
        spec = SCHEMAS[kind].fields[name].type
        if isinstance(spec, Array):
            assert msg[name].dtype == np.dtype(spec.dtype)
            np.testing.assert_array_equal(msg[name], value)
        else:
            assert msg[name] == value
    # Decoding without naming the kind accepts any known schema.
    assert decode(payload)["kind"] == kind


@pytest.mark.parametrize("kind", sorted(SCHEMAS))
def test_optional_fields_may_be_left_out(kind: str) -> None:
    optional = [n for n, f in SCHEMAS[kind].fields.items() if f.optional]
    msg = decode(encode(kind, seq=0, **example_fields(kind, optional=False)), kind)
    assert all(msg[n] is None for n in optional)


def test_arrays_travel_little_endian_any_layout() -> None:
    depth = np.arange(12, dtype=">f4").reshape(3, 4).T  # big-endian, not contiguous
    payload = encode("topnav.RGBD", seq=1, rgb=np.zeros((4, 3, 3), np.uint8), depth=depth,
                     K=np.eye(3), blocked=False)
    raw = msgpack.unpackb(payload)["depth"]
    assert raw["dtype"] == "float32" and raw["shape"] == [4, 3]
    assert raw["data"] == np.ascontiguousarray(depth, dtype="<f4").tobytes()
    np.testing.assert_array_equal(decode(payload)["depth"], depth)


def _valid(kind: str) -> dict[str, Any]:
    return msgpack.unpackb(encode(kind, seq=5, **example_fields(kind)))


def _mutate(kind: str, change) -> bytes:
    msg = _valid(kind)
    change(msg)
    return msgpack.packb(msg, use_bin_type=True)


def _set(path: tuple[str, ...], value: Any):
    def change(msg: dict[str, Any]) -> None:
        target = msg
        for part in path[:-1]:
            target = target[part]
        target[path[-1]] = value
    return change


def _drop(name: str):
    return lambda msg: msg.pop(name)


MALFORMED = {
    "not msgpack": (b"\xc1\x00garbage", None, "not msgpack"),
    "truncated msgpack": (encode("topnav.Obstacle", seq=1, blocked=True, nearest_m=1.0)[:-3],
                          None, "not msgpack"),
    "not a map": (msgpack.packb([1, 2, 3]), None, "expected a map"),
    "unknown kind": (_mutate("topnav.Obstacle", _set(("kind",), "topnav.Nope")), None, "kind"),
    "unhashable kind": (_mutate("topnav.Obstacle", _set(("kind",), ["topnav.RGBD"])), None,
                        "kind"),
    "wrong kind": (encode("topnav.Obstacle", seq=1, blocked=True, nearest_m=1.0),
                   "topnav.RGBD", "kind"),
    "wrong version": (_mutate("topnav.Obstacle", _set(("v",), 99)), None, "version"),
    "missing seq": (_mutate("topnav.Obstacle", _drop("seq")), None, "'seq'"),
    "negative stamp": (_mutate("topnav.Obstacle", _set(("stamp_ns",), -1)), None, "'stamp_ns'"),
    "wrong dtype": (_mutate("topnav.RGBD", _set(("rgb", "dtype"), "float32")), None, "'rgb'"),
    "wrong shape": (_mutate("topnav.RGBD", _set(("K", "shape"), [3, 4])), None, "'K'"),
    "wrong rank": (_mutate("topnav.RGBD", _set(("depth", "shape"), [4, 4, 1])), None,
                   "'depth'"),
    "negative dim": (_mutate("topnav.RGBD", _set(("depth", "shape"), [-4, -4])), None,
                     "'depth'"),
    "wrong data length": (_mutate("topnav.RGBD", _set(("depth", "data"), b"\x00" * 7)), None,
                          "'depth'"),
    "array not a map": (_mutate("topnav.Registration", _set(("t",), [0.0, 0.0, 0.0])), None,
                        "'t'"),
    "array extra key": (_mutate("topnav.Registration", _set(("q", "order"), "C")), None, "'q'"),
    "missing field": (_mutate("topnav.RGBD", _drop("rgb")), None, "'rgb'"),
    "nan where finite required": (_mutate("topnav.Registration", _set(("rmse",), math.nan)),
                                  None, "'rmse'"),
    "inf where finite required": (_mutate("topnav.Obstacle", _set(("nearest_m",), math.inf)),
                                  None, "'nearest_m'"),
    "below range": (_mutate("topnav.Registration", _set(("keyframe",), -1)), None,
                    "'keyframe'"),
    "wrong scalar type": (_mutate("topnav.Obstacle", _set(("blocked",), "yes")), None,
                          "'blocked'"),
    "bool for int": (_mutate("topnav.Registration", _set(("matches",), True)), None,
                     "'matches'"),
    "bad action": (_mutate("topnav.Command", _set(("action",), "jump")), None, "'action'"),
    "bad policy action": (_mutate("topnav.PolicyAction", _set(("action",), "reset")), None,
                          "'action'"),
    "bad event": (_mutate("topnav.Event", _set(("event",), "exploded")), None, "'event'"),
    "non-string map key": (msgpack.packb({1: 2}), None, "not msgpack"),
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_payload_raises_naming_the_field(case: str) -> None:
    payload, kind, words = MALFORMED[case]
    with pytest.raises(MessageError, match=words.replace("(", r"\(")):
        decode(payload, kind)


def test_oversize_payload_is_refused_before_unpacking(monkeypatch) -> None:
    monkeypatch.setattr(bus, "MAX_PAYLOAD_BYTES", 100)
    with pytest.raises(MessageError, match="exceeds"):
        decode(b"\x00" * 101)


@pytest.mark.parametrize(("kind", "fields", "words"), [
    ("topnav.Obstacle", {"blocked": True}, "'nearest_m'"),
    ("topnav.Obstacle", {"blocked": True, "nearest_m": 1.0, "colour": "red"}, "unknown"),
    ("topnav.Registration", {**example_fields("topnav.Registration"), "rmse": math.nan},
     "'rmse'"),
    ("topnav.Command", {"action": "jump", "source": "test"}, "'action'"),
    ("topnav.Command", {"action": "forward", "distance_m": 0.3, "source": "test"},
     "'distance_m'"),
    ("topnav.RGBD", {**example_fields("topnav.RGBD"), "K": np.eye(4)}, "'K'"),
])
def test_encode_refuses_bad_fields(kind: str, fields: dict[str, Any], words: str) -> None:
    with pytest.raises(MessageError, match=words):
        encode(kind, seq=0, **fields)


def test_prefix_and_config_stay_on_loopback() -> None:
    assert bus.prefix_for("r2") == "topnav/r2"
    for bad in ("", "a/b", "a*", "a$b"):
        with pytest.raises(ValueError, match="robot name"):
            bus.prefix_for(bad)
    conf = bus.zenoh_config()

    def get(key: str) -> Any:
        return json.loads(conf.get_json(key))

    assert get("scouting/multicast/enabled") is False
    assert get("mode") == "peer"
    endpoints = get("listen/endpoints") + get("connect/endpoints")
    assert endpoints and all(e.startswith("tcp/127.0.0.1:") for e in endpoints)


# --------------------------------------------------------------------------- over Zenoh


@pytest.fixture
def hub():
    """A session that listens on a free loopback endpoint, as the dataflow's launcher does."""
    endpoint = free_endpoint()
    session = open_session(connect=[], listen=[endpoint])
    try:
        yield endpoint
    finally:
        session.close()


def _publisher(session: Any, key: str) -> Any:
    pub = session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_until(lambda: pub.matching_status.matching), f"no subscriber on {key}"
    return pub


def test_inbox_drops_and_counts_malformed_and_keeps_running(hub: str) -> None:
    key = "topnav/test/watchdog/obstacle"
    receiver, sender = open_session(connect=[hub]), open_session(connect=[hub])
    seen: list[int] = []
    try:
        inbox = Inbox(receiver, key, "topnav.Obstacle", on_message=lambda m: seen.append(m["seq"]))
        pub = _publisher(sender, key)
        pub.put(encode("topnav.Obstacle", seq=1, blocked=False, nearest_m=2.0))
        bad = [MALFORMED[c][0] for c in ("not msgpack", "unhashable kind", "wrong version",
                                         "inf where finite required")]
        bad.append(encode("topnav.Command", seq=2, action="left", source="test"))  # wrong kind
        for payload in bad:
            pub.put(payload)
        pub.put(encode("topnav.Obstacle", seq=2, blocked=True, nearest_m=0.05))
        msg = inbox.wait_for(2, timeout=5.0)
        assert msg is not None and msg["blocked"] is True and msg["nearest_m"] == 0.05
        assert wait_until(lambda: inbox.dropped == len(bad))
        assert inbox.received == 2 and seen == [1, 2]
        assert inbox.wait_for(1, timeout=0.0)["nearest_m"] == 2.0
        assert inbox.wait_next(after_seq=1, timeout=0.0)["seq"] == 2
        assert inbox.wait_for(3, timeout=0.05) is None  # late input: None, no exception
        inbox.close()
    finally:
        sender.close()
        receiver.close()


def _documented_snippet() -> str:
    """The decoding example of bus.py's docstring, as code."""
    doc = bus.__doc__ or ""
    block = doc.split("::", 1)[1].split("\n\n", 2)[1]
    return textwrap.dedent(block)


def test_outside_client_decodes_with_plain_msgpack(hub: str) -> None:
    # A plain Zenoh client, configured by hand (no topnav.transport.bus), connected to the endpoint.
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("connect/endpoints", json.dumps([hub]))
    outside = zenoh.open(conf)
    operator = open_session(connect=[hub])
    got: list[tuple[str, bytes]] = []
    done = threading.Event()

    def on_sample(sample: Any) -> None:
        got.append((str(sample.key_expr), sample.payload.to_bytes()))
        done.set()

    try:
        sub = outside.declare_subscriber("topnav/**", on_sample)
        rgb = np.random.default_rng(1).integers(0, 255, (8, 6, 3), dtype=np.uint8)
        payload = encode("topnav.RGBD", seq=42, rgb=rgb, depth=np.full((8, 6), 1.5, np.float32),
                         K=np.eye(3), blocked=False, action="forward")
        _publisher(operator, "topnav/robot/camera/rgbd").put(payload)
        assert done.wait(5.0)
        key, received = got[0]
        assert key == "topnav/robot/camera/rgbd" and received == payload
        scope: dict[str, Any] = {"payload": received}
        exec(_documented_snippet(), scope)  # the docstring's own example
        np.testing.assert_array_equal(scope["rgb"], rgb)
        m = scope["m"]
        assert (m["kind"], m["v"], m["seq"], m["action"]) == ("topnav.RGBD", 1, 42, "forward")
        depth = np.frombuffer(m["depth"]["data"], m["depth"]["dtype"]).reshape(m["depth"]["shape"])
        assert depth.shape == (8, 6) and float(depth[0, 0]) == 1.5
        sub.undeclare()
    finally:
        operator.close()
        outside.close()


def test_valid_looking_but_wrong_messages_are_refused():
    # Each of these once killed an operator downstream (policy, registration, planner).
    reg = msgpack.unpackb(encode("topnav.Registration", seq=1, keyframe=0, t=np.zeros(3),
                                 q=np.array([1.0, 0, 0, 0]), rmse=0.01, matches=9, inliers=9,
                                 ok=True, reason=""))
    reg["q"]["data"] = np.zeros(4).tobytes()
    with pytest.raises(MessageError, match="'q': rows must have norm 1"):
        decode(msgpack.packb(reg), "topnav.Registration")
    for bad in (["x", None], [-1], [True]):
        with pytest.raises(MessageError, match="'candidates': every element must be a "
                                               "non-negative int"):
            decode(msgpack.packb({**msgpack.unpackb(encode(
                "topnav.Keyframe", seq=1, keyframe=0, memory="m")), "candidates": bad}))
    loc = {"keyframes": np.array([3, 4]), "t": np.zeros((2, 3)),
           "q": np.tile([1.0, 0, 0, 0], (2, 1)), "rmse": np.zeros(2),
           "ok": np.array([True, True])}
    assert decode(encode("topnav.Localization", seq=2, **loc))["keyframes"].tolist() == [3, 4]
    nan_q = loc["q"].copy()
    nan_q[1, 0] = np.nan
    with pytest.raises(MessageError, match="'q': contains NaN"):
        decode(encode("topnav.Localization", seq=2, **{**loc, "q": nan_q}))
    with pytest.raises(MessageError, match="must have as many rows"):
        decode(encode("topnav.Localization", seq=2, **{**loc, "rmse": np.zeros(3)}))


def test_a_frame_whose_parts_do_not_fit_together_is_rejected() -> None:
    fields = example_fields("topnav.RGBD")
    for change, why in (({"depth": np.ones((5, 4), np.float32)}, "differ in size"),
                        ({"rgb": np.zeros((0, 0, 3), np.uint8),
                          "depth": np.zeros((0, 0), np.float32)}, "empty image"),
                        ({"K": np.diag([0.0, 100.0, 1.0])}, "focal length")):
        payload = encode("topnav.RGBD", seq=1, **{**fields, **change})
        with pytest.raises(MessageError, match=why):
            decode(payload)


def _rendered_frame() -> dict[str, Any]:
    from topnav.sim import make_env

    with make_env("room", 0) as env:
        obs = env.reset(next(iter(env.routes.values())).start)
        return {"rgb": obs.rgb, "depth": obs.depth, "K": env.intrinsics, "blocked": False,
                "action": "forward"}


def test_compressed_arrays_decode_to_what_was_sent_lossless_where_promised() -> None:
    frame = _rendered_frame()
    raw = encode("topnav.RGBD", seq=1, **frame)
    for codecs in ({"depth": "zstd", "rgb": "png"}, {"depth": "zstd", "rgb": "zstd"}):
        payload = encode("topnav.RGBD", seq=1, codecs=codecs, **frame)
        assert len(payload) < len(raw) / 2, codecs
        msg = decode(payload, "topnav.RGBD")
        assert np.array_equal(msg["rgb"], frame["rgb"]) and msg["rgb"].dtype == np.uint8
        assert np.array_equal(msg["depth"], frame["depth"]) and msg["depth"].dtype == np.float32
    lossy = decode(encode("topnav.RGBD", seq=1, codecs={"rgb": "jpeg"}, **frame))["rgb"]
    assert lossy.shape == frame["rgb"].shape
    mse = np.mean((lossy.astype(float) - frame["rgb"]) ** 2)
    assert mse > 0 and 10 * np.log10(255**2 / mse) > 30.0  # JPEG q90 4:4:4: close, not equal


def test_a_bad_codec_is_refused_by_name_and_corrupt_data_is_a_message_error() -> None:
    with pytest.raises(MessageError, match="depth: 'jpeg' does not take float32"):
        bus.check_codecs("topnav.RGBD", {"depth": "jpeg"})
    with pytest.raises(MessageError, match="no array field of topnav.RGBD"):
        bus.check_codecs("topnav.RGBD", {"pose": "zstd"})
    frame = _rendered_frame()
    msg = msgpack.unpackb(encode("topnav.RGBD", seq=1, codecs={"depth": "zstd", "rgb": "png"},
                                 **frame))
    for field, data in (("depth", b"not zstd"), ("rgb", b"\x89PNG broken"),
                        # Decompresses to far more than its shape holds: refused, not unpacked.
                        ("depth", __import__("zstandard").ZstdCompressor().compress(
                            bytes(64 * 1024 * 1024)))):
        bad = {**msg, field: {**msg[field], "data": data}}
        with pytest.raises(MessageError, match=f"field '{field}'"):
            decode(msgpack.packb(bad, use_bin_type=True))
