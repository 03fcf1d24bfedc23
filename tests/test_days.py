"""Days in the simulator (topnav.sim.days): day 0 is today's world; later days change the
light, the camera, the furniture and the posters, reproducibly, accumulating, and never so
that a teach route stops being drivable."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from topnav.sim import SCENES, build_scene, make_env
from topnav.sim.days import PASSAGE_M, ROUTE_CLEARANCE_M, day_of, days, respond
from topnav.sim.expert import expert_drive
from topnav.sim.scenes import disc_clearance, footprint_array
from topnav.sim.world import AGENT_RADIUS_M, sweep


def _teach(scene: str, seed: int = 0):
    return build_scene(scene, seed, day=0)


def test_day_zero_is_the_teach_world() -> None:
    spec = _teach("room")
    same, day = day_of(spec, 0)
    assert same is spec and day.light is None and day.camera is None
    with make_env("room", 0) as a, make_env("room", 0, day=0) as b:
        assert np.array_equal(a.observe().rgb, b.observe().rgb)


def test_days_are_reproducible_and_differ() -> None:
    spec = _teach("house", 1)
    a_spec, a = day_of(spec, 4)
    b_spec, b = day_of(spec, 4)
    assert a == b and a_spec.parts == b_spec.parts
    _, other = day_of(spec, 5)
    assert other.light != a.light and other.hour != a.hour
    _, seed2 = day_of(_teach("house", 2), 4)
    assert seed2.light != a.light


def test_changes_accumulate_and_stay_bounded() -> None:
    spec = _teach("apartment")
    home = {q.name: q for q in spec.parts}
    counts = []
    for day_spec, day in days(spec, 30):
        parts = {q.name: q for q in day_spec.parts}
        for name in day.moved:
            assert parts[name] != home[name]
        assert all(name not in parts for name in day.removed)
        assert all(name in parts and name not in home for name in day.added + day.posters)
        # Nothing else of the teach day changed.
        untouched = set(home) - set(day.moved) - set(day.removed)
        assert all(parts[n] == home[n] for n in untouched)
        counts.append(len(day.moved) + len(day.added) + len(day.removed) + len(day.posters))
    assert max(counts) <= 20
    assert np.mean(counts[20:]) > np.mean(counts[:3])  # more has changed after weeks


@pytest.mark.parametrize("scene", SCENES)
def test_every_route_stays_drivable_on_every_day(scene: str) -> None:
    spec = _teach(scene)
    assert day_of(spec, 30)[0].parts == list(days(spec, 30))[-1][0].parts
    for day_spec, day in days(spec, 30):
        d = day.number
        solid = footprint_array([q for q in day_spec.parts if q.solid])
        changed = [q for q in day_spec.parts if q.name in day.moved + day.added]

        def blocked(pose: np.ndarray, solid: np.ndarray = solid) -> bool:
            xs, ys = sweep(pose, 0.25)
            return bool(np.any(disc_clearance(xs, ys, solid) < AGENT_RADIUS_M))

        for route in day_spec.routes.values():
            steps = expert_drive(route.start, route.waypoints, blocked, f"{scene} day {d}")
            path = np.array([pose[:2] for _, pose in steps])
            if changed:
                clear = disc_clearance(path[:, 0], path[:, 1], footprint_array(changed))
                # The route's line keeps ROUTE_CLEARANCE_M; the expert's steps stay near it.
                assert clear.min() > ROUTE_CLEARANCE_M - 0.15, (scene, d, route.name)


def test_an_object_put_down_leaves_doorways_open() -> None:
    spec = _teach("house")
    walls = [q for q in spec.parts if q.role == "wall"]
    for d in (5, 10, 20, 30):
        day_spec, day = day_of(spec, d)
        parts = {q.name: q for q in day_spec.parts}
        for name in day.added:
            box = parts[name]
            cx, cy = box.center
            gaps = sorted(disc_clearance(cx, cy, footprint_array([w]))[0] for w in walls)
            # At most one wall (its anchor) nearer than a passage: no doorway is narrowed.
            assert gaps[1] - max(box.size[:2]) / 2 > PASSAGE_M - 0.3, (d, name)


def test_the_light_and_camera_change_what_the_camera_sees() -> None:
    with make_env("room", 0) as today, make_env("room", 0, day=3) as later:
        a, b = today.observe(), later.observe()
    assert np.array_equal(a.depth, b.depth) or later.day.moved  # geometry: same unless moved
    diff = np.abs(a.rgb.astype(int) - b.rgb.astype(int)).mean()
    assert diff > 3.0
    assert later.day.camera.noise_dn > 0


def test_camera_response_is_gain_then_noise() -> None:
    from topnav.sim.days import CameraResponse

    rgb = np.full((4, 4, 3), 100, np.uint8)
    out = respond(rgb, CameraResponse((1.5, 1.0, 0.5), 0.0), np.random.default_rng(0))
    assert out[0, 0].tolist() == [150, 100, 50]
    bright = respond(np.full((64, 64, 3), 250, np.uint8), CameraResponse((2.0, 2.0, 2.0), 3.0),
                     np.random.default_rng(0))
    assert bright.max() == 255 and bright.dtype == np.uint8  # saturates, does not wrap
    noisy = respond(rgb.repeat(16, 0).repeat(16, 1), CameraResponse((1.0, 1.0, 1.0), 3.0),
                    np.random.default_rng(1))
    assert 2.0 < noisy.astype(float).std() < 4.0


def test_a_bad_day_is_one_line() -> None:
    with pytest.raises(ValueError, match="day -1"):
        build_scene("room", 0, day=-1)
    run = subprocess.run([sys.executable, "-m", "topnav", "sim", "show", "--env", "room",
                          "--day", "-2", "--out", "/nonexistent"], capture_output=True,
                         text=True, timeout=120)
    assert run.returncode != 0
    assert run.stderr.strip().count("\n") == 0 and "--day -2" in run.stderr


def test_sim_show_draws_a_day_beside_day_zero(tmp_path) -> None:
    run = subprocess.run([sys.executable, "-m", "topnav", "sim", "show", "--env", "room",
                          "--day", "5", "--per-route", "2", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    assert out["day"].startswith("day 5, ")
    import cv2

    views = cv2.imread(out["views"])
    top = cv2.imread(out["topdown"])
    assert views is not None and top is not None
    with make_env("room", 0) as env:
        routes = len(env.routes)
    # One row per route and day: twice the rows of a day-0 mosaic.
    assert views.shape[0] > 2 * routes * 100
