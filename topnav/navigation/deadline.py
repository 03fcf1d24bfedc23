"""A deadline that follows an input's own latency, so that slow is not taken for stalled.

The planner waits for each frame's inputs. One fixed deadline cannot serve every backend and
machine: DISK + LightGlue takes 450-650 ms a step on two cores, so 0.5 s calls a healthy run
stale on most steps, while a deadline long enough for it waits needlessly long on a stalled
SIFT. :class:`LatencyDeadline` keeps the last ``window`` latencies the caller measured (no
clock here: the caller passes durations) and gives ``clamp(factor * median, floor_s,
ceiling_s)``. The median, not the mean or the maximum: one stall (or a restart) among the
samples must not stretch the deadline that is to catch the next one.

Before any sample the deadline is ``first_s`` (a first answer includes warm-ups: models'
first inference, caches being filled); from the first sample until ``min_samples`` it is
``ceiling_s`` (``min_samples``, by default 5 or the whole window if shorter).
"""

from __future__ import annotations

import math
import statistics
from collections import deque

# Samples before the median is trusted: five frames of one slow step (a new keyframe's
# features) must not set the deadline from a window of one.
MIN_SAMPLES = 5


class LatencyDeadline:
    """How long to wait for something whose latency the caller measures.

    >>> d = LatencyDeadline(factor=3.0, floor_s=0.5, ceiling_s=1.2, first_s=10.0, min_samples=2)
    >>> d.deadline_s
    10.0
    >>> d.observe(0.30); d.deadline_s
    1.2
    >>> d.observe(0.34); round(d.deadline_s, 3)   # 3 x median 0.32 s
    0.96
    """

    def __init__(self, factor: float = 3.0, floor_s: float = 0.5, ceiling_s: float = 1.2,
                 first_s: float = 10.0, window: int = 15,
                 min_samples: int | None = None) -> None:
        if not (math.isfinite(factor) and factor > 0):
            raise ValueError(f"deadline factor {factor}: expected a number > 0")
        if not (math.isfinite(floor_s) and math.isfinite(ceiling_s) and 0 < floor_s <= ceiling_s):
            raise ValueError(f"deadline floor {floor_s} s and ceiling {ceiling_s} s: expected "
                             "0 < floor <= ceiling")
        if not (math.isfinite(first_s) and first_s > 0):
            raise ValueError(f"first deadline {first_s} s: expected a number > 0")
        if window < 1:
            raise ValueError(f"deadline window {window}: expected at least 1")
        min_samples = min(MIN_SAMPLES, window) if min_samples is None else min_samples
        if not 1 <= min_samples <= window:
            raise ValueError(f"deadline window {window} and min_samples {min_samples}: expected "
                             "1 <= min_samples <= window")
        self.factor, self.floor_s, self.ceiling_s, self.first_s = (
            factor, floor_s, ceiling_s, first_s)
        self.min_samples = min_samples
        self._samples: deque[float] = deque(maxlen=window)

    def observe(self, latency_s: float) -> None:
        """One measured latency (seconds, >= 0); the oldest beyond ``window`` is forgotten."""
        if not (math.isfinite(latency_s) and latency_s >= 0):
            raise ValueError(f"latency {latency_s}: expected a finite number >= 0")
        self._samples.append(float(latency_s))

    @property
    def samples(self) -> int:
        return len(self._samples)

    @property
    def median_s(self) -> float | None:
        """The median of the window's latencies; None before the first."""
        return statistics.median(self._samples) if self._samples else None

    @property
    def deadline_s(self) -> float:
        if not self._samples:
            return self.first_s
        if len(self._samples) < self.min_samples:
            return self.ceiling_s
        return min(max(self.factor * statistics.median(self._samples), self.floor_s),
                   self.ceiling_s)
