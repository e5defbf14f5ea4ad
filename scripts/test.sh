#!/usr/bin/env bash
# Set up and run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
# -m "": every test, the slow ones included (a plain `pytest` deselects them)
.venv/bin/python -m pytest -q -m "" "$@"
