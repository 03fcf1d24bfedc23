"""topnav on a ROS 2 robot (the ``ros2`` extra, ``bash scripts/setup-ros2.sh``).

- :mod:`~topnav.ros2.environment`: where ROS 2 runs (``.venv-ros2``) and the DDS profile that
  keeps it on this machine;
- :mod:`~topnav.ros2.messages`: ROS 2 messages to and from topnav's arrays;
- :mod:`~topnav.ros2.motion`: a discrete step (forward 0.25 m, a 10 deg turn) executed closed
  loop on odometry, as velocity commands;
- :mod:`~topnav.ros2.bridge`: the ``topnav_bridge`` node (``operators/ros2_bridge.py``);
- :mod:`~topnav.ros2.sim_robot`: the pybullet world as a ROS 2 robot (``topnav ros2 sim``).

Only ``environment`` and ``motion`` import without rclpy; the rest run in ``.venv-ros2``.
"""
