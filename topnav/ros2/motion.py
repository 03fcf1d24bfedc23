"""A discrete topnav step as closed-loop motion on odometry.

topnav's navigator moves in the paper's steps: ``forward`` 0.25 m, ``left`` / ``right``
10 deg. A real base takes velocity commands and reports where it went, so a step is driven
like Nav2's ``drive_on_heading`` and ``spin`` behaviours: from the odometry pose where it
starts, towards a target along the start heading (or a target yaw), under speed and
acceleration limits, decelerating so as to stop on the target, then zero velocity.

:class:`StepMotion` is plain arithmetic over (x, y, yaw) poses and times: it does no I/O,
and the bridge calls :meth:`StepMotion.command` on each odometry message. It ends ``done``
(within tolerance of the target), ``blocked`` (no progress for ``blocked_after_s`` while
commanding motion: a bumper, a wall the base would not enter) or ``timed_out`` (the step took
longer than ``timeout_s``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from topnav.params import D_STEP_M, THETA_STEP_RAD

# The commands that move the robot; any other (update, finish, reset) is executed standing.
MOVES = ("forward", "left", "right")


@dataclass(frozen=True)
class MotionLimits:
    """Speed, acceleration and tolerance of a step (a TurtleBot-like base's defaults)."""

    max_linear: float = 0.25  # m/s
    max_angular: float = 0.6  # rad/s
    linear_accel: float = 0.5  # m/s^2
    angular_accel: float = 2.0  # rad/s^2
    # Near the target the braking curve asks for almost nothing; a base ignores tiny speeds.
    min_linear: float = 0.02  # m/s
    min_angular: float = 0.08  # rad/s
    distance_tolerance: float = 0.005  # m
    angle_tolerance: float = math.radians(0.5)
    # Heading held along a forward step (rad/s per rad of heading error).
    heading_gain: float = 2.0
    # Odometry and commands arrive this late (s): the step brakes and ends on where the
    # robot will be by then, not where it was (a 30 Hz loop on 50 Hz odometry).
    latency_s: float = 0.08
    blocked_after_s: float = 1.0  # no progress for this long while moving: blocked
    progress_m: float = 0.01  # progress that counts (m, or rad for a turn)
    timeout_s: float = 10.0

    def __post_init__(self) -> None:
        for name in ("max_linear", "max_angular", "linear_accel", "angular_accel",
                     "distance_tolerance", "angle_tolerance", "blocked_after_s", "progress_m",
                     "timeout_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"motion limit {name} {value!r}: expected a number > 0")
        if not 0 <= self.min_linear < self.max_linear:
            raise ValueError(f"motion limit min_linear {self.min_linear!r}: expected 0 <= it < "
                             f"max_linear {self.max_linear}")
        if not 0 <= self.min_angular < self.max_angular:
            raise ValueError(f"motion limit min_angular {self.min_angular!r}: expected 0 <= it "
                             f"< max_angular {self.max_angular}")


def wrap(a: float) -> float:
    """``a`` wrapped to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def step_moved(last: tuple[float, float, float], now: tuple[float, float, float],
               d_step_m: float = D_STEP_M, theta_step_rad: float = THETA_STEP_RAD
               ) -> str | None:
    """The step a base driven by someone else has made from odometry pose ``last`` to
    ``now``: ``forward`` once it has gone ``d_step_m``, else ``left`` / ``right`` once it has
    turned ``theta_step_rad``, else None (a teach drive's frames are taken at those
    intervals, as the expert's steps would have taken them)."""
    if math.hypot(now[0] - last[0], now[1] - last[1]) >= d_step_m:
        return "forward"
    turned = wrap(now[2] - last[2])
    if abs(turned) >= theta_step_rad:
        return "left" if turned > 0 else "right"
    return None


def _braked(remaining: float, top: float, accel: float, low: float, previous: float,
            dt: float) -> float:
    """The speed towards a target ``remaining`` away: at most ``top``, at most ``previous``
    plus one ``dt`` of ``accel`` (ramping up), and no faster than stopping on the target with
    ``accel`` allows; at least ``low`` so as to arrive."""
    ramp = abs(previous) + accel * max(dt, 0.0)
    brake = math.sqrt(2.0 * accel * max(remaining, 0.0))
    return max(min(top, ramp, brake), low)


class StepMotion:
    """One step from odometry pose ``start`` (x, y, yaw) at time ``now`` (s)."""

    def __init__(self, action: str, start: tuple[float, float, float], now: float,
                 limits: MotionLimits | None = None, distance_m: float | None = None,
                 angle_rad: float = THETA_STEP_RAD) -> None:
        if action not in MOVES:
            raise ValueError(f"motion {action!r}: expected one of {', '.join(MOVES)}")
        self.action = action
        self.limits = limits or MotionLimits()
        self.start = tuple(float(v) for v in start)
        # distance_m: a forward shorter than the step (the last one onto a goal); None: a step
        self.target = (D_STEP_M if distance_m is None else distance_m) if action == "forward" \
            else angle_rad
        self.sign = -1.0 if action == "right" else 1.0
        self.started = self._last_time = self._progress_time = float(now)
        self._best = 0.0
        self._speed = 0.0
        self.done = self.blocked = self.timed_out = False
        self.progress = 0.0

    @property
    def ended(self) -> bool:
        return self.done or self.blocked or self.timed_out

    def _progressed(self, pose: tuple[float, float, float]) -> float:
        x0, y0, yaw0 = self.start
        if self.action == "forward":
            return (pose[0] - x0) * math.cos(yaw0) + (pose[1] - y0) * math.sin(yaw0)
        return self.sign * wrap(pose[2] - yaw0)

    def command(self, pose: tuple[float, float, float], now: float) -> tuple[float, float]:
        """(linear m/s, angular rad/s) to send at odometry ``pose`` and time ``now``; (0, 0)
        once the step has ended (see :attr:`ended`)."""
        if self.ended:
            return 0.0, 0.0
        lim = self.limits
        dt, self._last_time = now - self._last_time, now
        self.progress = self._progressed(pose)
        remaining = self.target - self.progress
        tolerance = lim.distance_tolerance if self.action == "forward" else lim.angle_tolerance
        if remaining <= tolerance:
            self.done = True
            return 0.0, 0.0
        # Braking looks ahead by the latency; the last of the step is crept at low speed.
        remaining -= self._speed * lim.latency_s
        if self.progress > self._best + lim.progress_m:
            self._best, self._progress_time = self.progress, now
        if now - self._progress_time > lim.blocked_after_s:
            self.blocked = True
            return 0.0, 0.0
        if now - self.started > lim.timeout_s:
            self.timed_out = True
            return 0.0, 0.0
        if self.action == "forward":
            self._speed = _braked(remaining, lim.max_linear, lim.linear_accel, lim.min_linear,
                                  self._speed, dt)
            heading_error = wrap(self.start[2] - pose[2])
            turn = max(-lim.max_angular, min(lim.max_angular, lim.heading_gain * heading_error))
            return self._speed, turn
        self._speed = _braked(remaining, lim.max_angular, lim.angular_accel, lim.min_angular,
                              self._speed, dt)
        return 0.0, self.sign * self._speed


def step_duration_s(limits: MotionLimits, distance_m: float = D_STEP_M,
                    angle_rad: float = THETA_STEP_RAD) -> float:
    """How long the longer of a forward step and a turn takes under ``limits`` (s): a
    trapezoid of speed, or a triangle when the step is too short to reach the top speed."""

    def trapezoid(d: float, top: float, accel: float) -> float:
        return d / top + top / accel if d >= top * top / accel else 2 * math.sqrt(d / accel)

    return max(trapezoid(distance_m, limits.max_linear, limits.linear_accel),
               trapezoid(angle_rad, limits.max_angular, limits.angular_accel))
