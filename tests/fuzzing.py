"""Bad payloads for an operator input, from one valid message: the kinds a robot's bus meets.

``payloads(kind, fields, n, seed)`` yields ``n`` payloads, cycling through the mutations
below (seeded): random bytes, a truncated encoding, a field of the wrong type, an array of
the wrong dtype, shape or length, NaN and inf, a zero quaternion, a huge declared size,
huge, negative or non-integer ``seq``, ids that do not exist, a wrong ``kind`` or version, a
missing field, deep nesting, and valid messages with odd but legal values.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import msgpack
import numpy as np

from topnav.transport.bus import SCHEMAS, Array, encode

ODD_VALUES = (None, "x", "", 1.5, -1, 2**63, [], {}, True, b"\x00\xff", [None], {"a": 1},
              float("nan"), float("inf"))


def _array_map(dtype: str, shape: list[int], data: bytes) -> dict[str, Any]:
    return {"dtype": dtype, "shape": shape, "data": data}


def _mutate(base: dict[str, Any], kind: str, rng: np.random.Generator, which: int,
            odd_seqs: tuple[int, ...]) -> bytes:
    msg = dict(base)
    schema = SCHEMAS[kind]
    names = list(schema.fields)
    arrays = [n for n in names if isinstance(schema.fields[n].type, Array) and n in base]
    name = names[rng.integers(len(names))]
    if which == 0:  # random bytes
        return rng.bytes(int(rng.integers(0, 600)))
    if which == 1:  # truncated
        raw = msgpack.packb(msg, use_bin_type=True)
        return raw[:int(rng.integers(0, len(raw)))]
    if which == 2:  # a field of the wrong type
        msg[name] = ODD_VALUES[rng.integers(len(ODD_VALUES))]
    elif which == 3 and arrays:  # an array of the wrong dtype, shape or length
        a = arrays[rng.integers(len(arrays))]
        spec = schema.fields[a].type
        shape = [int(v) for v in rng.integers(0, 5, size=int(rng.integers(0, 4)))]
        msg[a] = _array_map(str(rng.choice(["float16", "object", "int8", spec.dtype])),
                            shape, rng.bytes(int(rng.integers(0, 64))))
    elif which == 4 and arrays:  # NaN or inf inside an array
        a = arrays[rng.integers(len(arrays))]
        spec = schema.fields[a].type
        value = base[a]
        arr = np.frombuffer(value["data"], dtype=np.dtype(spec.dtype).newbyteorder("<")).copy()
        if arr.size and arr.dtype.kind == "f":
            arr[rng.integers(arr.size)] = rng.choice([np.nan, np.inf, -np.inf])
        msg[a] = _array_map(value["dtype"], value["shape"], arr.tobytes())
    elif which == 5 and "q" in msg:  # a zero quaternion
        msg["q"] = _array_map("float64", [4], np.zeros(4).tobytes())
    elif which == 6 and arrays:  # a huge declared size (the data does not follow)
        a = arrays[rng.integers(len(arrays))]
        msg[a] = _array_map(base[a]["dtype"], [2**31, 2**31], b"")
    elif which == 7:  # seq: huge, negative, not an int
        msg["seq"] = [2**64 - 1, -1, -(2**63), 10**12, 1.5, "0", None][rng.integers(7)]
    elif which == 8:  # ids that do not exist
        for key in ("keyframe", "candidates", "keyframes"):
            if key in msg:
                msg[key] = ([10**9, 2**40] if key == "candidates" else
                            _array_map("int64", [1], np.array([10**9]).tobytes())
                            if key == "keyframes" else 10**9)
        msg["memory"] = msg.get("memory", "") + "-no-such-map"
    elif which == 9:  # kind or version
        if rng.integers(2):
            msg["kind"] = ["topnav.Nope", 7, None, ["x"], {"k": 1}][rng.integers(5)]
        else:
            msg["v"] = [0, 2, "1", None][rng.integers(4)]
    elif which == 10:  # a missing field
        msg.pop(name, None)
    elif which == 11:  # deep nesting
        nest: Any = 1
        for _ in range(int(rng.integers(50, 400))):
            nest = [nest]
        msg[name] = nest
    else:  # valid, with odd but legal values: another seq, a far-off one
        msg["seq"] = int(odd_seqs[rng.integers(len(odd_seqs))])
    return msgpack.packb(msg, use_bin_type=True)


MUTATIONS = 13


def payloads(kind: str, fields: dict[str, Any], n: int, seed: int = 0, seq: int = 0,
             odd_seqs: tuple[int, ...] = (0, 1, 2**32, 10**15)) -> Iterator[bytes]:
    """``n`` bad (or oddly valid: ``seq`` one of ``odd_seqs``) payloads for an input of
    schema ``kind``, from the valid message ``fields`` with ``seq``."""
    rng = np.random.default_rng(seed)
    base = msgpack.unpackb(encode(kind, seq=seq, **fields), raw=False)
    for k in range(n):
        yield _mutate(base, kind, rng, k % MUTATIONS, odd_seqs)
