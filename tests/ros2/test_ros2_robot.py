"""The ROS 2 sim robot and the bridge node, through real rclpy on a domain of this module's:
steps driven on odometry, zero velocity at once, a base that stops by itself, bad input that
is reported and never moves the robot, sockets on loopback only."""

from __future__ import annotations

import math
import os
import subprocess
import threading
import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.qos import QoSProfile
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import String

from tests.conftest import wait_until
from topnav.datasets.bag import camera_of, depth_image
from topnav.datasets.frames import DatasetError
from topnav.params import D_STEP_M, THETA_STEP_RAD
from topnav.ros2 import environment, topics
from topnav.ros2.bridge import BridgeConfig, BridgeNode, Spinner
from topnav.ros2.messages import camera_info_message, image_message, read_colour

# Open floor in the room, facing +x: 1.5 m clear ahead.
START = (1.2, 1.5, 0.0)


class Probe:
    """What a test sees of the graph: cmd_vel, ground truth and the bridge's event lines."""

    def __init__(self, node) -> None:
        self.node = node
        self.cmd: list[tuple[float, float, float]] = []  # (time, linear, angular)
        self.truth: list[tuple[float, float, float, float, float]] = []  # t, x, y, yaw, v
        self.events: list[str] = []
        node.create_subscription(Twist, topics.CMD_VEL, lambda m: self.cmd.append(
            (time.monotonic(), m.linear.x, m.angular.z)), QoSProfile(depth=200))
        node.create_subscription(Odometry, topics.GROUND_TRUTH, self._on_truth,
                                 QoSProfile(depth=200))
        node.create_subscription(String, topics.EVENT, lambda m: self.events.append(m.data),
                                 QoSProfile(depth=50))
        self.cmd_pub = node.create_publisher(Twist, topics.CMD_VEL, QoSProfile(depth=10))

    def _on_truth(self, m: Odometry) -> None:
        q = m.pose.pose.orientation
        self.truth.append((time.monotonic(), m.pose.pose.position.x, m.pose.pose.position.y,
                           2 * math.atan2(q.z, q.w), m.twist.twist.linear.x))


@pytest.fixture(scope="module")
def graph(ros_domain, tmp_path_factory):
    """The sim robot (a child process) at START, the bridge node and a probe in this one."""
    log = tmp_path_factory.mktemp("ros2") / "sim.log"
    with environment.sim_robot("room", 0, START, {"obstacles": [[2.6, 1.5, 0.4]]},
                               ros_domain, log):
        spinner = Spinner(lambda: BridgeNode(BridgeConfig(
            ground_truth_topic=topics.GROUND_TRUTH)))
        probe = Probe(rclpy.create_node("probe"))
        spinner.executor.add_node(probe.node)
        bridge = spinner.node
        ready = wait_until(lambda: bridge.odometry() is not None and probe.truth
                           and bridge.frame_after(0, 0.1, threading.Event()), timeout=60)
        assert ready, log.read_text()[-2000:]
        yield bridge, probe
        spinner.executor.remove_node(probe.node)
        probe.node.destroy_node()
        spinner.close()


def test_messages_round_trip_through_the_real_data_readers():
    rgb = np.random.default_rng(0).integers(0, 255, (4, 6, 3), dtype=np.uint8)
    assert np.array_equal(read_colour(image_message(rgb, "rgb8", 5, "cam"), "c"), rgb)
    depth = np.array([[0.0, 1.234], [2.5, 0.3]], dtype=np.float32)
    for encoding, tol in (("32FC1", 0.0), ("16UC1", 0.0005)):
        back = depth_image(image_message(depth, encoding, 5, "cam"), "d")
        assert np.allclose(back, depth, atol=tol)
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    assert np.allclose(camera_of(camera_info_message(K, 100, 80, 5, "cam"), "i")[0], K)
    with pytest.raises(DatasetError, match="i: CameraInfo with focal lengths fx 0"):
        camera_of(camera_info_message(np.zeros((3, 3)), 100, 80, 5, "cam"), "i")


def test_a_forward_step_and_a_turn_are_driven_on_odometry(graph):
    bridge, probe = graph
    stop = threading.Event()
    odom0, truth0 = bridge.odometry(), probe.truth[-1]
    assert bridge.execute("forward", stop) is False
    time.sleep(0.3)
    odom1, truth1 = bridge.odometry(), probe.truth[-1]
    assert math.dist(odom0[:2], odom1[:2]) == pytest.approx(D_STEP_M, abs=0.012)
    # Odometry is off by its 1 % scale error: the truth is not exactly a step.
    true_step = math.dist(truth0[1:3], truth1[1:3])
    assert true_step == pytest.approx(D_STEP_M, abs=0.02) and true_step != pytest.approx(
        math.dist(odom0[:2], odom1[:2]), abs=1e-4)
    assert max(abs(v) for _, v, _ in probe.cmd[-60:]) <= bridge.cfg.limits.max_linear + 1e-9
    assert probe.cmd[-1][1:] == (0.0, 0.0)
    assert bridge.execute("left", stop) is False
    time.sleep(0.3)
    turned = math.remainder(bridge.odometry()[2] - odom1[2], 2 * math.pi)
    assert turned == pytest.approx(THETA_STEP_RAD, abs=math.radians(1.0))
    frame = bridge.frame_after(bridge.now_ns(), 5.0, stop)
    assert frame is not None and frame.rgb.shape == (256, 256, 3)
    assert frame.pose_gt is not None and frame.pose_gt[0] > START[0] + 0.2


def test_an_abort_stops_the_base_within_0_3_s(graph):
    bridge, probe = graph
    stop = threading.Event()
    done = threading.Thread(target=bridge.execute, args=("forward", stop))
    done.start()
    assert wait_until(lambda: probe.cmd and probe.cmd[-1][1] > 0.1, timeout=5)  # mid-step
    aborted = time.monotonic()
    bridge.abort()
    done.join(timeout=5)
    assert wait_until(lambda: probe.cmd[-1][0] > aborted, timeout=2), probe.cmd[-5:]
    zero = next(t for t, v, w in probe.cmd if t >= aborted and v == 0.0 and w == 0.0)
    assert zero - aborted <= 0.3
    assert wait_until(lambda: probe.truth[-1][0] > aborted + 0.3, timeout=3)
    assert all(abs(x[4]) < 1e-9 for x in probe.truth if x[0] > aborted + 0.3)


def test_the_base_stops_by_itself_when_cmd_vel_goes_quiet(graph):
    _, probe = graph
    for _ in range(5):
        probe.cmd_pub.publish(Twist())
    moving = Twist()
    moving.angular.z = 0.5
    for _ in range(5):
        probe.cmd_pub.publish(moving)
        time.sleep(0.05)
    last = time.monotonic()
    assert wait_until(lambda: probe.truth[-1][0] > last + 0.8, timeout=3)
    yaws = [x[3] for x in probe.truth if x[0] > last + 0.65]
    assert max(yaws) - min(yaws) < 1e-6  # stopped within the 0.5 s watchdog and a tick


def test_a_wall_ahead_is_reported_blocked(graph):
    bridge, probe = graph
    stop = threading.Event()
    outcomes = []
    for _ in range(20):  # the obstacle 1.4 m ahead of the start, or a wall, within 5 m
        outcomes.append(bridge.execute("forward", stop))
        if outcomes[-1]:
            break
    assert outcomes[-1] is True and outcomes.count(True) == 1, probe.truth[-1]
    assert probe.cmd[-1][1:] == (0.0, 0.0)
    stuck = probe.truth[-1]
    assert not bridge.execute("left", stop)  # a turn in place is never blocked
    assert math.dist(stuck[1:3], probe.truth[-1][1:3]) < 1e-6


def test_bad_frames_and_camera_info_are_one_event_line_and_no_motion(graph):
    bridge, probe = graph
    node = rclpy.create_node("bad_camera")
    colour = node.create_publisher(Image, "/bad/color", QoSProfile(depth=5))
    depth = node.create_publisher(Image, "/bad/depth", QoSProfile(depth=5))
    info = node.create_publisher(CameraInfo, "/bad/info", QoSProfile(depth=5))
    bad = Spinner(lambda: BridgeNode(BridgeConfig(
        colour_topic="/bad/color", depth_topic="/bad/depth", camera_info_topic="/bad/info",
        cmd_vel_topic="/bad/cmd_vel")))
    try:
        K = np.array([[128.0, 0, 127.5], [0, 128.0, 127.5], [0, 0, 1]])
        info.publish(camera_info_message(np.zeros((3, 3)), 256, 256, 1, "cam"))
        assert wait_until(lambda: any("focal lengths fx 0" in e for e in probe.events), 10)
        ns = bad.node.now_ns()
        for _ in range(3):
            info.publish(camera_info_message(K, 256, 256, ns, "cam"))
            yuv = image_message(np.zeros((256, 256, 3), np.uint8), "rgb8", ns, "cam")
            yuv.encoding = "yuv422"
            colour.publish(yuv)
            depth.publish(image_message(np.ones((256, 256), np.float32), "32FC1", ns, "cam"))
            time.sleep(0.1)
        assert bad.node.frame_after(0, 2.0, threading.Event()) is None
        lines = [e for e in probe.events if "yuv422" in e]
        assert lines == ["/bad/color: image encoding 'yuv422'; expected one of rgb8, bgr8, "
                         "mono8, or a CompressedImage topic"]
    finally:
        bad.close()
        node.destroy_node()


def test_a_base_that_subscribes_late_still_gets_the_startup_zeros(graph):
    """A bridge started (or restarted mid-step) before its base's cmd_vel subscription is
    matched keeps sending zero velocity until STARTUP_ZERO_S after the match."""
    from topnav.ros2.bridge import STARTUP_ZERO_S

    bridge = Spinner(lambda: BridgeNode(BridgeConfig(cmd_vel_topic="/late/cmd_vel")))
    node = rclpy.create_node("late_base")
    heard: list[tuple[float, float, float]] = []
    try:
        time.sleep(STARTUP_ZERO_S + 0.5)  # longer than the zeros went on before a match
        node.create_subscription(Twist, "/late/cmd_vel", lambda m: heard.append(
            (time.monotonic(), m.linear.x, m.angular.z)), QoSProfile(depth=200))
        bridge.executor.add_node(node)
        assert wait_until(lambda: heard, timeout=10)
        assert all(v == 0 and w == 0 for _, v, w in heard)
        time.sleep(STARTUP_ZERO_S + 0.5)
        quiet = len(heard)  # then the zeros end
        time.sleep(0.5)
        assert len(heard) == quiet
    finally:
        bridge.executor.remove_node(node)
        node.destroy_node()
        bridge.close()


def test_no_socket_of_the_bridge_leaves_loopback(graph):
    out = subprocess.run(["ss", "-H", "-tuanp"], capture_output=True, text=True,
                         check=True).stdout
    mine = [line.split() for line in out.splitlines() if f"pid={os.getpid()}," in line]
    assert mine  # the DDS participant's sockets
    local = [fields[4] for fields in mine]
    assert all(addr.startswith(("127.0.0.1:", "[::1]:", "[::ffff:127.0.0.1]:"))
               for addr in local), local


def test_the_map_is_drawn_as_nodes_and_edges():
    from builtin_interfaces.msg import Time

    from topnav.ros2.bridge import map_markers

    positions = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 2.0, 1.0]])
    nodes, links = map_markers(positions, [(0, 1), (1, 2)], Time()).markers
    assert [(p.x, p.y) for p in nodes.points] == [(0.0, 0.0), (1.0, 0.0), (1.0, 2.0)]
    assert [(p.x, p.y) for p in links.points] == [(0.0, 0.0), (1.0, 0.0), (1.0, 0.0),
                                                  (1.0, 2.0)]
    assert nodes.header.frame_id == links.header.frame_id == "map"
