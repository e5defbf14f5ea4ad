"""The mismatch study (`ridelog.studies.mismatch_study(...)`, `ridelog study mismatch`): the paper's Tables 3-5,
filter parameters mismatched, truth nominal.

Every run records one log (nominal vehicle) and replays it once through the nominal kinetic filter
and every mismatched variant in the same pass, so all variants see the same random numbers: the
differences between rows are the mismatch, not Monte Carlo noise.

For an estimator that calibrates parameters from the log (`kinetic-adaptive`, and `kinetic-full-adaptive`
on accelerometer logs) the table also holds
RMSE / √bound per state, the bound that of the model that generated the logs with the calibrated
parameters unknown (their prior the estimator's), from the whole log
(`bounds.generating.generating_bound_with_parameters`): what no estimator that calibrates them from
the whole log can beat. A ratio below `BELOW_BOUND` is flagged (a modelling error, not a result);
`SELF_CALIBRATION_GOAL` is the ratio the estimator is held to.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pandas as pd

from ridelog.errors import ConfigError
from ridelog.paths import DATA_DIR
from ridelog.studies.consistency import error_curves, steady_rmse, steady_window
from ridelog.studies.montecarlo import BELOW_BOUND, _body_truth, below_bound_line, spawn_seeds, upper_limit
from ridelog.studies.options import DEFAULT_OPTIONS, StudyOptions
from ridelog.studies.parallel import executor, map_ordered
from ridelog.studies.report import markdown_table, write_tables
from ridelog.studies.runs import RunSpec, Variant, cached_run, check_counts, estimator_names, settings_file, settings_for
from ridelog.vehicle.derivatives import PARAMETERS
from ridelog.vehicle.halfcar import BODY_STATE
from ridelog.vehicle.parameters import VehicleParameters

#: kinetic-adaptive's goal: steady RMSE within this factor of √bound (whole log, parameters unknown) on every state.
SELF_CALIBRATION_GOAL = 1.2

#: The paper's variants: suspension ±50 % (Table 3), inertia and W_A −50, −25, +25, +50 % (Tables 4-5).
PAPER_VARIANTS: tuple[tuple[str, tuple[float, ...]], ...] = (
    ("K_f", (-50, 50)), ("K_r", (-50, 50)), ("C_f", (-50, 50)), ("C_r", (-50, 50)),
    ("M_B", (-50, -25, 25, 50)), ("I_yy", (-50, -25, 25, 50)), ("W_A", (-50, -25, 25, 50)),
)


def variant(param: str, change_pct: float, estimator: str = "kinetic") -> Variant:
    return Variant(label=f"{param} {change_pct:+g}%", scales=((param, 1.0 + change_pct / 100.0),), estimator=estimator)


def paper_table() -> pd.DataFrame:
    return pd.read_csv(DATA_DIR / "paper" / "tables_3_5.csv")


def mismatch_study(
    scenario: str, runs: int = 20, variants: tuple[tuple[str, tuple[float, ...]], ...] = PAPER_VARIANTS, *,
    estimators: str | tuple[str, ...] = ("kinetic",), options: StudyOptions = DEFAULT_OPTIONS,
) -> pd.DataFrame:
    """The mismatch study (the paper's Tables 3-5): average steady-window RMSE per (estimator, variant)
    (rows: each estimator's nominal first, then every (parameter, change in %) of `variants`, default the
    paper's) and state (columns), over `runs` runs; every estimator's model is mismatched the same way.
    `options` as for `montecarlo_study` (`StudyOptions`)."""
    check_counts(runs, options.jobs)
    for param, _ in variants:
        if param not in PARAMETERS:
            raise ConfigError(f"parameter {param}: not one of {', '.join(PARAMETERS)}")
    variants = tuple((p, tuple(c)) for p, c in variants)
    settings_path = settings_file(options.settings, scenario)
    names = estimator_names(estimators)
    all_variants = tuple(variant(p, c, e) for e in names for p, changes in variants for c in changes)
    specs = [RunSpec(scenario=scenario, seed=seed, estimators=names, settings_path=settings_path, variants=all_variants)
             for seed in spawn_seeds(options.seed, runs)]
    with executor(options.jobs, options.scheduler) as pool:
        frames = map_ordered(functools.partial(cached_run, cache_dir=options.cache_dir), specs, pool,
                             desc=f"mismatch {scenario}", progress=options.progress)
    df = pd.concat(frames, ignore_index=True)
    curves = error_curves(df)
    t_steady = steady_window(df["t"].to_numpy())
    table = _steady_table(steady_rmse(curves, t_steady), names, variants)
    add_bound_ratios(table, df, curves, specs[0], t_steady)
    return table


def variants_from_scales(params: tuple[str, ...], scales: tuple[float, ...]) -> tuple[tuple[str, tuple[float, ...]], ...]:
    """Variants for scale factors of parameters (0.5 → -50 %)."""
    return tuple((p, tuple(round((s - 1.0) * 100.0, 10) for s in scales)) for p in params)


def _steady_table(steady: pd.DataFrame, estimators: tuple[str, ...],
                  variants: tuple[tuple[str, tuple[float, ...]], ...]) -> pd.DataFrame:
    """The table's rows from the steady-window RMSE per estimator name: each estimator's nominal, then its variants."""
    nominal = VehicleParameters()
    rows = []
    for e in estimators:
        rows.append({"estimator": e, "parameter": "nominal", "change_pct": 0.0, "value": np.nan, **steady.loc[e].to_dict()})
        for param, changes in variants:
            for change in changes:
                name = f"{e} {variant(param, change).label}"
                value = getattr(nominal.scaled(**{param: 1.0 + change / 100.0}), param)
                rows.append({"estimator": e, "parameter": param, "change_pct": float(change), "value": value,
                             **steady.loc[name].to_dict()})
    return pd.DataFrame(rows)


def calibrating(name: str) -> bool:
    """Whether the estimator calibrates vehicle parameters from the log (`KineticAdaptive`,
    `KineticFullAdaptive` or a subclass)."""
    from ridelog.estimator.calibration.adaptive import KineticAdaptive
    from ridelog.estimator.calibration.full_adaptive import KineticFullAdaptive
    from ridelog.estimator.registry import resolve

    cls = resolve(name)
    return isinstance(cls, type) and issubclass(cls, (KineticAdaptive, KineticFullAdaptive))


def add_bound_ratios(table: pd.DataFrame, df: pd.DataFrame, curves: pd.DataFrame, spec: RunSpec, t_steady: float) -> None:
    """The columns ratio_<state> (steady-window mean of RMSE(t) / √bound(t), as the Monte Carlo study's)
    for the calibrating estimators' rows, and table.attrs["bound"] = {"what": …, "sd": steady mean √bound
    per state} (or {"what": why there is none}). The bound: `generating_bound_with_parameters`, the
    runs' generating model with the estimator's calibrated parameters unknown under its prior
    (`[calibration]` of the study's settings), from the whole log."""
    from ridelog.recorder.scenario import load_scenario
    from ridelog.studies.bounds.generating import UnknownParameters, generating_bound_with_parameters

    names = [e for e in dict.fromkeys(table["estimator"]) if calibrating(e)]
    for s in BODY_STATE:
        table[f"ratio_{s}"] = np.nan
        table[f"upper_{s}"] = np.nan
    if not names:
        return
    settings = settings_for(spec)
    from ridelog.estimator.calibration.full_adaptive import KineticFullAdaptive
    from ridelog.estimator.registry import resolve

    full = issubclass(resolve(names[0]), KineticFullAdaptive)  # fed by the accelerometers, whatever wheel_motion says
    source = "accelerometer" if full else settings.wheel_motion.source
    v_sigma = (settings.kinetic_full if full else settings.kinetic).initial_sigma[4]
    cal = settings.calibration
    times = np.sort(df[df["estimator"] == names[0]]["t"].unique())
    seeds, truth = _body_truth(df, names[0], times)
    scenarios = [load_scenario(spec.scenario, list(spec.overrides), seed=seed) for seed in seeds]
    bound = generating_bound_with_parameters(scenarios, source, times, truth, v_sigma,
                                             UnknownParameters(tuple(cal.parameters), cal.prior_sigma))
    steady = times >= t_steady
    table.attrs["runs"] = len(seeds)
    table.attrs["bound"] = {"what": bound.what, "kind": bound.kind, "no_bound": dict(bound.no_bound),
                            "sd": dict(zip(BODY_STATE, bound.sd[steady].mean(axis=0).tolist()))}
    if bound.causal_sd is not None:
        table.attrs["bound"]["causal_sd"] = dict(zip(BODY_STATE, bound.causal_sd[steady].mean(axis=0).tolist()))
    for i, row in table.iterrows():
        if row["estimator"] not in names:
            continue
        name = row["estimator"]
        if row["parameter"] != "nominal":
            name = f"{name} {variant(row['parameter'], row['change_pct']).label}"
        rmse = curves[curves["estimator"] == name].set_index("t").loc[times]
        rows = df[(df["estimator"] == name) & (df["t"] >= t_steady)]
        k = np.searchsorted(times, rows["t"].to_numpy())
        for j, s in enumerate(BODY_STATE):
            ratio = float(np.mean(rmse[f"rmse_{s}"].to_numpy()[steady] / bound.sd[steady, j]))
            table.loc[i, f"ratio_{s}"] = ratio
            # its 95 % upper limit from the spread of the runs (each run's steady mean of (error/√bound)² one sample)
            per_run = pd.Series((rows[f"err_{s}"].to_numpy() / bound.sd[k, j]) ** 2).groupby(rows["seed"].to_numpy()).mean()
            table.loc[i, f"upper_{s}"] = upper_limit(ratio, per_run.to_numpy())


def bound_table(table: pd.DataFrame) -> pd.DataFrame:
    """The calibrating estimators' rows: RMSE / √bound per state, the states above the goal and those
    below the bound (flagged)."""
    rows = table[table[f"ratio_{BODY_STATE[0]}"].notna()]
    none = table.attrs.get("bound", {}).get("no_bound", {})
    out = rows[["estimator", "parameter", "change_pct"] + [f"ratio_{s}" for s in BODY_STATE]].copy()
    out.columns = ["estimator", "parameter", "change_pct", *BODY_STATE]
    out["above the goal"] = [", ".join(s for s in BODY_STATE if r[s] > SELF_CALIBRATION_GOAL) for _, r in out.iterrows()]
    out["below the bound"] = [", ".join(f"{s} {r[s]:.3g}" for s in BODY_STATE if r[s] < BELOW_BOUND and s not in none)
                              for _, r in out.iterrows()]
    return out.reset_index(drop=True)


BOUND_LABEL = "RMSE / √bound (generating model, the calibrated parameters unknown, whole log)"


def bound_flags(table: pd.DataFrame) -> list[str]:
    """One line per ratio below BELOW_BOUND: a modelling error in the bound or the study, not a result; with
    a sampling note where the ratio's 95 % upper limit from the spread of the runs reaches BELOW_BOUND (a
    state seen once a run, such as v, has about one degree of freedom a run)."""
    lines = []
    runs = table.attrs.get("runs", 0)
    none = table.attrs.get("bound", {}).get("no_bound", {})
    for (_, r), (_, full) in zip(bound_table(table).iterrows(), table[table[f"ratio_{BODY_STATE[0]}"].notna()].iterrows()):
        label = f"{r['estimator']} {'' if r['parameter'] == 'nominal' else f'{r.parameter} {r.change_pct:+g}% '}"
        for s in BODY_STATE:
            if r[s] < BELOW_BOUND:
                lines.append(below_bound_line(label, s, r[s], none, lambda: full.get(f"upper_{s}", np.nan), runs))
    return lines


def bound_lines(table: pd.DataFrame) -> list[str]:
    """The bound's part of the summary (empty when no estimator calibrates)."""
    info = table.attrs.get("bound")
    if not info:
        return []
    if "sd" not in info:
        return ["", info["what"]]
    ratios = bound_table(table).copy()
    ratios["change"] = [("" if p == "nominal" else f"({c:+g}%)") for p, c in zip(ratios["parameter"], ratios["change_pct"])]
    ratios = ratios.drop(columns=["change_pct"]).set_index(["estimator", "parameter", "change"])
    flags = bound_flags(table)
    causal = info.get("causal_sd")
    return ["", f"Bound: {info['kind']} of the generating model ({info['what']}); √bound, steady-window mean: "
            + ", ".join(f"{s} {v:.4g}" for s, v in info["sd"].items())
            + ("" if causal is None else "; its causal counterpart (the data up to each frame): "
               + ", ".join(f"{s} {v:.4g}" for s, v in causal.items())),
            f"{BOUND_LABEL}, steady-window mean; goal ≤ {SELF_CALIBRATION_GOAL:g} on every state:",
            ratios.to_string(float_format=lambda v: f"{v:.3g}")] + (
        flags if flags else [f"Every ratio is at least {BELOW_BOUND:g}."])


def side_by_side(ours: pd.DataFrame) -> pd.DataFrame:
    """Our RMSE beside the paper's printed value, for the rows the paper has."""
    paper = paper_table().set_index(["parameter", "change_pct"])
    out = ours.copy()
    for s in BODY_STATE:
        out[f"paper {s}"] = [
            paper.loc[(p, c), s] if (p, c) in paper.index else np.nan for p, c in zip(ours["parameter"], ours["change_pct"])
        ]
    cols = ["estimator", "parameter", "change_pct", "value"] + [c for s in BODY_STATE for c in (s, f"paper {s}")]
    return out[cols]


def format_mismatch(table: pd.DataFrame) -> str:
    t = side_by_side(table).copy()
    t["change"] = [("" if p == "nominal" else f"({c:+g}%)") for p, c in zip(t["parameter"], t["change_pct"])]
    t = t.drop(columns=["change_pct"])
    text = t.set_index(["estimator", "parameter", "change"]).to_string(float_format=lambda v: f"{v:.4g}", na_rep="")
    return "\n".join([text, *bound_lines(table)])


def write_mismatch_report(table: pd.DataFrame, directory: Path, runs: int, scenario: str) -> Path:
    directory = Path(directory)
    tables = {"mismatch": side_by_side(table).set_index(["estimator", "parameter", "change_pct"])}
    info = table.attrs.get("bound", {})
    if "sd" in info:
        tables["bound_ratio"] = bound_table(table).set_index(["estimator", "parameter", "change_pct"])
    write_tables(tables, directory)
    text = [
        f"# Parameter mismatch: {scenario}, {runs} runs",
        "",
        "Average RMSE over the steady window (last half of the frames) of the kinetic filter with one",
        "model parameter mismatched (the truth nominal), beside the paper's Tables 3-5.",
        "",
        markdown_table(side_by_side(table), index=False),
    ]
    if "sd" in info:
        flags = bound_flags(table)
        text += [
            "",
            f"## {BOUND_LABEL}",
            "",
            f"The bound: {info['kind']} of the model that generated the logs, {info['what']} "
            "(`studies/bounds/generating.py`, `generating_bound_with_parameters`); √bound, steady-window mean:",
            "",
            markdown_table(pd.DataFrame([info["sd"]], index=["√bound"])),
            "",
            f"Steady-window mean of RMSE(t) / √bound(t); the goal: at most {SELF_CALIBRATION_GOAL:g} on every state; "
            f"below {BELOW_BOUND:g} is flagged.",
            "",
            markdown_table(bound_table(table), index=False),
            "",
        ]
        text += [f"- **{line}**" for line in flags] if flags else [f"Every ratio is at least {BELOW_BOUND:g}."]
    elif info:
        text += ["", info["what"]]
    path = directory / "report.md"
    path.write_text("\n".join(text) + "\n", encoding="utf-8")
    return path


__all__ = ["BOUND_LABEL", "PAPER_VARIANTS", "SELF_CALIBRATION_GOAL", "bound_flags", "bound_table", "calibrating",
           "format_mismatch", "mismatch_study", "paper_table", "side_by_side", "variant", "variants_from_scales",
           "write_mismatch_report"]
