"""The ros2_bridge operator on a Zenoh hub, in the camera's place, with the ROS 2 sim robot:
a command over the bus is driven on the base and answered by the next frame; a planner stop
halts it; a SIGKILLed bridge leaves the base to its own watchdog, and its restart sends zero
velocity at once."""

from __future__ import annotations

import queue
import signal
import time
from contextlib import contextmanager

import cv2
import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile
from sensor_msgs.msg import Image
from std_msgs.msg import String

from tests.conftest import stop, wait_until
from topnav.ros2 import environment, topics
from topnav.transport.bus import Inbox, encode

PREFIX = "topnav/test-ros2-bridge"
START = (1.2, 1.5, 0.0)
PARAMS = {"ground_truth_topic": topics.GROUND_TRUTH, "heartbeat_s": 0.2}


@pytest.fixture(scope="module")
def robot(ros_domain, tmp_path_factory):
    log = tmp_path_factory.mktemp("ros2") / "sim.log"
    with environment.sim_robot("room", 0, START, None, ros_domain, log) as proc:
        yield proc


class Watch:
    """cmd_vel and the true speed, seen from a node of this test, spun on demand."""

    def __init__(self) -> None:
        self.node = rclpy.create_node("watch")
        self.cmd: list[tuple[float, float, float]] = []
        self.speed: list[tuple[float, float]] = []
        self.events: list[str] = []
        self.node.create_subscription(Twist, topics.CMD_VEL, lambda m: self.cmd.append(
            (time.monotonic(), m.linear.x, m.angular.z)), QoSProfile(depth=500))
        self.node.create_subscription(Odometry, topics.GROUND_TRUTH, lambda m: self.speed.append(
            (time.monotonic(), m.twist.twist.linear.x)), QoSProfile(depth=500))
        self.node.create_subscription(String, topics.EVENT, lambda m: self.events.append(
            m.data), QoSProfile(depth=50))
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def until(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)
            if cond():
                return True
        return False


@contextmanager
def bridge_run(hub, key: str, kind: str):
    """The bridge operator on the hub, what it publishes on ``key`` (a queue and its inbox,
    which keeps the latest), and a Watch; all stopped and closed on leaving."""
    got: queue.Queue = queue.Queue()
    inbox = Inbox(hub.session, f"{PREFIX}/{key}", kind, on_message=got.put)
    proc = hub.start_operator("ros2_bridge", PREFIX, PARAMS)
    watch = Watch()
    try:
        yield got, inbox, proc, watch
    finally:
        if proc.poll() is None:
            stop(proc)
        inbox.close()
        watch.node.destroy_node()


def command(hub, seq: int, action: str) -> None:
    hub.put(f"{PREFIX}/cmd/action", encode("topnav.Command", seq=seq, action=action,
                                           source="test"))


def test_a_command_over_the_bus_is_driven_and_answered_by_the_next_frame(hub, robot):
    with bridge_run(hub, "camera/rgbd", "topnav.RGBD") as (frames, inbox, _, watch):
        first = frames.get(timeout=30)
        assert first["seq"] == 0 and first["rgb"].shape == (256, 256, 3)
        assert first["K"][0, 0] > 0 and first["pose_gt"] is not None
        command(hub, 0, "forward")
        assert wait_until(lambda: (inbox.latest or {}).get("seq") == 1, timeout=15)
        moved = float(np.hypot(*(inbox.latest["pose_gt"][:2] - first["pose_gt"][:2])))
        assert moved == pytest.approx(0.25, abs=0.02)
        assert inbox.latest["action"] == "forward" and not inbox.latest["blocked"]
        # A stale input, then a planner stop, each in the middle of a step: zero velocity
        # within 0.3 s.
        for seq, (what, detail, line) in enumerate((
                ("stale", {"inputs": ["registration"], "deadline_s": 1.2},
                 "step 1  waiting (no motion): registration late over the 1.2 s deadline"),
                ("stopped", {"reason": "test"}, "step 2  stopped: test")), start=1):
            assert wait_until(lambda s=seq: (inbox.latest or {}).get("seq") == s, timeout=15)
            command(hub, seq, "forward")
            moving = time.monotonic()
            assert watch.until(lambda t0=moving: any(t > t0 and v > 0.1
                                                     for t, v, _ in watch.cmd), timeout=10)
            halted = time.monotonic()
            hub.put(f"{PREFIX}/planner/event", encode("topnav.Event", seq=seq, event=what,
                                                      detail=detail))
            assert watch.until(lambda t0=halted: any(t > t0 and v == 0 and w == 0
                                                     for t, v, w in watch.cmd), timeout=2)
            zero = next(t for t, v, w in watch.cmd if t > halted and v == 0 and w == 0)
            assert zero - halted <= 0.3, what
            assert watch.until(lambda x=line: x in watch.events, timeout=3), watch.events


def test_a_killed_bridge_leaves_the_base_stopped_and_its_restart_sends_zero(hub, robot):
    with bridge_run(hub, "camera/rgbd", "topnav.RGBD") as (frames, _, proc, watch):
        frames.get(timeout=30)
        command(hub, 0, "left")
        assert watch.until(lambda: any(abs(w) > 0.1 for _, _, w in watch.cmd), timeout=10)
        proc.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        proc.wait(timeout=5)
        watch.spin(1.0)
        # The sim base's own watchdog: no cmd_vel for 0.5 s, it stops (one 20 ms tick late).
        assert all(abs(v) < 1e-9 for t, v in watch.speed if t > killed + 0.6)
        restarted = hub.start_operator("ros2_bridge", PREFIX, PARAMS)
        try:
            assert watch.until(lambda: any(t > killed + 1.0 and v == 0 and w == 0
                                           for t, v, w in watch.cmd), timeout=30)
        finally:
            stop(restarted)


def test_goals_and_cancel_go_to_the_planner_over_the_bus(hub, robot):
    from std_msgs.msg import UInt32
    from std_srvs.srv import Trigger

    with bridge_run(hub, "planner/goal", "topnav.Goal") as (goals, _, _, watch):
        publisher = watch.node.create_publisher(UInt32, topics.GOAL, QoSProfile(depth=5))
        client = watch.node.create_client(Trigger, topics.CANCEL)
        assert watch.until(lambda: publisher.get_subscription_count() > 0, timeout=15)
        publisher.publish(UInt32(data=7))
        watch.spin(0.2)
        assert goals.get(timeout=5)["goal"] == 7
        assert client.wait_for_service(timeout_sec=10)
        asked = time.monotonic()
        future = client.call_async(Trigger.Request())
        assert watch.until(future.done, timeout=10) and future.result().success
        assert goals.get(timeout=5)["goal"] == -1
        assert watch.until(lambda: any(t > asked and v == 0 and w == 0
                                       for t, v, w in watch.cmd), timeout=2)
        assert watch.until(lambda: any(e.startswith("cancelled") for e in watch.events), 5)


def test_a_registration_is_drawn_on_the_matches_image_of_its_frame(hub, robot):
    with bridge_run(hub, "camera/rgbd", "topnav.RGBD") as (frames, _, _, watch):
        first = frames.get(timeout=30)
        images: list[Image] = []
        watch.node.create_subscription(Image, topics.MATCHES, images.append,
                                       QoSProfile(depth=5))
        # Ten matches across the frame, each 20 px to the right in the keyframe.
        u = np.linspace(20, 200, 10, dtype=np.float32)
        uv = np.stack([u, u, u + 20, u], axis=1)

        def registration(seq: int) -> bytes:
            return encode("topnav.Registration", seq=seq, keyframe=3, t=np.zeros(3),
                          q=np.array([1.0, 0, 0, 0]), rmse=0.01, matches=12, inliers=10,
                          ok=True, reason="", inliers_uv=uv)

        hub.put(f"{PREFIX}/perception/registration", registration(5))  # not a frame it took
        # Until the bridge has matched this subscriber (it draws only while one watches).
        for _ in range(40):
            if watch.until(lambda: bool(images), timeout=0.25):
                break
            hub.put(f"{PREFIX}/perception/registration", registration(first["seq"]))
        assert images, "no image on /topnav/matches"
        img = images[-1]
        assert (img.encoding, img.width, img.height) == ("rgb8", 768, 384)
        pixels = np.frombuffer(bytes(img.data), np.uint8).reshape(384, 768, 3)
        # The matches in green on both halves; the left half is the frame the registration
        # answered, scaled to 384 px (compared below its caption, away from the lines).
        green = (pixels[..., 1] > 150) & (pixels[..., 0] < 100) & (pixels[..., 2] < 100)
        assert green[:, :384].sum() > 50 and green[:, 384:].sum() > 50
        left = cv2.resize(pixels[:, :384], (256, 256), interpolation=cv2.INTER_NEAREST)
        clear = ~cv2.resize(green[:, :384].astype(np.uint8), (256, 256)).astype(bool)
        clear[:20] = False
        diff = np.abs(left.astype(int) - first["rgb"].astype(int)).max(axis=2)
        assert np.median(diff[clear]) <= 2
