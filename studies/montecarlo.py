"""The Monte Carlo study (`ridelog.studies.montecarlo(...)`, `ridelog study montecarlo`): N independent
runs, bias and RMSE over time, NEES/NIS and the PCRLB.

Seeds come from one root seed (numpy SeedSequence.spawn), so a study is reproducible and its runs
independent. Each run records a log and replays it (studies/runs.py); runs execute on a local pool or
a Dask cluster and are cached on disk.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ridelog.callable_module import make_callable
from ridelog.estimator.registry import DEFAULT_ESTIMATORS, make_estimator
from ridelog.recorder.scenario import load_scenario
from ridelog.studies.consistency import consistency, error_curves, nees_band, steady_rmse, steady_window
from ridelog.studies.matched import matched_run, scenario_geometry
from ridelog.studies.parallel import executor, map_ordered
from ridelog.studies.pcrlb import camera_information, pcrlb
from ridelog.studies.report import markdown_table, plot_curves, write_tables
from ridelog.studies.runs import RunSpec, cached_run, check_counts, estimator_names, settings_file, settings_for
from ridelog.vehicle.halfcar import BODY_STATE


def spawn_seeds(root_seed: int, runs: int) -> list[int]:
    """Independent run seeds from one root seed."""
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(root_seed).spawn(runs)]


@dataclass(frozen=True, eq=False)
class MonteCarloResult:
    scenario: str
    runs: pd.DataFrame  # every run's per-frame rows
    curves: pd.DataFrame  # per (estimator, t): bias, RMSE, mean NEES / NIS
    steady: pd.DataFrame  # mean RMSE over the steady window, per estimator
    consistency: pd.DataFrame
    bounds: pd.DataFrame  # per t: √PCRLB and RMSE / √PCRLB of the kinetic filter
    t_steady: float
    matched: bool


def study(
    scenario: str, runs: int = 20, estimators: str | tuple[str, ...] = DEFAULT_ESTIMATORS, *, settings: str | Path | None = None,
    seed: int = 0, jobs: int = 1, scheduler: str | None = None, cache: str | Path | None = None,
    keep_logs: str | Path | None = None, matched: bool = False, overrides: tuple[str, ...] = (), progress: bool | None = False,
) -> MonteCarloResult:
    """`runs` runs of a scenario (a built-in name or .toml path) through the estimators (names, or
    "module:Class"), seeds spawned from `seed`; the tables of `MonteCarloResult`.

    `settings`: an estimator settings file (default: the scenario's); `jobs` local processes or a Dask
    `scheduler` address; `cache`: a directory of finished runs (default: none); `keep_logs`: a directory
    for every run's log; `matched`: the truth drawn from the kinetic filter's own model.
    """
    check_counts(runs, jobs)
    return run_montecarlo(
        scenario, runs, estimator_names(estimators), settings_file(settings, scenario), root_seed=seed, jobs=jobs,
        scheduler=scheduler, keep_logs=None if keep_logs is None else str(keep_logs),
        cache_dir=None if cache is None else str(cache), matched=matched, overrides=tuple(overrides), progress=progress,
    )


def run_montecarlo(
    scenario: str, runs: int, estimators: tuple[str, ...], settings_path: str, root_seed: int = 0,
    jobs: int = 1, scheduler: str | None = None, keep_logs: str | None = None, cache_dir: str | None = None,
    matched: bool = False, overrides: tuple[str, ...] = (), progress: bool | None = None,
) -> MonteCarloResult:
    specs = [
        RunSpec(scenario=scenario, seed=seed, estimators=estimators, settings_path=settings_path,
                overrides=overrides, keep_dir=keep_logs)
        for seed in spawn_seeds(root_seed, runs)
    ]
    fn = matched_run if matched else functools.partial(cached_run, cache_dir=cache_dir)
    with executor(jobs, scheduler) as pool:
        frames = map_ordered(fn, specs, pool, desc=f"montecarlo {scenario}", progress=progress)
    df = pd.concat(frames, ignore_index=True)
    return summarize(scenario, df, specs[0], matched)


def summarize(scenario: str, df: pd.DataFrame, spec: RunSpec, matched: bool) -> MonteCarloResult:
    curves = error_curves(df)
    t_steady = steady_window(df["t"].to_numpy())
    return MonteCarloResult(
        scenario=scenario, runs=df, curves=curves, steady=steady_rmse(curves, t_steady),
        consistency=consistency(df), bounds=kinetic_bounds(df, spec, curves, matched), t_steady=t_steady, matched=matched,
    )


def kinetic_bounds(df: pd.DataFrame, spec: RunSpec, curves: pd.DataFrame, matched: bool) -> pd.DataFrame:
    """√PCRLB per state at each frame for the kinetic filter's model, and RMSE / √PCRLB."""
    name = f"{spec.estimators[0]} (matched)" if matched else "kinetic"
    rows = df[df["estimator"] == name]
    if rows.empty:
        return pd.DataFrame()
    sc = load_scenario(spec.scenario, list(spec.overrides), seed=spec.seed)
    settings = settings_for(spec)
    cfg = settings.kinetic
    plant = make_estimator("kinetic", settings).plant
    landmarks, camera = scenario_geometry(sc)
    px, py = camera.geometry.pixel_pitch
    r_xy = np.array([(cfg.pixel_sigma * px) ** 2, (cfg.pixel_sigma * py) ** 2])
    times = np.sort(rows["t"].unique())
    truth = {t: g[[f"true_{s}" for s in BODY_STATE]].to_numpy() for t, g in rows.groupby("t")}
    wheel_rate = sc.wheel_state.rate_hz if settings.wheel_motion.source == "wheel-state" else sc.accelerometer.rate_hz
    bound = pcrlb(
        times, np.diag(np.square(cfg.initial_sigma)), plant, 1.0 / wheel_rate,
        lambda k: camera_information(truth[times[k]], times[k], landmarks.positions, camera, r_xy),
    )
    kinetic_curves = curves[curves["estimator"] == name].set_index("t").loc[times]
    out = pd.DataFrame({"t": times})
    for i, s in enumerate(BODY_STATE):
        out[f"pcrlb_{s}"] = np.sqrt(bound[:, i, i])
        out[f"ratio_{s}"] = kinetic_curves[f"rmse_{s}"].to_numpy() / out[f"pcrlb_{s}"].to_numpy()
    return out


def format_summary(result: MonteCarloResult) -> str:
    runs = result.runs["seed"].nunique()
    lines = [
        f"Monte Carlo: {result.scenario}, {runs} runs{' (matched model)' if result.matched else ''}; "
        f"steady window t >= {result.t_steady:g} s (last half of the frames)",
        "",
        "Average RMSE over the steady window:",
        result.steady.to_string(float_format=lambda v: f"{v:.4g}"),
        "",
        "Consistency (share of frames whose run-averaged NEES / NIS is inside its 95 % χ² band):",
        result.consistency.to_string(float_format=lambda v: f"{v:.3g}"),
    ]
    if not result.bounds.empty:
        steady = result.bounds[result.bounds["t"] >= result.t_steady]
        ratio = steady[[f"ratio_{s}" for s in BODY_STATE]].mean()
        lines += ["", "Kinetic RMSE / √PCRLB (steady-window mean): "
                  + ", ".join(f"{s} {ratio[f'ratio_{s}']:.3g}" for s in BODY_STATE)]
    return "\n".join(lines)


def write_report(result: MonteCarloResult, directory: Path) -> Path:
    """Markdown report with its tables (CSV + Markdown) and figures (PNG)."""
    directory = Path(directory)
    runs = result.runs["seed"].nunique()
    tables = {"steady_rmse": result.steady, "consistency": result.consistency, "curves": result.curves.set_index(["estimator", "t"])}
    if not result.bounds.empty:
        tables["pcrlb"] = result.bounds.set_index("t")
    write_tables(tables, directory)
    body = list(BODY_STATE[:4])
    figures = [
        plot_curves(result.curves, "bias", body, directory / "bias.png", f"Bias over {runs} runs (cf. paper Figs 5, 10)"),
        plot_curves(result.curves, "rmse", body, directory / "rmse.png", f"RMSE over {runs} runs (cf. paper Figs 6, 11)"),
    ]
    lo, hi = nees_band(runs)
    nees = result.curves.rename(columns={"nees": "value_nees", "nis": "value_nis"})
    figures.append(plot_curves(nees, "value", ["nees"], directory / "nees.png", "Run-averaged NEES and its 95 % band",
                               bands={"nees": (lo, hi)}))
    if not result.bounds.empty:
        b = result.bounds.assign(estimator="kinetic RMSE / √PCRLB")
        figures.append(plot_curves(b, "ratio", body, directory / "pcrlb_ratio.png", "Kinetic RMSE / √PCRLB"))
    text = [
        f"# Monte Carlo study: {result.scenario}",
        "",
        f"{runs} runs{' on the matched model' if result.matched else ''}; steady window t ≥ {result.t_steady:g} s.",
        "",
        "## Average RMSE over the steady window",
        "",
        markdown_table(result.steady),
        "",
        "## Consistency",
        "",
        markdown_table(result.consistency),
        "",
    ]
    text += [f"![{f.stem}]({f.name})" for f in figures]
    path = directory / "report.md"
    path.write_text("\n".join(text) + "\n", encoding="utf-8")
    return path


__all__ = ["MonteCarloResult", "format_summary", "run_montecarlo", "spawn_seeds", "study", "write_report"]

make_callable(__name__, f"{__name__}:study")
