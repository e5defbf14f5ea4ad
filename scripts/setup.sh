#!/usr/bin/env bash
# Create .venv (if missing) and install ridelog (editable) with the exact versions of requirements.lock,
# test and Dask extras included, then compile the kernels ahead of time (`ridelog build-kernels`, docs/install.md;
# skipped with a note if there is no C compiler: the JIT is used). Regenerate the lock with scripts/lock.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
stamp=.venv/.ridelog-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ requirements.lock -nt "$stamp" ]; then
  .venv/bin/python -m pip install --quiet --upgrade pip
  .venv/bin/python -m pip install --quiet -r requirements.lock
  .venv/bin/python -m pip install --quiet --no-deps -e .
  touch "$stamp"
fi
# the compiled kernels (a no-op when they match the sources); without a compiler the JIT is used
.venv/bin/ridelog build-kernels || echo "note: the kernels are not compiled ahead of time; replays use numba's JIT"
