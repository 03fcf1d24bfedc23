"""The teleop operator: key mapping, and end to end in a pseudo-terminal over real Zenoh."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import termios
import threading
import time

import pytest
from conftest import free_port

from topnav.operators.teleop import HELP, KeyDecoder, action_for_key
from topnav.transport.bus import decode, open_session


def test_action_for_key():
    expected = {"w": "forward", "W": "forward", "up": "forward", "a": "left", "left": "left",
                "d": "right", "right": "right", "u": "update", "f": "finish", "q": "quit",
                "ctrl-c": "quit", "ctrl-d": "quit"}
    for key, action in expected.items():
        assert action_for_key(key) == action, key
    for key in ("x", "down", "esc", " ", "\n", "s"):
        assert action_for_key(key) is None, key


def test_key_decoder_splits_escape_sequences():
    dec = KeyDecoder()
    assert dec.feed(b"w\x1b[Aa\x1bOD\x03") == ["w", "up", "a", "left", "ctrl-c"]
    assert dec.feed(b"d\x1b") == ["d"]  # an arrow may still be on its way
    assert dec.feed(b"[") == []
    assert dec.feed(b"C") == ["right"]
    assert dec.feed(b"\x1b") == [] and dec.flush() == ["esc"]  # a lone Esc
    assert dec.feed(b"\x1bx") == ["esc", "x"]
    assert dec.flush() == []


class Teleop:
    """teleop as a real process on a pty, connected to a hub session that listens for commands."""

    def __init__(self, *args: str) -> None:
        port = free_port()
        self.prefix = f"topnav/teleop{port}"
        self.hub = open_session(connect=[], listen=[f"tcp/127.0.0.1:{port}"])
        self.commands: list[dict] = []
        self.sub = self.hub.declare_subscriber(
            f"{self.prefix}/cmd/action",
            lambda s: self.commands.append(decode(s.payload.to_bytes(), "topnav.Command")))
        self.master, self.slave = os.openpty()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "topnav.operators.teleop", "--endpoint",
             f"tcp/127.0.0.1:{port}", "--prefix", self.prefix, *args],
            stdin=self.slave, stdout=self.slave, stderr=self.slave, start_new_session=True)
        self.screen = b""
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while True:
            try:
                data = os.read(self.master, 1024)
            except OSError:  # the pty closed
                return
            if not data:
                return
            self.screen += data

    def wait(self, predicate, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out waiting for {what}; screen: {self.screen!r}")
            time.sleep(0.02)

    def ready(self) -> None:
        # The help is shown once the terminal is in cbreak mode; then wait for the Zenoh link.
        self.wait(lambda: b"q quit" in self.screen, 20.0, "the key help")
        self.wait(lambda: self.hub.info.peers_zid(), 10.0, "teleop to link to the hub")

    def type(self, keys: bytes) -> None:
        os.write(self.master, keys)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.sub.undeclare()
        self.hub.close()
        os.close(self.slave)
        os.close(self.master)


@pytest.fixture
def teleop_factory():
    made = []

    def make(*args: str) -> Teleop:
        made.append(Teleop(*args))
        return made[-1]

    yield make
    for t in made:
        t.close()


def test_teleop_drives_over_zenoh_in_a_terminal(teleop_factory):
    tele = teleop_factory()
    before = termios.tcgetattr(tele.slave)
    tele.ready()
    assert HELP.splitlines()[0].encode() in tele.screen
    tele.type(b"w")
    tele.wait(lambda: len(tele.commands) == 1, 10.0, "the first command")
    tele.type(b"a\x1b[Dxd\x1b[Cu\x1b[A")
    tele.wait(lambda: len(tele.commands) == 7, 10.0, "seven commands")
    tele.type(b"f")
    assert tele.proc.wait(timeout=10) == 0  # quit_on_finish
    actions = [c["action"] for c in tele.commands]
    assert actions == ["forward", "left", "left", "right", "right", "update", "forward", "finish"]
    assert [c["seq"] for c in tele.commands] == list(range(8))
    assert {c["source"] for c in tele.commands} == {"teleop"}
    assert b"#7 finish" in tele.screen
    after = termios.tcgetattr(tele.slave)
    assert after[3] & (termios.ICANON | termios.ECHO) == before[3] & (termios.ICANON | termios.ECHO)


def test_teleop_quit_key_and_sigint(teleop_factory):
    tele = teleop_factory()
    tele.ready()
    tele.type(b"q")
    assert tele.proc.wait(timeout=10) == 0 and tele.commands == []

    tele = teleop_factory("--set", "quit_on_finish=false")
    tele.ready()
    tele.type(b"f")
    tele.wait(lambda: len(tele.commands) == 1, 10.0, "finish")
    assert tele.proc.poll() is None  # still running
    tele.proc.send_signal(signal.SIGINT)
    assert tele.proc.wait(timeout=10) == 0


def test_teleop_without_a_terminal_says_so():
    port = free_port()
    out = subprocess.run(
        [sys.executable, "-m", "topnav.operators.teleop", "--endpoint", f"tcp/127.0.0.1:{port}",
         "--prefix", f"topnav/t{port}"],
        stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and "needs a terminal on stdin" in out.stderr
