"""Perception on a second machine: the embedding operator runs in its own network namespace
(a host of its own, linked to this one by a veth pair), started by `topnav run --machine gpu`
from the same dataflow file, and talks to the robot's hub over TLS.

Needs root, `ip` and `openssl`; skipped otherwise. The namespace and its link are removed
afterwards; nothing leaves this machine (the veth pair is private to the test).
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import demo_copy

from topnav.bench.netns import NetnsUnavailable, veth_host
from topnav.scenarios import DEMO_TASK, run_task
from topnav.sim import intrinsics
from topnav.transport.bus import Inbox, TlsFiles, encode, open_session
from topnav.transport.dataflow import Supervisor, load_dataflow
from topnav.transport.runtime import wait_alive

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("ip") is None or shutil.which("openssl") is None,
    reason="needs root, ip (network namespaces) and openssl")


def _sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=30)


@pytest.fixture()
def gpu_host() -> Iterator[tuple[str, str, str]]:
    """A network namespace reached over a veth pair: (namespace, robot address, gpu address)."""
    try:
        with veth_host() as host:
            yield host.namespace, host.local_ip, host.remote_ip
    except NetnsUnavailable as exc:
        pytest.skip(str(exc))


def _certificates(folder: Path, machines: dict[str, str]) -> None:
    """A test CA and one certificate per machine, valid for its address (EC P-256)."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    _sh("openssl", "req", "-x509", *ec, "-keyout", str(folder / "ca.key"),
        "-out", str(folder / "ca.pem"), "-days", "1", "-subj", "/CN=topnav test CA")
    for serial, (name, ip) in enumerate(machines.items(), start=1):
        _sh("openssl", "req", "-new", *ec, "-keyout", str(folder / f"{name}.key"),
            "-out", str(folder / f"{name}.csr"), "-subj", f"/CN={name}")
        (folder / f"{name}.ext").write_text(f"subjectAltName=IP:{ip}\n")
        _sh("openssl", "x509", "-req", "-in", str(folder / f"{name}.csr"),
            "-CA", str(folder / "ca.pem"), "-CAkey", str(folder / "ca.key"),
            "-set_serial", str(serial), "-days", "1", "-out", str(folder / f"{name}.pem"),
            "-extfile", str(folder / f"{name}.ext"))


def _two_machine_flow(folder: Path, robot_ip: str, gpu_ip: str, port: int,
                      on_gpu: tuple[str, ...] = ("embedding",), only_gpu: bool = True,
                      mutual: bool = False) -> Path:
    """The repository's dataflow with ``on_gpu`` on machine `gpu`, the rest on `robot`
    (``only_gpu``: the robot's not started by `topnav run`, the test plays them)."""
    raw = yaml.safe_load((ROOT / "dataflow.yaml").read_text())
    raw["robot"] = "remote-test"
    raw["machines"] = {
        name: {"host": ip, "remote": True, "certificate": f"{name}.pem",
               "private_key": f"{name}.key"}
        for name, ip in (("robot", robot_ip), ("gpu", gpu_ip))}
    raw["zenoh"] = {"endpoint": f"tls/{robot_ip}:{port}", "hub": "robot",
                    "listen": {"robot": [f"tls/{robot_ip}:0"], "gpu": [f"tls/{gpu_ip}:0"]},
                    "tls": {"root_ca": "ca.pem", "mutual": mutual}}
    for name, op in raw["operators"].items():
        op["machine"] = "gpu" if name in on_gpu else "robot"
        if name not in on_gpu and only_gpu:
            op["autostart"] = False
    raw["operators"]["policy"].setdefault("params", {})["model"] = str(
        ROOT / "models" / "navigator.npz")
    path = folder / "two-machines.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def _start_gpu_launcher(ns: str, flow: Path, logs: Path) -> subprocess.Popen:
    """`topnav run FILE --machine gpu` on the namespace's host."""
    return subprocess.Popen(
        ["ip", "netns", "exec", ns, sys.executable, "-m", "topnav", "run", str(flow),
         "--machine", "gpu", "--log-dir", str(logs)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)


def _stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(timeout=10)


def test_embedding_on_a_second_host_over_tls(gpu_host, tmp_path):
    ns, robot_ip, gpu_ip = gpu_host
    _certificates(tmp_path, {"robot": robot_ip, "gpu": gpu_ip})
    flow = load_dataflow(_two_machine_flow(tmp_path, robot_ip, gpu_ip, 7447))
    assert [op.name for op in flow.select("gpu")] == ["embedding"]
    assert flow.select("robot") == []

    with Supervisor(flow, machine="robot"):  # hosts the hub on the veth address, TLS only
        gpu = _start_gpu_launcher(ns, flow.path, tmp_path / "gpu-logs")
        session = open_session(connect=[flow.endpoint], listen=[f"tls/{robot_ip}:0"],
                               tls=flow.tls_for("robot"))
        try:
            missing = wait_alive(session, flow.prefix, ["embedding"], timeout=120.0)
            assert not missing, _output(gpu, tmp_path)
            embeddings = Inbox(session, flow.key("perception/embedding"), "topnav.Embedding")
            publisher = session.declare_publisher(flow.key("camera/rgbd"))
            rng = np.random.default_rng(0)
            rgb = rng.integers(0, 255, (256, 256, 3), dtype=np.uint8)
            payload = encode("topnav.RGBD", seq=7, rgb=rgb,
                             depth=np.full((256, 256), 2.0, np.float32),
                             K=intrinsics(256), blocked=False, action="reset")
            got = None
            for _ in range(30):  # bounded: a frame a second until its embedding is back
                publisher.put(payload)
                got = embeddings.wait_for(7, timeout=1.0)
                if got is not None:
                    break
            assert got is not None, _output(gpu, tmp_path)
            assert got["vector"].shape == (1280,) and np.isfinite(got["vector"]).all()
            embeddings.close()

            # The same hub refuses a peer that does not trust its CA: TLS is really in use.
            stranger = open_session(connect=[flow.endpoint], listen=[],
                                    tls=TlsFiles(str(tmp_path / "gpu.pem")))
            try:
                assert wait_alive(stranger, flow.prefix, ["embedding"], timeout=3.0)
            finally:
                stranger.close()
        finally:
            session.close()
            _stop(gpu)
    assert gpu.returncode == 0, _output(gpu, tmp_path)


@pytest.mark.slow
def test_a_navigation_task_with_perception_on_a_second_host_over_mutual_tls(
        gpu_host, tmp_path, demo):
    # The demo task (room map, obstacle, replanning) with embedding and registration in the
    # namespace: the same outcome as on one host. Its map and teach runs are the one-host
    # demo's (conftest), so only the navigation runs again.
    ns, robot_ip, gpu_ip = gpu_host
    _certificates(tmp_path, {"robot": robot_ip, "gpu": gpu_ip})
    flow = load_dataflow(_two_machine_flow(tmp_path, robot_ip, gpu_ip, 7447,
                                           on_gpu=("embedding", "registration"),
                                           only_gpu=False, mutual=True))
    demo_copy(demo, tmp_path / "out")
    gpu = _start_gpu_launcher(ns, flow.path, tmp_path / "gpu-logs")
    try:
        row = run_task(flow, DEMO_TASK, tmp_path / "out")
        here = demo["row"]
        assert row["finished"] and here["finished"], (row["detail"]["reason"],
                                                      _output(gpu, tmp_path))
        for what in ("initial_node", "path_initial", "path_final", "removed_edges"):
            assert row["detail"][what] == here["detail"][what], what
        assert abs(row["goal_distance_m"] - here["goal_distance_m"]) < 0.05

    finally:
        _stop(gpu)
    assert gpu.returncode == 0, _output(gpu, tmp_path)

    # The hub again (the task's launcher hosted it and is gone), with the perception host's
    # launcher: a peer that trusts the CA but shows no certificate is refused (mutual TLS),
    # and so is one that does not trust the CA, while one with its certificate gets in.
    with Supervisor(flow, machine="robot", only=[]):
        gpu = _start_gpu_launcher(ns, flow.path, tmp_path / "gpu-logs-2")
        try:
            member = open_session(connect=[flow.endpoint], listen=[],
                                  tls=flow.tls_for("robot"))
            try:
                assert not wait_alive(member, flow.prefix, ["embedding"], timeout=120.0)
            finally:
                member.close()
            for tls in (TlsFiles(str(tmp_path / "ca.pem")), TlsFiles(str(tmp_path / "gpu.pem"))):
                stranger = open_session(connect=[flow.endpoint], listen=[], tls=tls)
                try:
                    assert wait_alive(stranger, flow.prefix, ["embedding"], timeout=3.0)
                finally:
                    stranger.close()
        finally:
            _stop(gpu)


def _output(proc: subprocess.Popen, folder: Path) -> str:
    """The gpu launcher's output and its operator logs, for a failing assertion."""
    text = ""
    if proc.poll() is not None and proc.stdout is not None:
        text = proc.stdout.read()[-3000:]
    for log in sorted((folder / "gpu-logs").glob("*.log")):
        text += f"\n--- {log.name}\n" + log.read_text()[-3000:]
    return text or "(no output yet)"
