"""`topnav run dataflow.yaml`: start and supervise the operators mapped to one machine.

    topnav run dataflow.yaml [--machine NAME] [--set op.key=value ...] [--only op1,op2]
                             [--endpoint E] [--duration S] [--log-dir DIR] [--check]
                             [--allow-camera-change]

Prints where each operator runs (machine, pid) and its key expressions, hosts
the Zenoh hub when this machine is the hub, restarts crashed operators with
back-off (the file's ``supervisor`` section) and stops everything on Ctrl-C or
SIGTERM. Exit code: 0 when all went well, 1 when an operator was given up on,
2 for a bad file or command line.
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import Any

from topnav.cli.common import add_camera_change_args, stop_on_signals, with_camera_change
from topnav.transport.dataflow import (
    DEFAULT_MACHINE,
    DataflowError,
    Supervisor,
    SupervisorError,
    format_table,
    load_dataflow,
    with_overrides,
)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="topnav run", description=__doc__.splitlines()[0])
    parser.add_argument("file", help="the dataflow file (dataflow.yaml)")
    parser.add_argument("--machine", default=DEFAULT_MACHINE,
                        help="start the operators mapped to this machine "
                             f"(default {DEFAULT_MACHINE})")
    parser.add_argument("--set", action="append", default=[], metavar="OP.KEY=VALUE",
                        help="override a parameter (also robot=, zenoh.endpoint=, "
                             "supervisor.KEY=); repeatable")
    parser.add_argument("--endpoint", default=None, metavar="ENDPOINT",
                        help="the hub's Zenoh endpoint (default: the file's zenoh.endpoint, "
                             "tcp/127.0.0.1:7447): a second run on this host needs its own")
    parser.add_argument("--only", default=None, metavar="OP1,OP2",
                        help="start only these operators (also those with autostart: false)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="stop after S seconds (default: run until Ctrl-C)")
    parser.add_argument("--log-dir", default=None,
                        help="write each operator's output to DIR/NAME.log")
    parser.add_argument("--check", action="store_true",
                        help="validate the file and print the table; start nothing")
    parser.add_argument("--log-level", default="INFO")
    add_camera_change_args(parser)
    return parser


def waiting_for_started(dataflow: Any, machine: str, only: list[str] | None) -> Any:
    """With ``--only``, each ``wait_for`` list keeps the operators that will run (those named,
    and those of other machines, which start there) and what names no operator, so that a
    camera started with fewer operators does not wait for ones that never come."""
    if only is None:
        return dataflow
    running = set(only) | {n for n, op in dataflow.operators.items() if op.machine != machine}
    trimmed = {f"{name}.wait_for": [w for w in op.params["wait_for"]
                                    if w in running or w not in dataflow.operators]
               for name, op in dataflow.operators.items()
               if isinstance(op.params.get("wait_for"), list)}
    return with_overrides(dataflow, trimmed) if trimmed else dataflow


def main(argv: list[str]) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s run %(levelname)s %(message)s")
    only = None if args.only is None else [n.strip() for n in args.only.split(",") if n.strip()]
    try:
        overrides = [*args.set, *([f"zenoh.endpoint={args.endpoint}"] if args.endpoint else [])]
        dataflow = waiting_for_started(
            with_camera_change(load_dataflow(args.file, overrides), args), args.machine, only)
        if args.check:
            dataflow.select(args.machine, only)
            print(format_table(dataflow, machine=args.machine))
            return 0
        supervisor = Supervisor(dataflow, machine=args.machine, only=only, log_dir=args.log_dir)
    except (DataflowError, SupervisorError) as exc:
        print(f"topnav run: {exc}", file=sys.stderr)
        return 2

    stop = stop_on_signals()
    try:
        supervisor.start()
    except SupervisorError as exc:
        supervisor.stop()
        print(f"topnav run: {exc}", file=sys.stderr)
        return 2
    print(supervisor.table(), flush=True)
    code = supervisor.run(duration=args.duration, stop=stop)
    if supervisor.failed:
        for name, why in supervisor.gave_up_on().items():
            print(f"topnav run: gave up on {name}: {why}", file=sys.stderr)
    return code
