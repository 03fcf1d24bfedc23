"""MCAP recording and playback of topnav's Zenoh traffic.

A recording holds every sample the recorder saw, payload bytes unchanged:

- one channel per key expression (topic = the full key expression), message
  encoding ``msgpack``;
- the channel's schema is named after the codec schema (``topnav.RGBD``, ...,
  see :data:`topnav.transport.bus.SCHEMAS`), chosen by the key's suffix (``camera/rgbd``)
  or else by the payload's ``kind``; its encoding is ``jsonschema`` and its data
  a JSON Schema of the msgpack map (arrays are maps ``{dtype, shape, data}``,
  ``data`` raw little-endian bytes). A key no schema knows gets a schema-less
  channel (schema id 0);
- ``log_time`` = receive time (ns since the Unix epoch, made non-decreasing so
  that file order is log-time order), ``publish_time`` = the sample's Zenoh timestamp
  (the publisher's clock; unique per publication, so a restarted recorder can tell what an
  earlier segment already holds), else the message's ``stamp_ns`` when the payload carries
  one, else the receive time;
  ``sequence`` = the message's ``seq`` when it fits in 32 bits;
- a ``topnav`` metadata record (prefix, schema version, start time).

Crash safety: the recorder writes to ``PATH.part`` and renames it to ``PATH``
only when :meth:`McapRecorder.close` has written the summary and index, so a
file named ``*.mcap`` is always complete. Chunks are flushed to the operating
system as they fill (``chunk_bytes``) or age (``flush_s``), so a recorder that
is killed leaves ``PATH.part`` readable up to its last complete chunk: the
official reader reads it linearly (``mcap.reader.NonSeekingReader``, which
raises ``EndOfFile`` at the torn tail), and :func:`summarize`,
:func:`iter_messages` and :func:`play` read it up to there and say so
(``finalized: False``). A recorder that starts where a killed one left ``PATH.part`` (a
restarted operator) first keeps that part as the segment ``PATH`` with ``.segN`` before
``.mcap`` (:func:`crashed_segment`), never truncating it; :func:`segments` lists a
recording's segments and ``topnav info`` reads them all. What the killed writer had not
written yet, and what was published while it was down, the restarted recorder reads back
from the publishers' histories (:class:`topnav.transport.bus.HistorySubscriber`), skipping what the
kept segments hold (:func:`recorded_publications`).
"""

from __future__ import annotations

import contextlib
import fnmatch
import json
import logging
import math
import os
import queue
import threading
import time
from collections import Counter
from collections.abc import Callable, Collection, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import msgpack
from mcap.reader import SeekingReader, make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

from topnav.transport import bus

log = logging.getLogger("topnav.recording")

MESSAGE_ENCODING = "msgpack"
SCHEMA_ENCODING = "jsonschema"
PART_SUFFIX = ".part"
DEFAULT_CHUNK_BYTES = 1024 * 1024
DEFAULT_FLUSH_S = 1.0
# The header fields encode() writes first; a peek stops after this many map entries.
_PEEK_ENTRIES = 8


class RecordingError(ValueError):
    """A recording that is missing, not MCAP, or unreadable; the text names the file."""


# --------------------------------------------------------------------------- schemas


def _json_type(field: bus.Field) -> dict[str, Any]:
    if isinstance(field.type, bus.Array):
        shape_items: list[dict[str, Any]] = [
            {"type": "integer", "minimum": 0} if n is None else {"const": n}
            for n in field.type.shape
        ]
        return {
            "type": "object",
            "properties": {
                "dtype": {"const": field.type.dtype},
                "shape": {"type": "array", "prefixItems": shape_items,
                          "minItems": len(shape_items), "maxItems": len(shape_items)},
                "data": {"description": "raw little-endian bytes (msgpack bin), C order; with "
                                        "codec, those bytes compressed (zstd) or the image "
                                        "file (png, jpeg)"},
                "codec": {"enum": sorted(bus.CODECS)},
            },
            "required": ["dtype", "shape", "data"],
        }
    names = {int: "integer", float: "number", str: "string", bool: "boolean",
             dict: "object", list: "array"}
    out: dict[str, Any] = {"type": names[field.type]}
    if field.choices is not None:
        out["enum"] = list(field.choices)
    if field.low is not None:
        out["minimum"] = field.low
    if field.high is not None:
        out["maximum"] = field.high
    return out


def schema_json(name: str) -> bytes:
    """The JSON Schema (as UTF-8 bytes) of codec schema ``name``, as stored in recordings."""
    schema = bus.SCHEMAS[name]
    props: dict[str, Any] = {
        "kind": {"const": name},
        "v": {"const": bus.SCHEMA_VERSION},
        "seq": {"type": "integer", "minimum": 0},
        "stamp_ns": {"type": "integer", "minimum": 0},
    }
    required = ["kind", "v", "seq", "stamp_ns"]
    for fname, field in schema.fields.items():
        props[fname] = _json_type(field)
        if not field.optional:
            required.append(fname)
    doc = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": name,
        "description": f"topnav message on '<prefix>/{schema.key}', msgpack-encoded",
        "type": "object",
        "properties": props,
        "required": required,
    }
    return json.dumps(doc, sort_keys=True).encode()


def schema_for(key: str, payload: bytes) -> str | None:
    """The codec schema name of a sample: by the key's suffix, else by the payload's kind."""
    for schema in bus.SCHEMAS.values():
        if key == schema.key or key.endswith("/" + schema.key):
            return schema.name
    kind = peek_header(payload).get("kind")
    return kind if isinstance(kind, str) and kind in bus.SCHEMAS else None


def peek_header(payload: bytes) -> dict[str, Any]:
    """``kind``, ``seq`` and ``stamp_ns`` of a payload, without unpacking its arrays.

    Reads only the first map entries (the codec writes the header first). Returns
    what it found; ``{}`` for a payload that is not a msgpack map.
    """
    unpacker = msgpack.Unpacker(raw=False, max_buffer_size=max(len(payload), 1))
    found: dict[str, Any] = {}
    try:
        unpacker.feed(payload)
        entries = unpacker.read_map_header()
        for _ in range(min(entries, _PEEK_ENTRIES)):
            name = unpacker.unpack()
            value = unpacker.unpack()
            if name in ("kind", "seq", "stamp_ns"):
                found[name] = value
                if len(found) == 3:
                    break
    except Exception:  # msgpack raises several unrelated types on bad input
        return found
    return found


def _u64(value: Any) -> int | None:
    if isinstance(value, int) and not isinstance(value, bool) and 0 <= value < 2**64:
        return value
    return None


# --------------------------------------------------------------------------- writing


def segment_path(path: str | os.PathLike[str], number: int) -> str:
    """``run.mcap`` -> ``run.seg1.mcap``: where a killed writer's part of ``path`` is kept."""
    root, ext = os.path.splitext(os.fspath(path))
    return f"{root}.seg{number}{ext or '.mcap'}"


def crashed_segment(path: str | os.PathLike[str]) -> str | None:
    """Keep ``path``'s ``.part`` (left by a killed writer) as its next free segment; its path,
    or None when there was none."""
    part = os.fspath(path) + PART_SUFFIX
    if not os.path.exists(part):
        return None
    number = 1
    while os.path.exists(segment_path(path, number)):
        number += 1
    os.replace(part, segment_path(path, number))
    return segment_path(path, number)


def segments(path: str | os.PathLike[str]) -> list[str]:
    """The files of one recording, in order: its kept segments, then ``path`` (or its
    ``.part`` while a writer is on it), those that exist."""
    out, number = [], 1
    while os.path.exists(segment_path(path, number)):
        out.append(segment_path(path, number))
        number += 1
    for last in (os.fspath(path), os.fspath(path) + PART_SUFFIX):
        if os.path.exists(last):
            out.append(last)
            break
    return out


class McapRecorder:
    """Write samples to an MCAP file, chunked, flushed as it goes; thread-safe.

    ``path`` is where the finished file lands; until :meth:`close` it is
    ``path + ".part"``. A chunk ends (is compressed and flushed to the OS) when
    it holds ``chunk_bytes`` of payload or its oldest message is ``flush_s`` old
    (checked on each write and on :meth:`flush_if_due`).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
        flush_s: float = DEFAULT_FLUSH_S,
        compression: str = "zstd",
        metadata: dict[str, str] | None = None,
    ) -> None:
        if chunk_bytes <= 0:
            raise ValueError(f"chunk_bytes {chunk_bytes}: expected > 0")
        if flush_s <= 0:
            raise ValueError(f"flush_s {flush_s}: expected > 0")
        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                 "none": CompressionType.NONE}
        if compression not in kinds:
            raise ValueError(f"compression {compression!r}: expected one of {sorted(kinds)}")
        self.path = os.fspath(path)
        self.part_path = self.path + PART_SUFFIX
        self.chunk_bytes, self.flush_s = int(chunk_bytes), float(flush_s)
        self.message_count = 0
        self.counts: dict[str, int] = {}
        self.closed = False
        self._lock = threading.Lock()
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._last_log_ns = 0
        self._pending_bytes = 0
        self._pending_since: float | None = None
        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        self.kept_segment = crashed_segment(self.path)  # never truncate a killed writer's part
        self._file: IO[bytes] = open(self.part_path, "wb")  # noqa: SIM115 (closed in close())
        # We decide when a chunk ends (size or age), so the writer never cuts one itself.
        self._writer = Writer(self._file, chunk_size=2**62, compression=kinds[compression])
        self._writer.start(profile="", library=f"topnav {LIBRARY_IDENTIFIER}")
        meta = {"schema_version": str(bus.SCHEMA_VERSION),
                "started_ns": str(time.time_ns()), **(metadata or {})}
        self._writer.add_metadata("topnav", {str(k): str(v) for k, v in meta.items()})
        self._file.flush()

    @classmethod
    def open(cls, path: str | os.PathLike[str], **options: Any) -> McapRecorder:
        """Start a recording at ``path`` (see the class for ``options``)."""
        return cls(path, **options)

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def _channel(self, key: str, payload: bytes) -> int:
        channel = self._channels.get(key)
        if channel is None:
            name = schema_for(key, payload)
            schema_id = 0
            if name is not None:
                schema_id = self._schemas.get(name, 0)
                if not schema_id:
                    schema_id = self._writer.register_schema(
                        name=name, encoding=SCHEMA_ENCODING, data=schema_json(name))
                    self._schemas[name] = schema_id
            channel = self._writer.register_channel(
                topic=key, message_encoding=MESSAGE_ENCODING, schema_id=schema_id)
            self._channels[key] = channel
        return channel

    def write(self, key: str, payload: bytes, log_time_ns: int | None = None,
              publish_time_ns: int | None = None) -> bool:
        """Record one sample received on ``key`` at ``log_time_ns`` (default: now), published
        at ``publish_time_ns`` (default: the payload's stamp, else the log time).

        Returns ``False`` (and writes nothing) once the recorder is closed: a
        sample that races shutdown is dropped, never an error in Zenoh's thread.
        """
        if not isinstance(key, str) or not key:
            raise ValueError(f"key {key!r}: expected a non-empty key expression")
        payload = bytes(payload)
        now = time.time_ns() if log_time_ns is None else int(log_time_ns)
        header = peek_header(payload)
        with self._lock:
            if self.closed:
                return False
            log_ns = max(now, self._last_log_ns)
            self._last_log_ns = log_ns
            seq = header.get("seq")
            self._writer.add_message(
                channel_id=self._channel(key, payload),
                log_time=log_ns,
                data=payload,
                publish_time=(_u64(publish_time_ns) or _u64(header.get("stamp_ns"))
                              or log_ns),
                sequence=seq if _u64(seq) is not None and seq < 2**32 else 0,
            )
            self.message_count += 1
            self.counts[key] = self.counts.get(key, 0) + 1
            self._pending_bytes += len(payload)
            if self._pending_since is None:
                self._pending_since = time.monotonic()
            self._maybe_flush()
        return True

    def _maybe_flush(self) -> None:
        if self._pending_since is None:
            return
        if (self._pending_bytes >= self.chunk_bytes
                or time.monotonic() - self._pending_since >= self.flush_s):
            self._writer.flush()  # ends the chunk, writes it and its index, flushes the file
            self._pending_bytes, self._pending_since = 0, None

    def flush_if_due(self) -> None:
        """End the open chunk if it is ``flush_s`` old (call this from a loop when idle)."""
        with self._lock:
            if not self.closed:
                self._maybe_flush()

    def close(self, metadata: dict[str, str] | None = None) -> None:
        """Write ``metadata`` (a ``topnav.end`` record: what is only known at the end),
        the summary and index, fsync, and rename ``PATH.part`` to ``PATH``."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            try:
                if metadata:
                    self._writer.add_metadata("topnav.end", {str(k): str(v)
                                                             for k, v in metadata.items()})
                self._writer.finish()
                self._file.flush()
                os.fsync(self._file.fileno())
            finally:
                self._file.close()
            os.replace(self.part_path, self.path)


class QueuedRecorder:
    """Samples handed over from Zenoh's callback thread, written by a thread of their own.

    :meth:`put` never blocks the callback (compression and disk writes happen on the
    writer thread): a sample that finds the bounded queue (``max_samples``) full is dropped
    and counted per key, logged at most once per ``DROP_LOG_INTERVAL_S``; :meth:`missed`
    counts samples the bus says never arrived. ``held`` gives the ``(key, publish_time_ns)``
    of samples earlier segments already hold (a restarted recorder's history repeats them),
    which are not written again; the writer thread calls it before it writes anything, so
    that reading those segments does not delay the subscription (samples queue meanwhile).
    :meth:`close` writes the rest, then the counts (``topnav.end`` metadata: ``dropped`` and
    ``missed`` as JSON, which ``topnav info`` shows) and finalises the file.
    """

    def __init__(self, recorder: McapRecorder, max_samples: int = 4096,
                 held: Callable[[], Collection[tuple[str, int]]] = tuple) -> None:
        if max_samples < 1:
            raise ValueError(f"max_samples {max_samples}: expected >= 1")
        self.recorder = recorder
        self.dropped: dict[str, int] = {}
        self.missing: dict[str, int] = {}
        self.repeated = 0  # history samples an earlier segment holds
        self._held_by = held
        self._queue: queue.Queue = queue.Queue(maxsize=max_samples)
        self._logged_at = -math.inf
        self._thread = threading.Thread(target=self._drain, name="recorder-writer", daemon=True)
        self._thread.start()

    def put(self, key: str, payload: bytes, publish_time_ns: int | None = None) -> None:
        """Queue one sample received now on ``key`` (from any thread; never blocks)."""
        try:
            self._queue.put_nowait((key, bytes(payload), time.time_ns(), publish_time_ns))
        except queue.Full:
            self.dropped[key] = self.dropped.get(key, 0) + 1
            now = time.monotonic()
            if now - self._logged_at >= bus.DROP_LOG_INTERVAL_S:
                self._logged_at = now
                log.warning("recorder queue full (%d samples): dropped %d samples so far",
                            self._queue.maxsize, sum(self.dropped.values()))

    def _drain(self) -> None:
        idle_s = min(0.25, self.recorder.flush_s / 2)
        held = self._held_by()
        while True:
            try:
                item = self._queue.get(timeout=idle_s)
            except queue.Empty:
                self.recorder.flush_if_due()
                continue
            if item is None:
                return
            if held and (item[0], item[3]) in held:
                self.repeated += 1
                continue
            self.recorder.write(*item)

    def missed(self, publisher: str, count: int) -> None:
        """Count ``count`` samples of ``publisher`` the bus lost before they reached us."""
        self.missing[publisher] = self.missing.get(publisher, 0) + count
        log.warning("recorder: %d samples of publisher %s never arrived", count, publisher)

    def close(self) -> None:
        """Write what is queued, then the drop counts, and finalise the file."""
        self._queue.put(None)  # after every sample already queued
        self._thread.join()
        self.recorder.close({"dropped": json.dumps(self.dropped, sort_keys=True),
                             "missed": json.dumps(self.missing, sort_keys=True)})


# --------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class _Item:
    topic: str
    schema: str
    encoding: str
    message: Message


def _open(path: str | os.PathLike[str]) -> IO[bytes]:
    path = os.fspath(path)
    if not os.path.exists(path):
        hint = ""
        if os.path.exists(path + PART_SUFFIX):
            hint = (f"; {path + PART_SUFFIX!r} exists: a recording not finalised (recorder still"
                    " running, or killed) - read that file to use what it holds")
        raise RecordingError(f"recording {path!r}: no such file{hint}")
    if os.path.isdir(path):
        raise RecordingError(f"recording {path!r}: is a directory, expected an MCAP file")
    f = open(path, "rb")  # noqa: SIM115 (callers close it)
    if f.read(8) != b"\x89MCAP0\r\n":
        f.close()
        raise RecordingError(f"recording {path!r}: not an MCAP file (bad magic bytes)")
    f.seek(0)
    return f


def _reader(f: IO[bytes]) -> Any:
    """The official reader over ``f`` from its start (each query needs a fresh one)."""
    f.seek(0)
    return make_reader(f)


def _summary(f: IO[bytes]) -> Any:
    """The summary section of a finalised file, ``None`` for a file without one."""
    try:
        reader = _reader(f)
        if not isinstance(reader, SeekingReader):
            return None
        return reader.get_summary()
    except Exception:  # no (valid) footer: the recorder did not finish - read linearly
        return None


class _Linear:
    """Read an MCAP file front to back, stopping quietly at a torn tail."""

    def __init__(self, f: IO[bytes]) -> None:
        self._f = f
        self.truncated = False
        self.error = ""
        self.metadata: dict[str, dict[str, str]] = {}

    def __iter__(self) -> Iterator[_Item]:
        self._f.seek(0)
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        try:
            for record in StreamReader(self._f).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Metadata):
                    self.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Message):
                    channel = channels[record.channel_id]
                    schema = schemas.get(channel.schema_id)
                    yield _Item(channel.topic, schema.name if schema else "",
                                channel.message_encoding, record)
        except Exception as exc:  # anything past the last whole record is a torn tail
            self.truncated = True
            self.error = f"{type(exc).__name__}: {exc}".rstrip(": ")


def _metadata(f: IO[bytes]) -> dict[str, dict[str, str]]:
    reader = _reader(f)
    return {m.name: dict(m.metadata) for m in reader.iter_metadata()}


def summarize(path: str | os.PathLike[str]) -> dict[str, Any]:
    """What a recording holds, as plain data (the ``topnav info --json`` output).

    Keys: ``path``, ``finalized`` (summary and index present), ``truncated`` and
    ``error`` (a torn tail, unfinalised files only), ``message_count``,
    ``channel_count``, ``first_stamp_ns`` / ``last_stamp_ns`` (log times, ns since
    the epoch; ``None`` when empty), ``duration_s`` (last - first), ``metadata``,
    and ``channels``: one entry per topic, sorted, with ``topic``, ``schema`` (""
    for none), ``message_encoding``, ``message_count``, ``bytes``,
    ``first_stamp_ns``, ``last_stamp_ns`` and ``rate_hz`` = (count - 1) / span
    (0.0 with fewer than two messages or a zero span).
    """
    with _open(path) as f:
        summary = _summary(f)
        linear = None
        if summary is not None:
            items: Iterable[_Item] = (
                _Item(c.topic, summary.schemas[c.schema_id].name if c.schema_id else "",
                      c.message_encoding, m)
                for _, c, m in _reader(f).iter_messages(log_time_order=False)
            )
        else:
            linear = _Linear(f)
            items = linear
        per: dict[str, dict[str, Any]] = {}
        for item in items:
            entry = per.get(item.topic)
            t = item.message.log_time
            if entry is None:
                entry = per[item.topic] = {
                    "topic": item.topic, "schema": item.schema,
                    "message_encoding": item.encoding, "message_count": 0, "bytes": 0,
                    "first_stamp_ns": t, "last_stamp_ns": t,
                }
            entry["message_count"] += 1
            entry["bytes"] += len(item.message.data)
            entry["first_stamp_ns"] = min(entry["first_stamp_ns"], t)
            entry["last_stamp_ns"] = max(entry["last_stamp_ns"], t)
        if summary is not None:
            # Channels that never got a message still belong in the table.
            for c in summary.channels.values():
                per.setdefault(c.topic, {
                    "topic": c.topic,
                    "schema": summary.schemas[c.schema_id].name if c.schema_id else "",
                    "message_encoding": c.message_encoding, "message_count": 0, "bytes": 0,
                    "first_stamp_ns": None, "last_stamp_ns": None,
                })
            metadata = _metadata(f)
        else:
            assert linear is not None
            metadata = linear.metadata
    channels = [per[t] for t in sorted(per)]
    for c in channels:
        span = (c["last_stamp_ns"] - c["first_stamp_ns"]) / 1e9 if c["message_count"] else 0.0
        c["rate_hz"] = (c["message_count"] - 1) / span if c["message_count"] > 1 and span else 0.0
    stamped = [c for c in channels if c["message_count"]]
    first = min((c["first_stamp_ns"] for c in stamped), default=None)
    last = max((c["last_stamp_ns"] for c in stamped), default=None)
    return {
        "path": os.fspath(path),
        "finalized": summary is not None,
        "truncated": bool(linear and linear.truncated),
        "error": linear.error if linear else "",
        "message_count": sum(c["message_count"] for c in channels),
        "channel_count": len(channels),
        "first_stamp_ns": first,
        "last_stamp_ns": last,
        "duration_s": (last - first) / 1e9 if first is not None else 0.0,
        "metadata": metadata,
        "channels": channels,
    }


def topics_of(path: str | os.PathLike[str]) -> list[str]:
    """The topics (key expressions) a recording has messages on, sorted."""
    with _open(path) as f:
        summary = _summary(f)
        if summary is not None:
            counts = summary.statistics.channel_message_counts if summary.statistics else {}
            return sorted({c.topic for c in summary.channels.values() if counts.get(c.id)})
        return sorted({item.topic for item in _Linear(f)})


def _topic_match(topic: str, patterns: list[str] | None) -> bool:
    return patterns is None or any(fnmatch.fnmatchcase(topic, p) for p in patterns)


def _patterns(topics: str | Iterable[str] | None) -> list[str] | None:
    """Shell globs over full key expressions; a string may hold several, comma-separated."""
    if topics is None:
        return None
    items = topics.split(",") if isinstance(topics, str) else list(topics)
    out = [p.strip() for p in items if p.strip()]
    if not out:
        raise ValueError("topics: expected at least one glob, e.g. 'topnav/robot/camera/*'")
    return out


def _check_window(start_s: float | None, end_s: float | None) -> None:
    if start_s is not None and start_s < 0:
        raise ValueError(f"start {start_s} s: expected >= 0 (seconds from the first message)")
    if end_s is not None and end_s < 0:
        raise ValueError(f"end {end_s} s: expected >= 0 (seconds from the first message)")
    if start_s is not None and end_s is not None and end_s < start_s:
        raise ValueError(f"end {end_s} s is before start {start_s} s")


def iter_messages(
    path: str | os.PathLike[str],
    topics: str | Iterable[str] | None = None,
    start_s: float | None = None,
    end_s: float | None = None,
) -> Iterator[tuple[str, bytes, int]]:
    """``(topic, payload, log_time_ns)`` of a recording, in log-time order.

    ``topics``: shell globs (``fnmatch``, ``*`` also matches ``/``) over the full
    key expression, e.g. ``"*/camera/rgbd"``; ``None`` for all. ``start_s`` /
    ``end_s``: seconds from the recording's first message; a message at ``t`` is
    kept when ``start_s <= t < end_s``. An unfinalised file (a recorder that
    crashed) is read up to its last complete record.
    """
    patterns = _patterns(topics)
    _check_window(start_s, end_s)
    with _open(path) as f:
        summary = _summary(f)
        if summary is not None:
            stats = summary.statistics
            if stats is None or stats.message_count == 0:
                return
            t0 = stats.message_start_time
            wanted = sorted({c.topic for c in summary.channels.values()
                             if _topic_match(c.topic, patterns)})
            if not wanted:
                return
            start_ns = None if start_s is None else t0 + round(start_s * 1e9)
            end_ns = None if end_s is None else t0 + round(end_s * 1e9)
            for _, channel, message in _reader(f).iter_messages(
                topics=wanted, log_time_order=True, starting_at=start_ns, ending_before=end_ns,
            ):
                yield channel.topic, message.data, message.log_time
            return
        t0 = None
        for item in _Linear(f):
            t = item.message.log_time
            if t0 is None:
                t0 = t
            rel = (t - t0) / 1e9
            if start_s is not None and rel < start_s:
                continue
            if end_s is not None and rel >= end_s:
                break  # the recorder writes in log-time order
            if _topic_match(item.topic, patterns):
                yield item.topic, item.message.data, t


def recorded_publications(paths: Iterable[str | os.PathLike[str]]) -> Counter[tuple[str, int]]:
    """How often the files hold each ``(topic, publish_time_ns)``: each publication once,
    unless a restarted recorder wrote one twice (read up to a torn tail)."""
    held: Counter[tuple[str, int]] = Counter()
    for path in paths:
        with _open(path) as f:
            held.update((item.topic, item.message.publish_time) for item in _Linear(f))
    return held


def recorded_frames(path: str | os.PathLike[str]) -> Iterator[dict[str, Any]]:
    """The decoded ``camera/rgbd`` frames of a recording, each ``seq`` once (heartbeats
    repeat a frame), in recorded order."""
    seen: set[int] = set()
    for _topic, payload, _t in iter_messages(path, topics=f"*/{bus.FRAME_KEY}"):
        msg = bus.decode(payload, "topnav.RGBD")
        if msg["seq"] not in seen:
            seen.add(msg["seq"])
            yield msg


def recorded_embeddings(path: str | os.PathLike[str]) -> dict[int, Any]:
    """The ``perception/embedding`` vectors of a recording by frame ``seq`` (the first of
    each): what the run's planner compared its places with."""
    out: dict[int, Any] = {}
    for _topic, payload, _t in iter_messages(path, topics=f"*/{bus.EMBEDDING_KEY}"):
        msg = bus.decode(payload, "topnav.Embedding")
        out.setdefault(int(msg["seq"]), msg["vector"])
    return out


def recorded_dataflow(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """The run a recording was made by (robot, operators with their modules and parameters),
    as its recorder kept it; None for a recording without it (made by hand, or older)."""
    meta = summarize(path)["metadata"].get("topnav", {})
    if not meta.get("dataflow"):
        return None
    try:
        described = json.loads(meta["dataflow"])
    except json.JSONDecodeError as exc:
        raise RecordingError(f"{path}: its dataflow metadata is not JSON ({exc})") from None
    if not isinstance(described, dict) or not isinstance(described.get("operators"), dict):
        raise RecordingError(f"{path}: its dataflow metadata has no operators")
    return described


def recorded_folder(recording: str | os.PathLike[str], described: dict[str, Any],
                    named: str) -> Path | None:
    """Where a folder the recorded run named (``named``, e.g. its map operator's ``path``) is
    now, or None when it is not found. A relative name is tried as the run's launcher saw it
    (from the directory the recorder's relative ``out`` was relative to), then from the
    working directory, then from the recording's folder and each one above it."""
    path = Path(named)
    if path.is_absolute():
        return path if path.exists() else None
    here = Path(recording).resolve()
    bases = [Path.cwd(), *here.parents]
    out = described["operators"].get("recorder", {}).get("params", {}).get("out", "")
    if out and not os.path.isabs(out) and here.as_posix().endswith("/" + Path(out).as_posix()):
        bases.insert(0, Path(here.as_posix()[:-len(Path(out).as_posix())]))
    return next((base / path for base in bases if (base / path).exists()), None)


# --------------------------------------------------------------------------- playback


def play(
    session: Any,
    path: str | os.PathLike[str],
    rate: float = 1.0,
    topics: str | Iterable[str] | None = None,
    start_s: float | None = None,
    end_s: float | None = None,
    loop: bool = False,
    max_loops: int | None = None,
    stop: threading.Event | None = None,
    wait_s: float = 0.0,
    prefix: tuple[str, str] | None = None,
) -> dict[str, Any]:
    """Republish a recording's payloads, unchanged, on their original key expressions (with
    ``prefix = (recorded, new)``, under ``new`` instead of ``recorded``).

    Timing follows the log times divided by ``rate`` (``float("inf")`` for as
    fast as possible). ``loop`` repeats until ``stop`` is set or ``max_loops``
    passes were played (``max_loops`` alone also repeats). ``wait_s``: first wait
    up to this long for a subscriber matching any played topic. Publishing blocks
    rather than drops when Zenoh's queue is full; the player keeps no history (the
    file is one). Returns ``messages`` (published),
    ``loops`` (complete passes), ``topics`` (count per topic), ``elapsed_s`` and
    ``stopped`` (whether ``stop`` ended it).
    """

    if not rate > 0:
        raise ValueError(f"rate {rate}: expected > 0")
    if max_loops is not None and max_loops < 1:
        raise ValueError(f"max_loops {max_loops}: expected >= 1")
    _check_window(start_s, end_s)
    patterns = _patterns(topics)
    passes = max_loops if max_loops is not None else (None if loop else 1)
    stop = stop or threading.Event()
    publishers: dict[str, Any] = {}

    def publisher(topic: str) -> Any:
        pub = publishers.get(topic)
        if pub is None:
            key = topic
            if prefix is not None and (topic + "/").startswith(prefix[0] + "/"):
                key = prefix[1] + topic[len(prefix[0]):]
            # The file is the history: the player keeps none of its own.
            pub = publishers[topic] = bus.declare_publisher(session, key, history=False)
        return pub

    if wait_s > 0:
        for topic in topics_of(path):
            if _topic_match(topic, patterns):
                publisher(topic)
        deadline = time.monotonic() + wait_s
        while (publishers and time.monotonic() < deadline and not stop.is_set()
               and not any(p.matching_status.matching for p in publishers.values())):
            stop.wait(0.01)

    counts: dict[str, int] = {}
    sent = loops = 0
    started = time.monotonic()
    try:
        while passes is None or loops < passes:
            wall0, t0 = time.monotonic(), None
            for topic, payload, log_ns in iter_messages(path, patterns, start_s, end_s):
                if t0 is None:
                    t0 = log_ns
                delay = wall0 + (log_ns - t0) / 1e9 / rate - time.monotonic()
                if (delay > 0 and stop.wait(delay)) or stop.is_set():
                    break
                publisher(topic).put(payload)
                counts[topic] = counts.get(topic, 0) + 1
                sent += 1
            if stop.is_set():
                break
            loops += 1
            if t0 is None:
                break  # nothing selected: looping would spin
    finally:
        for pub in publishers.values():
            with contextlib.suppress(Exception):
                pub.undeclare()
    return {"messages": sent, "loops": loops, "topics": counts,
            "elapsed_s": time.monotonic() - started, "stopped": stop.is_set()}


__all__ = [
    "MESSAGE_ENCODING", "SCHEMA_ENCODING", "McapRecorder", "RecordingError", "iter_messages",
    "peek_header", "play", "schema_for", "schema_json", "summarize", "topics_of",
]
