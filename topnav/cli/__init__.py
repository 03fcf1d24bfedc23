"""The `topnav` command.

Each command lives in its own module of this package with a
`main(argv: list[str]) -> int`; it is imported only when run, so that
`topnav sim list` does not pay for importing torch.
"""

from __future__ import annotations

import importlib
import signal
import sys

from topnav import __version__
from topnav.cli.bench import BENCHES

COMMANDS: dict[str, str] = {
    "sim": "the pybullet world: list scenes, draw them",
    "bench": f"benchmarks that print JSON ({', '.join(BENCHES)})",
    "run": "start the operators of a dataflow file",
    "info": "summarise an MCAP recording",
    "play": "republish an MCAP recording on Zenoh (or serve it to Foxglove: --foxglove)",
    "export": "write a recording for the Foxglove app (export FILE --foxglove OUT)",
    "import": "a recording from real RGB-D data (tum DIR | 7scenes DIR | bag BAG --out REC)",
    "view": "a live Foxglove WebSocket server showing a running dataflow",
    "replay": "run a recorded navigation again through today's code; list what differs",
    "video": "a recorded run as a video: camera, keyframe matches, top-down, captions",
    "teach": "drive a route through the dataflow and record it",
    "memory": "build a visual memory from a recording",
    "retrace": "label a retraced path for navigator training",
    "train": "train and select the MLP navigator",
    "repeat": "follow a visual memory autonomously",
    "map": "build, inspect and draw a topological map",
    "navigate": "localize on a map and drive to a goal node, replanning around trouble",
    "ros2": "topnav on a ROS 2 robot: the bridge, a simulated robot (ros2 sim | bridge)",
    "demo": "the end-to-end demo of the README",
}
# A command whose name is a Python keyword lives in a module of another name.
MODULES: dict[str, str] = {"import": "dataset_import"}


def _usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: topnav [--version] COMMAND [ARGS]", "", "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, text in COMMANDS.items()]
    lines += ["", "`topnav COMMAND --help` for a command's options."]
    return "\n".join(lines)


# Errors that say what is wrong with a file or an argument the user gave: one line, exit 2,
# whichever command meets them (module, class; looked up only in modules already loaded).
USER_ERRORS = (
    ("topnav.transport.dataflow", "DataflowError"),
    ("topnav.transport.dataflow", "SupervisorError"),
    ("topnav.transport.runtime", "ParameterError"), ("topnav.mapping.memory", "MemoryFileError"),
    ("topnav.mapping.topomap", "MapFileError"), ("topnav.navigation.policy", "ModelFileError"),
    ("topnav.navigation.policy", "DatasetError"), ("topnav.transport.recording", "RecordingError"),
    ("topnav.tasks", "TaskError"), ("topnav.perception.embedding", "EmbedderUnavailable"),
    ("topnav.viewers.video", "VideoError"), ("topnav.datasets.frames", "DatasetError"),
    ("topnav.ros2.environment", "RosUnavailable"),
)


def _is_user_error(exc: BaseException) -> bool:
    return any(isinstance(exc, getattr(sys.modules[module], name))
               for module, name in USER_ERRORS if module in sys.modules)


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0
    if argv[0] == "--version":
        print(f"topnav {__version__}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        print(f"topnav: unknown command {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    # SIGTERM unwinds like Ctrl-C, so that every started operator is stopped and every
    # recording finalised on the way out.
    signal.signal(signal.SIGTERM, _interrupt)
    module = importlib.import_module(f"topnav.cli.{MODULES.get(name, name)}")
    try:
        return int(module.main(rest) or 0)
    except KeyboardInterrupt:
        print(f"topnav {name}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        if not _is_user_error(exc):
            raise
        print(f"topnav {name}: {exc}", file=sys.stderr)
        return 2
