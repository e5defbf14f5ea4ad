#!/usr/bin/env bash
# Build the wheel, install it (not editable) into a new virtual environment outside the checkout, and
# record and replay a scenario from an empty directory there: the installed package must carry its data.
set -euo pipefail
cd "$(dirname "$0")/.."
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
PY=${PYTHON:-python3}
.venv/bin/python -m pip wheel --quiet --no-deps -w "$work/dist" .
wheel=$(ls "$work"/dist/ridelog-*.whl)
echo "built $(basename "$wheel")"
# what the wheel installs at the top of site-packages: ridelog/ only (and its .dist-info)
top=$(.venv/bin/python -c "import sys, zipfile; print(' '.join(sorted({n.split('/')[0] for n in zipfile.ZipFile(sys.argv[1]).namelist()})))" "$wheel")
echo "wheel top level: $top"
for entry in $top; do
  case "$entry" in ridelog|ridelog-*.dist-info) ;; *) echo "unexpected top-level entry in the wheel: $entry" >&2; exit 1 ;; esac
done
"$PY" -m venv "$work/venv"
"$work/venv/bin/python" -m pip install --quiet --upgrade pip
"$work/venv/bin/python" -m pip install --quiet -c requirements.lock "$wheel"
mkdir "$work/run"
cd "$work/run"
"$work/venv/bin/ridelog" --help >/dev/null
"$work/venv/bin/ridelog" record bump -o bump.mcap --no-progress
"$work/venv/bin/ridelog" replay bump.mcap --no-progress  # the JIT: no compiled kernels yet
# the compiled kernels in the installed package (or the user cache): the same digest, no numba in the replay
"$work/venv/bin/ridelog" build-kernels -q || echo "note: no compiled kernels (no C compiler); skipping their check"
jit_digest=$(RIDELOG_KERNELS=jit "$work/venv/bin/ridelog" replay bump.mcap -q -o jit.parquet | tail -1)
aot_digest=$("$work/venv/bin/ridelog" replay bump.mcap -q -o aot.parquet | tail -1)
[ "$jit_digest" = "$aot_digest" ] || { echo "compiled kernels: $aot_digest, JIT: $jit_digest" >&2; exit 1; }
"$work/venv/bin/python" -c "import ridelog, ridelog.recorder, ridelog.estimator; print('import ridelog from', ridelog.__file__)"
case "$("$work/venv/bin/python" -c "import ridelog; print(ridelog.__file__)")" in
  "$work/venv/"*) ;;
  *) echo "ridelog imported from outside the new environment" >&2; exit 1 ;;
esac
echo "wheel check passed"
