"""The real scanned room (BundleFusion's copyroom, ../shared/scenes/copyroom) as a scene:
gravity-aligned, its free space and routes, real renders, and a route taught through the
operator graph in it."""

from __future__ import annotations

import numpy as np
from conftest import free_endpoint, project_flow, shared_data

from topnav.sim import build_scene, drive_route, load_scan, make_env
from topnav.sim.scan import (
    MIN_ROUTE_M,
    MIN_VIEW_COVERAGE,
    _read_poses,
    scan_files,
)
from topnav.tasks import teach
from topnav.transport.recording import recorded_frames

COPYROOM = shared_data("scenes/copyroom")


def test_the_scanning_camera_stands_upright_after_the_alignment() -> None:
    scan = load_scan(COPYROOM)
    poses = _read_poses(scan_files(COPYROOM)[1])
    up = -(scan.alignment[:3, :3] @ poses[:, :3, 1].T).T  # OpenCV y is down
    # A hand-held scan: the camera tilts, but its mean up is the floor's normal within 5 deg.
    mean_up = up.mean(axis=0) / np.linalg.norm(up.mean(axis=0))
    assert mean_up[2] > np.cos(np.radians(5.0))
    # The camera was carried at a person's height above the floor found.
    heights = (scan.alignment @ poses[:, :, 3].T).T[:, 2]
    assert 1.0 < np.median(heights) < 2.0


def test_its_routes_are_driven_seeing_the_scan_and_its_plan_is_a_room() -> None:
    spec = build_scene(str(COPYROOM))
    assert spec.name == "copyroom"
    x0, y0, x1, y1 = spec.bounds
    assert 2.0 < x1 - x0 < 4.5 and 3.0 < y1 - y0 < 4.5  # the free floor of a 3.5 x 3.9 m room
    assert len(spec.routes) >= 3
    with make_env(str(COPYROOM)) as env:
        for route in spec.routes.values():
            assert route.length_m >= MIN_ROUTE_M
            steps = drive_route(env, route)  # raises where a step is blocked
            seen = [float(np.mean(s.obs.depth > 0)) for s in steps]
            assert min(seen) >= MIN_VIEW_COVERAGE, route.name
            # What the scan never saw renders in one neutral grey, and has no depth.
            obs = steps[-1].obs
            hole = obs.depth == 0
            if hole.any():
                assert np.ptp(obs.rgb[hole].astype(int), axis=0).max() == 0


def test_a_route_is_taught_through_the_operator_graph_in_the_scan(tmp_path) -> None:
    flow = project_flow({"zenoh.endpoint": free_endpoint(), "registration.backend": "sift"})
    route = next(iter(build_scene(str(COPYROOM)).routes))
    result = teach(flow, str(COPYROOM), route, tmp_path / "teach.mcap")
    assert result["blocked"] == 0 and result["frames"] > 8
    frames = list(recorded_frames(tmp_path / "teach.mcap"))
    assert len(frames) >= result["frames"]
    assert all(float(np.mean(np.asarray(f["depth"]) > 0)) >= MIN_VIEW_COVERAGE for f in frames)
