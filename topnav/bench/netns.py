"""A second host for benches and tests: a network namespace linked to this one by a veth pair.

Needs root and ``ip`` (iproute2); ``rate_mbit`` shapes the link both ways with ``tc`` (a token
bucket: what a Wi-Fi or a small Ethernet link lets through). Everything is removed on exit;
nothing leaves this machine (the pair is private to the namespaces).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass


class NetnsUnavailable(RuntimeError):
    """Network namespaces cannot be made here (not root, no ``ip``, or refused)."""


@dataclass(frozen=True)
class VethHost:
    namespace: str
    local_ip: str  # this host's end of the link
    remote_ip: str  # the namespace's

    def command(self, *argv: str) -> list[str]:
        """``argv`` run inside the namespace."""
        return ["ip", "netns", "exec", self.namespace, *argv]


def _sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=30)


def available() -> str | None:
    """Why namespaces cannot be made here, or None when they can be tried."""
    if os.geteuid() != 0:
        return "needs root"
    if shutil.which("ip") is None:
        return "needs ip (iproute2)"
    return None


@contextmanager
def veth_host(tag: str = "", rate_mbit: float | None = None) -> Iterator[VethHost]:
    """A namespace reached over a veth pair (``10.213.N.1`` here, ``.2`` there)."""
    why = available() or (None if rate_mbit is None or shutil.which("tc") else "needs tc")
    if why:
        raise NetnsUnavailable(why)
    tag = tag or str(os.getpid() % 100000)
    ns, here, there = f"topnav-{tag}", f"tnh{tag}", f"tnn{tag}"
    net = f"10.213.{int(tag) % 250 if tag.isdigit() else 7}"
    host = VethHost(ns, f"{net}.1", f"{net}.2")
    try:
        _sh("ip", "netns", "add", ns)
        _sh("ip", "link", "add", here, "type", "veth", "peer", "name", there)
        _sh("ip", "link", "set", there, "netns", ns)
        _sh("ip", "addr", "add", f"{host.local_ip}/30", "dev", here)
        _sh("ip", "link", "set", here, "up")
        _sh(*host.command("ip", "addr", "add", f"{host.remote_ip}/30", "dev", there))
        _sh(*host.command("ip", "link", "set", there, "up"))
        _sh(*host.command("ip", "link", "set", "lo", "up"))
        if rate_mbit is not None:
            shape = ["root", "tbf", "rate", f"{rate_mbit}mbit", "burst", "64kb",
                     "latency", "400ms"]
            _sh("tc", "qdisc", "add", "dev", here, *shape)
            _sh(*host.command("tc", "qdisc", "add", "dev", there, *shape))
    except subprocess.CalledProcessError as exc:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        subprocess.run(["ip", "link", "del", here], capture_output=True)
        raise NetnsUnavailable(f"network namespaces unavailable here: "
                               f"{exc.stderr.strip()}") from None
    try:
        yield host
    finally:
        subprocess.run(["ip", "netns", "del", ns], capture_output=True)  # takes the veth pair
        subprocess.run(["ip", "link", "del", here], capture_output=True)
