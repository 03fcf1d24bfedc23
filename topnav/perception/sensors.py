"""Camera faults the loop must not drive on: a frozen camera, an image without contrast
(black or saturated), a depth map without valid points.

:class:`SensorWatch` looks at each frame the planner decides on. While a frame is faulty the
planner sends no motion (``update``: the camera answers with a new frame, the robot stays),
says why in a ``sensor_fault`` event, and goes on by itself with the first good frame; after
``max_frames`` faulty frames in a row it stops. Frozen means: the frame is identical to the
previous one although the command between them moved the robot and the move was not
refused (a refused move, ``blocked``, leaves the view unchanged on purpose).
"""

from __future__ import annotations

import hashlib
from typing import Any

import numpy as np

from topnav.params import ACTIONS

MIN_CONTRAST = 8  # grey levels between the darkest and brightest pixel
MIN_VALID_DEPTH = 0.01  # of the pixels
MOVES = tuple(a for a in ACTIONS if a != "update")


def frame_digest(frame: dict[str, Any]) -> bytes:
    return hashlib.blake2b(np.ascontiguousarray(frame["rgb"]).tobytes()
                           + np.ascontiguousarray(frame["depth"]).tobytes(),
                           digest_size=16).digest()


def image_fault(rgb: np.ndarray, depth: np.ndarray) -> str | None:
    """What is wrong with one frame on its own, or None."""
    if rgb.size == 0 or int(rgb.max()) - int(rgb.min()) < MIN_CONTRAST:
        return "an image without contrast (black or saturated)"
    with np.errstate(invalid="ignore"):
        valid = float(np.mean(np.isfinite(depth) & (depth > 0))) if depth.size else 0.0
    if valid < MIN_VALID_DEPTH:
        return f"no valid depth ({valid:.1%} of the pixels)"
    return None


class SensorWatch:
    """Faults of consecutive frames (see the module text)."""

    def __init__(self, max_frames: int = 150) -> None:
        if max_frames < 1:
            raise ValueError(f"max_frames must be >= 1, got {max_frames}")
        self.max_frames = max_frames
        self.faulty = 0  # faulty frames in a row
        self._digest: bytes | None = None
        self._frozen: bytes | None = None  # the frame a frozen camera repeats

    @property
    def exhausted(self) -> bool:
        return self.faulty >= self.max_frames

    def check(self, frame: dict[str, Any]) -> str | None:
        """The fault of this frame (None: good), given the frames seen before it."""
        digest = frame_digest(frame)
        fault = image_fault(frame["rgb"], frame["depth"])
        if digest != self._frozen:
            self._frozen = None
        if (digest == self._digest and frame.get("action") in MOVES
                and not frame.get("blocked")):
            self._frozen = digest  # until a frame differs, whatever the commands were
        if fault is None and self._frozen is not None:
            fault = "a frozen camera (the same frame although the robot moved)"
        self._digest = digest
        self.faulty = self.faulty + 1 if fault else 0
        return fault
