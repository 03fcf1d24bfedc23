"""`topnav view`: a live Foxglove WebSocket server on 127.0.0.1 showing a running dataflow.

It subscribes to everything under the robot's prefix like any other Zenoh client and never
slows the loop: Zenoh's callback only keeps the newest camera frame (topnav.viewers.foxglove_view.
LiveBridge), and conversion runs on its own thread, so a slow viewer loses frames, the robot
never waits. Open it in the Foxglove app: "Open connection", ws://127.0.0.1:PORT, and load
docs/foxglove-layout.json.
"""

from __future__ import annotations

import argparse

from topnav.cli.common import add_progress_args, fail, progress_of, stop_on_signals
from topnav.transport.bus import DEFAULT_ENDPOINT, DEFAULT_ROBOT, open_session, prefix_for


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="topnav view", description=__doc__)
    parser.add_argument("--endpoint", default=DEFAULT_ENDPOINT,
                        help=f"the dataflow's Zenoh endpoint (default {DEFAULT_ENDPOINT})")
    parser.add_argument("--robot", default=DEFAULT_ROBOT,
                        help=f"robot name: keys under topnav/ROBOT (default {DEFAULT_ROBOT})")
    parser.add_argument("--prefix", default=None,
                        help="key prefix to show instead of topnav/ROBOT (e.g. topnav/replay)")
    parser.add_argument("--port", type=int, default=8765,
                        help="WebSocket port on 127.0.0.1 (default 8765; 0 picks a free one)")
    parser.add_argument("--map", default=None, metavar="DIR",
                        help="the map folder the run serves: its nodes drawn where the sim's "
                             "ground truth has them (default: a drawing of the served graph)")
    parser.add_argument("--jpeg", action="store_true",
                        help="send the colour image as JPEG (CompressedImage) instead of raw")
    add_progress_args(parser)
    args = parser.parse_args(argv)
    if not 0 <= args.port <= 65535:
        return fail("topnav view", f"--port {args.port}: expected 0..65535")
    try:
        prefix = args.prefix or prefix_for(args.robot)
    except ValueError as exc:
        return fail("topnav view", str(exc))

    import foxglove

    from topnav.viewers.foxglove_view import FoxgloveView, LiveBridge, layout_from_folder

    folder = layout_from_folder(args.map) if args.map else None  # MapFileError: one line
    context = foxglove.Context()
    view = FoxgloveView(context, compressed=args.jpeg)
    try:
        server = foxglove.start_server(name=f"topnav view {prefix}", host="127.0.0.1",
                                       port=args.port, context=context)
    except RuntimeError as exc:
        return fail("topnav view", f"port {args.port}: {exc}")
    stop = stop_on_signals()
    session = open_session(connect=[args.endpoint])
    bridge = LiveBridge(session, prefix, view, folder)
    progress = progress_of(args)
    progress(f"topnav view: {prefix} via {args.endpoint} on ws://127.0.0.1:{server.port} "
        "(Ctrl-C stops)")
    try:
        stop.wait()
    finally:
        bridge.close()
        session.close()
        server.stop()
    progress(f"topnav view: converted {bridge.converted} messages, skipped "
        f"{bridge.samples.skipped} frames a slow viewer could not take")
    return 0
