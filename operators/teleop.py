"""teleop: drive the robot from a terminal; publishes ``cmd/action`` (topnav.Command).

Keys (shown on screen): w or up arrow forward, a or left arrow turn left, d or
right arrow turn right, u update (next keyframe), f finish, q quit. The
terminal is put in cbreak mode (keys arrive one by one, Ctrl-C still
interrupts) and restored on exit. With ``quit_on_finish`` the operator exits
after sending ``finish``. Every command carries ``source="teleop"`` and a
``seq`` counting the commands sent.
"""

from __future__ import annotations

import logging
import os
import select
import sys

from topnav.transport.bus import COMMAND_KEY
from topnav.transport.runtime import OperatorContext, operator_context

PARAMS = {"quit_on_finish": True}

log = logging.getLogger("topnav.teleop")

# Key name -> command. Key names: single characters, arrows ("up", ...), "ctrl-c", "ctrl-d".
KEYMAP: dict[str, str] = {
    "w": "forward", "up": "forward",
    "a": "left", "left": "left",
    "d": "right", "right": "right",
    "u": "update",
    "f": "finish",
    "q": "quit", "ctrl-c": "quit", "ctrl-d": "quit",
}

HELP = (
    "topnav teleop  keys:  w/up forward   a/left turn left   d/right turn right\n"
    "                      u update (next keyframe)   f finish   q quit"
)

_ESCAPES = {b"[A": "up", b"[B": "down", b"[C": "right", b"[D": "left",
            b"OA": "up", b"OB": "down", b"OC": "right", b"OD": "left"}
_CONTROL = {b"\x03": "ctrl-c", b"\x04": "ctrl-d"}


def action_for_key(key: str) -> str | None:
    """The command for one key name: an action of topnav.Command, ``"quit"``, or ``None``."""
    return KEYMAP.get(key.lower() if len(key) == 1 else key)


class KeyDecoder:
    """Turn terminal bytes into key names, arrows' escape sequences included.

    An escape sequence split across reads is kept until the next :meth:`feed`;
    :meth:`flush` gives up on it (a lone Esc key) when no more bytes come.
    """

    def __init__(self) -> None:
        self._pending = b""

    def feed(self, data: bytes) -> list[str]:
        buf, keys = self._pending + data, []
        i = 0
        while i < len(buf):
            byte = buf[i:i + 1]
            if byte == b"\x1b":
                seq = buf[i + 1:i + 3]
                if len(seq) < 2 and (not seq or seq in (b"[", b"O")):
                    break  # maybe the rest of an arrow key is still on its way
                if seq in _ESCAPES:
                    keys.append(_ESCAPES[seq])
                    i += 3
                    continue
                keys.append("esc")
                i += 1
            elif byte in _CONTROL:
                keys.append(_CONTROL[byte])
                i += 1
            else:
                keys.append(byte.decode("latin-1"))
                i += 1
        self._pending = buf[i:]
        return keys

    def flush(self) -> list[str]:
        pending, self._pending = self._pending, b""
        return ["esc"] + self.feed(pending[1:]) if pending else []


def main(argv: list[str] | None = None) -> int:
    with operator_context("teleop", PARAMS, argv) as ctx:
        fd = sys.stdin.fileno()
        if not os.isatty(fd):
            log.error("teleop needs a terminal on stdin (run it in a terminal, not a pipe)")
            return 2
        import termios
        import tty

        saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)
        try:
            return _drive(ctx, fd)
        finally:
            termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def _drive(ctx: OperatorContext, fd: int) -> int:
    def show(text: str) -> None:
        sys.stdout.write(text + "\n")
        sys.stdout.flush()

    show(HELP)
    ctx.ready()  # the camera's first frame may wait for the human's keyboard
    decoder, seq = KeyDecoder(), 0
    while not ctx.stop.is_set():
        ready, _, _ = select.select([fd], [], [], 0.1)
        if ready:
            data = os.read(fd, 64)
            if not data:
                show("teleop: terminal closed")
                return 0
            keys = decoder.feed(data)
        else:
            keys = decoder.flush()
        for key in keys:
            action = action_for_key(key)
            if action is None:
                continue
            if action == "quit":
                show("teleop: quit")
                return 0
            ctx.publish(COMMAND_KEY, "topnav.Command", seq=seq, action=action, source="teleop")
            show(f"#{seq} {action}")
            seq += 1
            if action == "finish" and ctx.params["quit_on_finish"]:
                show("teleop: finished")
                return 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
