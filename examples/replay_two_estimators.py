"""Record the bump scenario, replay it through the kinetic and kinematic filters, plot their errors.

    python examples/replay_two_estimators.py [--out DIR] [--spawn]

Writes DIR/bump.mcap, DIR/errors.png (estimate minus truth per body state) and DIR/replay.rrd (a
Rerun recording; `ridelog view DIR/replay.rrd`, or `--spawn` to watch the replay live), and prints the
comparison table (RMSE and bias per state).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402 - after choosing the backend

import ridelog  # noqa: E402

STATES = ("x_c", "x_c_dot", "theta", "theta_dot")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="output directory (default: a new temporary one)")
    parser.add_argument("--spawn", action="store_true", help="open a Rerun viewer and stream the replay to it")
    args = parser.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="ridelog-"))
    out.mkdir(parents=True, exist_ok=True)

    log = ridelog.record("bump", out / "bump.mcap", duration=4.0)
    run = ridelog.replay_log(log, ["kinetic", "kinematic"], rrd=out / "replay.rrd", spawn=args.spawn)

    results = run.results  # held in memory (the default, results=True)
    assert results is not None
    fig, axes = plt.subplots(len(STATES), 1, figsize=(7, 8), sharex=True)
    for ax, state in zip(axes, STATES):
        for name, rows in results.groupby("estimator", sort=False):
            ax.plot(rows["t"], rows[state] - rows[f"true_{state}"], label=name, lw=1.2)
        ax.set_ylabel(f"{state} error", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    settings_name = run.settings_path.name if run.settings_path else "given as an object"
    axes[0].set_title(f"{log.name}: estimate minus truth (settings {settings_name})", fontsize=10)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(out / "errors.png", dpi=100)

    print(run.comparison.to_string(float_format=lambda v: f"{v:.3g}"))
    print(f"results digest {run.digest}")
    print(f"wrote {out / 'errors.png'} and {run.rrd} (open it with: ridelog view {run.rrd})")


if __name__ == "__main__":
    main()
