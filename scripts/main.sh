#!/usr/bin/env bash
# The main job: set up, record the paper's two scenarios, and describe each log.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p out
for scenario in bump rough-road; do
  .venv/bin/ridelog record "$scenario" -o "out/$scenario.mcap"
  .venv/bin/ridelog info "out/$scenario.mcap"
  echo
done
