"""The ROS 2 tests: real rclpy nodes, the sim robot and the bridge, in .venv-ros2
(`scripts/test.sh` runs them there: `.venv-ros2/bin/python -m pytest tests/ros2`). Each
module gets a ROS_DOMAIN_ID of its own and the loopback DDS profile."""

from __future__ import annotations

import os

import pytest

from topnav.ros2 import environment

if not environment.has_rclpy():
    # The base environment has no rclpy: these are collected only in .venv-ros2.
    collect_ignore_glob = ["test_*.py"]


@pytest.fixture(scope="module")
def ros_domain():
    """This module's ROS_DOMAIN_ID, set in the environment (what rclpy and every process
    the test starts read); rclpy initialised in this process on it."""
    import rclpy

    saved = dict(os.environ)
    domain_id = environment.free_domain_id()
    os.environ.update(environment.dds_environment(domain_id=domain_id))
    rclpy.init()
    yield domain_id
    if rclpy.ok():
        rclpy.shutdown()
    os.environ.clear()
    os.environ.update(saved)
