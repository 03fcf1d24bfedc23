#!/usr/bin/env bash
# Check the import contracts of pyproject.toml ([tool.importlinter]) with lint-imports.
# operators/ and sim/ install as topnav.operators and topnav.sim (package-dir), which
# import-linter cannot follow: the check runs on a copy that lays them under topnav/,
# from inside that copy (lint-imports looks in its working directory first).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
tree=$(mktemp -d)
trap 'rm -rf "$tree"' EXIT
cp -r "$root/topnav" "$tree/topnav"
cp -r "$root/operators" "$tree/topnav/operators"
cp -r "$root/sim" "$tree/topnav/sim"
find "$tree" -name __pycache__ -prune -exec rm -rf {} +
cd "$tree"
PYTHONPATH="$tree" "$root/.venv/bin/lint-imports" "$root/pyproject.toml" "$@"
