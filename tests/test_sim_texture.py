"""Texture richness: SIFT keypoints over route frames of every scene (real renders).

The acceptance criterion is over all route frames (see `topnav bench sim`); this test
renders a deterministic subsample of at least 150 frames per scene.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from topnav.sim import SCENES, make_env, plan_route

MIN_FRAMES = 150


@pytest.mark.parametrize("name", SCENES)
def test_route_frames_are_rich_in_sift_keypoints(name: str) -> None:
    sift = cv2.SIFT_create()
    with make_env(name, 0) as env:
        poses = [q for r in env.routes.values() for _, q in plan_route(env, r)]
        stride = max(1, len(poses) // MIN_FRAMES)
        picks = poses[::stride]
        assert len(picks) >= min(MIN_FRAMES, len(poses))
        counts, holes = [], 0
        for pose in picks:
            obs = env.reset(pose)
            counts.append(len(sift.detect(cv2.cvtColor(obs.rgb, cv2.COLOR_RGB2GRAY), None)))
            holes += int(np.count_nonzero(obs.depth <= 0))
    counts = np.array(counts)
    assert np.median(counts) >= 250, np.median(counts)
    assert np.mean(counts >= 120) >= 0.95, np.mean(counts >= 120)
    assert holes == 0  # closed scenes: every pixel sees a surface
