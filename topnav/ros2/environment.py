"""Where ROS 2 runs for topnav, and how its DDS is kept on this machine.

ROS 2 lives in its own virtual environment, ``.venv-ros2`` (``scripts/setup-ros2.sh``), which
sees the base ``.venv`` through a ``.pth`` file: the ROS wheels' start-up hook re-executes
every Python process of its environment, and the base install stays free of it. A topnav
process that needs rclpy and has none re-executes itself there (:func:`run_under_ros`).

Fast DDS reads ``fastdds_loopback.xml`` (UDPv4 on 127.0.0.1 only, no built-in transports,
unicast discovery to 127.0.0.1) unless ``FASTDDS_DEFAULT_PROFILES_FILE`` is already set: a
robot whose nodes run on several machines sets its own profile. ``ROS_AUTOMATIC_DISCOVERY_RANGE``
is not a substitute: alone it still binds every interface, and beside the profile it adds
sockets on 0.0.0.0, so it is unset where the profile is topnav's.
"""

from __future__ import annotations

import importlib.util
import os
import random
import socket
import subprocess
import sys
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path

PROFILE = Path(__file__).with_name("fastdds_loopback.xml")
PYTHON_ENV = "TOPNAV_ROS2_PYTHON"  # another interpreter with rclpy than .venv-ros2's
SETUP = "bash scripts/setup-ros2.sh"
REPOSITORY = Path(__file__).resolve().parents[2]


class RosUnavailable(RuntimeError):
    """ROS 2 (rclpy) is not installed where topnav looks for it."""


def ros_python() -> Path:
    """The Python of the ROS 2 environment: ``$TOPNAV_ROS2_PYTHON``, else ``.venv-ros2`` of
    the repository (or of the working directory, for an installed topnav)."""
    given = os.environ.get(PYTHON_ENV)
    if given:
        return Path(given)
    for root in (REPOSITORY, Path.cwd()):
        python = root / ".venv-ros2" / "bin" / "python"
        if python.exists():
            return python
    return REPOSITORY / ".venv-ros2" / "bin" / "python"


def dds_environment(base: Mapping[str, str] | None = None,
                    domain_id: int | None = None) -> dict[str, str]:
    """``base`` (default: this process's environment) with Fast DDS as the middleware and
    this machine's loopback profile where none is set; ``domain_id`` sets ROS_DOMAIN_ID."""
    env = dict(os.environ if base is None else base)
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env.setdefault("FASTDDS_DEFAULT_PROFILES_FILE", str(PROFILE))
    if env["FASTDDS_DEFAULT_PROFILES_FILE"] == str(PROFILE):
        # Measured: with ROS_AUTOMATIC_DISCOVERY_RANGE set, rmw_fastrtps adds discovery
        # sockets on 0.0.0.0 and every interface beside the profile's loopback ones.
        env.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
        env.pop("ROS_STATIC_PEERS", None)
    if domain_id is not None:
        if not 0 <= domain_id <= 232:
            raise ValueError(f"ROS_DOMAIN_ID {domain_id}: expected 0..232 (Fast DDS's ports)")
        env["ROS_DOMAIN_ID"] = str(domain_id)
    return env


def has_rclpy() -> bool:
    return importlib.util.find_spec("rclpy") is not None


def run_under_ros() -> None:
    """Make this process one that can use rclpy with the DDS environment: set it here when
    rclpy is importable, else re-execute the same command line under :func:`ros_python`
    (the process keeps its pid: a supervisor still owns it). RosUnavailable, naming the
    set-up step, when there is no such Python."""
    if has_rclpy():
        os.environ.update(dds_environment())
        return
    python = ros_python()
    if not os.access(python, os.X_OK):
        raise RosUnavailable(f"ROS 2 is not installed: {python} not found; run {SETUP}")
    os.execve(str(python), [str(python), *sys.orig_argv[1:]], dds_environment())


def free_domain_id(low: int = 100, high: int = 232) -> int:
    """A ROS_DOMAIN_ID in [low, high) whose first participant's ports are free on this
    machine (a test or bench beside a user's ROS 2 graph gets a graph of its own)."""
    rng = random.SystemRandom()
    for _ in range(64):
        domain = rng.randrange(low, high)
        base = 7400 + 250 * domain
        try:
            for port in (base, base + 10, base + 11):
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                    s.bind(("127.0.0.1", port))
        except OSError:
            continue
        return domain
    raise RosUnavailable(f"no free ROS_DOMAIN_ID in {low}..{high - 1}")


@contextmanager
def sim_robot(scene: str, seed: int, start: tuple[float, float, float],
              edits: Mapping[str, Sequence[Sequence[float]]] | None, domain_id: int,
              log_path: Path, extra: Sequence[str] = ()) -> Iterator[subprocess.Popen]:
    """``topnav ros2 sim`` as a child process on ROS_DOMAIN_ID ``domain_id``, its output in
    ``log_path``; stopped (SIGTERM, then SIGKILL) on leaving."""
    from topnav.sim.scan import is_scan_folder

    python = ros_python()
    if not os.access(python, os.X_OK):
        raise RosUnavailable(f"ROS 2 is not installed: {python} not found; run {SETUP}")
    where = "--scan" if is_scan_folder(scene) else "--env"
    cmd = [str(python), "-m", "topnav", "ros2", "sim", where, scene, "--seed", str(seed),
           "--start", ",".join(f"{float(v):.6f}" for v in start), *extra]
    for kind in ("obstacles", "changes"):
        for item in (edits or {}).get(kind, []):
            cmd += [f"--{kind[:-1]}", ",".join(str(float(v)) for v in item)]
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(cmd, env=dds_environment(domain_id=domain_id), stdout=log,
                                stderr=subprocess.STDOUT, cwd=REPOSITORY)
    try:
        yield proc
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@contextmanager
def domain(domain_id: int) -> Iterator[None]:
    """ROS_DOMAIN_ID (and the loopback DDS profile) set in this process's environment while
    inside: what the operators a run starts inherit."""
    saved = dict(os.environ)
    os.environ.update(dds_environment(domain_id=domain_id))
    try:
        yield
    finally:
        os.environ.clear()
        os.environ.update(saved)
