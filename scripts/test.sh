#!/usr/bin/env bash
# Run the linters (ruff, the import contracts) and the whole test suite in .venv (made on
# first use).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
bash scripts/lint-imports.sh
exec .venv/bin/python -m pytest -q "$@"
