"""`topnav bench faults --json`: one navigation task per fault, the fault injected mid-task.

The task is the demo's (the room map of two teach routes, the start of the first route to the
end of the second) without its obstacle. As soon as the planner has sent its command for
frame ``--at-step`` the bench SIGKILLs one operator (the supervisor restarts it), or stops
processes for ``--pause-s`` (SIGSTOP / SIGCONT): ``perception-pause`` the embedding and
registration (what a cut link to a perception host looks like to the robot; this bench does
not cut a real link between network namespaces), ``pause registration`` the registration
alone (a stalled operator, not a slow one). A row::

    {"fault": "pause registration", "finished": true, "goal_distance_m": 0.03,
     "forward_cmds_while_stale": 0, "forward_cmds_while_paused": 0, "stale_after_s": 1.25,
     "recovered_after_s": 2.6, "messages_lost_in_recording": 0,
     "messages_repeated_in_recording": 0, "stale_events": 1, "steps": 80}

``forward_cmds_while_stale``: forward commands published between a ``stale`` event and the
``resumed`` that ends it; ``forward_cmds_while_paused``: forward commands published between
the SIGSTOP and the SIGCONT (None for a kill); ``stale_after_s``: from the fault to the first
``stale`` event; ``recovered_after_s``: from the fault to the first command of a later frame;
``messages_lost_in_recording``: samples this bench's own subscriber saw on the bus that the
recording (all its segments) does not hold; ``messages_repeated_in_recording``: publications
(topic and Zenoh timestamp) the recording holds twice (a restarted recorder's history written
again).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from topnav.bench import with_machine
from topnav.cli.common import (
    OneLineArgumentParser,
    add_dataflow_args,
    add_progress_args,
    load_flow,
    progress_of,
)
from topnav.progress import Progress

FAULTS = ("none", "kill camera", "kill embedding", "kill registration", "kill policy",
          "kill watchdog", "kill planner", "kill recorder", "perception-pause",
          "pause registration")
PAUSED = {"perception-pause": ("embedding", "registration"),
          "pause registration": ("registration",)}
PAUSE_S = 2.0


class Injector:
    """The ``during`` hook of a navigation: injects ``fault`` once, watches the bus."""

    def __init__(self, fault: str, at_step: int, progress: Progress,
                 pause_s: float = PAUSE_S) -> None:
        self.fault, self.at_step, self.progress, self.pause_s = fault, at_step, progress, pause_s
        self.t_fault: float | None = None
        self.t_resumed: float | None = None
        self.seq_fault: int | None = None
        self.commands: list[tuple[float, int, str]] = []
        self.events: list[tuple[float, str]] = []
        self.observed: dict[str, int] = {}
        self._lock = threading.Lock()
        self._subs: list[Any] = []
        self._sup: Any = None

    def watch(self, session: Any, prefix: str) -> None:
        from topnav.transport.bus import COMMAND_KEY, EVENT_KEY, decode

        def on_sample(sample: Any) -> None:
            key = str(sample.key_expr)
            now = time.monotonic()
            with self._lock:
                self.observed[key] = self.observed.get(key, 0) + 1
            if key.endswith("/" + COMMAND_KEY) or key.endswith("/" + EVENT_KEY):
                try:
                    msg = decode(sample.payload.to_bytes())
                except ValueError:
                    return
                inject = False
                with self._lock:
                    if "action" in msg and key.endswith("/" + COMMAND_KEY):
                        self.commands.append((now, msg["seq"], msg["action"]))
                        # At once, not at the task's next poll: the operators have answered
                        # this frame and none has begun the next, so what the planner does
                        # next is the fault's doing alone.
                        inject = (self.t_fault is None and self._sup is not None
                                  and self.fault != "none" and msg["seq"] >= self.at_step)
                        if inject:
                            self.t_fault, self.seq_fault = now, msg["seq"]
                    elif key.endswith("/" + EVENT_KEY):
                        self.events.append((now, msg["event"]))
                if inject:
                    self._inject()

        self._subs.append(session.declare_subscriber(f"{prefix}/**", on_sample))

    def __call__(self, sup: Any, session: Any, seen: list[dict[str, Any]]) -> None:
        if not self._subs:
            self._sup = sup
            self.watch(session, sup.dataflow.prefix)
        if (self.fault in PAUSED and self.t_fault is not None and self.t_resumed is None
                and time.monotonic() - self.t_fault >= self.pause_s):
            self._resume()

    def _inject(self) -> None:
        if self.fault.startswith("kill "):
            name = self.fault.split()[1]
            pid = self._sup.pid(name)
            if pid is not None:
                os.kill(pid, signal.SIGKILL)
            self.progress(f"bench faults: SIGKILL {name} (pid {pid}) after frame "
                          f"{self.seq_fault}")
        else:
            self._signal(signal.SIGSTOP)
            self.progress(f"bench faults: {', '.join(PAUSED[self.fault])} stopped for "
                          f"{self.pause_s:g} s after frame {self.seq_fault}")

    def _resume(self) -> None:
        self._signal(signal.SIGCONT)
        self.t_resumed = time.monotonic()

    def _signal(self, sig: int) -> None:
        for name in PAUSED[self.fault]:
            pid = self._sup.pid(name)
            if pid is not None:
                os.kill(pid, sig)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        if self.fault in PAUSED and self.t_fault is not None and self.t_resumed is None:
            self._resume()  # a task that ended early must not leave its operators stopped

    def forward_while_stale(self) -> int:
        """Forward commands published inside a stale interval (stale .. resumed)."""
        intervals, opened = [], None
        for t, what in self.events:
            if what == "stale" and opened is None:
                opened = t
            elif what in ("resumed", "stopped", "finished") and opened is not None:
                intervals.append((opened, t))
                opened = None
        if opened is not None:
            intervals.append((opened, float("inf")))
        return sum(1 for t, _, action in self.commands if action == "forward"
                   and any(a < t < b for a, b in intervals))

    def forward_while_paused(self) -> int | None:
        """Forward commands published between the SIGSTOP and the SIGCONT of a pause."""
        if self.fault not in PAUSED or self.t_fault is None:
            return None
        end = self.t_resumed if self.t_resumed is not None else float("inf")
        return sum(1 for t, _, action in self.commands
                   if action == "forward" and self.t_fault < t < end)

    def stale_after_s(self) -> float | None:
        """From the fault to the first ``stale`` event after it."""
        if self.t_fault is None:
            return None
        later = [t for t, what in self.events if what == "stale" and t >= self.t_fault]
        return round(min(later) - self.t_fault, 3) if later else None

    def recovered_after_s(self) -> float | None:
        if self.t_fault is None:
            return None
        later = [t for t, seq, _ in self.commands if seq > self.seq_fault]
        return round(min(later) - self.t_fault, 2) if later else None


def recorded_counts(path: Path) -> dict[str, int]:
    from topnav.transport.recording import segments, summarize

    counts: dict[str, int] = {}
    for part in segments(path):
        for channel in summarize(part)["channels"]:
            counts[channel["topic"]] = counts.get(channel["topic"], 0) + channel["message_count"]
    return counts


def main(argv: list[str]) -> int:
    parser = OneLineArgumentParser(prog="topnav bench faults", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--faults", default=",".join(FAULTS),
                        help=f"comma-separated, of: {', '.join(FAULTS)}")
    parser.add_argument("--at-step", type=int, default=15, help="inject after this frame")
    parser.add_argument("--pause-s", type=float, default=PAUSE_S,
                        help=f"how long a pause fault stops its processes (default {PAUSE_S:g})")
    parser.add_argument("--out", type=Path, default=Path("out/bench-faults"))
    parser.add_argument("--json", action="store_true")
    add_dataflow_args(parser, private=True)
    add_progress_args(parser)
    args = parser.parse_args(argv)
    if not args.pause_s > 0:
        print(f"topnav bench faults: --pause-s {args.pause_s:g}: expected seconds > 0",
              file=sys.stderr)
        return 2
    chosen = [f.strip() for f in args.faults.split(",") if f.strip()]
    unknown = [f for f in chosen if f not in FAULTS]
    if unknown:
        print(f"topnav bench faults: --faults {', '.join(unknown)}: expected some of "
              f"{', '.join(FAULTS)}", file=sys.stderr)
        return 2
    from topnav.mapping.topomap import TopologicalMap
    from topnav.scenarios import DEMO_MAP, DEMO_TASK, node_of, start_pose, teach_scene
    from topnav.tasks import navigate
    from topnav.transport.recording import recorded_publications, segments

    flow = load_flow(args, private=True)
    progress = progress_of(args)
    summary = teach_scene(flow, DEMO_MAP, args.out / DEMO_MAP.scene, progress=progress)
    topo = TopologicalMap.load(summary["map"])
    goal = node_of(topo, DEMO_MAP.routes, DEMO_TASK.goal)
    start = start_pose(topo, DEMO_MAP.routes, DEMO_TASK, 0)
    rows = []
    bar = progress.bar("bench faults", total=len(chosen), unit="task", leave=True)
    for k, fault in enumerate(chosen, start=1):
        progress(f"bench faults [{k}/{len(chosen)}] {fault}")
        injector = Injector(fault, args.at_step, progress, pause_s=args.pause_s)
        recording = args.out / f"faults-{fault.replace(' ', '-')}.mcap"
        for old in [recording, *recording.parent.glob(recording.stem + ".seg*.mcap")]:
            old.unlink(missing_ok=True)
        try:
            result = navigate(flow, DEMO_MAP.scene, Path(summary["map"]), goal, start,
                              recording=recording, progress=progress, during=injector,
                              timeout_s=900.0)
        finally:
            injector.close()
        recorded = recorded_counts(recording)
        lost = sum(max(0, n - recorded.get(key, 0)) for key, n in injector.observed.items())
        repeated = sum(n - 1 for n in recorded_publications(segments(recording)).values()
                       if n > 1)
        rows.append({"fault": fault, "finished": result["finished"],
                     "goal_distance_m": result["goal_distance_m"],
                     "forward_cmds_while_stale": injector.forward_while_stale(),
                     "forward_cmds_while_paused": injector.forward_while_paused(),
                     "stale_after_s": injector.stale_after_s(),
                     "recovered_after_s": injector.recovered_after_s(),
                     "messages_lost_in_recording": lost,
                     "messages_repeated_in_recording": repeated,
                     "stale_events": sum(1 for _, e in injector.events if e == "stale"),
                     "steps": result["steps"], "reason": result["reason"]})
        progress(f"  -> {'finished' if result['finished'] else 'NOT finished'}, goal distance "
                 f"{result['goal_distance_m']} m, recovered after "
                 f"{rows[-1]['recovered_after_s']} s, {lost} messages missing from the recording")
        bar.update()
    bar.close()
    report = {"faults": rows}
    report = with_machine(report)
    print(json.dumps(report) if args.json else json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
