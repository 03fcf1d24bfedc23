"""Path retracing bookkeeping (paper 4.1.3): labels in, training rows out."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import cam_world

from topnav.navigation.retrace import PathRetrace, guide
from topnav.perception import geometry
from topnav.perception.registration import RelativePose


def seen(key: tuple, obs: tuple = (0.0, 0.0, 0.0)) -> RelativePose:
    """T_key_obs of the keyframe at world pose ``key`` seen from the robot at ``obs``."""
    T = np.linalg.inv(cam_world(*key)) @ cam_world(*obs)
    R = T[:3, :3]
    return RelativePose(R, T[:3, 3], geometry.quat_from_matrix(R), 0.01, 100, 80, True, "")


FAILED = RelativePose.failed(5, 0, "too few matches")


def test_labels_become_rows_and_update_moves_on():
    r = PathRetrace(3)
    step = r.step(seen((1.0, 0.0, 0.0)), "forward")
    assert (step.command, step.keyframe, step.done, step.advanced) == ("forward", 0, False, False)
    assert step.row["action"] == "forward" and step.row["memory_index"] == 0
    step = r.step(seen((0.0, 0.0, 0.0)), "update")
    assert (step.command, step.keyframe, step.advanced) == ("update", 1, True)
    assert step.row["action"] == "update" and step.row["memory_index"] == 0
    assert [row["memory_index"] for row in r.rows] == [0, 0]


def test_update_at_the_last_keyframe_is_finish_without_a_row():
    r = PathRetrace(2)
    r.step(seen((0.0, 0.0, 0.0)), "update")
    step = r.step(seen((0.0, 0.0, 0.0)), "update")
    assert step.command == "finish" and step.done and step.row is None and step.keyframe == 1
    assert len(r.rows) == 1


def test_a_human_may_finish_early_and_failed_registrations_give_no_row():
    r = PathRetrace(5)
    step = r.step(FAILED, "left")
    assert step.command == "left" and step.row is None and r.skipped == 1
    step = r.step(None, "forward")
    assert step.row is None and r.skipped == 2
    step = r.step(seen((1.0, 0.0, 0.0)), "finish")
    assert step.done and step.keyframe == 0 and r.rows == []


def test_exploration_turns_instead_but_records_the_label():
    r = PathRetrace(2, explore=1.0, seed=3)
    steps = [r.step(seen((1.0, 0.0, 0.0)), "forward") for _ in range(20)]
    assert all(s.command in ("left", "right") for s in steps)
    assert {s.command for s in steps} == {"left", "right"}
    assert all(s.row["action"] == "forward" for s in steps)
    assert r.step(seen((0.0, 0.0, 0.0)), "update").command == "update"  # never explored
    again = PathRetrace(2, explore=1.0, seed=3)
    assert [again.step(None, "forward").command for _ in range(20)] == [s.command for s in steps]
    assert all(PathRetrace(2).step(None, a).command == a for a in ("forward", "left", "right"))


def test_bad_arguments():
    with pytest.raises(ValueError, match="label 'jump'"):
        PathRetrace(2).step(None, "jump")
    with pytest.raises(ValueError, match="probability"):
        PathRetrace(2, explore=1.5)
    with pytest.raises(ValueError, match="keyframes"):
        PathRetrace(0)


def test_guide_tells_where_the_keyframe_is():
    # robot at the origin facing +x; keyframe 1 m ahead and 0.5 m to its right, turned 30 deg
    # right of the robot's heading: the robot looks 30 deg further left, so turn right.
    g = guide(seen((1.0, -0.5, math.radians(-30.0))))
    assert g == {"ok": True, "ahead_m": 1.0, "right_m": 0.5, "yaw_deg": 30.0}
    assert guide(FAILED) == {"ok": False} and guide(None) == {"ok": False}
