"""`topnav play FILE.mcap`: republish a recording on Zenoh with its original timing."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading

from topnav.bus import DEFAULT_ENDPOINT, open_session
from topnav.recording import RecordingError, play, summarize


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav play", description=__doc__)
    parser.add_argument("file", help="an MCAP recording")
    parser.add_argument("--endpoint", action="append", default=None,
                        help=f"Zenoh endpoint to connect to (repeatable; default {DEFAULT_ENDPOINT}"
                             " unless --listen is given)")
    parser.add_argument("--listen", action="append", default=None,
                        help="endpoint to listen on (e.g. serve the dataflow's endpoint yourself)")
    parser.add_argument("--rate", type=float, default=1.0,
                        help="speed factor (2 = twice as fast; inf = as fast as possible)")
    parser.add_argument("--topics", default=None,
                        help="comma-separated shell globs over full key expressions, "
                             "e.g. '*/camera/rgbd' (default: all)")
    parser.add_argument("--start", type=float, default=None,
                        help="seconds from the first message to start at")
    parser.add_argument("--end", type=float, default=None,
                        help="seconds from the first message to stop before")
    parser.add_argument("--loop", action="store_true", help="repeat until Ctrl-C")
    parser.add_argument("--max-loops", type=int, default=None, help="stop after N passes")
    parser.add_argument("--wait", type=float, default=2.0,
                        help="seconds to wait for a subscriber before playing (default 2)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    args = parser.parse_args(argv)

    try:
        info = summarize(args.file)
    except RecordingError as exc:
        print(f"topnav play: {exc}", file=sys.stderr)
        return 2
    if not info["finalized"]:
        print(f"topnav play: {args.file} is not finalized; playing up to its last chunk",
              file=sys.stderr)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    listen = args.listen or ["tcp/127.0.0.1:0"]
    connect = args.endpoint if args.endpoint is not None else (
        [] if args.listen else [DEFAULT_ENDPOINT])
    session = open_session(connect=connect, listen=listen)
    try:
        print(f"topnav play: {args.file} ({info['message_count']} messages, "
              f"{info['duration_s']:.2f} s) at rate {args.rate} via {connect or listen}",
              file=sys.stderr, flush=True)
        result = play(session, args.file, rate=args.rate, topics=args.topics,
                      start_s=args.start, end_s=args.end, loop=args.loop,
                      max_loops=args.max_loops, stop=stop, wait_s=args.wait)
    except ValueError as exc:
        print(f"topnav play: {exc}", file=sys.stderr)
        return 2
    finally:
        session.close()
    if args.json:
        print(json.dumps(result))
    else:
        print(f"topnav play: published {result['messages']} messages in {result['loops']} "
              f"pass(es), {result['elapsed_s']:.2f} s", file=sys.stderr)
    return 0
