"""Manual path retracing (paper section 4.1.3) as a pure state machine: labels in, rows out.

Someone who knows where the robot is (the ground-truth expert, or a human at the teleop
keyboard) labels every frame with the action that brings the robot to the active keyframe
of the visual memory: ``forward``, ``left``, ``right``, or ``update`` once it is reached.
Each labelled frame with an ok registration becomes a navigator training row
(:func:`topnav.navigation.policy.dataset_row`); ``update`` moves on to the next keyframe, and on the
last one it is ``finish``. A human may also ``finish`` early.

Exploration (expert only): with probability ``explore`` a random turn is executed instead
of a motion label, while the row still records the label, so that the data also holds the
states a navigator reaches after an error and must correct.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from topnav.navigation.policy import dataset_row
from topnav.params import ALL_ACTIONS
from topnav.perception import geometry

MOTIONS = ("forward", "left", "right")


@dataclass(frozen=True)
class RetraceStep:
    """What one labelled frame gives."""

    command: str  # for the camera: the label, or an exploring turn
    keyframe: int  # the active keyframe for the next frame
    done: bool
    advanced: bool  # the label moved on to the next keyframe
    row: dict[str, Any] | None  # the training row (None: failed registration, or finish)


class PathRetrace:
    """Label bookkeeping over a memory of ``keyframes`` keyframes, starting at keyframe 0."""

    def __init__(self, keyframes: int, explore: float = 0.0, seed: int = 0) -> None:
        if keyframes < 1:
            raise ValueError(f"a retrace needs a memory with keyframes, got {keyframes}")
        if not 0.0 <= explore <= 1.0:
            raise ValueError(f"explore must be a probability in [0, 1], got {explore}")
        self.keyframes = keyframes
        self.explore = explore
        self.active = 0
        self.rows: list[dict[str, Any]] = []
        self.skipped = 0  # labelled frames whose registration failed
        self._rng = np.random.default_rng(seed)

    def step(self, registration: Any, label: str) -> RetraceStep:
        """Record ``label`` for a frame registered (``registration``) to the active keyframe."""
        if label not in ALL_ACTIONS:
            raise ValueError(f"label {label!r}, expected one of {ALL_ACTIONS}")
        last = self.active == self.keyframes - 1
        if label == "update" and last:
            label = "finish"
        row = None
        if label != "finish":
            if registration is not None and registration.ok:
                row = dataset_row(registration, label, self.active)
                self.rows.append(row)
            else:
                self.skipped += 1  # no training input from a failed registration
        command = label
        if label in MOTIONS and self._rng.random() < self.explore:
            command = str(self._rng.choice(["left", "right"]))
        advanced = label == "update"
        if advanced:
            self.active += 1
        return RetraceStep(command, self.active, label == "finish", advanced, row)


def guide(registration: Any) -> dict[str, Any]:
    """Where the active keyframe is, for a human labeller: ``ahead_m``, ``right_m`` (its
    position seen from the robot) and ``yaw_deg`` (robot heading minus keyframe heading:
    positive means turn right to face its way); ``ok`` False when not registered."""
    if registration is None or not registration.ok:
        return {"ok": False}
    offset = geometry.keyframe_offset(np.asarray(registration.R), registration.t)
    return {"ok": True, "ahead_m": round(float(offset[2]), 2),
            "right_m": round(float(offset[0]), 2),
            "yaw_deg": round(math.degrees(registration.yaw), 1)}
