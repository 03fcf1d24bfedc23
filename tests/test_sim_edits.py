"""Scene edits for a navigation run: obstacles block the agent and show in depth, changes
stand beside the path and move the view's embedding away from the mapped one."""

from __future__ import annotations

import argparse
import math
import queue

import numpy as np
import pytest
from conftest import stop

from topnav.cli.common import add_scene_edit_args, parse_box
from topnav.params import EPS_NAV
from topnav.perception.embedding import cosine_similarity, make_embedder
from topnav.sim import CHANGE_DEPTH_M, apply_scene_edits, change_yaw, make_env
from topnav.sim.textures import make_texture, rng_for
from topnav.transport.bus import Inbox

PREFIX = "topnav/editstest"


@pytest.fixture(scope="module")
def embedder():
    return make_embedder("efficientnet-lite0")


def _ahead(pose: tuple[float, float, float], d: float) -> tuple[float, float]:
    x, y, yaw = pose
    return x + d * math.cos(yaw), y + d * math.sin(yaw)


def test_obstacle_ahead_blocks_forward_and_shows_in_depth() -> None:
    with make_env("room") as env:
        pose = (1.0, 1.4, 0.0)
        env.reset(pose)
        apply_scene_edits(env, [list(_ahead(pose, 1.0))], [])
        [box] = env.obstacle_footprints()
        assert box.size == (0.4, 0.4, 0.8) and box.kind == "obstacle"
        # Its near face is 0.8 m ahead; the 0.8 m box fills the image below the horizon.
        near = env.observe().depth[175:245, 112:144]
        assert abs(float(np.median(near)) - 0.8) < 0.03
        # The disc (radius 0.2) may reach x = 1.6: two steps pass, the third is blocked.
        assert [env.step("forward").blocked for _ in range(3)] == [False, False, True]
        np.testing.assert_allclose(env.pose, (1.5, 1.4, 0.0), atol=1e-9)


def test_change_beside_the_path_does_not_block() -> None:
    with make_env("house") as env:
        env.reset((3.0, 5.9, 0.0))  # the corridor's centre line, walls at y = 5 and 6.8
        apply_scene_edits(env, [], [[4.0, 6.5, 1.5]])
        [panel] = env.obstacle_footprints()
        # Turned along the nearest wall (the corridor's), so it stays beside the path.
        assert panel.kind == "change" and panel.yaw == 0.0
        assert panel.size[:2] == (1.5, CHANGE_DEPTH_M)
        assert env.collides(4.0, 6.5) and not env.collides(4.0, 5.9)
        assert not any(env.step("forward").blocked for _ in range(8))
        np.testing.assert_allclose(env.pose, (5.0, 5.9, 0.0), atol=1e-9)
        # Against a wall running along y it turns along y.
        assert abs(abs(change_yaw(env.spec, 0.3, 2.5)) - math.pi / 2) < 1e-9


# A change 2 m ahead, facing the camera: measured cosines 0.63 (castle) and 0.70 (room),
# at most 0.74 over scene seeds 1 - 5.
@pytest.mark.parametrize("scene,pose", [("castle", (12.0, 4.0, 0.0)),
                                        ("room", (2.5, 2.0, math.pi))])
def test_change_in_view_alters_the_image_and_its_embedding(embedder, scene, pose) -> None:
    with make_env(scene) as env:
        before = env.reset(pose)
        env.add_change(size=1.5, pose=(*_ahead(pose, 2.0), pose[2] + math.pi / 2))
        after = env.observe()
    diff = np.abs(after.rgb.astype(int) - before.rgb.astype(int)).mean(axis=2)
    # 1.5 x 2 m at 2 m: about 96 x 128 px of the 256 x 256 view, all of them changed.
    assert diff.mean() > 10.0 and diff[80:180, 100:156].mean() > 50.0
    assert abs(float(np.median(after.depth[100:150, 110:146])) - (2.0 - CHANGE_DEPTH_M / 2)) < 0.03
    cos = float(cosine_similarity(*embedder.embed([before.rgb, after.rgb])))
    assert cos < EPS_NAV, f"{scene}: cosine {cos:.3f} with the change, expected < {EPS_NAV}"


def test_change_texture_is_seeded_by_scene_and_number() -> None:
    a = make_texture("change", 1.5, 2.0, rng_for(0, "room", "change1-0"))
    b = make_texture("change", 1.5, 2.0, rng_for(0, "room", "change1-0"))
    c = make_texture("change", 1.5, 2.0, rng_for(0, "room", "change2-0"))
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize("obstacles,changes,match", [
    ([[1.0]], [], r"obstacle 1 \[1.0\]: expected \[x, y\] or \[x, y, size\]"),
    ([[1, 2], [1, 2, 3, 4]], [], r"obstacle 2 \[1, 2, 3, 4\]"),
    ([], [[1.0, "a"]], r"change 1 \[1.0, 'a'\]: expected"),
    ([], [[1.0, 2.0, 0.0]], r"change 1 .*size > 0"),
    ([], [[1.0, 2.0, -1.0]], r"change 1 .*size > 0"),
    ([[math.nan, 1.0]], [], r"obstacle 1 .*finite"),
    ([[True, 1.0]], [], r"obstacle 1"),
    (["1,2"], [], r"obstacle 1 '1,2'"),
])
def test_apply_scene_edits_rejects_bad_items(obstacles, changes, match) -> None:
    with make_env("room") as env:
        with pytest.raises(ValueError, match=match):
            apply_scene_edits(env, obstacles, changes)
        assert env.obstacle_footprints() == []  # nothing placed when any item is bad


def test_parse_box_and_the_edit_arguments(capsys) -> None:
    assert parse_box("1,2") == [1.0, 2.0]
    assert parse_box("1,2,0.5") == [1.0, 2.0, 0.5]
    for bad in ("1", "a,b", "1,2,-1", "1,2,0", "1,2,3,4", "nan,1"):
        with pytest.raises(argparse.ArgumentTypeError, match="expected x,y or x,y,size"):
            parse_box(bad)
    parser = argparse.ArgumentParser()
    add_scene_edit_args(parser)
    args = parser.parse_args(["--obstacle", "1,2", "--obstacle", "3,4,0.6", "--change", "5,6"])
    assert args.obstacle == [[1.0, 2.0], [3.0, 4.0, 0.6]] and args.change == [[5.0, 6.0]]
    assert parser.parse_args([]).obstacle == []
    with pytest.raises(SystemExit):
        parser.parse_args(["--change", "1"])
    assert "argument --change: '1': expected x,y or x,y,size" in capsys.readouterr().err


def test_draw_scene_edits_labels_each_kind_once() -> None:
    import matplotlib.pyplot as plt

    from topnav.viewers.plots import draw_scene_edits

    fig, ax = plt.subplots()
    draw_scene_edits(ax, [[1.0, 1.0], [2.0, 2.0, 0.6]], [[3.0, 3.0], [4.0, 4.0, 2.0]])
    assert len(ax.patches) == 4
    assert ax.get_legend_handles_labels()[1] == ["obstacle", "scene change"]
    w, h = np.ptp(ax.patches[3].get_xy(), axis=0)
    np.testing.assert_allclose((w, h), (2.0, CHANGE_DEPTH_M))
    plt.close(fig)


def test_camera_operator_places_the_obstacles(hub) -> None:
    frames: queue.Queue = queue.Queue()
    inbox = Inbox(hub.session, f"{PREFIX}/camera/rgbd", "topnav.RGBD", on_message=frames.put)
    proc = hub.start_operator("camera", PREFIX, {
        "scene": "room", "start": [1.0, 1.4, 0.0], "obstacles": [[2.0, 1.4]],
        "heartbeat_s": 0.2})
    try:
        first = frames.get(timeout=30)
        assert abs(float(np.median(first["depth"][175:245, 112:144])) - 0.8) < 0.03
    finally:
        stop(proc)
        inbox.close()
