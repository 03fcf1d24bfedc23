"""Teaching by a person's own Twist teleop: `topnav teach --robot ros2 --twist` records a
frame at each step of odometry of a drive it does not command (a node of this test is the
person, on the sim robot's cmd_vel), Ctrl-C ends it with the recording finished, and
`memory build` takes that recording."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import rclpy
from geometry_msgs.msg import Twist
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from std_msgs.msg import String

from tests.conftest import ROOT, free_endpoint
from topnav.mapping.memory import VisualMemory
from topnav.ros2 import environment, topics
from topnav.transport.recording import recorded_frames

START = (1.2, 1.5, 0.0)  # the room, free ahead and around


def test_a_twist_teleop_drive_is_recorded_at_steps_of_odometry(ros_domain, tmp_path):
    out = tmp_path / "twist.mcap"
    with environment.sim_robot("room", 0, START, None, ros_domain, tmp_path / "sim.log"):
        teach = subprocess.Popen(
            [sys.executable, "-m", "topnav", "teach", "--robot", "ros2", "--twist",
             "--for", "120", "--out", str(out), "--endpoint", free_endpoint(),
             "--set", "robot=twist-teach-test",
             "--set", f"ros2_bridge.ground_truth_topic={topics.GROUND_TRUTH}", "--quiet"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        node = rclpy.create_node("person")
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            status: list[str] = []
            node.create_subscription(String, topics.STATUS, lambda m: status.append(m.data),
                                     QoSProfile(depth=5))
            cmd = node.create_publisher(Twist, topics.CMD_VEL, QoSProfile(depth=10))
            end = time.monotonic() + 90
            while not status and time.monotonic() < end and teach.poll() is None:
                executor.spin_once(timeout_sec=0.1)
            assert status, f"the bridge never came up: {teach.stderr.read()[-2000:]}"
            executor.spin_once(timeout_sec=2.0)  # its first frame
            # 0.6 m ahead, a pause, then 1 rad to the left: 2 steps forward, 5 turn steps.
            # Slowly, as one teaches: a frame is taken up to a camera period (10 Hz) after
            # odometry crossed the step, and the robot moves on meanwhile (at 0.5 rad/s the
            # turn frames came 11-16 deg apart; at 0.2 rad/s one frame of five came 14.9 deg
            # after the one before, a frame 0.4 s late; at 0.2 m/s on a loaded machine the
            # forward ones 0.30 m).
            for linear, angular, seconds in ((0.1, 0.0, 6.0), (0.0, 0.0, 1.0),
                                             (0.0, 0.1, 10.0), (0.0, 0.0, 1.5)):
                until = time.monotonic() + seconds
                while time.monotonic() < until:
                    msg = Twist()
                    msg.linear.x, msg.angular.z = linear, angular
                    cmd.publish(msg)
                    executor.spin_once(timeout_sec=0.05)
            teach.send_signal(signal.SIGINT)  # the person is done: Ctrl-C
            stdout, stderr = teach.communicate(timeout=60)
        finally:
            if teach.poll() is None:
                teach.kill()
            node.destroy_node()
    assert teach.returncode == 0, stderr[-3000:]
    result = json.loads(stdout)
    frames = list(recorded_frames(out))
    assert result["frames"] == len(frames)
    actions = [f["action"] for f in frames]
    assert actions[0] == "reset"
    assert actions[1:].count("forward") == 2 and actions[1:].count("right") == 0
    assert 4 <= actions[1:].count("left") <= 6, actions
    poses = np.array([f["pose_gt"] for f in frames])
    forward = [i for i, a in enumerate(actions) if a == "forward"]
    steps = np.linalg.norm(np.diff(poses[[0, *forward], :2], axis=0), axis=1)
    assert np.all(np.abs(steps - 0.25) < 0.05), steps  # a frame at each 0.25 m
    turns = np.degrees(np.diff(poses[[forward[-1], *range(forward[-1] + 1, len(frames))], 2]))
    assert np.all(np.abs(turns[turns > 1] - 10) < 3), turns  # and at each 10 deg
    memory = subprocess.run(
        [sys.executable, "-m", "topnav", "memory", "build", str(out), "--out",
         str(tmp_path / "memory"), "--quiet"], capture_output=True, text=True, cwd=ROOT,
        timeout=300)
    assert memory.returncode == 0, memory.stderr[-3000:]
    keyframes = VisualMemory.load(tmp_path / "memory")
    assert 2 <= len(keyframes.rgb) <= len(frames)
