"""Shared test helpers: free loopback endpoints, a Zenoh hub, operator processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from topnav.transport.bus import free_loopback_endpoint, open_session
from topnav.transport.dataflow import load_dataflow, with_overrides
from topnav.transport.runtime import RUN_ENV, wait_alive

ROOT = Path(__file__).resolve().parents[1]
# Third-party data (datasets, scans) lives beside the checkout, never in it.
SHARED = ROOT.parent / "shared"


def shared_data(relative: str) -> Path:
    """``../shared/RELATIVE``; skips the calling test module, in one line naming the folder,
    where it is not there."""
    path = SHARED / relative
    if not path.exists():
        pytest.skip(f"no {path}: the shared data folder is not beside this checkout",
                    allow_module_level=True)
    return path


def run_topnav(*argv: str) -> subprocess.CompletedProcess:
    """``python -m topnav ARGV`` as a user runs it, its output captured."""
    return subprocess.run([sys.executable, "-m", "topnav", *argv], capture_output=True,
                          text=True, timeout=120)


def refused(argv: list[str], named: str, out: Path) -> str:
    """Run ``topnav ARGV``, which must refuse in one line naming ``named`` (status 2) and
    leave nothing at ``out``, not even a temporary file; returns that line."""
    done = run_topnav(*argv)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert named in lines[0], lines[0]
    assert not list(out.parent.glob(f"*{out.name}*"))
    return lines[0]


def project_flow(overrides: dict[str, Any] | None = None) -> Any:
    """The project's own dataflow.yaml, with ``overrides`` (``op.key``: value) applied."""
    return with_overrides(load_dataflow(ROOT / "dataflow.yaml"), overrides or {})


def cam_world(x: float, y: float, yaw: float):
    """T_world_cam of a robot pose: the sim's camera (OpenCV axes, z up in the world)."""
    from topnav.sim import camera_pose_world

    return camera_pose_world((x, y, yaw))


def seen(key: tuple, obs: tuple) -> Any:
    """T_key_obs, a perfect registration: the keyframe at world pose ``key`` seen from the
    observation at ``obs``."""
    import numpy as np

    from topnav.perception import geometry
    from topnav.perception.registration import RelativePose

    T = np.linalg.inv(cam_world(*key)) @ cam_world(*obs)
    R, t = T[:3, :3], T[:3, 3]
    return RelativePose(R, t, geometry.quat_from_matrix(R), 0.02, 100, 80, True, "")


def free_port() -> int:
    return int(free_endpoint().rsplit(":", 1)[1])


def free_endpoint() -> str:
    return free_loopback_endpoint()


def wait_until(cond: Callable[[], Any], timeout: float = 10.0, interval: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        time.sleep(interval)
    return True


class Hub:
    """A Zenoh session listening on a free loopback endpoint, as `topnav run` hosts it."""

    def __init__(self) -> None:
        self.endpoint = free_endpoint()
        self.session = open_session(connect=[], listen=[self.endpoint])

    def start_operator(self, name: str, prefix: str, params: dict[str, Any],
                       wait: float = 60.0, run: str | None = None) -> subprocess.Popen:
        """``python -m topnav.operators.NAME`` on this hub, returned once it is ready;
        ``run``: the run id a launcher would give it (none: it takes any run)."""
        env = {k: v for k, v in os.environ.items() if k != RUN_ENV}
        proc = subprocess.Popen(
            [sys.executable, "-m", f"topnav.operators.{name}", "--endpoint", self.endpoint,
             "--prefix", prefix, "--params", json.dumps(params), "--log-level", "WARNING"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env={**env, **({RUN_ENV: run} if run else {})})
        missing = wait_alive(self.session, prefix, [name], wait)
        if missing:
            proc.kill()
            raise AssertionError(f"operator {name} not ready: {proc.communicate()[0][-3000:]}")
        return proc

    def put(self, key: str, payload: bytes) -> None:
        """One message, blocking rather than dropped when the link is busy (as operators
        publish): a test's single frame lost under load would fail it for nothing."""
        import zenoh

        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def stats(self, prefix: str, name: str) -> dict[str, dict[str, int]]:
        for reply in self.session.get(f"{prefix}/stats/{name}", timeout=5.0):
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
        raise AssertionError(f"no stats from {name}")

    def close(self) -> None:
        self.session.close()


@pytest.fixture()
def hub() -> Iterator[Hub]:
    h = Hub()
    yield h
    h.close()


def stop(proc: subprocess.Popen, timeout: float = 10.0) -> str:
    """SIGINT an operator, wait for it, return its output."""
    import signal

    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out


@pytest.fixture(scope="session")
def demo(tmp_path_factory) -> dict:
    """The demo task on one host (teach the room's two routes, build their map, navigate past
    the obstacle): ``out`` (``out/room`` holds the teach recordings and the map), ``row``.
    Read-only for the tests (a test that runs in it copies it: :func:`demo_copy`). Under
    pytest-xdist the first worker to ask builds it and the others wait for it and share it."""
    import fcntl

    from topnav.scenarios import DEMO_TASK, run_task

    shared = os.environ.get("PYTEST_XDIST_WORKER") is not None
    root = tmp_path_factory.getbasetemp()
    out = (root.parent if shared else root) / "demo"
    with open(f"{out}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        done = out / "row.json"
        if done.is_file():
            return {"out": out, "row": json.loads(done.read_text())}
        # The project's own registration (auto: AUTO_BACKEND, the fastest that passes the
        # demo's obstacle and relocalizations).
        flow = project_flow({
            "zenoh.endpoint": free_endpoint(),
            "policy.model": str(ROOT / "models" / "navigator.npz"),
        })
        out.mkdir(exist_ok=True)
        done.write_text(json.dumps(run_task(flow, DEMO_TASK, out)))
        # Every worker reads the row as JSON (lists, not tuples), this one too.
        return {"out": out, "row": json.loads(done.read_text())}


def demo_copy(demo: dict, into: Path) -> None:
    """The demo's teach recordings and map under ``into``, for a run that writes there."""
    import shutil

    from topnav.scenarios import DEMO_MAP

    shutil.copytree(demo["out"] / DEMO_MAP.scene, into / DEMO_MAP.scene)
