"""Tune the estimators' process noise Q (and the wheel-motion corner) on tuning seeds.

    .venv/bin/python scripts/tune.py [--seeds 8] [--write]

For each paper scenario, logs are recorded with seeds 1001.. (never the scenarios' own seeds 1 and
2, nor the seeds the tests use), and for each estimator a grid of process-noise levels on ẋ_c and θ̇
is replayed; the level minimising the mean of log RMSE over x_c, ẋ_c, θ, θ̇ in the steady-state
window (last half of the frames) is kept. For the accelerometer set-ups the `kinetic-full` table is
the file's (its settings come from the generating model, docs/kinetic-full.md) but for what its model
approximates: the Padé delay residual's density and rate, on a grid scored the same way. `--write`
writes data/estimators/*.toml with the choice and the grid's figures in comments (nested tables such
as `[kinetic_full.road]` included; the other tables the file has are kept). docs/estimators.md
explains the rest of the settings.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import math
import tempfile
from pathlib import Path

import numpy as np

from ridelog.estimator.config import EstimatorSettings, FilterConfig, WheelMotionConfig, load_settings
from ridelog.estimator.registry import make_estimator
from ridelog.recorder.recorder import record
from ridelog.recorder.scenario import load_scenario
from ridelog.replay.engine import replay_log
from ridelog.replay.results.table import results_frame

ROOT = Path(__file__).resolve().parents[1]
BODY = ("x_c", "x_c_dot", "theta", "theta_dot")
LEVELS = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 0.1, 1.0)

# Paper's initial estimates and what the initial errors can be (Section 4.1 and 4.2).
SETUPS = {
    "bump": dict(
        initial_state=(0.0, 0.0, 0.0, 0.0, 1.0), initial_sigma=(0.005, 0.05, 0.005, 0.05, 0.5), source="wheel-state",
    ),
    "rough-road": dict(
        initial_state=(0.01, 0.1, 0.01, 0.1, 10.0), initial_sigma=(0.02, 0.2, 0.02, 0.2, 5.0), source="wheel-state",
    ),
    "accelerometer": dict(  # the rough road again, with x_w integrated from the accelerometers
        scenario="rough-road", initial_state=(0.01, 0.1, 0.01, 0.1, 10.0),
        initial_sigma=(0.02, 0.2, 0.02, 0.2, 5.0), source="accelerometer",
    ),
    "bump-accelerometer": dict(  # the bump with accelerometer wheel motion
        scenario="bump", initial_state=(0.0, 0.0, 0.0, 0.0, 1.0), initial_sigma=(0.005, 0.05, 0.005, 0.05, 0.5),
        source="accelerometer",
    ),
}
CORNERS = (0.5, 1.0, 2.0, 4.0)
#: the kinetic-full delay residual's grid: density and rate relative to the Padé error's (docs/kinetic-full.md)
RESIDUAL_SCALES = (1.0, 3.0, 10.0, 30.0)
RESIDUAL_RATES = (1.0, 2.0, 3.0, 5.0, 10.0)


def tune_kinetic_full(logs: list[Path], current: EstimatorSettings, source: str, corner: float) -> tuple[object, str]:
    """The file's `[kinetic_full]` table with the delay residual chosen on the grid (as it is without a Padé delay)."""
    cfg = current.kinetic_full
    if cfg.delay != "pade":
        return cfg, "kinetic-full: no Padé delay, nothing tuned"
    best = None
    for scale, rate in itertools.product(RESIDUAL_SCALES, RESIDUAL_RATES):
        trial = dataclasses.replace(cfg, delay_residual_scale=scale, delay_residual_rate=rate)
        settings = EstimatorSettings(wheel_motion=WheelMotionConfig(source=source, corner_hz=corner), kinetic_full=trial)
        value, rmse = score(logs, "kinetic-full", settings)
        if best is None or value < best[0]:
            best = (value, trial, rmse)
    _, cfg, rmse = best
    note = (f"kinetic-full: delay residual density x{cfg.delay_residual_scale:g}, rate x{cfg.delay_residual_rate:g}; "
            f"mean steady RMSE over {len(logs)} tuning seeds: " + ", ".join(f"{s} {r:.3g}" for s, r in zip(BODY, rmse)))
    return cfg, note


def score(logs: list[Path], name: str, settings: EstimatorSettings) -> tuple[float, np.ndarray]:
    rmse = []
    for log in logs:
        df = results_frame(replay_log(log, [make_estimator(name, settings)], settings, progress=False).rows)
        steady = df[df["t"] >= np.sort(df["t"].unique())[len(df) // 2]]
        rmse.append([math.sqrt(np.mean(steady[f"err_{s}"] ** 2)) for s in BODY])
    rmse = np.mean(rmse, axis=0)
    return float(np.mean(np.log(rmse))), rmse


def tune(setup: str, seeds: int, tmp: Path) -> tuple[EstimatorSettings, list[str]]:
    spec = SETUPS[setup]
    scenario = spec.get("scenario", setup)
    logs = []
    for seed in range(1001, 1001 + seeds):
        path = tmp / f"{scenario}-{seed}.mcap"
        if not path.exists():
            record(load_scenario(scenario, seed=seed), path, progress=False)
        logs.append(path)
    base = FilterConfig(initial_state=spec["initial_state"], initial_sigma=spec["initial_sigma"])
    corners = CORNERS if spec["source"] == "accelerometer" else (1.0,)
    notes, chosen = [], {}
    best_corner = None
    for name in ("kinetic", "kinematic"):
        best = None
        for corner, q_x, q_t in itertools.product(corners if name == "kinetic" else (best_corner or 1.0,), LEVELS, LEVELS):
            cfg = dataclasses.replace(base, process_noise=(0.0, q_x, 0.0, q_t, 1e-6))
            settings = EstimatorSettings(wheel_motion=WheelMotionConfig(source=spec["source"], corner_hz=corner), **{name: cfg})
            value, rmse = score(logs, name, settings)
            if best is None or value < best[0]:
                best = (value, corner, cfg, rmse)
        value, corner, cfg, rmse = best
        if name == "kinetic":
            best_corner = corner
        chosen[name] = cfg
        notes.append(
            f"{name}: q(x_c_dot) = {cfg.process_noise[1]:g}, q(theta_dot) = {cfg.process_noise[3]:g}"
            + (f", corner {corner:g} Hz" if spec["source"] == "accelerometer" and name == "kinetic" else "")
            + f"; mean steady RMSE over {seeds} tuning seeds: "
            + ", ".join(f"{s} {r:.3g}" for s, r in zip(BODY, rmse))
        )
        print(f"[{setup}] {notes[-1]}", flush=True)
    path = ROOT / "data" / "estimators" / f"{setup}.toml"
    current = load_settings(path) if path.is_file() else EstimatorSettings()
    full = current.kinetic_full
    if spec["source"] == "accelerometer":
        full, note = tune_kinetic_full(logs, current, spec["source"], best_corner or 1.0)
        notes.append(note)
        print(f"[{setup}] {note}", flush=True)
    settings = dataclasses.replace(
        current,
        description=f"Tuned by scripts/tune.py on {scenario} seeds 1001-{1000 + seeds} ({spec['source']} wheel motion).",
        wheel_motion=WheelMotionConfig(source=spec["source"], corner_hz=best_corner or 1.0),
        kinetic=chosen["kinetic"], kinematic=chosen["kinematic"],
        direct=dataclasses.replace(chosen["kinetic"]), kinetic_full=full,
    )
    return settings, notes


def to_toml(settings: EstimatorSettings, notes: list[str]) -> str:
    """The settings as a compact, commented TOML file (vectors on one line)."""

    def value(v) -> str:
        if isinstance(v, str):
            return '"' + v.replace('"', '\\"') + '"'
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    def table(name: str, content: dict) -> list[str]:
        """`[name]` with its values, then each nested table as `[name.key]` (e.g. `[kinetic_full.road]`)."""
        out = ["", f"[{name}]"] + [f"{k} = {value(v)}" for k, v in content.items() if not isinstance(v, dict)]
        for k, v in content.items():
            if isinstance(v, dict):
                out += table(f"{name}.{k}", v)
        return out

    data = dataclasses.asdict(settings)
    lines = [f"# {line}" for line in notes] + ["", f"description = {value(data.pop('description'))}"]
    for name, content in data.items():
        content.pop("vehicle", None)  # the filters' model is Table 1 unless a file says otherwise
        lines += table(name, content)
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, default=8)
    parser.add_argument("--setup", action="append", choices=list(SETUPS))
    parser.add_argument("--write", action="store_true", help="write data/estimators/<setup>.toml")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for setup in args.setup or list(SETUPS):
            settings, notes = tune(setup, args.seeds, Path(tmp))
            if args.write:
                path = ROOT / "data" / "estimators" / f"{setup}.toml"
                path.write_text(to_toml(settings, notes))
                print(f"wrote {path}")


if __name__ == "__main__":
    main()
