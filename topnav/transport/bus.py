"""Zenoh transport: the one session factory, the key expressions, the one message codec.

Every message is a msgpack map with at least ``kind``, ``v`` (schema version),
``seq`` and ``stamp_ns``. Arrays travel as ``{"dtype", "shape", "data"}`` with
raw little-endian bytes, so any msgpack client can decode them::

    import msgpack, numpy as np
    m = msgpack.unpackb(payload)
    rgb = np.frombuffer(m["rgb"]["data"], m["rgb"]["dtype"]).reshape(m["rgb"]["shape"])

An array may instead travel compressed (a publisher's choice, e.g. the camera's ``wire``
parameter for a slow link): its map then says ``"codec"``: ``"zstd"`` (lossless, any dtype:
``data`` is the zstd frame of those bytes), ``"png"`` (lossless uint8 images) or ``"jpeg"``
(lossy uint8 colour). :func:`decode` undoes it; a recording keeps the payload as sent.

Decoding validates type, shape and range against the schemas below and raises
:class:`MessageError` naming the key and the problem; :class:`Inbox` turns that
into a logged, counted drop so that a bad payload never kills an operator.
"""

from __future__ import annotations

import json
import logging
import math
import re
import socket
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgpack
import numpy as np

from topnav.params import ALL_ACTIONS, D_STEP_M

log = logging.getLogger("topnav.bus")

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_ROBOT = "robot"
SCHEMA_VERSION = 1
# Largest payload a decoder accepts: a 1024x1024 RGB-D frame is ~7 MB.
MAX_PAYLOAD_BYTES = 64 * 1024 * 1024
# How far from 1 a unit quaternion's norm may be (float32 round trips stay well within).
UNIT_TOLERANCE = 1e-3
# An inbox logs dropped (malformed) messages at most once per this many seconds.
DROP_LOG_INTERVAL_S = 10.0
# Samples each publisher keeps for a late or restarted subscriber (the recorder): a killed
# recorder's unwritten chunk and its restart gap are read back from here. 128 RGB-D frames
# of 256x256 are ~60 MB in the camera's process; 4 s of a 30 Hz camera.
HISTORY_SAMPLES = 128


# --------------------------------------------------------------------------- sessions


@dataclass(frozen=True)
class TlsFiles:
    """PEM files of Zenoh's encrypted links (``tls/`` and ``quic/`` endpoints).

    They go in the session's link settings, not in an endpoint's ``#...`` part, because
    peers also connect to the addresses that gossip tells them about, and those carry none.
    """

    root_ca: str  # the CA that signed every machine's certificate
    certificate: str | None = None  # this machine's, for the endpoints it listens on
    private_key: str | None = None
    # Mutual: a listener asks each peer for a certificate the CA signed (a peer without one is
    # refused), and this session shows its own when it connects.
    mutual: bool = False


def zenoh_config(
    connect: Iterable[str] = (DEFAULT_ENDPOINT,),
    listen: Iterable[str] = ("tcp/127.0.0.1:0",),
    mode: str = "peer",
    tls: TlsFiles | None = None,
    shared_memory: bool = True,
) -> Any:
    """A Zenoh config for topnav: peer mode, multicast scouting off, loopback by default.

    Each session listens on its own port (port 0 picks a free one) and connects to
    the dataflow's endpoint; gossip then links peers to each other directly, which
    peer-to-peer routing needs. Remote machines are reached only through endpoints
    named explicitly (the dataflow file's ``zenoh`` section). Zenoh hands large samples
    between processes of one machine through shared memory (also across network
    namespaces); ``shared_memory=False`` sends every byte over the link, as between two
    machines (the transport bench).
    """
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    # Multicast scouting would send to a LAN group: never on.
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    # Publishers keep a history (declare_publisher); Zenoh orders it by timestamps.
    conf.insert_json5("timestamping/enabled", "true")
    if not shared_memory:
        conf.insert_json5("transport/shared_memory/enabled", "false")
    if tls is not None:
        link = {"root_ca_certificate": tls.root_ca}
        if tls.certificate is not None and tls.private_key is not None:
            link |= {"listen_certificate": tls.certificate, "listen_private_key": tls.private_key}
            if tls.mutual:
                link |= {"enable_mtls": True, "connect_certificate": tls.certificate,
                         "connect_private_key": tls.private_key}
        conf.insert_json5("transport/link/tls", json.dumps(link))
    return conf


def open_session(
    connect: Iterable[str] = (DEFAULT_ENDPOINT,),
    listen: Iterable[str] = ("tcp/127.0.0.1:0",),
    mode: str = "peer",
    tls: TlsFiles | None = None,
    shared_memory: bool = True,
) -> Any:
    """Open a Zenoh session with :func:`zenoh_config`."""
    import zenoh

    return zenoh.open(zenoh_config(connect=connect, listen=listen, mode=mode, tls=tls,
                                   shared_memory=shared_memory))


def free_loopback_endpoint() -> str:
    """A TCP endpoint on a port of 127.0.0.1 that is free now (for a bus of one's own)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def declare_publisher(session: Any, key: str, history: bool = True) -> Any:
    """A publisher that blocks rather than drops when the link is congested (the loop is
    lock-step: a sample lost on the way would stall it or leave a hole in the recording).

    With ``history`` it keeps its last :data:`HISTORY_SAMPLES` for a subscriber that asks for
    them (:class:`HistorySubscriber`) and numbers its samples so that such a subscriber sees a
    miss; without, it is a plain publisher (which can tell whether anyone subscribes).
    """
    import zenoh
    import zenoh.ext

    block = zenoh.CongestionControl.BLOCK
    if not history:
        return session.declare_publisher(key, congestion_control=block)
    return zenoh.ext.declare_advanced_publisher(
        session, key, congestion_control=block,
        # Its history is answered as its samples are sent: blocking, never dropped (a
        # camera's 128 frames overflow the link's queue at once).
        cache=zenoh.ext.CacheConfig(
            HISTORY_SAMPLES, replies_config=zenoh.ext.RepliesConfig(congestion_control=block)),
        publisher_detection=True, sample_miss_detection=zenoh.ext.MissDetectionConfig())


def publishers_reached(session: Any, key: str, timeout_s: float, settle_s: float = 0.2) -> int:
    """Wait until the publishers (:func:`declare_publisher`) on ``key`` that this session sees
    stop appearing (none new for ``settle_s``), at most ``timeout_s``; how many it sees."""
    deadline, seen, since = time.monotonic() + timeout_s, -1, time.monotonic()
    while True:
        now = time.monotonic()
        count = sum(1 for reply in session.liveliness().get(f"{key}/@adv/pub/**", timeout=1.0)
                    if reply.ok is not None)
        if count != seen:
            seen, since = count, now
        if (seen > 0 and now - since >= settle_s) or now >= deadline:
            return seen
        time.sleep(0.02)


class HistorySubscriber:
    """A subscriber that first receives what the publishers on ``key`` still keep from the
    last ``max_age_s`` seconds, then live samples; ``on_miss(publisher, count)`` hears of
    samples that neither delivered.

    History comes from the publishers this session reaches when it is declared, and a
    session that has just connected reaches only the hub until gossip links it to the others:
    with ``discover_s`` it first waits (at most that long) until the publishers it sees stop
    appearing (without, a recorder restarted at 30 Hz got no history in 3 of 8 tries).
    """

    def __init__(self, session: Any, key: str, callback: Callable[[Any], None],
                 max_age_s: float, on_miss: Callable[[str, int], None] | None = None,
                 discover_s: float = 0.0) -> None:
        import zenoh.ext

        if discover_s > 0:
            publishers_reached(session, key, discover_s)

        self._sub = zenoh.ext.declare_advanced_subscriber(
            session, key, callback,
            history=zenoh.ext.HistoryConfig(max_age=max_age_s),
            recovery=zenoh.ext.RecoveryConfig(periodic_queries=None, heartbeat=True))
        self._miss = None if on_miss is None else self._sub.sample_miss_listener(
            lambda miss: on_miss(str(miss.source), int(miss.nb)))

    def undeclare(self) -> None:
        if self._miss is not None:
            self._miss.undeclare()
        self._sub.undeclare()


def prefix_for(robot: str = DEFAULT_ROBOT) -> str:
    """The key-expression prefix of one robot's traffic."""
    if not robot or any(c in robot for c in "/*$?#"):
        raise ValueError(f"robot name {robot!r}: expected a non-empty name without / * $ ? #")
    return f"topnav/{robot}"


MAP_NAME = r"[A-Za-z0-9_.-]{1,128}"  # one key-expression chunk, no wildcard


def map_name(path: str) -> str:
    """The key-expression-safe name a map or memory folder is served under (``map/<name>/**``)."""
    return re.sub(r"[^A-Za-z0-9_.-]", "_", Path(path).resolve().name)[:128] or "map"


# --------------------------------------------------------------------------- key expressions

# Every key under a robot's prefix, named once: the schemas, the operator table
# (topnav.transport.dataflow.OPERATORS), the operators and the tasks use these names.
FRAME_KEY = "camera/rgbd"
EMBEDDING_KEY = "perception/embedding"
REGISTRATION_KEY = "perception/registration"
LOCALIZATION_KEY = "perception/localization"
POLICY_KEY = "policy/action"
OBSTACLE_KEY = "watchdog/obstacle"
KEYFRAME_KEY = "planner/keyframe"
EVENT_KEY = "planner/event"
COMMAND_KEY = "cmd/action"
LABEL_KEY = "expert/label"
GOAL_KEY = "planner/goal"  # goals for a planner that serves them (a ROS 2 robot's /topnav/goal)
MAP_KEYS = "map/**"  # the map operator serves these queryables


def map_graph_key(name: str) -> str:
    """The graph of the map served as ``name`` (``*``: every map's)."""
    return f"map/{name}/graph"


def map_keyframe_key(name: str, keyframe: int | str) -> str:
    """One keyframe's images of the map served as ``name`` (``*``: any keyframe)."""
    return f"map/{name}/keyframe/{keyframe}"


# --------------------------------------------------------------------------- schemas


@dataclass(frozen=True)
class Array:
    """An ndarray field: dtype and shape, ``None`` for any size on that axis."""

    dtype: str
    shape: tuple[int | None, ...]
    finite: bool = False  # reject NaN / inf (depth may carry NaN = invalid, poses may not)
    unit_rows: bool = False  # each row along the last axis has norm 1 (quaternions)


@dataclass(frozen=True)
class Field:
    type: Any  # int, float, str, bool, dict, list or Array
    optional: bool = False
    choices: tuple[str, ...] | None = None
    low: float | None = None
    high: float | None = None
    items: type | None = None  # a list's element type (int: >= 0, ids)
    pattern: str | None = None  # a string's whole value must match (re.fullmatch)


@dataclass(frozen=True)
class Schema:
    """One message type: its name (MCAP schema name), key under the prefix, fields."""

    name: str
    key: str
    fields: dict[str, Field]
    same_rows: tuple[str, ...] = ()  # array fields that must have as many rows as each other
    check: Callable[[dict[str, Any]], str | None] | None = None  # across fields: a problem


_ACTION = Field(str, choices=ALL_ACTIONS)
MIN_IMAGE_SIDE = 1  # an empty image is nothing to embed, register or test


def _rgbd_problem(msg: dict[str, Any]) -> str | None:
    """A frame every consumer can use: colour and depth of one size, a real camera matrix."""
    if msg["rgb"].shape[:2] != msg["depth"].shape:
        return f"rgb {msg['rgb'].shape[:2]} and depth {msg['depth'].shape} differ in size"
    if min(msg["depth"].shape) < MIN_IMAGE_SIDE:
        return f"an empty image ({msg['depth'].shape})"
    if not (msg["K"][0, 0] > 0 and msg["K"][1, 1] > 0):
        return "K has a focal length that is not positive"
    return None

SCHEMAS: dict[str, Schema] = {
    s.name: s
    for s in (
        Schema("topnav.RGBD", FRAME_KEY, {
            "rgb": Field(Array("uint8", (None, None, 3))),
            "depth": Field(Array("float32", (None, None))),
            "K": Field(Array("float64", (3, 3), finite=True)),
            "pose_gt": Field(Array("float64", (3,), finite=True), optional=True),
            # T_world_cam (4, 4) where ground truth has the whole camera pose (an imported
            # real sequence's motion capture); pose_gt is its planar part.
            "pose_gt_3d": Field(Array("float64", (4, 4), finite=True), optional=True),
            "blocked": Field(bool),
            "action": Field(str, optional=True, choices=(*ALL_ACTIONS, "reset")),
            "stage_ms": Field(dict, optional=True),  # {"render": ms}: the stage budget's
        }, check=_rgbd_problem),
        Schema("topnav.Embedding", EMBEDDING_KEY, {
            "vector": Field(Array("float32", (None,), finite=True)),
            "model": Field(str),
        }),
        Schema("topnav.Registration", REGISTRATION_KEY, {
            "keyframe": Field(int, low=0),
            "t": Field(Array("float64", (3,), finite=True)),
            "q": Field(Array("float64", (4,), finite=True, unit_rows=True)),
            "rmse": Field(float, low=0.0),
            "matches": Field(int, low=0),
            "inliers": Field(int, low=0),
            "ok": Field(bool),
            "reason": Field(str),
            # {"extraction", "matching", "fit": ms} of this frame (`topnav bench loop`)
            "stage_ms": Field(dict, optional=True),
            # the feature backend that made it (registration.backend "auto" resolved)
            "backend": Field(str, optional=True),
            # An even spread of the fit's inlier matches, (u, v) in the frame then in the
            # keyframe, pixels: what a viewer draws (the ROS 2 bridge's /topnav/matches).
            "inliers_uv": Field(Array("float32", (None, 4), finite=True), optional=True),
        }),
        Schema("topnav.PolicyAction", POLICY_KEY, {
            # No proposal (None) when the registration it answers failed.
            "action": Field(str, optional=True, choices=ALL_ACTIONS),
            "probs": Field(Array("float32", (None,), finite=True)),
            "classes": Field(list),
        }),
        Schema("topnav.Obstacle", OBSTACLE_KEY, {
            "blocked": Field(bool),
            "nearest_m": Field(float, low=0.0),
            # Where blocked: the one-step turn after which the frame shows the way clear
            # (topnav.navigation.obstacle.turn_away); None where no turn does.
            "turn_away": Field(str, optional=True, choices=("left", "right")),
        }),
        Schema("topnav.Keyframe", KEYFRAME_KEY, {
            # The keyframe to register frame ``seq`` against; ``candidates`` (optional)
            # asks for a localization over those keyframes instead (Algorithm A4).
            "keyframe": Field(int, low=0),
            "memory": Field(str, pattern=MAP_NAME),  # goes into a key expression
            "candidates": Field(list, optional=True, items=int),
        }),
        Schema("topnav.Localization", LOCALIZATION_KEY, {
            "keyframes": Field(Array("int64", (None,))),
            "t": Field(Array("float64", (None, 3), finite=True)),
            "q": Field(Array("float64", (None, 4), finite=True, unit_rows=True)),
            "rmse": Field(Array("float64", (None,), finite=True)),
            "ok": Field(Array("bool", (None,))),
        }, same_rows=("keyframes", "t", "q", "rmse", "ok")),
        Schema("topnav.Event", EVENT_KEY, {
            "event": Field(str, choices=(
                "started", "localized", "keyframe", "replanned", "edge_removed",
                "recovery", "guide", "stopped", "finished", "relocalizing", "relocalize",
                "stale", "resumed", "sensor_fault", "unreachable", "edge_restored",
                "waiting", "goal_rejected", "manoeuvre", "view_candidate",
            )),  # guide: where the active keyframe is, for a human labelling a retrace;
            # relocalizing: a search turn while no keyframe is frontal; relocalize: A4 again
            # after the navigator gave up on the map; stale: an input missed its deadline
            # (no motion until it comes: resumed); sensor_fault: a frame not to drive on;
            # unreachable: the start is localized and no path leads to the goal (a stop
            # follows); edge_restored: an edge removed because a view differed is back;
            # waiting: a planner serving goals waits for one; goal_rejected: not the map's;
            # manoeuvre: the commands that drive onto a keyframe out of view
            "detail": Field(dict),
        }),
        Schema("topnav.Goal", GOAL_KEY, {
            "goal": Field(int, low=-1),  # a map's node; -1: cancel the navigation going on
            "source": Field(str),
        }),
        Schema("topnav.Command", COMMAND_KEY, {
            "action": Field(str, choices=(*ALL_ACTIONS, "reset")),
            # A forward shorter than the step (m): the last one onto a goal. None: D_STEP_M.
            "distance_m": Field(float, optional=True, low=0.0, high=D_STEP_M),
            "pose": Field(Array("float64", (3,), finite=True), optional=True),
            "source": Field(str),
        }),
        Schema("topnav.MapGraph", "map/graph", {
            # What the planner decides on: node i's embedding is row i; a memory (layout
            # "route") has no edges and is followed in order.
            "name": Field(str, pattern=MAP_NAME),
            "layout": Field(str, choices=("graph", "route")),
            "embeddings": Field(Array("float32", (None, None), finite=True)),
            "edges": Field(Array("int64", (None, 2))),
            # Dijkstra's cost per edge where a map keeps closures (topnav.mapping.closures)
            "edge_costs": Field(Array("float64", (None,), finite=True), optional=True),
            # A map's traversals: each one's first and last node (what a stop names when
            # the goal cannot be reached)
            "memories": Field(Array("int64", (None, 2)), optional=True),
            # The views a map learned of its places (topnav.mapping.views): view N + i
            # (N nodes) is a view of node view_places[i], with embedding row i
            "view_places": Field(Array("int64", (None,)), optional=True),
            "view_embeddings": Field(Array("float32", (None, None), finite=True), optional=True),
            # The camera of its keyframes: K and (width, height); a run's camera is checked
            # against it at start (topnav.perception.sensors.camera_change)
            "K": Field(Array("float64", (3, 3), finite=True)),
            "image_size": Field(Array("int64", (2,))),
        }),
        Schema("topnav.Label", LABEL_KEY, {
            # A retrace's ground-truth label for frame ``seq`` (executed by the planner).
            "action": Field(str, choices=ALL_ACTIONS),
            "source": Field(str),
        }),
        Schema("topnav.KeyframeData", "map/keyframe", {
            "keyframe": Field(int, low=0),
            "rgb": Field(Array("uint8", (None, None, 3))),
            "depth": Field(Array("float32", (None, None))),
            "K": Field(Array("float64", (3, 3), finite=True)),
            # A learned view's pose in its place's teach keyframe frame (T_key_view): the
            # registration against it is published in the place's frame
            "T_place": Field(Array("float64", (4, 4), finite=True), optional=True),
        }),
    )
}
SCHEMA_BY_KEY: dict[str, Schema] = {s.key: s for s in SCHEMAS.values()}


class MessageError(ValueError):
    """A payload that does not match its schema; the text names the key and the problem."""


# --------------------------------------------------------------------------- codec


# How arrays may be compressed on the wire (module text), and which dtypes each takes.
CODECS: dict[str, tuple[str, ...] | None] = {"zstd": None, "png": ("uint8",),
                                             "jpeg": ("uint8",)}
JPEG_QUALITY = 90
ZSTD_LEVEL = 1  # a frame per camera step: fast beats small


def _pack_array(name: str, value: Any, spec: Array, codec: str | None = None) -> dict[str, Any]:
    arr = np.asarray(value)
    if arr.dtype != np.dtype(spec.dtype):
        arr = arr.astype(spec.dtype)
    _check_shape(name, arr.shape, spec)
    arr = np.ascontiguousarray(arr, dtype=np.dtype(spec.dtype).newbyteorder("<"))
    packed = {"dtype": spec.dtype, "shape": list(arr.shape)}
    if codec is None:
        return packed | {"data": arr.tobytes()}
    if codec == "zstd":
        import zstandard

        data = zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress(arr.tobytes())
    else:
        import cv2

        image = cv2.cvtColor(arr, cv2.COLOR_RGB2BGR) if arr.ndim == 3 else arr
        # Full-resolution chroma: the scenes' fine textures lose 6 dB PSNR to 4:2:0.
        params = [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY, cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
                  cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444] if codec == "jpeg" else []
        ok, buf = cv2.imencode(f".{codec}", image, params)
        if not ok:
            raise MessageError(f"field {name!r}: {codec} cannot encode shape {arr.shape}")
        data = buf.tobytes()
    return packed | {"codec": codec, "data": data}


def check_codecs(kind: str, codecs: Any) -> dict[str, str]:
    """``codecs`` for messages of ``kind`` (array field -> codec), or MessageError naming what
    does not fit."""
    if not isinstance(codecs, dict):
        raise MessageError(f"codecs {codecs!r}: expected a mapping of array field -> codec")
    arrays = {n: f.type for n, f in SCHEMAS[kind].fields.items() if isinstance(f.type, Array)}
    for name, codec in codecs.items():
        if name not in arrays:
            raise MessageError(f"codecs: {name!r} is no array field of {kind}; those are "
                               f"{sorted(arrays)}")
        dtype = arrays[name].dtype
        if not isinstance(codec, str) or codec not in CODECS or (
                CODECS[codec] is not None and dtype not in CODECS[codec]):
            raise MessageError(f"codecs: {name}: {codec!r} does not take "
                               f"{dtype}; codecs: {sorted(CODECS)} (png and jpeg: "
                               "uint8 images)")
    return dict(codecs)


def _decompress(name: str, value: dict[str, Any], shape: list[int], dtype: np.dtype) -> bytes:
    """The raw bytes of a compressed array map; never more than its shape holds."""
    codec, data = value["codec"], value["data"]
    expected = math.prod(shape) * dtype.itemsize
    if codec not in CODECS or not isinstance(data, bytes):
        raise MessageError(f"field {name!r}: codec {str(codec)[:20]!r}, expected one of "
                           f"{sorted(CODECS)} with bytes")
    try:
        if codec == "zstd":
            import zstandard

            return zstandard.ZstdDecompressor().decompress(data, max_output_size=expected)
        import cv2

        flag = cv2.IMREAD_COLOR if len(shape) == 3 else cv2.IMREAD_GRAYSCALE
        image = cv2.imdecode(np.frombuffer(data, np.uint8), flag)
    except Exception as exc:  # a corrupt stream is a malformed message, not a crash
        raise MessageError(f"field {name!r}: {codec} data does not decode ({exc})") from None
    if image is None or list(image.shape) != shape:
        raise MessageError(f"field {name!r}: {codec} data does not decode to shape {shape}")
    return (cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if image.ndim == 3 else image).tobytes()


def _check_shape(name: str, shape: tuple[int, ...], spec: Array) -> None:
    if len(shape) != len(spec.shape) or any(
        want is not None and want != got for want, got in zip(spec.shape, shape, strict=True)
    ):
        raise MessageError(f"field {name!r}: shape {tuple(shape)}, expected {spec.shape}")


def _unpack_array(name: str, value: Any, spec: Array) -> np.ndarray:
    if not isinstance(value, dict) or set(value) - {"codec"} != {"dtype", "shape", "data"}:
        raise MessageError(f"field {name!r}: expected an array map {{dtype, shape, data}} "
                           "(and an optional codec)")
    if value["dtype"] != spec.dtype:
        raise MessageError(f"field {name!r}: dtype {value['dtype']!r}, expected {spec.dtype!r}")
    shape = value["shape"]
    if not isinstance(shape, list) or not all(isinstance(n, int) and n >= 0 for n in shape):
        raise MessageError(f"field {name!r}: shape must be a list of non-negative ints")
    _check_shape(name, tuple(shape), spec)
    data = value["data"]
    dtype = np.dtype(spec.dtype).newbyteorder("<")
    if "codec" in value:
        data = _decompress(name, value, shape, dtype)
    if not isinstance(data, bytes) or len(data) != math.prod(shape) * dtype.itemsize:
        raise MessageError(f"field {name!r}: data length does not match shape {shape}")
    arr = np.frombuffer(data, dtype=dtype).reshape(shape).astype(spec.dtype, copy=False)
    if spec.finite and not np.isfinite(arr).all():
        raise MessageError(f"field {name!r}: contains NaN or inf")
    if spec.unit_rows and arr.size and not np.allclose(np.linalg.norm(arr, axis=-1), 1.0,
                                                       atol=UNIT_TOLERANCE):
        raise MessageError(f"field {name!r}: rows must have norm 1 (unit quaternions)")
    return arr


def _check_scalar(name: str, value: Any, field: Field) -> Any:
    kind = field.type
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        value = float(value)
    ok = isinstance(value, kind) and not (kind is int and isinstance(value, bool))
    if not ok:
        raise MessageError(f"field {name!r}: {type(value).__name__}, expected {kind.__name__}")
    if kind is float and not math.isfinite(value):
        raise MessageError(f"field {name!r}: {value} is not finite")
    if field.pattern is not None and not re.fullmatch(field.pattern, value):
        raise MessageError(f"field {name!r}: {value[:80]!r} does not match {field.pattern}")
    if field.choices is not None and value not in field.choices:
        raise MessageError(f"field {name!r}: {value!r}, expected one of {field.choices}")
    if field.low is not None and value < field.low:
        raise MessageError(f"field {name!r}: {value} below {field.low}")
    if field.high is not None and value > field.high:
        raise MessageError(f"field {name!r}: {value} above {field.high}")
    if field.items is not None and not all(
            isinstance(v, field.items) and not isinstance(v, bool)
            and not (field.items is int and v < 0) for v in value):
        raise MessageError(f"field {name!r}: every element must be a "
                           f"{'non-negative int' if field.items is int else field.items.__name__}")
    return value


# Every message may say which run it belongs to (the envelope's ``run``, beside ``seq``):
# a launcher's id, shared by the operators it starts.
MAX_RUN_CHARS = 64


def _check_run(run: Any) -> str:
    if not isinstance(run, str) or not 0 < len(run) <= MAX_RUN_CHARS:
        raise MessageError(f"run {str(run)[:80]!r}: expected a string of 1 to {MAX_RUN_CHARS} "
                           "characters")
    return run


def encode(kind: str, seq: int, stamp_ns: int | None = None, run: str | None = None,
           codecs: dict[str, str] | None = None, **fields: Any) -> bytes:
    """Encode one message of schema ``kind`` (e.g. ``"topnav.RGBD"``) to msgpack bytes;
    ``run``: the run it belongs to (see :class:`Inbox`), none when not given; ``codecs``:
    array field -> how it is compressed (module text; default raw)."""
    schema = SCHEMAS[kind]
    msg: dict[str, Any] = {
        "kind": kind,
        "v": SCHEMA_VERSION,
        "seq": int(seq),
        "stamp_ns": int(time.time_ns() if stamp_ns is None else stamp_ns),
    }
    if run:
        msg["run"] = _check_run(run)
    codecs = check_codecs(kind, codecs) if codecs else {}
    unknown = set(fields) - set(schema.fields)
    if unknown:
        raise MessageError(f"{kind}: unknown fields {sorted(unknown)}")
    for name, field in schema.fields.items():
        value = fields.get(name)
        if value is None:
            if not field.optional:
                raise MessageError(f"{kind}: missing field {name!r}")
            continue
        if isinstance(field.type, Array):
            msg[name] = _pack_array(name, value, field.type, codecs.get(name))
        else:
            if field.type is float:
                value = float(value)
            elif field.type is int:
                value = int(value)
            elif field.type is bool:
                value = bool(value)
            msg[name] = _check_scalar(name, value, field)
    return msgpack.packb(msg, use_bin_type=True)


def decode(payload: bytes, kind: str | None = None) -> dict[str, Any]:
    """Decode and validate one message; arrays come back as numpy arrays.

    ``kind`` is the schema the caller expects; ``None`` accepts any known schema.
    Raises :class:`MessageError` on anything malformed.
    """
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise MessageError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    try:
        msg = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types
        raise MessageError(f"not msgpack: {exc}") from None
    if not isinstance(msg, dict):
        raise MessageError(f"expected a map, got {type(msg).__name__}")
    got = msg.get("kind")
    # isinstance first: an unhashable kind (a list, a map) must not escape as TypeError.
    if not isinstance(got, str) or got not in SCHEMAS or (kind is not None and got != kind):
        raise MessageError(f"kind {got!r}, expected {kind or 'a known schema'!r}")
    if msg.get("v") != SCHEMA_VERSION:
        raise MessageError(f"{got}: schema version {msg.get('v')!r}, expected {SCHEMA_VERSION}")
    for name in ("seq", "stamp_ns"):
        _check_scalar(name, msg.get(name), Field(int, low=0))
    run = msg.get("run")
    if run is not None:
        _check_run(run)
    schema = SCHEMAS[got]
    out: dict[str, Any] = {"kind": got, "seq": msg["seq"], "stamp_ns": msg["stamp_ns"],
                           "run": run}
    for name, field in schema.fields.items():
        if name not in msg or msg[name] is None:
            if not field.optional:
                raise MessageError(f"{got}: missing field {name!r}")
            out[name] = None
            continue
        if isinstance(field.type, Array):
            out[name] = _unpack_array(name, msg[name], field.type)
        else:
            out[name] = _check_scalar(name, msg[name], field)
    if len({len(out[name]) for name in schema.same_rows}) > 1:
        raise MessageError(f"{got}: fields {', '.join(schema.same_rows)} must have as many rows")
    problem = schema.check(out) if schema.check is not None else None
    if problem:
        raise MessageError(f"{got}: {problem}")
    return out


# --------------------------------------------------------------------------- receiving


class Inbox:
    """Subscribe to one key, decode every sample, keep the newest good one per ``seq``.

    Malformed payloads are counted in ``dropped`` and dropped, and logged with their key at
    most once per ``DROP_LOG_INTERVAL_S`` (with the count since the last line: a flood of bad
    payloads must not flood the log). ``check`` (optional) is the receiver's own test of a
    well-formed message (e.g. an embedding as long as the map's): a reason it gives drops
    the message the same way. With ``run``, a message of another run (or of none) is
    counted in ``foreign`` and dropped the same way: a recording played into the bus, or a
    second launcher's camera, is never taken for this run's. ``on_message`` (optional) is
    called from Zenoh's thread with each decoded message; otherwise use :meth:`wait_for`.
    """

    def __init__(
        self,
        session: Any,
        key: str,
        kind: str,
        on_message: Callable[[dict[str, Any]], None] | None = None,
        keep: int = 64,
        run: str | None = None,
        check: Callable[[dict[str, Any]], str | None] | None = None,
    ) -> None:
        self.key, self.kind, self.dropped, self.received = key, kind, 0, 0
        self.run, self.foreign = run or None, 0
        self._check = check
        self._on_message, self._keep = on_message, keep
        self._by_seq: dict[int, dict[str, Any]] = {}
        self._latest: dict[str, Any] | None = None
        self._logged_drops, self._drop_logged_at = 0, -math.inf
        self._cond = threading.Condition()
        self._sub = session.declare_subscriber(key, self._handle)

    def _handle(self, sample: Any) -> None:
        try:
            msg = decode(sample.payload.to_bytes(), self.kind)
        except MessageError as exc:
            self._drop(sample.key_expr, str(exc))
            return
        if self.run is not None and msg["run"] != self.run:
            self._drop(sample.key_expr, f"run {msg['run'] or 'none'}, not this run's "
                                        f"{self.run}", foreign=True)
            return
        problem = self._check(msg) if self._check is not None else None
        if problem:
            self._drop(sample.key_expr, problem)
            return
        with self._cond:
            self.received += 1
            self._latest = msg
            self._by_seq[msg["seq"]] = msg
            while len(self._by_seq) > self._keep:
                del self._by_seq[min(self._by_seq)]
            self._cond.notify_all()
        if self._on_message is not None:
            self._on_message(msg)

    def _drop(self, key: Any, why: str, foreign: bool = False) -> None:
        now = time.monotonic()
        with self._cond:
            if foreign:
                self.foreign += 1
            else:
                self.dropped += 1
            total = self.dropped + self.foreign
            due = now - self._drop_logged_at >= DROP_LOG_INTERVAL_S
            if due:
                unseen = total - self._logged_drops - 1
                self._logged_drops, self._drop_logged_at = total, now
        if due:
            log.warning("dropped message on %s: %s%s", key, why,
                        f" ({unseen} more dropped since the last such line)" if unseen else "")

    @property
    def latest(self) -> dict[str, Any] | None:
        with self._cond:
            return self._latest

    def wait_for(self, seq: int, timeout: float,
                 stop: threading.Event | None = None) -> dict[str, Any] | None:
        """The message with this ``seq``, waiting up to ``timeout`` seconds (or until
        ``stop`` is set); ``None`` if it did not come."""
        return self._wait(lambda: self._by_seq.get(seq), timeout, stop)

    def wait_new(self, seen_seq: int | None, timeout: float,
                 stop: threading.Event | None = None) -> dict[str, Any] | None:
        """The newest message once its ``seq`` differs from ``seen_seq`` (the last one taken),
        waiting as :meth:`wait_for` does. Not "greater than": one stray message with a huge
        ``seq`` must not make every later frame look old (a restarted camera counts from 0)."""
        return self._wait(
            lambda: self._latest if self._latest is not None and self._latest["seq"] != seen_seq
            else None, timeout, stop)

    def wait_next(self, after_seq: int, timeout: float,
                  stop: threading.Event | None = None) -> dict[str, Any] | None:
        """The newest message with ``seq > after_seq``, waiting as :meth:`wait_for` does."""
        return self._wait(
            lambda: self._latest if self._latest is not None and self._latest["seq"] > after_seq
            else None, timeout, stop)

    def _wait(self, found: Callable[[], dict[str, Any] | None], timeout: float,
              stop: threading.Event | None) -> dict[str, Any] | None:
        deadline = time.monotonic() + timeout
        with self._cond:
            while (msg := found()) is None:
                left = deadline - time.monotonic()
                if left <= 0 or (stop is not None and stop.is_set()):
                    return None
                # Short slices when a stop flag is given: it is set from a signal handler.
                self._cond.wait(left if stop is None else min(left, 0.1))
            return msg

    def close(self) -> None:
        self._sub.undeclare()


def gather(inboxes: dict[str, Inbox], seq: int, timeout: float,
           stop: threading.Event | None = None) -> dict[str, dict[str, Any] | None]:
    """Frame ``seq``'s message from each inbox under one deadline for them all (``None``
    for those that missed it): a frame waits ``timeout`` at most, not once per input."""
    deadline = time.monotonic() + timeout
    return {name: inbox.wait_for(seq, max(0.0, deadline - time.monotonic()), stop)
            for name, inbox in inboxes.items()}


def fetch(session: Any, key: str, kind: str, timeout: float = 5.0) -> dict[str, Any]:
    """Query ``key`` and decode the first good reply; :class:`MessageError` if none came."""
    import zenoh

    problems = []
    try:
        replies = session.get(key, timeout=timeout)
    except zenoh.ZError as exc:  # not a key expression (a name no schema check caught)
        raise MessageError(f"query {key!r}: {str(exc).split(' at ')[0]}") from None
    for reply in replies:
        sample = reply.ok
        if sample is None:
            text = reply.err.payload.to_bytes()[:200].decode("utf-8", "replace")
            problems.append(f"error reply: {text}")
            continue
        try:
            return decode(sample.payload.to_bytes(), kind)
        except MessageError as exc:
            problems.append(str(exc))
    why = f": {'; '.join(problems)}" if problems else ""
    raise MessageError(f"query {key!r}: no valid {kind} reply within {timeout} s{why}")
