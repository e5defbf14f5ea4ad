#!/usr/bin/env bash
# The main job: set up; record the paper's two scenarios; replay each through every estimator,
# print the comparison tables and write a Rerun recording (.rrd) of each replay.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
mkdir -p out
for scenario in bump rough-road; do
  .venv/bin/ridelog record "$scenario" -o "out/$scenario.mcap"
  .venv/bin/ridelog info "out/$scenario.mcap"
  echo
  .venv/bin/ridelog replay "out/$scenario.mcap" -o "out/$scenario.results.parquet" --rrd "out/$scenario.rrd"
  echo
done
# the rough road again, with the wheel motion integrated from the accelerometers
.venv/bin/ridelog replay out/rough-road.mcap --config data/estimators/accelerometer.toml \
  -o out/rough-road.accelerometer.results.parquet --rrd out/rough-road.accelerometer.rrd
echo
echo "Open a recording with:  .venv/bin/ridelog view out/rough-road.rrd   (or: .venv/bin/rerun out/rough-road.rrd)"
echo "Rerun also opens the logs themselves:  .venv/bin/rerun out/rough-road.mcap"
