"""7-Scenes in: real RedKitchen frames (../shared/data/7scenes-redkitchen/) imported to MCAP
with their camera, millimetre depth and pose files; the frame selection; depth registration
to the colour camera; and bad folders and options refused in one line with no file left."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import refused, run_topnav, shared_data

from topnav.datasets.frames import register_depth
from topnav.datasets.sevenscenes import import_7scenes, parse_frames
from topnav.datasets.tum import camera_matrix, planar_pose
from topnav.transport.recording import recorded_frames

DATA = shared_data("data/7scenes-redkitchen")
K_7SCENES = camera_matrix(585, 585, 320, 240)



def number_of(frame: dict) -> int:
    """The frame number a recorded frame's stamp says (frames are stamped at 30 Hz)."""
    return round(frame["stamp_ns"] * 30 / 1e9)


def raw_depth(number: int, folder: Path = DATA) -> np.ndarray:
    return cv2.imread(str(folder / f"frame-{number:06d}.depth.png"), cv2.IMREAD_UNCHANGED)


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """Frames 150-160 (the copy keeps every 2nd: six frames) imported by the command."""
    out = tmp_path_factory.mktemp("7scenes") / "kitchen.mcap"
    done = run_topnav("import", "7scenes", str(DATA), "--out", str(out), "--frames", "150-160",
                  "--quiet")
    assert done.returncode == 0, done.stderr
    assert '"frames": 6' in done.stdout
    return out


def test_the_import_keeps_the_real_frames_with_their_camera_depth_and_pose(recording):
    frames = list(recorded_frames(recording))
    assert [f["seq"] for f in frames] == list(range(6))
    assert [number_of(f) for f in frames] == [150, 152, 154, 156, 158, 160]
    for frame in frames:
        n = number_of(frame)
        assert frame["rgb"].shape == (480, 640, 3) and frame["depth"].dtype == np.float32
        np.testing.assert_array_equal(frame["K"], K_7SCENES)
        mm = raw_depth(n)
        valid = (mm > 0) & (mm < 65535)
        assert valid.mean() > 0.3
        np.testing.assert_array_equal(frame["depth"][valid],
                                      mm[valid].astype(np.float32) / np.float32(1000))
        assert np.all(frame["depth"][~valid] == 0)  # the project's "no depth"
        T = np.loadtxt(DATA / f"frame-{n:06d}.pose.txt")
        np.testing.assert_array_equal(frame["pose_gt_3d"], T)
        np.testing.assert_allclose(frame["pose_gt"], planar_pose(T))
    colour = cv2.cvtColor(cv2.imread(str(DATA / "frame-000150.color.jpg")), cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(frames[0]["rgb"], colour)


def test_frames_and_every_select_frame_numbers(tmp_path):
    out = tmp_path / "sel.mcap"
    done = run_topnav("import", "7scenes", str(DATA), "--out", str(out), "--quiet",
                  "--frames", "150-154,600-604", "--every", "2")
    assert done.returncode == 0, done.stderr
    # Selected: 150 152 154 600 602 604 (the copy keeps every 2nd); every 2nd of them.
    assert [number_of(f) for f in recorded_frames(out)] == [150, 154, 602]
    assert parse_frames("150-350, 600-700,5") == [(150, 350), (600, 700), (5, 5)]


def test_depth_intrinsics_equal_to_the_colour_camera_register_depth_as_it_is(recording,
                                                                               tmp_path):
    out = tmp_path / "reg.mcap"
    done = run_topnav("import", "7scenes", str(DATA), "--out", str(out), "--quiet",
                  "--frames", "150-152", "--depth-intrinsics", "585,585,320,240")
    assert done.returncode == 0, done.stderr
    assert '"depth_registered": true' in done.stdout
    plain = {number_of(f): f["depth"] for f in recorded_frames(recording)}
    for frame in recorded_frames(out):
        np.testing.assert_array_equal(frame["depth"], plain[number_of(frame)])


def test_registration_puts_a_known_point_at_its_colour_pixel():
    K_depth, K_colour = camera_matrix(500, 500, 300, 200), camera_matrix(600, 610, 320, 240)
    depth = np.zeros((480, 640), dtype=np.float32)
    depth[150, 375] = 2.0  # the point (0.3, -0.2, 2.0) of the depth camera
    registered = register_depth(depth, K_depth, K_colour)
    assert registered.dtype == np.float32 and registered.shape == (480, 640)
    # Seen by the colour camera: u = 600 * 0.15 + 320, v = 610 * -0.1 + 240.
    assert registered[179, 410] == 2.0 and np.count_nonzero(registered) == 1


def test_registration_keeps_the_nearest_surface_per_colour_pixel():
    depth = np.zeros((480, 640), dtype=np.float32)
    depth[240, 320], depth[240, 321] = 3.0, 1.0  # both land on colour pixel (160, 120)
    depth[0, 0] = np.nan  # invalid: nowhere
    registered = register_depth(depth, camera_matrix(600, 600, 320, 240),
                                camera_matrix(200, 200, 160, 120), size=(320, 240))
    assert registered.shape == (240, 320)
    assert registered[120, 160] == 1.0 and np.count_nonzero(registered) == 1


def _copy(tmp_path: Path, numbers: tuple[int, ...] = (150, 152), intrinsics: bool = True) -> Path:
    """A sequence folder of the copy's frames ``numbers``."""
    folder = tmp_path / "seq-01"
    folder.mkdir()
    for n in numbers:
        for path in DATA.glob(f"frame-{n:06d}.*"):
            shutil.copy(path, folder)
    if intrinsics:
        shutil.copy(DATA / "camera-intrinsics.txt", folder)
    return folder


def test_the_library_defaults_the_intrinsics_and_drops_65535(tmp_path):
    folder = _copy(tmp_path, intrinsics=False)
    mm = raw_depth(152, folder)
    mm[:10, :10] = 65535  # 7-Scenes' other "no depth"
    cv2.imwrite(str(folder / "frame-000152.depth.png"), mm)
    result = import_7scenes(folder, tmp_path / "lib.mcap", every=1)
    assert result["frames"] == 2 and result["intrinsics"] == "default"
    frames = list(recorded_frames(tmp_path / "lib.mcap"))
    np.testing.assert_array_equal(frames[1]["K"], K_7SCENES)
    assert np.all(frames[1]["depth"][:10, :10] == 0)



def test_a_frame_without_its_pose_file_is_refused(tmp_path):
    folder = _copy(tmp_path)
    (folder / "frame-000152.pose.txt").unlink()
    out = tmp_path / "rec.mcap"
    refused(["import", "7scenes", str(folder), "--out", str(out)],
             str(folder / "frame-000152.pose.txt"), out)


@pytest.mark.parametrize("spoil", ["scaled", "nan", "empty"])
def test_a_pose_that_is_not_finite_and_rigid_is_refused(tmp_path, spoil):
    folder = _copy(tmp_path)
    pose = folder / "frame-000152.pose.txt"
    T = np.loadtxt(pose)
    T[:3, :3] *= 1.01 if spoil == "scaled" else 1.0  # off orthonormal by 2%
    T[0, 3] = np.nan if spoil == "nan" else T[0, 3]
    np.savetxt(pose, T)
    if spoil == "empty":
        pose.write_text("")
    out = tmp_path / "rec.mcap"
    refused(["import", "7scenes", str(folder), "--out", str(out)], str(pose), out)


def test_a_depth_image_of_another_size_is_refused(tmp_path):
    folder = _copy(tmp_path)
    depth = folder / "frame-000152.depth.png"
    cv2.imwrite(str(depth), raw_depth(152, folder)[::2, ::2].copy())
    out = tmp_path / "rec.mcap"
    line = refused(["import", "7scenes", str(folder), "--out", str(out)], str(depth), out)
    assert "expected 640 x 480" in line


@pytest.mark.parametrize("frames", ["150-", "160-150", "a-b"])
def test_bad_frames_are_refused(tmp_path, frames):
    out = tmp_path / "rec.mcap"
    refused(["import", "7scenes", str(DATA), "--out", str(out), "--frames", frames],
             "--frames", out)


def test_frames_selecting_nothing_are_refused(tmp_path):
    out = tmp_path / "rec.mcap"
    refused(["import", "7scenes", str(DATA), "--out", str(out), "--frames", "2000-3000"],
             "--frames 2000-3000", out)


@pytest.mark.parametrize(("option", "value"), [
    ("--intrinsics", "585,0,320"),  # not four numbers, fx > 0
    ("--intrinsics", "585,585,900,240"),  # the principal point outside the image
    ("--depth-intrinsics", "585,585,320,-5"),
])
def test_bad_intrinsics_are_refused(tmp_path, option, value):
    out = tmp_path / "rec.mcap"
    refused(["import", "7scenes", str(DATA), "--out", str(out), "--frames", "150-152",
              option, value], option, out)
