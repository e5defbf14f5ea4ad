#!/usr/bin/env bash
# Re-resolve requirements.lock from pyproject.toml (keeping the locked versions that still satisfy it;
# pass --upgrade to move everything to the newest releases). The lower bounds in pyproject.toml are the
# locked versions: raise them with the lock.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/python -m uv --version >/dev/null 2>&1 || .venv/bin/python -m pip install --quiet uv
.venv/bin/python -m uv pip compile pyproject.toml --extra test --extra dask --python-version 3.11 \
  --annotation-style line -o requirements.lock "$@"
