#!/usr/bin/env bash
# mypy on the public API (ridelog/__init__.py, ridelog/api.py, the studies' entry points), examples/ and the
# plug-in example. The installed package `ridelog` maps its sub-packages to the top-level folders
# (pyproject.toml, [tool.setuptools.package-dir]), which mypy cannot follow through the editable install's
# import hook: the same layout is laid out as symlinks under build/typecheck/ (nothing copied).
set -euo pipefail
cd "$(dirname "$0")/.."
tree=build/typecheck/ridelog
rm -rf build/typecheck
mkdir -p "$tree"
for entry in ridelog/*; do
  case "$(basename "$entry")" in __pycache__) ;; *) ln -s "../../../$entry" "$tree/$(basename "$entry")" ;; esac
done
for folder in vehicle recorder logformat replay estimator viewer studies data; do
  ln -s "../../../$folder" "$tree/$folder"
done
.venv/bin/mypy "$@"
