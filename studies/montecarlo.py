"""The Monte Carlo study (`ridelog.studies.montecarlo_study(...)`, `ridelog study montecarlo`): N independent
runs, bias and RMSE over time, NEES/NIS and the PCRLB.

Seeds come from one root seed (numpy SeedSequence.spawn), so a study is reproducible and its runs
independent. Each run records a log and replays it (studies/runs.py); runs execute on a local pool or
a Dask cluster and are cached on disk.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ridelog.errors import ConfigError
from ridelog.estimator.registry import DEFAULT_ESTIMATORS, make_estimator, resolve
from ridelog.recorder.scenario import load_scenario
from ridelog.studies.bounds.common import camera_information
from ridelog.studies.bounds.generating import PCRLB, generating_bound, generating_bound_whole_log
from ridelog.studies.bounds.pcrlb import pcrlb
from ridelog.studies.consistency import consistency, error_curves, nees_band, steady_rmse, steady_window
from ridelog.studies.matched import matched_run, scenario_geometry
from ridelog.studies.options import DEFAULT_OPTIONS, StudyOptions
from ridelog.studies.parallel import executor, map_ordered
from ridelog.studies.report import markdown_table, plot_curves, write_tables
from ridelog.studies.runs import RunSpec, cached_run, check_counts, estimator_names, settings_file, settings_for
from ridelog.vehicle.halfcar import BODY_STATE


def spawn_seeds(root_seed: int, runs: int) -> list[int]:
    """Independent run seeds from one root seed."""
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(root_seed).spawn(runs)]


#: A steady RMSE / √bound below this is flagged: an estimator cannot beat the generating model's bound,
#: so a ratio below it (allowing for the sampling error of a small study) is a modelling error to find.
BELOW_BOUND = 0.9


@dataclass(frozen=True, eq=False)
class MonteCarloResult:
    scenario: str
    runs: pd.DataFrame  # every run's per-frame rows
    curves: pd.DataFrame  # per (estimator, t): bias, RMSE, mean NEES / NIS
    steady: pd.DataFrame  # mean RMSE over the steady window, per estimator
    consistency: pd.DataFrame
    bounds: pd.DataFrame  # per t: √bound of the generating model (bound_*), √PCRLB of the kinetic filter's model (filter_pcrlb_*)
    t_steady: float
    matched: bool
    ratios: pd.DataFrame = field(default_factory=pd.DataFrame)  # per (estimator, t): ratio_*, filter_ratio_*
    bound_kind: str = ""  # PCRLB | best linear (generating_bound), or "" when no bound applies
    bound_what: str = ""  # the model the bound is for, one line
    no_bound: dict[str, str] = field(default_factory=dict)  # states the data's model admits no bound for, and why

    @property
    def bound_label(self) -> str:
        return f"RMSE / √bound (generating model: {self.bound_kind})"

    def steady_ratios(self) -> pd.DataFrame:
        """Steady-window mean RMSE / √bound per estimator, with the states below BELOW_BOUND flagged."""
        if self.ratios.empty:
            return pd.DataFrame()
        steady = self.ratios[self.ratios["t"] >= self.t_steady]
        table = steady.groupby("estimator", sort=False)[[f"ratio_{s}" for s in BODY_STATE]].mean()
        table.columns = list(BODY_STATE)
        table["below the bound"] = [", ".join(f"{s} {row[s]:.3g}" for s in BODY_STATE if row[s] < BELOW_BOUND and s not in self.no_bound)
                                    for _, row in table.iterrows()]
        return table

    def upper_ratio(self, name: str, state: str) -> float:
        """The steady ratio's 95 % upper limit from the spread of the runs. Each run's steady mean of
        (error / √bound)² is one independent sample, however correlated its frames (a constant state
        such as v gives about one degree of freedom a run), so its mean ± 2 sd / √runs bounds the
        study's; the ratio scales with the root of the relative upper limit."""
        rows = self.runs[(self.runs["estimator"] == name) & (self.runs["t"] >= self.t_steady)]
        whole = f"bound_whole_log_{state}"
        offline = whole in self.bounds and _is_offline(name)
        bound = self.bounds.set_index("t")[whole if offline else f"bound_{state}"]
        scaled = (rows[f"err_{state}"].to_numpy() / bound.loc[rows["t"]].to_numpy()) ** 2
        per_run = pd.Series(scaled).groupby(rows["seed"].to_numpy()).mean().to_numpy()
        return upper_limit(float(self.steady_ratios().loc[name, state]), per_run)

    def flags(self) -> list[str]:
        """One line per steady ratio below BELOW_BOUND: a modelling error, not a result; with the
        sampling note when the ratio's 95 % upper limit (`upper_ratio`) reaches BELOW_BOUND."""
        table = self.steady_ratios()
        runs = self.runs["seed"].nunique()
        lines = []
        for name, row in table.iterrows():
            for s in BODY_STATE:
                if row[s] < BELOW_BOUND:
                    lines.append(below_bound_line(f"{name}: ", s, row[s], self.no_bound, lambda: self.upper_ratio(name, s), runs))
        return lines


def upper_limit(ratio: float, per_run: np.ndarray) -> float:
    """A steady ratio's 95 % upper limit from the runs' steady means of (error / √bound)², each run one
    independent sample: their mean + 2 sd / √runs, relative, under the ratio's root (∞ with under two runs)."""
    per_run = np.asarray(per_run, dtype=float)
    if len(per_run) < 2 or not np.isfinite(per_run).all() or per_run.mean() == 0.0:
        return float("inf")
    rel = 2.0 * per_run.std(ddof=1) / np.sqrt(len(per_run)) / per_run.mean()
    return float(ratio * np.sqrt(1.0 + rel))


def below_bound_line(label: str, state: str, ratio: float, no_bound: dict[str, str], upper: Callable[[], float],
                     runs: int) -> str:
    """The flag of a ratio below BELOW_BOUND: a state without a bound says why (not a modelling error); any other
    is a modelling error, with the sampling note where its 95 % upper limit (`upper()`) reaches BELOW_BOUND."""
    head = f"{label}{state} {ratio:.3g} < {BELOW_BOUND:g}: "
    if state in no_bound:
        return head + f"{no_bound[state]} (not a modelling error)"
    line = head + "below the bound — a modelling error, not a result"
    limit = upper()
    if limit >= BELOW_BOUND:
        line += f" (or sampling: {runs} runs, 95 % upper limit {limit:.3g}; more runs to tell)"
    return line


def montecarlo_study(
    scenario: str, runs: int = 20, estimators: str | tuple[str, ...] = DEFAULT_ESTIMATORS, *,
    options: StudyOptions = DEFAULT_OPTIONS, keep_logs: str | Path | None = None, matched: bool = False,
    overrides: tuple[str, ...] = (),
) -> MonteCarloResult:
    """The Monte Carlo study: `runs` runs of a scenario (a built-in name or .toml path) through the
    estimators (names, or "module:Class"), seeds spawned from `options.seed`; the tables of `MonteCarloResult`.

    `options`: the settings file, root seed, jobs or Dask scheduler, run cache and progress bar
    (`StudyOptions`); `keep_logs`: a directory for every run's log; `matched`: the truth drawn from the
    kinetic filter's own model; `overrides`: scenario parameters set by dotted key ("duration=1.5").
    """
    check_counts(runs, options.jobs)
    names = estimator_names(estimators)
    settings_path = settings_file(options.settings, scenario)
    specs = [
        RunSpec(scenario=scenario, seed=seed, estimators=names, settings_path=settings_path,
                overrides=tuple(overrides), keep_dir=None if keep_logs is None else str(keep_logs))
        for seed in spawn_seeds(options.seed, runs)
    ]
    fn = matched_run if matched else functools.partial(cached_run, cache_dir=options.cache_dir)
    with executor(options.jobs, options.scheduler) as pool:
        frames = map_ordered(fn, specs, pool, desc=f"montecarlo {scenario}", progress=options.progress)
    df = pd.concat(frames, ignore_index=True)
    return summarize(scenario, df, specs[0], matched)


def summarize(scenario: str, df: pd.DataFrame, spec: RunSpec, matched: bool) -> MonteCarloResult:
    curves = error_curves(df)
    t_steady = steady_window(df["t"].to_numpy())
    bounds, ratios, kind, what, no_bound = study_bounds(df, spec, curves, matched)
    return MonteCarloResult(
        scenario=scenario, runs=df, curves=curves, steady=steady_rmse(curves, t_steady),
        consistency=consistency(df, t_steady=t_steady), bounds=bounds, t_steady=t_steady, matched=matched, ratios=ratios,
        bound_kind=kind, bound_what=what, no_bound=no_bound,
    )


def camera_estimators(df: pd.DataFrame, spec: RunSpec, matched: bool) -> list[str]:
    """The study's estimators that use the camera (`Estimator.uses_camera`), as named in the results."""
    if matched:
        return [f"{spec.estimators[0]} (matched)"]
    present = set(df["estimator"].unique())
    return [name for name in spec.estimators if name in present and getattr(resolve(name), "uses_camera", True)]


def _body_truth(df: pd.DataFrame, name: str, times: np.ndarray) -> tuple[list[int], np.ndarray]:
    """(seeds in run order, true body state (runs, frames, 5)) from one estimator's rows."""
    rows = df[df["estimator"] == name]
    seeds = list(dict.fromkeys(rows["seed"].tolist()))
    truth = np.empty((len(seeds), len(times), 5))
    for r, (_, g) in enumerate(rows.groupby("seed", sort=False)):
        g = g.set_index("t")
        truth[r] = g.loc[times, [f"true_{s}" for s in BODY_STATE]].to_numpy()
    return seeds, truth


def study_bounds(df: pd.DataFrame, spec: RunSpec, curves: pd.DataFrame,
                 matched: bool) -> tuple[pd.DataFrame, pd.DataFrame, str, str, dict[str, str]]:
    """(bounds per t, ratios per (estimator, t), kind, what, the states without a bound) for the study's
    camera estimators.

    The bound is that of the model that generated the logs (`studies.bounds.generating`), from the
    scenario each run's log carries (`load_scenario(spec.scenario, overrides, seed)`, the recorder's
    attachment) and the data the estimators use (`wheel_motion.source`). Beside it, for the kinetic
    filter, the filter-model PCRLB: the same recursion under the filter's own plant, Q and R
    (`pcrlb`), which bounds nothing on these logs. On a matched study the filter's model is the
    generating one, and the two coincide.
    """
    names = camera_estimators(df, spec, matched)
    if not names:
        return pd.DataFrame(), pd.DataFrame(), "", "", {}
    settings = settings_for(spec)
    times = np.sort(df[df["estimator"] == names[0]]["t"].unique())
    seeds, truth = _body_truth(df, names[0], times)
    sc = load_scenario(spec.scenario, list(spec.overrides), seed=seeds[0])
    out = pd.DataFrame({"t": times})
    filter_sd = None
    if matched or "kinetic" in names:
        filter_sd = filter_model_pcrlb(sc, settings, times, truth)
        for i, s in enumerate(BODY_STATE):
            out[f"filter_pcrlb_{s}"] = filter_sd[:, i]
    if matched:
        sd, kind, what, no_bound = filter_sd, PCRLB, "matched: the kinetic filter's own model generated the data", {}
    else:
        scenarios = [load_scenario(spec.scenario, list(spec.overrides), seed=seed) for seed in seeds]
        bound = generating_bound(scenarios, settings.wheel_motion.source, times, truth, settings.kinetic.initial_sigma[4])
        sd, kind, what, no_bound = bound.sd, bound.kind, bound.what, dict(bound.no_bound)
    whole = None  # the whole-log bound, for the offline estimators (smoothers: the causal bound bounds nothing for them)
    offline = [name for name in names if not matched and _is_offline(name)]
    if offline:
        source = "accelerometer" if any(getattr(resolve(name), "wheel_input", None) == "accelerations" for name in offline) \
            else settings.wheel_motion.source
        whole_bound = generating_bound_whole_log(scenarios, source, times, truth, settings.kinetic.initial_sigma[4])
        whole, no_bound = whole_bound.sd, {**no_bound, **whole_bound.no_bound}
        what += f"; {', '.join(offline)} against the whole-log bound (fixed interval)"
        for i, s in enumerate(BODY_STATE):
            out[f"bound_whole_log_{s}"] = whole[:, i]
    for i, s in enumerate(BODY_STATE):
        out[f"bound_{s}"] = sd[:, i]
    ratios = []
    for name in names:
        rmse = curves[curves["estimator"] == name].set_index("t").loc[times]
        part = pd.DataFrame({"estimator": name, "t": times})
        own = whole if name in offline else sd
        for i, s in enumerate(BODY_STATE):
            part[f"ratio_{s}"] = rmse[f"rmse_{s}"].to_numpy() / own[:, i]
            if filter_sd is not None and (matched or name == "kinetic"):
                part[f"filter_ratio_{s}"] = rmse[f"rmse_{s}"].to_numpy() / filter_sd[:, i]
        ratios.append(part)
    return out, pd.concat(ratios, ignore_index=True), kind, what, no_bound


def _is_offline(name: str) -> bool:
    """Whether the estimator so named uses the whole log (`Estimator.offline`: a smoother)."""
    try:
        return bool(getattr(resolve(name), "offline", False))
    except ConfigError:  # a study's row name that is no estimator's (a matched run's)
        return False


def filter_model_pcrlb(sc, settings, times: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """√PCRLB (frames, 5) under the kinetic filter's own model (plant, Q, pixel σ, P0), the camera's
    information averaged over the runs' true states (`pcrlb`): the bound of the data the filter
    assumes, not of the data it is given."""
    cfg = settings.kinetic
    plant = make_estimator("kinetic", settings).plant
    landmarks, camera = scenario_geometry(sc)
    px, py = camera.geometry.pixel_pitch
    r_xy = np.array([(cfg.pixel_sigma * px) ** 2, (cfg.pixel_sigma * py) ** 2])
    wheel_rate = sc.wheel_state.rate_hz if settings.wheel_motion.source == "wheel-state" else sc.accelerometer.rate_hz
    bound = pcrlb(
        times, np.diag(np.square(cfg.initial_sigma)), plant, 1.0 / wheel_rate,
        lambda k: camera_information(truth[:, k], times[k], landmarks.positions, camera, r_xy),
    )
    return np.sqrt(np.diagonal(bound, axis1=1, axis2=2))


def _state_list(values, digits: str = ".3g") -> str:
    return ", ".join(f"{s} {values[i]:{digits}}" for i, s in enumerate(BODY_STATE))


def format_summary(result: MonteCarloResult) -> str:
    runs = result.runs["seed"].nunique()
    lines = [
        f"Monte Carlo: {result.scenario}, {runs} runs{' (matched model)' if result.matched else ''}; "
        f"steady window t >= {result.t_steady:g} s (last half of the frames)",
        "",
        "Average RMSE over the steady window:",
        result.steady.to_string(float_format=lambda v: f"{v:.4g}"),
        "",
        "Consistency (share of frames whose run-averaged NEES / NIS is inside its 95 % χ² band; \"steady\": the steady window alone):",
        result.consistency.to_string(float_format=lambda v: f"{v:.3g}"),
    ]
    lines += bound_lines(result)
    return "\n".join(lines)


def bound_lines(result: MonteCarloResult) -> list[str]:
    """The bound's part of the summary: what it is, √bound, the ratios, the filter-model PCRLB, flags."""
    if result.bounds.empty:
        return []
    steady = result.bounds[result.bounds["t"] >= result.t_steady]
    sd = steady[[f"bound_{s}" for s in BODY_STATE]].mean().to_numpy()
    lines = ["", f"Bound: {result.bound_kind} of the generating model ({result.bound_what}); "
             f"√bound, steady-window mean: {_state_list(sd, '.4g')}",
             f"{result.bound_label}, steady-window mean:",
             result.steady_ratios().to_string(float_format=lambda v: f"{v:.3g}")]
    if not result.matched and "filter_ratio_x_c" in result.ratios:
        kinetic = result.ratios[(result.ratios["estimator"] == "kinetic") & (result.ratios["t"] >= result.t_steady)]
        ratio = kinetic[[f"filter_ratio_{s}" for s in BODY_STATE]].mean().to_numpy()
        lines += ["Kinetic RMSE / √(filter-model PCRLB) (the filter's own Q and R; not a bound on these logs), "
                  f"steady-window mean: {_state_list(ratio)}"]
    flags = result.flags()
    lines += [""] + flags if flags else [f"Every steady ratio is at least {BELOW_BOUND:g}."]
    return lines


def write_report(result: MonteCarloResult, directory: Path) -> Path:
    """Markdown report with its tables (CSV + Markdown) and figures (PNG)."""
    directory = Path(directory)
    runs = result.runs["seed"].nunique()
    tables = {"steady_rmse": result.steady, "consistency": result.consistency, "curves": result.curves.set_index(["estimator", "t"])}
    if not result.bounds.empty:
        tables["pcrlb"] = result.bounds.set_index("t")
        tables["bound_ratios"] = result.ratios.set_index(["estimator", "t"])
        tables["steady_bound_ratio"] = result.steady_ratios()
    write_tables(tables, directory)
    figures = _report_figures(result, directory, runs)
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
    if not result.bounds.empty:
        text += _report_bound_section(result)
    text += [f"![{f.stem}]({f.name})" for f in figures]
    path = directory / "report.md"
    path.write_text("\n".join(text) + "\n", encoding="utf-8")
    return path


def _report_figures(result: MonteCarloResult, directory: Path, runs: int) -> list[Path]:
    """The report's figures: bias, RMSE, NEES and, with a bound, the ratios to it."""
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
        floor = {s: (BELOW_BOUND, 1.0) for s in body}
        figures.append(plot_curves(result.ratios, "ratio", body, directory / "pcrlb_ratio.png",
                                   f"{result.bound_label}; dashed: {BELOW_BOUND:g} and 1", bands=floor))
        if "filter_ratio_x_c" in result.ratios and not result.matched:
            kinetic = result.ratios[result.ratios["estimator"] == "kinetic"]
            figures.append(plot_curves(kinetic, "filter_ratio", body, directory / "filter_pcrlb_ratio.png",
                                       "Kinetic RMSE / √(filter-model PCRLB): the filter's own Q, R (not a bound on these logs)"))
    return figures


def _report_bound_section(result: MonteCarloResult) -> list[str]:
    """The report's lines on the bound: what it is, √bound, the ratios and the flags."""
    steady = result.bounds[result.bounds["t"] >= result.t_steady]
    sd = steady[[f"bound_{s}" for s in BODY_STATE]].mean().to_frame("√bound, steady mean").T
    text = [
        f"## The bound: {result.bound_kind} of the generating model",
        "",
        f"{result.bound_what} (`studies/bounds/generating.py`).",
        "",
        markdown_table(sd),
        "",
        f"### {result.bound_label}, steady-window mean",
        "",
        markdown_table(result.steady_ratios()),
        "",
    ]
    flags = result.flags()
    text += [f"- **{line}**" for line in flags] if flags else [f"Every steady ratio is at least {BELOW_BOUND:g}."]
    text += [""]
    if "filter_ratio_x_c" in result.ratios and not result.matched:
        text += ["The filter-model PCRLB (the kinetic filter's own Q and R, `filter_pcrlb_*` in pcrlb.csv) bounds the "
                 "data that filter assumes, not these logs: its ratio is in filter_pcrlb_ratio.png.", ""]
    return text


__all__ = ["BELOW_BOUND", "MonteCarloResult", "below_bound_line", "format_summary", "montecarlo_study", "spawn_seeds",
           "summarize", "upper_limit", "write_report"]
