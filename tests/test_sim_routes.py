"""The scripted expert: pure decisions, every route of every scene driven collision-free."""

from __future__ import annotations

import math

import numpy as np
import pytest

from topnav.sim import (
    AGENT_RADIUS_M,
    SCENES,
    drive_route,
    expert_action,
    keyframe_reached,
    make_env,
    plan_route,
    retrace_action,
)
from topnav.sim.scenes import disc_clearance


def test_expert_action_turns_then_drives() -> None:
    wps = [(1.0, 0.0), (1.0, 1.0)]
    assert expert_action((0.0, 0.0, 0.0), wps, 0) == ("forward", 0)
    assert expert_action((0.0, 0.0, math.radians(30)), wps, 0) == ("right", 0)
    assert expert_action((0.0, 0.0, math.radians(-30)), wps, 0) == ("left", 0)
    assert expert_action((0.0, 0.0, math.radians(4.9)), wps, 0) == ("forward", 0)
    # reached within 0.125 m: aim at the next waypoint
    assert expert_action((0.9, 0.0, 0.0), wps, 0) == ("left", 1)
    # passed sideways, less than a step away and behind: counts as reached
    assert expert_action((1.14, 0.05, 0.0), wps, 0)[1] == 1
    assert expert_action((1.0, 1.0, 0.0), wps, 1) == ("finish", 2)


def test_retrace_action_labels() -> None:
    key = (2.0, 0.0, 0.0)
    assert retrace_action((0.0, 0.0, 0.0), key) == "forward"
    assert retrace_action((0.0, 0.0, math.radians(20)), key) == "right"
    assert retrace_action((0.0, 0.0, math.radians(-20)), key) == "left"
    assert retrace_action((0.0, 2.0, 0.0), (0.0, 0.0, 0.0)) == "right"
    # reached: within half a step, facing the keyframe's heading
    assert retrace_action((1.9, 0.05, math.radians(3)), key) == "update"
    # reached but facing elsewhere: turn to the keyframe's heading first (in-place keyframes)
    assert retrace_action((1.9, 0.0, math.radians(40)), key) == "right"
    assert retrace_action((2.0, 0.0, math.radians(-40)), (2.0, 0.0, 0.0)) == "left"
    # 0.15 m short of it: not reached, drive on
    assert retrace_action((1.85, 0.0, 0.0), key) == "forward"


def test_keyframe_reached_counts_a_step_that_went_past() -> None:
    key = (2.0, 0.0, 0.0)
    assert keyframe_reached((1.9, 0.05, 1.0), key)  # close, any heading
    assert not keyframe_reached((1.8, 0.1, 0.0), key)  # 0.22 m short
    assert keyframe_reached((2.1, 0.18, 0.0), key)  # 0.2 m away but past it
    assert not keyframe_reached((2.3, 0.0, 0.0), key)  # past, but more than a step away
    # "past" is along the keyframe's heading, not the robot's
    assert keyframe_reached((2.15, 0.1, math.pi), key)
    assert not keyframe_reached((1.85, 0.1, math.pi), key)


@pytest.mark.parametrize("name", SCENES)
@pytest.mark.parametrize("seed", [0, 1])
def test_expert_drives_every_route_without_collision(name: str, seed: int) -> None:
    with make_env(name, seed) as env:
        for route in env.routes.values():
            plan = plan_route(env, route)  # raises on a blocked step
            actions = [a for a, _ in plan]
            poses = np.array([q for _, q in plan])
            assert actions[0] == "reset" and actions[-1] == "finish"
            assert "update" not in actions
            assert np.hypot(*(poses[-1, :2] - route.waypoints[-1])) <= 0.125 + 1e-9
            # a margin beyond the disc, so that small seed jitter never blocks
            clear = disc_clearance(poses[:, 0], poses[:, 1], env._footprints)
            assert clear.min() > AGENT_RADIUS_M + 0.15, (route.name, clear.min())
            walked = actions.count("forward") * 0.25
            assert walked == pytest.approx(route.length_m, rel=0.15)


def test_rendered_drive_matches_the_plan() -> None:
    with make_env("room", 0) as env:
        route = env.routes["right-bed"]
        steps = drive_route(env, route)
        plan = plan_route(env, route)
    assert [s.action for s in steps] == [a for a, _ in plan]
    assert steps[0].action == "reset" and steps[-1].action == "finish"
    assert not any(s.obs.blocked for s in steps)
    for s, (_, pose) in zip(steps, plan, strict=True):
        np.testing.assert_allclose(s.obs.pose, pose, atol=1e-12)
    for a, b in zip(steps[:-1], steps[1:], strict=True):
        if b.action == "forward":
            assert np.hypot(*(b.obs.pose[:2] - a.obs.pose[:2])) == pytest.approx(0.25, abs=1e-9)
