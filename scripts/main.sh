#!/usr/bin/env bash
# The main job: set up; record the paper's two scenarios; replay each through every estimator, print
# the comparison tables and write a Rerun recording (.rrd) of each replay.
#   - the paper's set-up (wheel motion from the noisy wheel states): the paper's three estimators and
#     the offline smoother, the unscented variant and the self-calibrating filter;
#   - the same logs fed by the wheel accelerometers: the three again, and kinetic-full, which takes
#     the accelerometers as measurements, and kinetic-full-adaptive, which calibrates W_A, M_B, I_yy on it.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
RIDELOG=.venv/bin/ridelog
PAPER=(--estimator kinetic --estimator kinematic --estimator direct
       --estimator kinetic-smoother --estimator kinetic-ukf --estimator kinetic-adaptive)
ACCEL=(--estimator kinetic --estimator kinematic --estimator direct --estimator kinetic-full --estimator kinetic-full-adaptive)
mkdir -p out
for scenario in bump rough-road; do
  "$RIDELOG" record "$scenario" -o "out/$scenario.mcap"
  "$RIDELOG" info "out/$scenario.mcap"
  echo
  "$RIDELOG" replay "out/$scenario.mcap" "${PAPER[@]}" -o "out/$scenario.results.parquet" --rrd "out/$scenario.rrd"
  echo
done
"$RIDELOG" replay out/bump.mcap "${ACCEL[@]}" --config data/estimators/bump-accelerometer.toml \
  -o out/bump.accelerometer.results.parquet --rrd out/bump.accelerometer.rrd
echo
"$RIDELOG" replay out/rough-road.mcap "${ACCEL[@]}" --config data/estimators/accelerometer.toml \
  -o out/rough-road.accelerometer.results.parquet --rrd out/rough-road.accelerometer.rrd
echo
echo "Open a recording with:  $RIDELOG view out/rough-road.rrd   (or: .venv/bin/rerun out/rough-road.rrd)"
echo "Rerun also opens the logs themselves:  .venv/bin/rerun out/rough-road.mcap"
