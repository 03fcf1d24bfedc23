"""`topnav play FILE.mcap`: republish a recording on Zenoh with its original timing.

It refuses to publish into a prefix where operators are alive (their liveliness tokens):
replayed frames would mix with a live run's. ``--prefix`` replays under another prefix
(point viewers and operators there); ``--into-live`` publishes anyway.

``--foxglove`` serves the recording to the Foxglove app instead (a WebSocket server on
127.0.0.1, ``--port``), with the app's playback controls: play, pause, seek and speed
(topnav.viewers.foxglove_view.RecordingPlayer). Nothing goes on Zenoh then.
"""

from __future__ import annotations

import argparse
import json
import sys

from topnav.cli.common import stop_on_signals
from topnav.transport.bus import DEFAULT_ENDPOINT, open_session
from topnav.transport.recording import RecordingError, play, summarize
from topnav.transport.runtime import live_operators


def recorded_prefix(info: dict) -> str | None:
    """The key prefix a recording was made under (its metadata, else its first topic's)."""
    prefix = info.get("metadata", {}).get("topnav", {}).get("prefix")
    if prefix:
        return prefix
    topics = [c["topic"] for c in info["channels"]]
    parts = topics[0].split("/") if topics else []
    return "/".join(parts[:2]) if len(parts) > 2 else None


def serve_foxglove(args: argparse.Namespace) -> int:
    """``--foxglove``: serve the recording until Ctrl-C."""
    from topnav.viewers.foxglove_view import RecordingPlayer

    if not 0 <= args.port <= 65535:
        print(f"topnav play: --port {args.port}: expected 0..65535", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    try:
        player = RecordingPlayer(args.file, port=args.port, map_dir=args.map)
    except RuntimeError as exc:  # the port is taken
        print(f"topnav play: port {args.port}: {exc}", file=sys.stderr)
        return 2
    print(f"topnav play: {args.file} ({len(player.times)} messages, "
          f"{(player.times[-1] - player.times[0]) / 1e9:.2f} s) on "
          f"ws://127.0.0.1:{player.port}, paused at the start (Ctrl-C stops)",
          file=sys.stderr, flush=True)
    try:
        stop.wait()
    finally:
        player.close()
    return 0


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
    parser.add_argument("--prefix", default=None,
                        help="replay under this key prefix instead of the recorded one "
                             "(e.g. topnav/replay)")
    parser.add_argument("--into-live", action="store_true",
                        help="publish even where live operators are (they would take the "
                             "replayed messages as their run's)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")
    parser.add_argument("--foxglove", action="store_true",
                        help="serve the recording to the Foxglove app (WebSocket, with play, "
                             "pause, seek and speed) instead of publishing it on Zenoh")
    parser.add_argument("--port", type=int, default=8765,
                        help="with --foxglove: the WebSocket port on 127.0.0.1 (default 8765; "
                             "0 picks a free one)")
    parser.add_argument("--map", default=None, metavar="DIR",
                        help="with --foxglove: the map folder to draw (default: the recorded "
                             "run's)")
    args = parser.parse_args(argv)
    if args.foxglove:
        return serve_foxglove(args)

    try:
        info = summarize(args.file)
    except RecordingError as exc:
        print(f"topnav play: {exc}", file=sys.stderr)
        return 2
    if not info["finalized"]:
        print(f"topnav play: {args.file} is not finalized; playing up to its last chunk",
              file=sys.stderr)
    stop = stop_on_signals()
    listen = args.listen or ["tcp/127.0.0.1:0"]
    connect = args.endpoint if args.endpoint is not None else (
        [] if args.listen else [DEFAULT_ENDPOINT])
    recorded = recorded_prefix(info)
    target = args.prefix or recorded
    session = open_session(connect=connect, listen=listen)
    try:
        if target is not None and not args.into_live:
            alive = live_operators(session, target)
            if alive:
                print(f"topnav play: operators are live on {target} ({', '.join(alive)}); "
                      "replay under another --prefix, or pass --into-live", file=sys.stderr)
                return 2
        print(f"topnav play: {args.file} ({info['message_count']} messages, "
              f"{info['duration_s']:.2f} s) at rate {args.rate} via {connect or listen}",
              file=sys.stderr, flush=True)
        result = play(session, args.file, rate=args.rate, topics=args.topics,
                      start_s=args.start, end_s=args.end, loop=args.loop,
                      max_loops=args.max_loops, stop=stop, wait_s=args.wait,
                      prefix=(recorded, args.prefix) if args.prefix and recorded else None)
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
