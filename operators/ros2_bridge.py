"""ros2_bridge: a ROS 2 robot in the camera's place (the node ``topnav_bridge``).

Publishes ``camera/rgbd`` from the robot's colour, depth and CameraInfo topics (one frame per
executed command, lock-step by ``seq``, as the camera operator) and executes ``cmd/action``
on the base: ``forward`` / ``left`` / ``right`` closed loop on odometry (topnav/ros2/motion.py),
the others standing. A step that makes no progress is reported ``blocked`` on its frame.
The planner's events go to ``/topnav/event`` and ``/topnav/status``; a stop, a stale input or
a sensor fault halts the base at once. ``/topnav/goal`` and ``/topnav/cancel`` become
``planner/goal`` messages (a planner with ``goals`` serves them). With ``capture:
odometry`` (teaching by a person's own Twist teleop) it drives nothing and takes a frame each
time odometry has gone a step or turned a turn step. Runs in ``.venv-ros2``
(re-executed there when started from the base environment). All the node's work:
topnav/ros2/bridge.py.
"""

from __future__ import annotations

import functools
import logging
import sys
from collections.abc import Callable
from typing import Any

from topnav.ros2 import topics
from topnav.ros2.environment import RosUnavailable, run_under_ros
from topnav.ros2.motion import MOVES, MotionLimits, step_moved
from topnav.transport.bus import (
    EVENT_KEY,
    FRAME_KEY,
    GOAL_KEY,
    REGISTRATION_KEY,
    MessageError,
    check_codecs,
)
from topnav.transport.runtime import (
    LockStep,
    OperatorContext,
    SetupError,
    operator_context,
    wait_alive,
)

log = logging.getLogger("topnav.ros2_bridge")
LIMITS = MotionLimits()

PARAMS = {
    "colour_topic": topics.COLOUR,  # defaults: a RealSense on a TurtleBot-like base
    "depth_topic": topics.DEPTH,
    "camera_info_topic": topics.CAMERA_INFO,
    "odom_topic": topics.ODOM,
    "cmd_vel_topic": topics.CMD_VEL,
    "stamped": False,  # TwistStamped on cmd_vel
    "ground_truth_topic": "",  # a simulator's true pose: frames carry it for scoring only
    "map_path": "",  # the map folder navigated: drawn on /topnav/map where it has poses
    # The base's limits (defaults: topnav.ros2.motion.MotionLimits)
    "max_linear": LIMITS.max_linear,  # m/s
    "max_angular": LIMITS.max_angular,  # rad/s
    "linear_accel": LIMITS.linear_accel,  # m/s^2
    "angular_accel": LIMITS.angular_accel,  # rad/s^2
    "blocked_after_s": LIMITS.blocked_after_s,  # no progress for this long: blocked
    "step_timeout_s": LIMITS.timeout_s,
    "settle_s": topics.SETTLE_S,  # stopped this long before a step's frame is taken
    "max_pair_dt_s": topics.MAX_PAIR_DT_S,  # colour and depth further apart: not a pair
    "frame_timeout_s": 5.0,  # waiting longer for a frame is logged (and waited again)
    "heartbeat_s": 0.5,
    "resend_for_s": 60.0,
    "wait_for": [],
    "wait_timeout_s": 120.0,
    "wire": {},
    "state": "",  # accepted for the camera's place in a run; a real robot keeps its own pose
    # "commands": a frame after each command, driven by the bridge (lock-step, as the
    # camera). "odometry": someone else drives the base (a person's Twist teleop, teaching);
    # a frame each time odometry has gone a step or turned a turn step since the last one,
    # nothing sent on cmd_vel.
    "capture": "commands",
}
CAPTURES = ("commands", "odometry")
def main(argv: list[str] | None = None) -> int:
    try:
        run_under_ros()
    except RosUnavailable as exc:
        print(f"ros2_bridge: {exc}", file=sys.stderr)
        return 2
    from topnav.ros2.bridge import BridgeConfig, BridgeNode, Spinner

    with operator_context("ros2_bridge", PARAMS, argv) as ctx:
        p = ctx.params
        try:
            wire = check_codecs("topnav.RGBD", p["wire"])
            if p["capture"] not in CAPTURES:
                raise ValueError(f"capture {p['capture']!r}: expected one of "
                                 f"{', '.join(CAPTURES)}")
            cfg = BridgeConfig(drives=p["capture"] == "commands",
                colour_topic=p["colour_topic"], depth_topic=p["depth_topic"],
                camera_info_topic=p["camera_info_topic"], odom_topic=p["odom_topic"],
                cmd_vel_topic=p["cmd_vel_topic"], stamped=p["stamped"],
                ground_truth_topic=p["ground_truth_topic"], map_path=p["map_path"],
                settle_s=p["settle_s"],
                max_pair_dt_s=p["max_pair_dt_s"],
                limits=MotionLimits(max_linear=p["max_linear"], max_angular=p["max_angular"],
                                    linear_accel=p["linear_accel"],
                                    angular_accel=p["angular_accel"],
                                    blocked_after_s=p["blocked_after_s"],
                                    timeout_s=p["step_timeout_s"]))
        except (MessageError, ValueError) as exc:
            raise SetupError(f"ros2_bridge: {exc}") from None
        spinner = Spinner(lambda: BridgeNode(cfg))
        node = spinner.node

        goals = {"seq": 0}

        def on_goal(goal: int) -> None:
            goals["seq"] += 1
            ctx.publish(GOAL_KEY, "topnav.Goal", seq=goals["seq"], goal=goal, source="ros2")

        node.on_goal = on_goal
        lockstep = LockStep(ctx)
        ctx.inbox(EVENT_KEY, "topnav.Event", on_message=node.follow_event)
        ctx.inbox(REGISTRATION_KEY, "topnav.Registration", on_message=node.follow_registration)

        def capture(after_ns: int):
            while not ctx.stop.is_set():
                frame = node.frame_after(after_ns, p["frame_timeout_s"], ctx.stop)
                if frame is not None:
                    return frame
                log.warning("no colour + depth pair with CameraInfo from %s, %s, %s within "
                            "%.0f s; waiting", cfg.colour_topic, cfg.depth_topic,
                            cfg.camera_info_topic, p["frame_timeout_s"])
            return None

        def publish(seq: int, frame, action: str, blocked: bool) -> None:
            lockstep.published(seq, functools.partial(publish, seq, frame, action, blocked))
            node.frame_published(seq, frame.rgb)
            ctx.publish(FRAME_KEY, "topnav.RGBD", seq=seq, rgb=frame.rgb, depth=frame.depth,
                        K=frame.K, pose_gt=frame.pose_gt, blocked=blocked, action=action,
                        codecs=wire)

        try:
            ctx.ready()
            missing = wait_alive(ctx.session, ctx.prefix, list(p["wait_for"]),
                                 p["wait_timeout_s"])
            if missing:
                log.warning("starting without %s (not up within %.0f s)", missing,
                            p["wait_timeout_s"])
            frame = capture(0)
            if frame is None:
                return 0
            seq, last, blocked = 0, "reset", False
            publish(seq, frame, last, blocked)
            if not cfg.drives:
                follow_odometry(ctx, node, capture, publish, frame.odom)
                return 0
            for cmd in lockstep.commands(p["heartbeat_s"], p["resend_for_s"]):
                if node.cancelled.is_set():
                    log.info("frame %d: %s not executed (cancelled)", seq, cmd["action"])
                    continue
                blocked = node.execute(cmd["action"], ctx.stop, cmd["distance_m"]) \
                    if cmd["action"] in MOVES else False
                ctx.stop.wait(cfg.settle_s)
                frame = capture(node.now_ns())
                if frame is None:
                    break
                seq, last = seq + 1, cmd["action"]
                publish(seq, frame, last, blocked)
                if blocked:
                    log.warning("frame %d: %s blocked", seq, last)
        finally:
            node.halt()
            spinner.close()
    return 0


def follow_odometry(ctx: OperatorContext, node: Any, capture: Callable[[int], Any],
                    publish: Callable[[int, Any, str, bool], None],
                    start: tuple[float, float, float] | None) -> None:
    """Frames of a drive by someone else: one each time the base has made a step
    (:func:`topnav.ros2.motion.step_moved`) since the last, until stopped."""
    seq, last = 0, start
    while not ctx.stop.wait(0.02):
        now = node.odometry()
        if last is None:
            last = now
            continue
        action = step_moved(last, now) if now is not None else None
        if action is None:
            continue
        frame = capture(node.now_ns())
        if frame is None:
            return
        seq += 1
        publish(seq, frame, action, False)
        last = frame.odom or now


if __name__ == "__main__":
    sys.exit(main())
