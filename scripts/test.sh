#!/usr/bin/env bash
# Run the linters (ruff, the import contracts) and the whole test suite: the base suite in
# .venv, then the ROS 2 tests (tests/ros2: real rclpy nodes) in .venv-ros2 (both made on
# first use). Arguments go to the base suite's pytest. The base suite runs on two workers
# (pytest-xdist), a test file each at a time: about half of a test's time is spent waiting on
# operator processes and the bus, and a file keeps its module fixtures on one worker.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
bash scripts/lint-imports.sh
.venv/bin/python -m pytest -q --numprocesses 2 --dist loadfile "$@"
bash scripts/setup-ros2.sh
exec .venv-ros2/bin/python -m pytest -q tests/ros2
