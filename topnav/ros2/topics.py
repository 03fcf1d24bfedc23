"""The ROS 2 names and timings topnav uses by default: a RealSense's topics on a
TurtleBot-like base (REP 105 frames). One place for the bridge, the sim robot and the
operator's parameters; every one is a parameter (remap a camera with ``--set``)."""

from __future__ import annotations

COLOUR = "/camera/color/image_raw"
DEPTH = "/camera/aligned_depth_to_color/image_raw"
CAMERA_INFO = "/camera/color/camera_info"
ODOM = "/odom"
CMD_VEL = "/cmd_vel"
# The sim robot's true pose, for scoring only (a real robot has none).
GROUND_TRUTH = "/topnav_sim/ground_truth"
GOAL = "/topnav/goal"
STATUS = "/topnav/status"
EVENT = "/topnav/event"
CANCEL = "/topnav/cancel"
DIAGNOSTICS = "/diagnostics"
MAP_MARKERS = "/topnav/map"  # visualization_msgs/MarkerArray, latched
MATCHES = "/topnav/matches"  # sensor_msgs/Image: the camera view, the keyframe, the inliers

SETTLE_S = 0.15  # after a step: stopped this long before its frame is taken
MAX_PAIR_DT_S = 0.05  # colour and depth stamps further apart are not one frame
