"""The latency study (`ridelog.studies.latency_study(...)`, `ridelog study latency`): camera latency handled
(frames at their exposure time) or ignored (frames at their arrival time), swept over latencies, same
seeds for every row."""

from __future__ import annotations

import functools
from pathlib import Path

import pandas as pd

from ridelog.errors import ConfigError
from ridelog.estimator.registry import resolve
from ridelog.studies.consistency import error_curves, steady_rmse, steady_window
from ridelog.studies.montecarlo import spawn_seeds
from ridelog.studies.options import DEFAULT_OPTIONS, StudyOptions
from ridelog.studies.parallel import executor, map_ordered
from ridelog.studies.report import markdown_table, write_tables
from ridelog.studies.runs import RunSpec, cached_run, check_counts, settings_file


def latency_study(
    scenario: str, runs: int = 10, latencies: tuple[float, ...] = (0.0, 0.02, 0.05, 0.1), *, estimator: str = "kinetic",
    options: StudyOptions = DEFAULT_OPTIONS,
) -> pd.DataFrame:
    """The latency study: steady-window RMSE of one estimator per (camera latency [s], frame time: "exposure",
    latency handled, or "arrival", ignored) and state, over `runs` runs, the same seeds for every row;
    `options` as for `montecarlo_study` (`StudyOptions`)."""
    check_counts(runs, options.jobs)
    resolve(estimator)
    if any(lat < 0 for lat in latencies):
        raise ConfigError("latencies must be >= 0")
    settings_path = settings_file(options.settings, scenario)
    seeds = spawn_seeds(options.seed, runs)
    cases = [(lat, ft) for lat in latencies for ft in ("exposure", "arrival")]
    specs = [
        RunSpec(scenario=scenario, seed=seed, estimators=(estimator,), settings_path=settings_path,
                overrides=(f"camera.latency={lat!r}",), frame_time=ft)
        for lat, ft in cases for seed in seeds
    ]
    with executor(options.jobs, options.scheduler) as pool:
        frames = map_ordered(functools.partial(cached_run, cache_dir=options.cache_dir), specs, pool,
                             desc=f"latency {scenario}", progress=options.progress)
    rows = []
    for i, (lat, ft) in enumerate(cases):
        df = pd.concat(frames[i * runs : (i + 1) * runs], ignore_index=True)
        steady = steady_rmse(error_curves(df), steady_window(df["t"].to_numpy())).iloc[0]
        rows.append({"latency_s": lat, "frames processed at": ft, **steady.to_dict()})
    return pd.DataFrame(rows).set_index(["latency_s", "frames processed at"])


def write_latency_report(table: pd.DataFrame, directory: Path, runs: int, scenario: str) -> Path:
    """The table as CSV and Markdown, and report.md."""
    directory = Path(directory)
    write_tables({"latency": table}, directory)
    title = f"# Camera latency: {scenario}, {runs} runs\n\n"
    path = directory / "report.md"
    path.write_text(title + markdown_table(table) + "\n", encoding="utf-8")
    return path


__all__ = ["latency_study", "write_latency_report"]
