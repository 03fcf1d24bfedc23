"""The Table 1 bench (`topnav bench features`): the study's lighting, pair counting, the report
(real pybullet renders)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from topnav.bench import features as bench
from topnav.perception.backends import BACKENDS, make_backend
from topnav.sim import camera_pose_world, make_env, plan_route
from topnav.sim import world as sim_world

STUDY = {**bench.STUDY_LIGHT, "shadows": True}


@pytest.fixture(scope="module")
def pose() -> list[float]:
    with make_env("room") as env:
        return [float(x) for x in plan_route(env, env.routes["right-south"])[5][1]]


@pytest.fixture(scope="module")
def lit_images(pose):
    return bench.render_grid([("room", pose)], bench.flash_directions(3), STUDY)[0]


def test_flash_directions_cover_the_cap_facing_the_camera():
    d = bench.flash_directions(25)
    assert d.shape == (25, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    # Towards the light = back towards the camera's side of the scene (camera z is forward),
    # at most FLASH_CONE_DEG off that axis, and around it evenly (no side favoured).
    off = np.degrees(np.arccos(-d[:, 2]))
    assert np.all(off < bench.FLASH_CONE_DEG) and off.max() > bench.FLASH_CONE_DEG - 10
    np.testing.assert_allclose(d[:, :2].mean(axis=0), [0.0, 0.0], atol=0.05)
    with pytest.raises(ValueError, match="cone_deg"):
        bench.flash_directions(5, 90.0)


def test_flash_distance_keeps_the_light_in_the_room():
    with make_env("room") as env:
        target = np.array([1.5, 1.8, 1.0])  # free space in the room
        assert env.clearance(1.5, 1.8) > 0.5
        up = np.array([0.05, 0.0, 1.0])
        # The ceiling (wall_height 2.6 m) comes first: the light stays a margin below it.
        dist = bench.flash_distance(env, target, up, 5.0)
        top = target[2] + dist * up[2] / np.linalg.norm(up)
        assert env.spec.wall_height - 0.4 < top < env.spec.wall_height - bench.FLASH_MARGIN_M
        assert bench.flash_distance(env, target, np.array([0.0, 0.0, 1.0]), 0.8) == 0.8


def test_study_lighting_changes_what_a_matcher_sees(pose):
    """Two study lights, 60 deg left and right of the camera with shadows, leave parts of the
    view without texture in one image and not the other; the bench's former light (world-fixed
    upper hemisphere, 0.3 ambient, 0.7 diffuse, no shadows) never did."""
    a = math.radians(60.0)
    sides = np.array([[-math.sin(a), 0.0, -math.cos(a)], [math.sin(a), 0.0, -math.cos(a)]])
    study = bench.render_grid([("room", pose)], sides, STUDY)[0]
    flat = bench.render_grid([("room", pose)], sides, {**STUDY, "shadows": False})[0]
    with make_env("room") as env:
        env.reset(pose)
        former = []
        for d in ((-0.7, 0.3, 0.65), (0.7, -0.3, 0.65)):
            env.set_light(d, ambient=0.3, diffuse=0.7, specular=0.05)
            former.append(env.observe().rgb)
    changed, before = bench.image_change(study), bench.image_change(former)
    assert changed["texture_lost"] > 0.1 and before["texture_lost"] < 0.01
    assert changed["changed_16"] > 0.25
    # Shadows are cast, on part of the view (TinyRenderer dims shadowed direct light to 0.8).
    for lit, unshadowed in zip(study, flat, strict=True):
        shadowed = np.abs(lit.astype(int) - unshadowed.astype(int)).max(axis=2) > 4
        assert 0.02 < shadowed.mean() < 0.5


def test_navigation_rendering_is_unchanged(pose):
    """The default render is the sim's former call (no shadows, the navigation light), and a
    shadowed study render leaves the world where it was."""
    with make_env("room") as env:
        obs = env.reset(pose)
        T = camera_pose_world(pose)
        eye = T[:3, 3]
        p = sim_world.p
        view = p.computeViewMatrix(eye.tolist(), (eye + T[:3, 2]).tolist(), [0, 0, 1],
                                   physicsClientId=env._client)
        proj = p.computeProjectionMatrixFOV(sim_world.HFOV_DEG, 1.0, sim_world.NEAR_M,
                                            sim_world.FAR_M, physicsClientId=env._client)
        light = sim_world.DEFAULT_LIGHT
        _, _, rgba, _, _ = p.getCameraImage(
            sim_world.IMAGE_SIZE, sim_world.IMAGE_SIZE, view, proj,
            lightDirection=list(light["direction"]), lightColor=[1, 1, 1], shadow=0,
            lightAmbientCoeff=light["ambient"], lightDiffuseCoeff=light["diffuse"],
            lightSpecularCoeff=light["specular"], renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK, physicsClientId=env._client)
        former = np.asarray(rgba, np.uint8).reshape(obs.rgb.shape[0], obs.rgb.shape[1], 4)
        assert obs.rgb.tobytes() == former[..., :3].tobytes()

        target, reach = bench.flash_target(pose, obs.depth)
        env.set_light((-0.5, 0.6, 0.6), ambient=0.05, diffuse=0.9, specular=0.3,
                      shadow_target=target, shadow_distance=reach)
        study = env.observe()
        np.testing.assert_allclose(study.depth, obs.depth, atol=2e-3)
        env.set_light()
        again = env.observe()
        assert again.rgb.tobytes() == obs.rgb.tobytes()
        assert again.depth.tobytes() == obs.depth.tobytes()
        with pytest.raises(ValueError, match="vertical"):
            env.set_light((0.0, 0.0, 1.0), shadow_target=target)


def test_count_pairs_on_renders(lit_images):
    tp, fp, extract_s, match_s = bench.count_pairs(make_backend("orb"), lit_images, 10.0)
    assert tp.shape == fp.shape == match_s.shape == (3, 3) and extract_s.shape == (3,)
    # The same image matched with itself: every match is at the same pixel.
    assert np.all(np.diag(tp) > 50) and np.all(np.diag(fp) == 0)
    assert np.all(match_s > 0)


def test_every_lightglue_backend_is_mirrored():
    assert bench.is_symmetric("disk+lightglue") and bench.is_symmetric("aliked+lightglue")
    assert not any(bench.is_symmetric(name) for name in BACKENDS if "+" not in name)


def test_lightglue_is_symmetric_so_the_bench_may_mirror_pairs(lit_images):
    backend = make_backend("disk+lightglue", {"max_keypoints": 256})
    assert bench.is_symmetric(backend.name)
    a, b = (backend.extract(img) for img in lit_images[:2])
    ab, ba = backend.match(a, b), backend.match(b, a)
    assert len(ab) > 20
    assert set(zip(ab.idx_a.tolist(), ab.idx_b.tolist(), strict=True)) == set(
        zip(ba.idx_b.tolist(), ba.idx_a.tolist(), strict=True)
    )
    tp, fp, _, _ = bench.count_pairs(backend, lit_images[:2], 10.0, symmetric=True)
    assert tp[0, 1] == tp[1, 0] and fp[0, 1] == fp[1, 0]


def test_bench_features_json(tmp_path, capsys):
    png = tmp_path / "t1.png"
    assert bench.main(["--json", "--viewpoints", "1", "--lights", "3", "--scenes", "room",
                       "--algorithms", "orb", "akaze", "--workers", "1",
                       "--png", str(png)]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["algorithms"]) == {"orb", "akaze"}
    for scores in report["algorithms"].values():
        assert {"H_conf", "I_SZ", "IG_per_s", "mean_time_s", "tp", "fp"} <= set(scores)
        assert 0.0 <= scores["H_conf"] <= 1.0 and 0.0 <= scores["I_SZ"] <= 1.0
    assert set(report["image_change"]) == {"changed_16", "changed_x2", "texture_lost"}
    assert report["shadows"] is True and report["ambient"] == bench.STUDY_LIGHT["ambient"]
    assert png.stat().st_size > 1000


def test_bench_features_defaults_cover_every_backend():
    assert bench.build_parser().parse_args([]).algorithms == list(BACKENDS)
