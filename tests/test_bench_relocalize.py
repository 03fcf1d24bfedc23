"""`topnav bench relocalize` on real data: the held-out TUM fr1_rpy slice split into two passes
(its even frames taught, every other odd frame repeated), imported with `topnav import tum`;
the JSON's figures and peers; recordings it cannot score refused in one line; and SeqSLAM's
patch normalisation."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_data

from topnav.bench.relocalize import PATCH, THUMB_SIZE, patch_normalised, seqslam_pick

DATA = shared_data("data/tum/fr1_rpy_frames_200_281")


def topnav(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "topnav", *argv], capture_output=True,
                          text=True, timeout=300)


def imported(tmp: Path, name: str, keep: slice, truth: bool = True) -> Path:
    """A recording of the slice's colour frames ``keep`` (the depth list whole: the import
    pairs each colour frame with its nearest depth image)."""
    folder = tmp / name
    folder.mkdir()
    for entry in ("rgb", "depth", "depth.txt", *(["groundtruth.txt"] if truth else [])):
        (folder / entry).symlink_to(DATA / entry)
    lines = (DATA / "rgb.txt").read_text().splitlines()
    frames = [ln for ln in lines if not ln.startswith("#")]
    (folder / "rgb.txt").write_text("\n".join(frames[keep]) + "\n")
    out = tmp / f"{name}.mcap"
    # The folder's name does not say the camera: name it.
    done = topnav("import", "tum", str(folder), "--camera", "tum-fr1", "--out", str(out),
                  "--quiet")
    assert done.returncode == 0, done.stderr
    return out


@pytest.fixture(scope="module")
def passes(tmp_path_factory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("relocalize")
    # 21 frames taught, 10 repeated (sift: the learned default takes seconds a frame here).
    return imported(tmp, "teach", slice(0, None, 2)), imported(tmp, "repeat", slice(1, None, 4))


@pytest.fixture(scope="module")
def report(passes) -> dict:
    teach, repeat = passes
    done = topnav("bench", "relocalize", "--teach", str(teach), "--repeat", str(repeat),
                  "--backends", "sift", "--json", "--quiet")
    assert done.returncode == 0, done.stderr
    print(done.stdout)  # the figures, for the log
    return json.loads(done.stdout)


def test_the_second_pass_is_scored_per_backend_and_peer(report):
    assert report["teach_frames"] == 21 and report["repeat_frames"] == 10
    assert 0 < report["memory"]["keyframes"] <= 21 and "machine" in report
    assert 0 < report["revisiting"] <= 10  # fr1_rpy turns in place: most frames revisit
    b = report["backends"]["sift"]
    assert b["frames"] == 10 and b["localized"] + b["no_keyframe"] == 10
    assert 0 <= b["correct"] <= b["revisiting"] == report["revisiting"]
    assert 0.0 <= b["correct_rate"] <= 1.0 and 0.0 <= b["within_5cm_5deg"] <= b["correct_rate"]
    assert b["failures"] == 0  # A4 chooses only ok registrations
    assert b["ms_per_frame_median"] > 0
    if b["correct"]:
        for key in ("t_err_median_m", "t_err_p90_m", "rot_err_median_deg", "rot_err_p90_deg"):
            assert math.isfinite(b[key]) and b[key] >= 0, key
        assert b["t_err_median_m"] < 0.1  # real registrations of a few centimetres
    seqslam, odometry = report["peers"]["seqslam"], report["peers"]["opencv_odometry"]
    assert seqslam["frames"] == 10 and 0.0 <= seqslam["correct_rate"] <= 1.0
    assert seqslam["thumbnail"] == list(THUMB_SIZE)
    assert odometry["pairs_of"] == "sift" and odometry["pairs"] == b["localized"]
    assert 0.0 <= odometry["within_5cm_5deg"] <= 1.0 and odometry["ms_per_pair_median"] > 0
    if b["correct"] > odometry["failures"]:
        assert math.isfinite(odometry["t_err_median_m"])
    assert 0.0 <= report["diagnostic"]["embedding_top1"]["correct_rate"] <= 1.0


def test_the_report_renders_a_row_per_backend_and_peer(report):
    from topnav.bench.report import render_relocalize

    lines = render_relocalize(report)
    rows = [ln for ln in lines if ln.startswith("| ") and not ln.startswith(("| method", "| ---"))]
    assert [r.split(" | ")[0] for r in rows] == [
        "| sift", "| peer: seqslam", "| peer: opencv odometry (sift's pairs)"]


def test_a_missing_recording_is_one_line_naming_it(passes, tmp_path):
    missing = tmp_path / "nowhere.mcap"
    done = topnav("bench", "relocalize", "--teach", str(missing), "--repeat", str(passes[1]),
                  "--quiet")
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1 and str(missing) in lines[0], done.stderr


def test_a_recording_without_ground_truth_is_one_line_naming_it(passes, tmp_path):
    bare = imported(tmp_path, "bare", slice(0, 2), truth=False)
    done = topnav("bench", "relocalize", "--teach", str(passes[0]), "--repeat", str(bare),
                  "--quiet")
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert str(bare) in lines[0] and "ground truth" in lines[0]


def test_seqslam_patches_are_normalised_and_an_image_matches_itself_best():
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (4, 96, 128, 3), dtype=np.uint8)
    images[1, :48] = 77  # a flat half: its patches say nothing, so they are zeros
    thumbs = np.stack([patch_normalised(im) for im in images])
    w, h = THUMB_SIZE
    assert thumbs.shape == (4, h, w) and thumbs.dtype == np.float32
    blocks = thumbs.reshape(4, h // PATCH, PATCH, w // PATCH, PATCH)
    means, stds = blocks.mean(axis=(2, 4)), blocks.std(axis=(2, 4))
    np.testing.assert_allclose(means, 0, atol=1e-5)
    textured = np.ones_like(stds, bool)
    textured[1, : h // PATCH // 2] = False
    np.testing.assert_allclose(stds[textured], 1, atol=1e-4)
    np.testing.assert_array_equal(stds[~textured], 0)
    # A brighter, higher-contrast copy normalises to the same thumbnail: still itself.
    brighter = np.clip(images[2].astype(int) * 1.2 + 10, 0, 255).astype(np.uint8)
    assert [seqslam_pick(t, thumbs) for t in thumbs] == [0, 1, 2, 3]
    assert seqslam_pick(patch_normalised(brighter), thumbs) == 2
