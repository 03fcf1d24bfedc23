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

from topnav.bus import Inbox, TlsFiles, encode, open_session
from topnav.dataflow import Supervisor, load_dataflow
from topnav.runtime import wait_alive
from topnav.sim import intrinsics

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.skipif(
    os.geteuid() != 0 or shutil.which("ip") is None or shutil.which("openssl") is None,
    reason="needs root, ip (network namespaces) and openssl")


def _sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=30)


@pytest.fixture()
def gpu_host() -> Iterator[tuple[str, str, str]]:
    """A network namespace reached over a veth pair: (namespace, robot address, gpu address)."""
    tag = f"{os.getpid() % 100000}"
    ns, host_if, ns_if = f"topnav-gpu-{tag}", f"tnh{tag}", f"tnn{tag}"
    net = f"10.213.{os.getpid() % 250}"
    robot_ip, gpu_ip = f"{net}.1", f"{net}.2"
    try:
        _sh("ip", "netns", "add", ns)
        _sh("ip", "link", "add", host_if, "type", "veth", "peer", "name", ns_if)
        _sh("ip", "link", "set", ns_if, "netns", ns)
        _sh("ip", "addr", "add", f"{robot_ip}/30", "dev", host_if)
        _sh("ip", "link", "set", host_if, "up")
        _sh("ip", "netns", "exec", ns, "ip", "addr", "add", f"{gpu_ip}/30", "dev", ns_if)
        _sh("ip", "netns", "exec", ns, "ip", "link", "set", ns_if, "up")
        _sh("ip", "netns", "exec", ns, "ip", "link", "set", "lo", "up")
    except subprocess.CalledProcessError as exc:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        subprocess.run(["ip", "link", "del", host_if], capture_output=True)
        pytest.skip(f"network namespaces unavailable here: {exc.stderr.strip()}")
    try:
        yield ns, robot_ip, gpu_ip
    finally:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)  # takes the veth pair
        subprocess.run(["ip", "link", "del", host_if], capture_output=True)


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


def _two_machine_flow(folder: Path, robot_ip: str, gpu_ip: str, port: int) -> Path:
    """The repository's dataflow with `embedding` on machine `gpu`, the rest on `robot`."""
    raw = yaml.safe_load((ROOT / "dataflow.yaml").read_text())
    raw["robot"] = "remote-test"
    raw["machines"] = {
        name: {"host": ip, "remote": True, "certificate": f"{name}.pem",
               "private_key": f"{name}.key"}
        for name, ip in (("robot", robot_ip), ("gpu", gpu_ip))}
    raw["zenoh"] = {"endpoint": f"tls/{robot_ip}:{port}", "hub": "robot",
                    "listen": {"robot": [f"tls/{robot_ip}:0"], "gpu": [f"tls/{gpu_ip}:0"]},
                    "tls": {"root_ca": "ca.pem"}}
    for name, op in raw["operators"].items():
        op["machine"] = "gpu" if name == "embedding" else "robot"
        if name != "embedding":
            op["autostart"] = False  # this test's own session plays the camera
    path = folder / "two-machines.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


def test_embedding_on_a_second_host_over_tls(gpu_host, tmp_path):
    ns, robot_ip, gpu_ip = gpu_host
    _certificates(tmp_path, {"robot": robot_ip, "gpu": gpu_ip})
    flow = load_dataflow(_two_machine_flow(tmp_path, robot_ip, gpu_ip, 7447))
    assert [op.name for op in flow.select("gpu")] == ["embedding"]
    assert flow.select("robot") == []

    with Supervisor(flow, machine="robot"):  # hosts the hub on the veth address, TLS only
        gpu = subprocess.Popen(
            ["ip", "netns", "exec", ns, sys.executable, "-m", "topnav", "run", str(flow.path),
             "--machine", "gpu", "--log-dir", str(tmp_path / "gpu-logs")],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)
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
            gpu.send_signal(signal.SIGINT)
            try:
                gpu.wait(timeout=30)
            except subprocess.TimeoutExpired:
                gpu.kill()
                gpu.wait(timeout=10)
    assert gpu.returncode == 0, _output(gpu, tmp_path)


def _output(proc: subprocess.Popen, folder: Path) -> str:
    """The gpu launcher's output and its operator logs, for a failing assertion."""
    text = ""
    if proc.poll() is not None and proc.stdout is not None:
        text = proc.stdout.read()[-3000:]
    for log in sorted((folder / "gpu-logs").glob("*.log")):
        text += f"\n--- {log.name}\n" + log.read_text()[-3000:]
    return text or "(no output yet)"
