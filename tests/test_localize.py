"""Localization and initial positioning, Algorithm A4 (paper 4.3.1)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import cam_world

from topnav.navigation.localize import (
    LOCALIZE_ACCEPT_COST,
    localization_costs,
    localize,
    place,
    placements,
)
from topnav.params import D_STEP_M, THETA_STEP_DEG
from topnav.perception import geometry
from topnav.perception.registration import RelativePose


def seen(key: tuple, obs: tuple = (0.0, 0.0, 0.0), ok: bool = True) -> RelativePose:
    """T_key_obs of the keyframe at world pose ``key`` seen from the robot at ``obs``."""
    T = np.linalg.inv(cam_world(*key)) @ cam_world(*obs)
    R, t = T[:3, :3], T[:3, 3]
    if not ok:
        return RelativePose.failed(3, 0, "too few matches")
    return RelativePose(R, t, geometry.quat_from_matrix(R), 0.01, 100, 80, True, "")


def test_cost_is_steps_of_translation_plus_rotation() -> None:
    pose = seen((1.0, 0.0, math.radians(20.0)))
    costs = localization_costs([pose])
    assert costs[0] == pytest.approx(1.0 / D_STEP_M + 20.0 / THETA_STEP_DEG)
    assert localization_costs([pose], d_step_m=0.5, theta_step_deg=5.0)[0] == pytest.approx(
        1.0 / 0.5 + 20.0 / 5.0)


def test_closest_frontal_keyframe_wins() -> None:
    poses = [seen((2.0, 0.0, 0.0)), seen((0.5, 0.1, 0.0)), seen((0.6, 0.0, 0.0)),
             seen((-0.3, 0.0, 0.0))]  # the last one is behind: nearest but not frontal
    assert localize(poses) == 1
    assert 3 not in localization_costs(poses)


def test_rotation_counts() -> None:
    # keyframe 0 is nearer but turned 90 deg: 0.5/0.25 + 9 = 11 > 1.0/0.25 = 4
    poses = [seen((0.5, 0.0, math.radians(90.0))), seen((1.0, 0.0, 0.0))]
    assert localize(poses) == 1


def test_pitch_and_roll_count_as_yaw_does() -> None:
    # A hand-held camera: keyframe 0 is as near as keyframe 1 and no turn away in yaw, but
    # pitched 15 deg; keyframe 1 is turned 10 deg in yaw only. The rotation's angle decides.
    tilted = seen((0.3, 0.0, 0.0))
    c, s = math.cos(math.radians(15.0)), math.sin(math.radians(15.0))
    pitch = np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])  # about the camera's x
    tilted = RelativePose(pitch @ tilted.R, tilted.t, geometry.quat_from_matrix(pitch @ tilted.R),
                          0.01, 100, 80, True, "")
    turned = seen((0.3, 0.0, math.radians(10.0)))
    assert abs(tilted.yaw) < math.radians(1.0)
    costs = localization_costs([tilted, turned])
    assert costs[0] == pytest.approx(0.3 / D_STEP_M + 15.0 / THETA_STEP_DEG, rel=1e-3)
    assert localize([tilted, turned]) == 1


def test_failed_registrations_do_not_count() -> None:
    poses = {4: seen((0.3, 0.0, 0.0), ok=False), 7: seen((1.5, 0.0, 0.0)), 9: None}
    assert localize(poses) == 7
    assert localize({4: seen((0.3, 0.0, 0.0), ok=False)}) is None


def test_tie_goes_to_the_lowest_index() -> None:
    a, b = seen((1.0, 0.2, 0.0)), seen((1.0, -0.2, 0.0))  # mirror images: equal cost
    assert localize({8: a, 3: b, 5: a}) == 3
    assert localize([a, b]) == 0


def test_no_frontal_keyframe() -> None:
    assert localize([seen((-1.0, 0.0, 0.0)), seen((0.0, -1.0, math.pi / 2))]) is None
    assert localize([]) is None


def test_a_keyframe_the_robot_stands_on_counts() -> None:
    # Registration noise puts a keyframe at the robot's own pose a hair behind it.
    here = seen((-1e-4, 0.0, 0.0))
    assert here.ahead < 0
    assert localize([seen((3.0, 0.0, 0.0)), here]) == 1
    assert localize([seen((3.0, 0.0, 0.0)), here], on_keyframe_m=0.0) == 0  # A4's literal t_z > 0


def test_min_ahead() -> None:
    poses = [seen((0.2, 0.0, 0.0)), seen((1.0, 0.0, 0.0))]
    assert localize(poses) == 0
    assert localize(poses, min_ahead_m=0.3) == 1  # the text's t_z > eps_z variant


def test_bad_steps() -> None:
    with pytest.raises(ValueError, match="positive"):
        localize([seen((1.0, 0.0, 0.0))], d_step_m=0.0)


def test_the_unicycle_limit_leaves_out_a_keyframe_beside_the_robot() -> None:
    # Robot heading -107 deg, keyframe 0.58 m away to its left looking at -130 deg (the random
    # suite's room task that finished 0.58 m short): frontal for A4, not drivable.
    robot = (2.11, 2.41, math.radians(-107.0))
    beside = seen((2.63, 2.15, math.radians(-130.0)), robot)
    ahead = seen((2.11 + 1.0 * math.cos(robot[2]), 2.41 + 1.0 * math.sin(robot[2]),
                  robot[2] + math.radians(20.0)), robot)
    on_it = seen((2.16, 2.40, math.radians(100.0)), robot)  # 5 cm off, facing back
    # 0.15 m beside and 0.17 m ahead: within a step sideways, turning towards it reaches it.
    step_aside = seen((2.11 + 0.17 * math.cos(robot[2]) - 0.15 * math.sin(robot[2]),
                       2.41 + 0.17 * math.sin(robot[2]) + 0.15 * math.cos(robot[2]),
                       robot[2]), robot)
    assert beside.ahead > 0 and beside.lateral > 5 * beside.ahead
    poses = [beside, ahead, on_it, step_aside]
    assert set(localization_costs(poses)) == {0, 1, 2, 3}
    assert set(localization_costs(poses, max_lateral_ratio=0.5)) == {1, 2, 3}
    assert localize([beside, ahead], max_lateral_ratio=0.5) == 1
    assert localize([beside, ahead]) == 0  # A4 alone takes the nearer one


def test_placements_keep_the_keyframes_passed_beside_the_frontal_ones():
    behind = seen((-0.5, 0.0, 0.0))  # 0.5 m behind the keyframe's view: passed, cost 2
    ahead = seen((0.75, 0.0, 0.0))  # frontal, cost 3
    wide = seen((-0.5, 1.0, 0.0))  # passed, but beyond the mirrored unicycle limit
    assert localize({0: behind, 1: ahead, 2: wide}) == 1  # A4's frontal test alone
    ranked = placements({0: behind, 1: ahead, 2: wide})
    assert [(p.keyframe, p.passed) for p in ranked] == [(0, True), (1, False), (2, True)]
    assert ranked[0].cost == pytest.approx(2.0)
    assert ranked[2].cost == pytest.approx(math.hypot(0.5, 1.0) / 0.25 + LOCALIZE_ACCEPT_COST)
    assert place({0: behind, 1: ahead}).keyframe == 0
    assert place({3: seen((0.3, 0.0, 0.0), ok=False)}) is None
