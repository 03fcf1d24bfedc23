"""ROS 2 bags in: bags that the tests write with rosbags (MCAP and sqlite3 storage) from the real
frames of the TUM RGB-D slice (../shared/data/tum/, 640 x 480 Kinect images), imported by
`topnav import bag`: the same frames and the same memory keyframes as the slice imported in
TUM form, a frame per step of odometry, and bad bags refused in one line with no file left."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
from conftest import refused, run_topnav
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from test_real_data import SLICE

from topnav.datasets.bag import colour_image, depth_image, import_bag
from topnav.datasets.frames import DatasetError, register_depth
from topnav.datasets.tum import CAMERAS, camera_matrix, import_tum, read_sequence
from topnav.perception import geometry
from topnav.tasks import memory_from_recording
from topnav.transport.recording import recorded_frames

TYPES = get_typestore(Stores.ROS2_HUMBLE)
MSG = TYPES.types
# The topics of a RealSense under the ROS 2 wrapper, depth aligned to the colour camera.
RGB = "/camera/color/image_raw"
DEPTH = "/camera/aligned_depth_to_color/image_raw"
INFO = "/camera/color/camera_info"
ODOM = "/odom"
# A depth camera of its own (a driver's unaligned depth), 25 mm beside the colour camera.
RAW_DEPTH = "/camera/depth/image_rect_raw"
DEPTH_INFO = "/camera/depth/camera_info"
COLOUR_FRAME, DEPTH_FRAME = "camera_color_optical_frame", "camera_depth_optical_frame"
K_DEPTH = camera_matrix(570.0, 570.0, 300.0, 230.0)
DEPTH_SIZE = (600, 460)
T_COLOUR_DEPTH = np.array([[1.0, 0, 0, -0.025], [0, 1, 0, 0], [0, 0, 1, 0.004], [0, 0, 0, 1]])
K_FR1 = camera_matrix(*CAMERAS["tum-fr1"])
D_FR1 = [0.2624, -0.9531, -0.0054, 0.0026, 1.1633]  # the benchmark page's fr1 distortion
TUM_UNITS_PER_MM = 5  # the slice's depth PNGs: 5000 units per metre
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
FRAMES, _ = read_sequence(SLICE)


def _header(stamp_s: float, frame_id: str = COLOUR_FRAME):
    sec = math.floor(stamp_s)
    return MSG["std_msgs/msg/Header"](stamp=MSG["builtin_interfaces/msg/Time"](
        sec=sec, nanosec=round((stamp_s - sec) * 1e9)), frame_id=frame_id)


def _image(stamp_s: float, pixels: np.ndarray, encoding: str, frame_id: str = COLOUR_FRAME):
    height, width = pixels.shape[:2]
    return MSG["sensor_msgs/msg/Image"](
        header=_header(stamp_s, frame_id), height=height, width=width, encoding=encoding,
        is_bigendian=0, step=pixels.nbytes // height, data=pixels.view(np.uint8).reshape(-1))


def _colour(stamp_s: float, rgb: np.ndarray, colour: str):
    """An Image (rgb8, bgr8 or another encoding given) or, ``png``, a CompressedImage."""
    if colour == "png":
        png = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))[1]
        return MSG["sensor_msgs/msg/CompressedImage"](header=_header(stamp_s), format="png",
                                                      data=png.reshape(-1))
    return _image(stamp_s, np.ascontiguousarray(rgb[..., ::-1] if colour == "bgr8" else rgb),
                  colour)


def _depth(stamp_s: float, tum_units: np.ndarray, depth: str):
    """16UC1: millimetres; 32FC1: metres, no depth NaN; another encoding: the raw units."""
    if depth == "16UC1":
        return _image(stamp_s, np.round(tum_units / TUM_UNITS_PER_MM).astype(np.uint16), depth)
    if depth == "32FC1":
        metres = tum_units.astype(np.float32) / np.float32(5000.0)
        return _image(stamp_s, np.where(tum_units > 0, metres, np.float32(np.nan)), depth)
    return _image(stamp_s, tum_units, depth)


def _camera_info(stamp_s: float, K: np.ndarray, size: tuple[int, int] = (640, 480),
                 frame_id: str = COLOUR_FRAME):
    return MSG["sensor_msgs/msg/CameraInfo"](
        header=_header(stamp_s, frame_id), height=size[1], width=size[0],
        distortion_model="plumb_bob",
        d=np.array(D_FR1), k=K.reshape(-1), r=np.eye(3).reshape(-1),
        p=np.hstack([K, np.zeros((3, 1))]).reshape(-1), binning_x=0, binning_y=0,
        roi=MSG["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                     do_rectify=False))


def _odometry(stamp_s: float, x: float, y: float, yaw: float):
    vector = MSG["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
    pose = MSG["geometry_msgs/msg/Pose"](
        position=MSG["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
        orientation=MSG["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2),
                                                        w=math.cos(yaw / 2)))
    return MSG["nav_msgs/msg/Odometry"](
        header=_header(stamp_s), child_frame_id="base_link",
        pose=MSG["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
        twist=MSG["geometry_msgs/msg/TwistWithCovariance"](
            twist=MSG["geometry_msgs/msg/Twist"](linear=vector, angular=vector),
            covariance=np.zeros(36)))


def _static_transform(T: np.ndarray):
    """/tf_static's one message: the depth camera's frame in the colour camera's."""
    q = geometry.quat_from_matrix(T[:3, :3])  # w, x, y, z
    transform = MSG["geometry_msgs/msg/Transform"](
        translation=MSG["geometry_msgs/msg/Vector3"](x=T[0, 3], y=T[1, 3], z=T[2, 3]),
        rotation=MSG["geometry_msgs/msg/Quaternion"](x=q[1], y=q[2], z=q[3], w=q[0]))
    stamped = MSG["geometry_msgs/msg/TransformStamped"](
        header=_header(0.0, COLOUR_FRAME), child_frame_id=DEPTH_FRAME, transform=transform)
    return MSG["tf2_msgs/msg/TFMessage"](transforms=[stamped])


def write_bag(path: Path, storage: str = "mcap", colour: str = "rgb8", depth: str = "16UC1",
              K: np.ndarray = K_FR1, odometry: np.ndarray | None = None,
              odometry_from: int = 0, small_depth_at: int | None = None,
              depth_camera: bool = False, tf_static: bool = True) -> Path:
    """The slice's frames as a ROS 2 bag: colour at its colour stamps, depth at its depth
    stamps, camera info with each colour image; ``odometry``: the robot's (x, y, yaw) at each
    colour stamp, published at 100 Hz along the straight lines between them from just before
    frame ``odometry_from``; ``small_depth_at``: that frame's depth image at half size;
    ``depth_camera``: depth as the camera K_DEPTH at T_COLOUR_DEPTH sees it (metres, on
    RAW_DEPTH, its info on DEPTH_INFO; with ``tf_static``, the transform on /tf_static)."""
    messages = []
    if depth_camera and tf_static:
        messages.append(("/tf_static", 0.0, _static_transform(T_COLOUR_DEPTH)))
    for k, frame in enumerate(FRAMES):
        rgb = cv2.cvtColor(cv2.imread(str(frame.rgb)), cv2.COLOR_BGR2RGB)
        units = cv2.imread(str(frame.depth), cv2.IMREAD_UNCHANGED)
        if k == small_depth_at:
            units = np.ascontiguousarray(units[::2, ::2])
        messages += [(RGB, frame.stamp, _colour(frame.stamp, rgb, colour)),
                     (INFO, frame.stamp, _camera_info(frame.stamp, K))]
        stamp = float(frame.depth.stem)
        if depth_camera:
            seen = register_depth(units.astype(np.float32) / np.float32(5000.0), K_FR1, K_DEPTH,
                                  DEPTH_SIZE, np.linalg.inv(T_COLOUR_DEPTH))
            messages += [(RAW_DEPTH, stamp, _image(stamp, seen, "32FC1", DEPTH_FRAME)),
                         (DEPTH_INFO, stamp, _camera_info(stamp, K_DEPTH, DEPTH_SIZE,
                                                          DEPTH_FRAME))]
        else:
            messages.append((DEPTH, stamp, _depth(stamp, units, depth)))
    if odometry is not None:
        stamps = [f.stamp for f in FRAMES]
        for t in np.arange(stamps[odometry_from] - 0.005, stamps[-1] + 0.02, 0.01):
            x, y, yaw = (np.interp(t, stamps, odometry[:, i]) for i in range(3))
            messages.append((ODOM, t, _odometry(t, x, y, yaw)))
    with Writer(path, version=9, storage_plugin=STORAGES[storage]) as writer:
        types = {topic: msg.__msgtype__ for topic, _, msg in messages}
        connections = {topic: writer.add_connection(topic, msgtype, typestore=TYPES)
                       for topic, msgtype in types.items()}
        for topic, stamp, msg in sorted(messages, key=lambda m: m[1]):
            writer.write(connections[topic], round(stamp * 1e9),
                         TYPES.serialize_cdr(msg, msg.__msgtype__))
    return path


def _slice_indices(recording: Path) -> list[int]:
    """Which of the slice's frames the recording holds, by colour stamp (to the microsecond:
    the slice lists them so)."""
    stamps = np.array([f.stamp for f in FRAMES])
    indices = []
    for frame in recorded_frames(recording):
        k = int(np.argmin(np.abs(stamps - frame["stamp_ns"] / 1e9)))
        assert abs(stamps[k] - frame["stamp_ns"] / 1e9) < 1e-6
        indices.append(k)
    return indices


@pytest.fixture(scope="module")
def tum_import(tmp_path_factory) -> tuple[list[dict], object]:
    """The slice imported in TUM form: its frames and its memory (A2, no features)."""
    out = tmp_path_factory.mktemp("tum") / "tum.mcap"
    import_tum(SLICE, out)
    return list(recorded_frames(out)), memory_from_recording(out, backends=())


@pytest.mark.parametrize(("storage", "colour", "depth"), [
    ("mcap", "rgb8", "16UC1"), ("sqlite3", "png", "32FC1"), ("sqlite3", "bgr8", "16UC1")])
def test_a_bag_of_the_slice_imports_to_its_frames_and_memory_keyframes(
        tum_import, tmp_path, storage, colour, depth):
    bag = write_bag(tmp_path / "drive", storage, colour, depth)
    out = tmp_path / "drive.mcap"
    result = import_bag(bag, out, RGB, DEPTH, INFO)
    assert (result["frames"], result["width"], result["height"]) == (10, 640, 480)
    assert result["distortion"] == D_FR1 and result["undistorted"] is False
    tum_frames, tum_memory = tum_import
    frames = list(recorded_frames(out))
    assert _slice_indices(out) == list(range(10))
    for frame, tum in zip(frames, tum_frames, strict=True):
        np.testing.assert_array_equal(frame["rgb"], tum["rgb"])
        np.testing.assert_allclose(frame["K"], K_FR1)
        assert frame["pose_gt"] is None and frame["pose_gt_3d"] is None  # no ground truth
        assert np.array_equal(frame["depth"] > 0, tum["depth"] > 0)  # 0 and NaN: no depth
        # Millimetres round the slice's 0.2 mm units; metres are exact.
        np.testing.assert_allclose(frame["depth"], tum["depth"],
                                   atol=0.00051 if depth == "16UC1" else 0)
    memory = memory_from_recording(out, backends=())
    assert memory.poses_gt is None
    np.testing.assert_array_equal(memory.frame_indices, tum_memory.frame_indices)
    assert 1 < len(memory) < 10  # the slice's camera turns: some frames are not keyframes


# The robot drives 0.1 m per frame for four frames, then turns on the spot 4 deg per frame.
DRIVE = np.array([[0.1 * min(k, 4), 0.0, -math.radians(4 * max(k - 4, 0))] for k in range(10)])


@pytest.mark.parametrize(("every_m", "every_deg", "kept"), [
    (0.25, 10.0, [0, 3, 7]), (0.15, 30.0, [0, 2, 4])])
def test_odometry_keeps_a_frame_per_step_of_motion(tmp_path, every_m, every_deg, kept):
    bag = write_bag(tmp_path / "drive", odometry=DRIVE)
    out = tmp_path / "drive.mcap"
    done = run_topnav("import", "bag", str(bag), "--out", str(out), "--rgb", RGB, "--depth", DEPTH,
                  "--camera-info", INFO, "--odom", ODOM, "--every-m", str(every_m),
                  "--every-deg", str(every_deg), "--quiet")
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    assert result["frames"] == len(kept) and result["within_step"] == 10 - len(kept)
    assert result["no_odometry"] == 0 and result["ground_truth"] is False
    assert _slice_indices(out) == kept


def test_the_paper_step_is_the_default_and_memory_build_takes_the_import(tmp_path):
    bag = write_bag(tmp_path / "drive", "sqlite3", odometry=DRIVE, odometry_from=2)
    out = tmp_path / "drive.mcap"
    result = import_bag(bag, out, RGB, DEPTH, INFO, odom=ODOM)
    assert (result["every_m"], result["every_deg"]) == (0.25, 10.0)
    assert (result["no_odometry"], result["within_step"]) == (2, 6)
    # From frame 2: frame 7 is the first 0.25 m or 10 deg from it (0.2 m and 12 deg).
    assert _slice_indices(out) == [2, 7]
    built = run_topnav("memory", "build", str(out), "--backends", "sift",
                   "--out", str(tmp_path / "memory"), "--quiet")
    assert built.returncode == 0, built.stderr
    assert json.loads(built.stdout)["frames"] == 2


def test_decoding_keeps_mono_rows_padding_and_byte_order():
    grey = np.arange(12, dtype=np.uint8).reshape(3, 4)
    padded = np.zeros((3, 6), np.uint8)
    padded[:, :4] = grey
    msg = _image(0.0, padded, "mono8")
    msg.width = 4  # six bytes a row, four of them pixels
    rgb = colour_image(msg, "sensor_msgs/msg/Image", "here")
    assert rgb.shape == (3, 4, 3) and np.all(rgb == grey[..., None])
    millimetres = np.array([[0, 1500], [65535, 250]], dtype=">u2")
    msg = _image(0.0, millimetres, "16UC1")
    msg.is_bigendian = 1
    np.testing.assert_allclose(depth_image(msg, "here"), [[0, 1.5], [65.535, 0.25]], rtol=1e-6)
    metres = np.array([[np.nan, np.inf], [-1.0, 2.0]], dtype=np.float32)
    np.testing.assert_array_equal(depth_image(_image(0.0, metres, "32FC1"), "here"),
                                  [[0, 0], [0, 2.0]])


def _import(bag: Path, out: Path, **topics: str) -> list[str]:
    options = {"rgb": RGB, "depth": DEPTH, "camera_info": INFO, **topics}
    return ["import", "bag", str(bag), "--out", str(out),
            *(arg for name, topic in options.items()
              for arg in (f"--{name.replace('_', '-')}", topic))]


@pytest.mark.parametrize("bag", ["missing", "folder", "image"])
def test_what_is_not_a_bag_is_refused(tmp_path, bag):
    path = {"missing": tmp_path / "drive", "folder": SLICE, "image": FRAMES[0].rgb}[bag]
    out = tmp_path / "rec.mcap"
    refused(_import(path, out), str(path), out)


def test_a_topic_not_in_the_bag_is_refused_with_the_topics_of_its_type(tmp_path):
    bag = write_bag(tmp_path / "drive", odometry=DRIVE)
    out = tmp_path / "rec.mcap"
    wrong = "/camera/depth/image_rect_raw"
    refused(_import(bag, out, depth=wrong), wrong, out)
    stderr = run_topnav(*_import(bag, out, depth=wrong)).stderr
    assert f"topics of that type: {DEPTH}, {RGB}" in stderr  # both are Images
    refused(_import(bag, out, camera_info="/camera/depth/camera_info"), INFO, out)
    refused(_import(bag, out, depth=ODOM), "(it is nav_msgs/msg/Odometry)", out)


@pytest.mark.parametrize(("colour", "depth", "topic"), [
    ("yuv422", "16UC1", RGB), ("rgb8", "mono16", DEPTH)])
def test_an_encoding_not_supported_is_refused(tmp_path, colour, depth, topic):
    bag = write_bag(tmp_path / "drive", colour=colour, depth=depth)
    out = tmp_path / "rec.mcap"
    refused(_import(bag, out), topic, out)


def test_a_depth_image_of_another_size_is_refused(tmp_path):
    bag = write_bag(tmp_path / "drive", "sqlite3", small_depth_at=4)
    out = tmp_path / "rec.mcap"
    refused(_import(bag, out), DEPTH, out)
    assert "320 x 240; expected 640 x 480" in run_topnav(*_import(bag, out)).stderr


def test_a_camera_info_without_a_focal_length_is_refused(tmp_path):
    bag = write_bag(tmp_path / "drive", K=np.zeros((3, 3)))
    out = tmp_path / "rec.mcap"
    refused(_import(bag, out), INFO, out)
    assert "fx 0, fy 0" in run_topnav(*_import(bag, out)).stderr


def _registered_depth_errors(tum_frames: list[dict], recording: Path) -> tuple[float, float]:
    """Over the frames: the largest median |depth - the slice's| where both have depth, and
    the smallest share of the slice's depth pixels that got depth."""
    errors, covered = [], []
    for frame, tum in zip(recorded_frames(recording), tum_frames, strict=True):
        assert frame["depth"].shape == (480, 640)
        both = (frame["depth"] > 0) & (tum["depth"] > 0)
        covered.append(both.sum() / (tum["depth"] > 0).sum())
        errors.append(np.median(np.abs(frame["depth"][both] - tum["depth"][both])))
    return float(max(errors)), float(min(covered))


def test_depth_of_its_own_camera_is_registered_to_the_colour_camera(tum_import, tmp_path):
    """A driver's unaligned depth (another K, another size, 25 mm aside and 4 mm ahead):
    registered with the depth camera's info and /tf_static it is the slice's registered depth
    again, but for the resampling's holes; without /tf_static the cameras are taken as one,
    the summary says so, and depth is off by centimetres."""
    tum_frames, _ = tum_import
    found = {}
    for tf_static in (True, False):
        bag = write_bag(tmp_path / f"drive-{tf_static}", depth_camera=True, tf_static=tf_static)
        out = tmp_path / f"drive-{tf_static}.mcap"
        how = import_bag(bag, out, RGB, RAW_DEPTH, INFO,
                         depth_camera_info=DEPTH_INFO)["depth_registration"]
        assert how["depth_size"] == list(DEPTH_SIZE) and how["depth_frame"] == DEPTH_FRAME
        np.testing.assert_allclose(how["K_depth"], K_DEPTH)
        found[tf_static] = how, *_registered_depth_errors(tum_frames, out)
    how, error, covered = found[True]
    assert how["extrinsics"] == "/tf_static"
    np.testing.assert_allclose(how["T_colour_depth"], T_COLOUR_DEPTH, atol=1e-6)
    assert error < 0.002 and covered > 0.75
    how, error, _ = found[False]
    assert how["extrinsics"].startswith("identity: /tf_static has no path")
    assert error > 0.01  # 25 mm aside: a pixel's depth lands where another surface is


def test_a_depth_camera_info_topic_that_is_not_there_is_named(tmp_path):
    bag = write_bag(tmp_path / "drive", depth_camera=True)
    out = tmp_path / "drive.mcap"
    with pytest.raises(DatasetError, match="--depth-camera-info /camera/depth/info: no "):
        import_bag(bag, out, RGB, RAW_DEPTH, INFO, depth_camera_info="/camera/depth/info")
    assert not out.exists()
