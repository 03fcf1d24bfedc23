#!/usr/bin/env bash
# The end-to-end demo: teach an apartment route, build its memory, repeat it.
# Writes out/demo/ (recordings, memory, trajectory plot) and prints the result.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/topnav demo "$@"
