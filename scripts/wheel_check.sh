#!/usr/bin/env bash
# Build the wheel, install it (not editable) into a new virtual environment outside the checkout, and
# record and replay a scenario from an empty directory there: the installed package must carry its data.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$(pwd)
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
# the first replay compiles the kernels (numba, cached beside the installed sources), the second loads them:
# the same digest, and the same as the checkout's editable install gives
cold_digest=$("$work/venv/bin/ridelog" replay bump.mcap -q -o cold.parquet | tail -1)
warm_digest=$("$work/venv/bin/ridelog" replay bump.mcap -q -o warm.parquet | tail -1)
[ "$cold_digest" = "$warm_digest" ] || { echo "cold cache: $cold_digest, warm cache: $warm_digest" >&2; exit 1; }
"$root/.venv/bin/ridelog" record bump -o here.mcap --no-progress -q
here_digest=$("$root/.venv/bin/ridelog" replay here.mcap -q -o here.parquet | tail -1)
[ "$cold_digest" = "$here_digest" ] || { echo "installed wheel: $cold_digest, editable install: $here_digest" >&2; exit 1; }
echo "replay digests agree: $cold_digest"
"$work/venv/bin/python" -c "import ridelog, ridelog.recorder, ridelog.estimator; print('import ridelog from', ridelog.__file__)"
case "$("$work/venv/bin/python" -c "import ridelog; print(ridelog.__file__)")" in
  "$work/venv/"*) ;;
  *) echo "ridelog imported from outside the new environment" >&2; exit 1 ;;
esac
echo "wheel check passed"
