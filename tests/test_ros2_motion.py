"""A discrete step as closed-loop motion (topnav/ros2/motion.py) on a simulated base, and
where ROS 2 runs (topnav/ros2/environment.py). No rclpy here: these run in the base venv;
tests/ros2/ runs the real nodes in .venv-ros2."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from itertools import pairwise
from xml.etree import ElementTree

import pytest

from topnav.params import D_STEP_M, THETA_STEP_RAD
from topnav.ros2 import environment
from topnav.ros2.motion import MotionLimits, StepMotion, step_duration_s, wrap

DT = 1 / 30


def drive(motion: StepMotion, pose=(0.0, 0.0, 0.0), lag: float = 1.0, seconds: float = 15.0,
          wall_x: float = math.inf):
    """Run ``motion`` against a unicycle that reaches ``lag`` of each command per tick (a
    base's own dynamics) and cannot pass x = ``wall_x``; the commands and final pose."""
    x, y, yaw = pose
    v = w = 0.0
    sent = []
    t = 0.0
    while t < seconds and not motion.ended:
        cv, cw = motion.command((x, y, yaw), t)
        sent.append((t, cv, cw))
        v, w = v + lag * (cv - v), w + lag * (cw - w)
        nx = x + v * DT * math.cos(yaw)
        if nx < wall_x:
            x, y = nx, y + v * DT * math.sin(yaw)
        yaw = wrap(yaw + w * DT)
        t += DT
    return sent, (x, y, yaw)


def test_forward_drives_a_step_along_the_heading_within_tolerance_and_limits():
    limits = MotionLimits()
    start = (1.0, 2.0, math.radians(30))
    motion = StepMotion("forward", start, 0.0, limits)
    sent, (x, y, yaw) = drive(motion, start)
    assert motion.done and not motion.blocked
    moved = math.hypot(x - start[0], y - start[1])
    assert abs(moved - D_STEP_M) <= 2 * limits.distance_tolerance
    assert abs(wrap(yaw - start[2])) < math.radians(0.5)
    speeds = [v for _, v, _ in sent]
    assert max(speeds) <= limits.max_linear + 1e-9
    # Speed rises by at most one tick of acceleration (the first command starts from rest).
    assert all(b - a <= limits.linear_accel * DT + 1e-9 for a, b in pairwise(speeds))
    assert motion.command((x, y, yaw), 99.0) == (0.0, 0.0)


@pytest.mark.parametrize("action,sign", [("left", 1), ("right", -1)])
def test_a_turn_turns_ten_degrees_in_place(action, sign):
    motion = StepMotion(action, (0.0, 0.0, 3.1), 0.0)
    sent, (x, y, yaw) = drive(motion, (0.0, 0.0, 3.1))
    assert motion.done
    assert abs(wrap(yaw - 3.1) - sign * THETA_STEP_RAD) < math.radians(1.0)
    assert (x, y) == (0.0, 0.0)
    assert all(v == 0.0 and sign * w >= 0 for _, v, w in sent)


def test_a_sluggish_base_still_ends_on_the_target():
    motion = StepMotion("forward", (0.0, 0.0, 0.0), 0.0)
    _, (x, _, _) = drive(motion, lag=0.3)
    assert motion.done and abs(x - D_STEP_M) < 0.02


def test_a_shortened_forward_ends_on_its_own_distance():
    motion = StepMotion("forward", (0.0, 0.0, 0.0), 0.0, distance_m=0.12)
    _, (x, _, _) = drive(motion)
    assert motion.done and abs(x - 0.12) < 0.02


def test_a_wall_is_reported_blocked_after_the_timeout_with_zero_velocity():
    limits = MotionLimits(blocked_after_s=0.8)
    motion = StepMotion("forward", (0.0, 0.0, 0.0), 0.0, limits)
    sent, (x, _, _) = drive(motion, wall_x=0.1)
    assert motion.blocked and not motion.done
    assert x < 0.1
    stuck_since = next(t for t, _, _ in sent if t > 0 and motion.progress <= 0.1)
    assert sent[-1][0] - stuck_since <= limits.blocked_after_s + 1.0
    assert motion.command((x, 0.0, 0.0), sent[-1][0] + DT) == (0.0, 0.0)


def test_a_step_that_never_ends_times_out():
    motion = StepMotion("left", (0.0, 0.0, 0.0), 0.0, MotionLimits(timeout_s=0.5,
                                                                    blocked_after_s=5.0))
    # A base that turns, but so slowly that the step cannot end in time.
    drive(motion, lag=0.02)
    assert motion.timed_out


def test_bad_limits_and_actions_name_what_is_wrong():
    with pytest.raises(ValueError, match="max_linear"):
        MotionLimits(max_linear=0)
    with pytest.raises(ValueError, match="min_angular"):
        MotionLimits(min_angular=2.0)
    with pytest.raises(ValueError, match="motion 'update'"):
        StepMotion("update", (0, 0, 0), 0.0)


def test_step_duration_is_the_trapezoid_of_the_slower_step():
    limits = MotionLimits(max_linear=0.25, linear_accel=0.5, max_angular=10.0,
                          angular_accel=100.0)
    assert step_duration_s(limits) == pytest.approx(0.25 / 0.25 + 0.25 / 0.5)
    short = MotionLimits(max_linear=1.0, linear_accel=0.5, max_angular=10.0,
                         angular_accel=100.0)
    assert step_duration_s(short) == pytest.approx(2 * math.sqrt(0.25 / 0.5))


def test_dds_environment_is_loopback_unless_the_user_set_a_profile():
    env = environment.dds_environment({}, domain_id=17)
    assert env["FASTDDS_DEFAULT_PROFILES_FILE"] == str(environment.PROFILE)
    assert env["RMW_IMPLEMENTATION"] == "rmw_fastrtps_cpp" and env["ROS_DOMAIN_ID"] == "17"
    ns = {"dds": "http://www.eprosima.com"}
    profile = ElementTree.parse(environment.PROFILE).getroot()
    assert profile.find(".//dds:useBuiltinTransports", ns).text == "false"
    addresses = [a.text for a in profile.iterfind(".//dds:address", ns)]
    assert len(addresses) == 4 and set(addresses) == {"127.0.0.1"}
    own = environment.dds_environment({"FASTDDS_DEFAULT_PROFILES_FILE": "/robot.xml"})
    assert own["FASTDDS_DEFAULT_PROFILES_FILE"] == "/robot.xml"
    with pytest.raises(ValueError, match="ROS_DOMAIN_ID 300"):
        environment.dds_environment({}, domain_id=300)


def test_free_domain_ids_are_in_range():
    assert 100 <= environment.free_domain_id() < 232


@pytest.mark.skipif(environment.has_rclpy(), reason="this environment has rclpy")
def test_the_bridge_without_ros_says_how_to_install_it(tmp_path):
    env = {**os.environ, environment.PYTHON_ENV: str(tmp_path / "no-python")}
    out = subprocess.run([sys.executable, "-m", "topnav.operators.ros2_bridge"],
                         capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip().splitlines() == [
        f"ros2_bridge: ROS 2 is not installed: {tmp_path / 'no-python'} not found; run "
        "bash scripts/setup-ros2.sh"]
    cli = subprocess.run([sys.executable, "-m", "topnav", "ros2", "sim", "--env", "room"],
                         capture_output=True, text=True, env=env, timeout=60)
    assert cli.returncode == 2 and len(cli.stderr.strip().splitlines()) == 1
    assert "scripts/setup-ros2.sh" in cli.stderr


def test_a_drive_by_someone_else_makes_a_step_at_each_step_length_or_turn():
    from topnav.ros2.motion import step_moved

    start = (1.0, 1.0, math.pi - 0.05)
    assert step_moved(start, start) is None
    assert step_moved(start, (1.0 - 0.24, 1.0, math.pi - 0.05)) is None
    assert step_moved(start, (1.0 - 0.25, 1.0, math.pi - 0.05)) == "forward"
    # across the -pi / pi seam: +0.18 rad is a left turn step
    assert step_moved(start, (1.0, 1.0, -math.pi + 0.13)) == "left"
    assert step_moved(start, (1.0, 1.0, math.pi - 0.20)) is None
    assert step_moved(start, (1.0, 1.0, math.pi - 0.23)) == "right"
