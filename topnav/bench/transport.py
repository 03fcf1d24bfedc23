"""`topnav bench transport --json`: what one RGB-D frame costs on the wire, per codec and link.

A real 256x256 render goes from this process to an echo process that decodes it (as
perception must) and answers with a one-field ack; per codec setting (``camera.wire``) and
link the bench reports the payload size, the encode time, and ``transport_ms``: from handing
the frame to Zenoh to the ack's arrival (the link both ways, the receiver's decode, the tiny
ack). Both ends send every byte through the link: no shared memory, which Zenoh otherwise
uses between processes of one machine, even across namespaces. Links: loopback; with root, a
veth pair to a network namespace (a second host), as is and shaped with ``tc`` to each
``--mbit`` rate (what a Wi-Fi link to a perception host lets through). ``step_ms`` = encode
+ transport: what the codec adds to or saves from a step::

    {"links": [{"link": "veth 100 Mbit/s", "codec": "depth zstd, rgb jpeg",
                "bytes": 118000, "encode_ms": 6.1, "transport_ms": 12.0, "step_ms": 18.1}]}
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from typing import Any

import numpy as np

from topnav.bench import with_machine
from topnav.cli.common import OneLineArgumentParser, add_progress_args, progress_of

SETTINGS: dict[str, dict[str, str]] = {
    "raw": {},
    "depth zstd": {"depth": "zstd"},
    "depth zstd, rgb png": {"depth": "zstd", "rgb": "png"},
    "depth zstd, rgb jpeg": {"depth": "zstd", "rgb": "jpeg"},
}
PREFIX = "topnav/bench-transport"
ACK_KEY = "ack"


def echo(endpoint: str) -> int:
    """The far end: decode each frame, answer its seq (runs until its stdin closes); alive
    (a liveliness token, as operators are) once it subscribes."""
    import threading

    from topnav.transport.bus import FRAME_KEY, decode, encode, open_session
    from topnav.transport.runtime import alive_key

    session = open_session(connect=[endpoint], listen=[], shared_memory=False)
    ack = session.declare_publisher(f"{PREFIX}/{ACK_KEY}")

    def on_frame(sample: Any) -> None:
        msg = decode(sample.payload.to_bytes(), "topnav.RGBD")
        ack.put(encode("topnav.Command", seq=msg["seq"], action="forward", source="echo"))

    sub = session.declare_subscriber(f"{PREFIX}/{FRAME_KEY}", on_frame)
    token = session.liveliness().declare_token(alive_key(PREFIX, "echo"))
    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()
    done.wait()
    token.undeclare()
    sub.undeclare()
    session.close()
    return 0


def measure(endpoint: str, far: list[str], frame: dict[str, Any],
            repeats: int) -> list[dict[str, Any]]:
    """Every codec setting over one link: the hub here on ``endpoint``, ``far`` the echo's
    command line."""
    import queue

    from topnav.transport.bus import FRAME_KEY, declare_publisher, decode, encode, open_session
    from topnav.transport.runtime import wait_alive

    session = open_session(connect=[], listen=[endpoint], shared_memory=False)
    proc = subprocess.Popen([*far, "--echo", endpoint], stdin=subprocess.PIPE, text=True)
    rows = []
    try:
        if wait_alive(session, PREFIX, ["echo"], timeout=60.0):
            raise RuntimeError(f"the echo process did not start (exit {proc.poll()})")
        acks: queue.Queue = queue.Queue()
        sub = session.declare_subscriber(f"{PREFIX}/{ACK_KEY}",
                                         lambda s: acks.put(decode(s.payload.to_bytes())["seq"]))
        pub = declare_publisher(session, f"{PREFIX}/{FRAME_KEY}")  # as the camera's
        seq = 0
        for name, codecs in SETTINGS.items():
            encode_ms, transport_ms, size = [], [], 0
            for i in range(repeats + 2):  # the first two warm the link and the codecs
                seq += 1
                t0 = time.perf_counter()
                payload = encode("topnav.RGBD", seq=seq, codecs=codecs, **frame)
                t1 = time.perf_counter()
                pub.put(payload)
                while True:  # bounded by the get's timeout
                    if acks.get(timeout=30.0) == seq:
                        break
                t2 = time.perf_counter()
                if i >= 2:
                    encode_ms.append((t1 - t0) * 1e3)
                    transport_ms.append((t2 - t1) * 1e3)
                size = len(payload)
            enc, tr = float(np.median(encode_ms)), float(np.median(transport_ms))
            rows.append({"codec": name, "bytes": size, "encode_ms": round(enc, 2),
                         "transport_ms": round(tr, 2),
                         "transport_ms_p90": round(float(np.percentile(transport_ms, 90)), 2),
                         "step_ms": round(enc + tr, 2)})
        sub.undeclare()
    finally:
        proc.stdin.close()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        session.close()
    return rows


def main(argv: list[str]) -> int:
    parser = OneLineArgumentParser(prog="topnav bench transport", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--mbit", default="100,20", help="shaped veth rates, comma-separated "
                        "(default 100,20; '' for none)")
    parser.add_argument("--repeats", type=int, default=30, help="frames per setting (30)")
    parser.add_argument("--echo", metavar="ENDPOINT", help=argparse.SUPPRESS)
    parser.add_argument("--json", action="store_true")
    add_progress_args(parser)
    args = parser.parse_args(argv)
    if args.echo:
        return echo(args.echo)
    try:
        rates = [float(r) for r in args.mbit.split(",") if r.strip()]
    except ValueError:
        print(f"topnav bench transport: --mbit {args.mbit!r}: expected numbers",
              file=sys.stderr)
        return 2
    if args.repeats < 1 or any(r <= 0 for r in rates):
        print("topnav bench transport: --repeats and --mbit must be > 0", file=sys.stderr)
        return 2
    progress = progress_of(args)
    from topnav.bench.netns import NetnsUnavailable, veth_host
    from topnav.sim import make_env
    from topnav.transport.bus import free_loopback_endpoint

    with make_env("room", 0) as env:
        obs = env.reset(next(iter(env.routes.values())).start)
        frame = {"rgb": obs.rgb, "depth": obs.depth, "K": env.intrinsics, "blocked": False,
                 "action": "forward"}
    me = [sys.executable, "-m", "topnav", "bench", "transport"]
    links: list[dict[str, Any]] = []
    progress("bench transport: loopback")
    endpoint = free_loopback_endpoint()
    links += [{"link": "loopback", **row}
              for row in measure(endpoint, me, frame, args.repeats)]
    skipped = None
    for rate in [None, *rates]:
        label = "veth" if rate is None else f"veth {rate:g} Mbit/s"
        progress(f"bench transport: {label}")
        try:
            with veth_host(rate_mbit=rate) as host:
                endpoint = f"tcp/{host.local_ip}:{free_loopback_endpoint().rsplit(':', 1)[1]}"
                links += [{"link": label, **row} for row in measure(
                    endpoint, host.command(*me), frame, args.repeats)]
        except NetnsUnavailable as exc:
            skipped = f"veth links not measured: {exc}"
            break
    report = {"frame": "256x256 RGB-D, room", "repeats": args.repeats, "links": links,
              **({"skipped": skipped} if skipped else {})}
    if args.json:
        print(json.dumps(with_machine(report)))
    else:
        for row in links:
            print(f"{row['link']:<18} {row['codec']:<22} {row['bytes'] / 1e3:7.1f} kB  encode "
                  f"{row['encode_ms']:6.2f} ms  transport {row['transport_ms']:7.2f} ms  "
                  f"step {row['step_ms']:7.2f} ms")
        if skipped:
            print(skipped)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
