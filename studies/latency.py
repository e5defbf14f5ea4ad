"""`ridelog study latency`: camera latency handled (frames at their exposure time) or ignored
(frames at their arrival time), swept over latencies, same seeds for every row."""

from __future__ import annotations

import functools

import pandas as pd

from ridelog.studies.consistency import error_curves, steady_rmse, steady_window
from ridelog.studies.montecarlo import spawn_seeds
from ridelog.studies.parallel import executor, map_ordered
from ridelog.studies.runs import RunSpec, cached_run


def run_latency(
    scenario: str, runs: int, settings_path: str, latencies: tuple[float, ...] = (0.0, 0.02, 0.05, 0.1),
    estimator: str = "kinetic", root_seed: int = 0, jobs: int = 1, scheduler: str | None = None,
    cache_dir: str | None = None, progress: bool | None = None,
) -> pd.DataFrame:
    """Steady-window RMSE per (latency, frame time) and state."""
    seeds = spawn_seeds(root_seed, runs)
    cases = [(lat, ft) for lat in latencies for ft in ("exposure", "arrival")]
    specs = [
        RunSpec(scenario=scenario, seed=seed, estimators=(estimator,), settings_path=settings_path,
                overrides=(f"camera.latency={lat!r}",), frame_time=ft)
        for lat, ft in cases for seed in seeds
    ]
    with executor(jobs, scheduler) as pool:
        frames = map_ordered(functools.partial(cached_run, cache_dir=cache_dir), specs, pool, desc=f"latency {scenario}", progress=progress)
    rows = []
    for i, (lat, ft) in enumerate(cases):
        df = pd.concat(frames[i * runs : (i + 1) * runs], ignore_index=True)
        steady = steady_rmse(error_curves(df), steady_window(df["t"].to_numpy())).iloc[0]
        rows.append({"latency_s": lat, "frames processed at": ft, **steady.to_dict()})
    return pd.DataFrame(rows).set_index(["latency_s", "frames processed at"])
