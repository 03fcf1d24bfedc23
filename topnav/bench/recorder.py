"""`topnav bench recorder --json`: does the recorder keep every sample of a 30 Hz camera?

This process plays a camera: it renders ``--views`` real RGB-D frames of a scene once (256x256,
the sim's renderer), then publishes them in turn as fresh ``camera/rgbd`` frames (new ``seq``
and stamp; same codec, same publisher as the camera operator) at ``--rate`` Hz for
``--minutes``, with a small ``cmd/action`` beside each. The recorder operator runs under a
supervisor, as in a run; ``--kill-at S`` SIGKILLs it S seconds in (the supervisor restarts
it). At the end the recorder is stopped with SIGINT and the recording (all its segments) is
compared with what was published, sample by sample::

    {"published": {"camera/rgbd": 18000, ...}, "recorded": {...}, "lost": 0, "repeated": 0,
     "dropped": 0, "missed": 0, "achieved_rate_hz": 30.0, "publish_ms_p99": 2.1, ...}

``lost``: published samples no segment holds; ``repeated``: samples held twice; ``dropped``,
``missed``: what the recorder itself counted (queue full; never arrived); ``late_frames``:
frames published more than one period behind schedule (this process, not the recorder,
fell behind).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from topnav.bench import with_machine
from topnav.cli.common import (
    OneLineArgumentParser,
    add_dataflow_args,
    add_progress_args,
    load_flow,
    progress_of,
)
from topnav.transport.dataflow import with_params


def render_views(scene: str, count: int) -> tuple[list[Any], np.ndarray]:
    """``count`` observations along the scene's first route (the expert drives it), and the
    camera intrinsics."""
    from topnav.sim import expert_action, make_env

    with make_env(scene, 0) as env:
        route = next(iter(env.routes.values()))
        views, index = [env.reset(route.start)], 0
        while len(views) < count:
            action, index = expert_action(env.pose, route.waypoints, index)
            if action == "finish":
                views.append(env.reset(route.start))
                index = 0
            else:
                views.append(env.step(action))
        return views, env.intrinsics


def held(path: Path) -> dict[str, set[int]]:
    """``seq`` of every message of the recording (all segments), per topic suffix; repeats
    counted under ``"_repeated"``."""
    from topnav.transport.recording import iter_messages, peek_header, segments

    out: dict[str, set[int]] = {}
    repeated = 0
    for part in segments(path):
        for topic, payload, _ in iter_messages(part):
            name = topic.split("/", 2)[2]
            seqs = out.setdefault(name, set())
            seq = peek_header(payload).get("seq")
            repeated += seq in seqs
            seqs.add(seq)
    out["_repeated"] = {repeated}
    return out


def main(argv: list[str]) -> int:
    parser = OneLineArgumentParser(prog="topnav bench recorder", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rate", type=float, default=30.0, help="frames per second (30)")
    parser.add_argument("--minutes", type=float, default=10.0, help="how long (10)")
    parser.add_argument("--kill-at", type=float, default=None, metavar="S",
                        help="SIGKILL the recorder S seconds in (its supervisor restarts it)")
    parser.add_argument("--scene", default="room")
    parser.add_argument("--views", type=int, default=60, help="distinct frames rendered (60)")
    parser.add_argument("--out", type=Path, default=None,
                        help="where the recording goes (default: a temporary folder, removed)")
    parser.add_argument("--json", action="store_true")
    add_dataflow_args(parser, private=True)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    if not args.rate > 0 or not args.minutes > 0 or args.views < 1:
        print("topnav bench recorder: --rate, --minutes and --views must be > 0",
              file=sys.stderr)
        return 2
    progress = progress_of(args)
    from topnav.tasks import supervise_until
    from topnav.transport.bus import COMMAND_KEY, FRAME_KEY, declare_publisher, encode, open_session
    from topnav.transport.dataflow import Supervisor

    flow = load_flow(args, private=True)
    progress(f"bench recorder: rendering {args.views} views of {args.scene}")
    views, K = render_views(args.scene, args.views)
    with tempfile.TemporaryDirectory(prefix="topnav-bench-recorder-") as tmp:
        folder = args.out or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        recording = folder / "bench-recorder.mcap"
        for old in [recording, *folder.glob("bench-recorder.seg*.mcap")]:
            old.unlink(missing_ok=True)
        flow = with_params(flow, recorder={"out": str(recording)})
        total = round(args.rate * args.minutes * 60)
        period = 1.0 / args.rate
        publish_s: list[float] = []
        late = 0
        with Supervisor(flow, only=["recorder"], log_dir=folder / "logs") as sup:
            session = open_session(connect=[flow.endpoint])
            try:
                frames = declare_publisher(session, flow.key(FRAME_KEY))
                commands = declare_publisher(session, flow.key(COMMAND_KEY))
                supervise_until(sup, lambda: Path(str(recording) + ".part").exists(), 60.0,
                                "bench recorder: the recorder")
                time.sleep(1.0)  # its subscription reaches these publishers
                bar = progress.bar("bench recorder", total=total, unit="frames")
                t0 = time.monotonic()
                killed = False
                for seq in range(total):
                    due = t0 + seq * period
                    now = time.monotonic()
                    if now < due:
                        time.sleep(due - now)
                    elif now - due > period:
                        late += 1
                    obs = views[seq % len(views)]
                    t = time.perf_counter()
                    frames.put(encode("topnav.RGBD", seq=seq, rgb=obs.rgb, depth=obs.depth, K=K,
                                      pose_gt=obs.pose, blocked=False, action="forward"))
                    commands.put(encode("topnav.Command", seq=seq, action="forward",
                                        source="bench"))
                    publish_s.append(time.perf_counter() - t)
                    if (args.kill_at is not None and not killed
                            and time.monotonic() - t0 >= args.kill_at):
                        os.kill(sup.pid("recorder"), signal.SIGKILL)
                        killed = True
                        progress(f"bench recorder: SIGKILL the recorder after frame {seq}")
                    if seq % 30 == 0:
                        sup.poll()
                        bar.update(seq - bar.n)
                bar.close()
                elapsed = time.monotonic() - t0
                time.sleep(2.0)  # the last samples reach the recorder
            finally:
                session.close()
        got = held(recording)
        repeated = got.pop("_repeated").pop()
        published = {FRAME_KEY: total, COMMAND_KEY: total}
        lost = sum(len(set(range(total)) - got.get(name, set())) for name in published)
        from topnav.transport.recording import segments, summarize

        parts = segments(recording)
        end = summarize(parts[-1])["metadata"].get("topnav.end", {})
        counted = {name: sum(json.loads(end.get(name, "{}")).values())
                   for name in ("dropped", "missed")}
        size = sum(os.path.getsize(p) for p in parts)
    ms = np.asarray(publish_s) * 1000.0
    report = {
        "scene": args.scene, "rate_hz": args.rate, "minutes": args.minutes,
        "kill_at_s": args.kill_at, "segments": len(parts),
        "published": published, "recorded": {k: len(v) for k, v in sorted(got.items())},
        "lost": lost, "repeated": int(repeated), **counted,
        "achieved_rate_hz": round(total / elapsed, 2), "late_frames": late,
        "publish_ms_median": round(float(np.median(ms)), 2),
        "publish_ms_p99": round(float(np.percentile(ms, 99)), 2),
        "recording_mb": round(size / 1e6, 1),
        "recorded_mb_per_s": round(size / 1e6 / elapsed, 2),
    }
    if args.json:
        print(json.dumps(with_machine(report)))
    else:
        print(f"published {total} frames at {report['achieved_rate_hz']} Hz over "
              f"{elapsed:.0f} s; lost {lost}, repeated {repeated}, dropped "
              f"{counted['dropped']}, missed {counted['missed']}; {report['recording_mb']} MB "
              f"in {len(parts)} segment(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
