"""Real RGB-D in: a slice of TUM RGB-D's fr1_rpy (a real Kinect sequence with motion-capture
ground truth, ../shared/data/tum/) imported to MCAP and read by memory build, map build, the
Foxglove export and the video; and bad folders refused in one line with no file left."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import refused, run_topnav, shared_data

from topnav.datasets.tum import (
    CAMERAS,
    associate,
    camera_matrix,
    import_tum,
    interpolate_pose,
    planar_pose,
    read_groundtruth,
    read_sequence,
    relative_truth,
)
from topnav.perception.geometry import matrix_from_quat, rotation_angle_deg
from topnav.transport.recording import recorded_frames

SLICE = shared_data("data/tum/rgbd_dataset_freiburg1_rpy")



@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """Four real frames (every third of the slice) imported by the command."""
    out = tmp_path_factory.mktemp("real") / "fr1_rpy.mcap"
    done = run_topnav("import", "tum", str(SLICE), "--out", str(out), "--every", "3", "--quiet")
    assert done.returncode == 0, done.stderr
    return out


def test_the_import_keeps_the_real_frames_with_their_camera_and_ground_truth(recording):
    frames = list(recorded_frames(recording))
    truth = read_groundtruth(SLICE / "groundtruth.txt")
    assert [f["seq"] for f in frames] == [0, 1, 2, 3]
    for frame in frames:
        assert frame["rgb"].shape == (480, 640, 3) and frame["depth"].shape == (480, 640)
        np.testing.assert_allclose(frame["K"], camera_matrix(*CAMERAS["tum-fr1"]))
        valid = frame["depth"][frame["depth"] > 0]
        assert 0.4 < np.median(valid) < 4.0  # metres: an office desk seen by a Kinect
        T = frame["pose_gt_3d"]
        # Ground truth at the colour stamp lies between its 100 Hz samples.
        near = np.argmin(np.abs(truth[0] - frame["stamp_ns"] / 1e9))
        assert np.linalg.norm(T[:3, 3] - truth[1][near]) < 0.01
        assert rotation_angle_deg(T[:3, :3].T @ matrix_from_quat(truth[2][near])) < 1.0
        np.testing.assert_allclose(frame["pose_gt"], planar_pose(T))
    # The colour image is the file's, RGB ordered.
    first = cv2.cvtColor(cv2.imread(str(sorted((SLICE / "rgb").iterdir())[0])),
                         cv2.COLOR_BGR2RGB)
    np.testing.assert_array_equal(frames[0]["rgb"], first)


def test_association_takes_the_closest_pairs_once_and_ground_truth_is_interpolated():
    assert associate([0.0, 0.03, 0.1], [0.011, 0.025, 0.5], max_dt=0.02) == [(0, 0), (1, 1)]
    stamps = np.array([0.0, 0.01])
    quats = np.array([[1.0, 0, 0, 0], [math.cos(0.1), 0, 0, math.sin(0.1)]])  # 0.2 rad about z
    T = interpolate_pose(stamps, np.array([[0.0, 0, 0], [1.0, 2, 3]]), quats, 0.005)
    np.testing.assert_allclose(T[:3, 3], [0.5, 1, 1.5])
    assert rotation_angle_deg(T[:3, :3]) == pytest.approx(math.degrees(0.1))
    assert interpolate_pose(stamps, np.zeros((2, 3)), quats, 0.02) is None


def test_the_slice_pairs_every_frame_and_its_ground_truth_moves_the_camera():
    frames, left_out = read_sequence(SLICE)
    assert len(frames) == 10 and left_out == {"unpaired": 0, "no_ground_truth": 0}
    T = relative_truth(frames[0].T_world_cam, frames[-1].T_world_cam)
    assert rotation_angle_deg(T[:3, :3]) > 5.0  # fr1_rpy: the camera turns


def test_memory_and_map_build_read_an_imported_recording(recording, tmp_path):
    memory = run_topnav("memory", "build", str(recording), "--backends", "sift",
                    "--out", str(tmp_path / "mem"), "--quiet")
    assert memory.returncode == 0, memory.stderr
    assert '"frames": 4' in memory.stdout
    built = run_topnav("map", "build", str(recording), "--backend", "sift",
                   "--out", str(tmp_path / "map"), "--json", "--quiet")
    assert built.returncode == 0, built.stderr
    assert (tmp_path / "map").is_dir()


def test_export_and_video_draw_an_imported_recording(recording, tmp_path):
    fox = tmp_path / "fox.mcap"
    exported = run_topnav("export", str(recording), "--foxglove", str(fox), "--json")
    assert exported.returncode == 0, exported.stderr
    assert '"converted": 4' in exported.stdout
    video = run_topnav("video", str(recording), "--out", str(tmp_path / "run.mp4"))
    assert video.returncode == 0, video.stderr
    capture = cv2.VideoCapture(str(tmp_path / "run.mp4"))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 4


def _partial_copy(tmp_path: Path, frames: int = 2) -> Path:
    """A TUM folder of the slice's first ``frames`` frames."""
    folder = tmp_path / "rgbd_dataset_freiburg1_rpy"
    (folder / "rgb").mkdir(parents=True)
    (folder / "depth").mkdir()
    for name in ("rgb.txt", "depth.txt"):
        lines = [ln for ln in (SLICE / name).read_text().splitlines() if not ln.startswith("#")]
        (folder / name).write_text("\n".join(lines[:frames]) + "\n")
        for line in lines[:frames]:
            shutil.copy(SLICE / line.split()[1], folder / line.split()[1])
    shutil.copy(SLICE / "groundtruth.txt", folder)
    return folder



def test_a_folder_without_rgb_txt_is_refused(tmp_path):
    folder = _partial_copy(tmp_path)
    (folder / "rgb.txt").unlink()
    out = tmp_path / "rec.mcap"
    refused(["import", "tum", str(folder), "--out", str(out)], str(folder / "rgb.txt"), out)


def test_a_depth_image_of_another_size_is_refused(tmp_path):
    folder = _partial_copy(tmp_path)
    depth = sorted((folder / "depth").iterdir())[1]
    small = cv2.imread(str(depth), cv2.IMREAD_UNCHANGED)[::2, ::2].copy()
    cv2.imwrite(str(depth), small)
    out = tmp_path / "rec.mcap"
    refused(["import", "tum", str(folder), "--out", str(out)], str(depth), out)
    assert "expected 640 x 480" in run_topnav("import", "tum", str(folder), "--out",
                                          str(out)).stderr


def test_bad_intrinsics_are_refused(tmp_path):
    out = tmp_path / "rec.mcap"
    refused(["import", "tum", str(SLICE), "--out", str(out), "--intrinsics", "517,0,318"],
             "--intrinsics", out)


def test_import_writes_through_the_library_too(tmp_path):
    result = import_tum(SLICE, tmp_path / "k.mcap", K=camera_matrix(500, 500, 320, 240),
                        every=5)
    assert result["frames"] == 2 and result["camera"] == "given"
    frame = next(iter(recorded_frames(tmp_path / "k.mcap")))
    assert frame["K"][0, 0] == 500
