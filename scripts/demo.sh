#!/usr/bin/env bash
# The end-to-end demo: teach two room routes, build their topological map, navigate across
# both with an obstacle that forces a recovery. Writes out/demo/ (recordings, map, plot).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/topnav demo "$@"
