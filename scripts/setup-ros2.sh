#!/usr/bin/env bash
# Make .venv-ros2: the ROS 2 Python client and messages (topnav's `ros2` extra, ROS 2 Kilted
# wheels with Fast DDS) over .venv, which it reads through a .pth file and does not change.
# The ROS wheels install a start-up hook that re-executes every Python process of their
# environment with ROS's LD_LIBRARY_PATH: kept out of .venv, the base install never sees it.
# Idempotent: reinstalls only when pyproject.toml (or this script) changed.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
VENV=.venv-ros2
STAMP=$VENV/.topnav-setup
want=$(cat pyproject.toml scripts/setup-ros2.sh | sha256sum | cut -d' ' -f1)
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ]; then
  exit 0
fi
PY=$(.venv/bin/python -c "import sys; print(sys._base_executable)")
[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
base=$(.venv/bin/python -c "import sysconfig; print(sysconfig.get_path('purelib'))")
site=$("$VENV/bin/python" -c "import sysconfig; print(sysconfig.get_path('purelib'))")
# addsitedir (not a bare path line) so that .venv's own .pth files (topnav's editable
# install) apply too.
echo "import site; site.addsitedir('$base')" > "$site/topnav_base.pth"
wheels=$(.venv/bin/python -c "import tomllib; print(' '.join(tomllib.load(open('pyproject.toml', 'rb'))['project']['optional-dependencies']['ros2']))")
echo "[setup-ros2] installing the ROS 2 wheels into $VENV" >&2
# shellcheck disable=SC2086
"$VENV/bin/python" -m pip --disable-pip-version-check -q install $wheels
echo "$want" > "$STAMP"
