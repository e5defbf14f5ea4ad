"""The mismatch study (`ridelog.studies.mismatch(...)`, `ridelog study mismatch`): the paper's Tables 3-5,
filter parameters mismatched, truth nominal.

Every run records one log (nominal vehicle) and replays it once through the nominal kinetic filter
and every mismatched variant in the same pass, so all variants see the same random numbers: the
differences between rows are the mismatch, not Monte Carlo noise.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pandas as pd

from ridelog.callable_module import make_callable
from ridelog.errors import ConfigError
from ridelog.paths import DATA_DIR
from ridelog.studies.consistency import error_curves, steady_rmse, steady_window
from ridelog.studies.montecarlo import spawn_seeds
from ridelog.studies.parallel import executor, map_ordered
from ridelog.studies.report import markdown_table, write_tables
from ridelog.studies.runs import RunSpec, Variant, cached_run, check_counts, estimator_names, settings_file
from ridelog.vehicle.derivatives import PARAMETERS
from ridelog.vehicle.halfcar import BODY_STATE
from ridelog.vehicle.parameters import VehicleParameters

#: The paper's variants: suspension ±50 % (Table 3), inertia and W_A −50, −25, +25, +50 % (Tables 4-5).
PAPER_VARIANTS: tuple[tuple[str, tuple[float, ...]], ...] = (
    ("K_f", (-50, 50)), ("K_r", (-50, 50)), ("C_f", (-50, 50)), ("C_r", (-50, 50)),
    ("M_B", (-50, -25, 25, 50)), ("I_yy", (-50, -25, 25, 50)), ("W_A", (-50, -25, 25, 50)),
)


def variant(param: str, change_pct: float, estimator: str = "kinetic") -> Variant:
    return Variant(label=f"{param} {change_pct:+g}%", scales=((param, 1.0 + change_pct / 100.0),), estimator=estimator)


def paper_table() -> pd.DataFrame:
    return pd.read_csv(DATA_DIR / "paper" / "tables_3_5.csv")


def study(
    scenario: str, runs: int = 20, variants: tuple[tuple[str, tuple[float, ...]], ...] = PAPER_VARIANTS, *,
    estimators: str | tuple[str, ...] = ("kinetic",), settings: str | Path | None = None, seed: int = 0, jobs: int = 1,
    scheduler: str | None = None, cache: str | Path | None = None, progress: bool | None = False,
) -> pd.DataFrame:
    """The mismatch table: average steady-window RMSE per (estimator, parameter, change) and state, over
    `runs` runs. `variants`: ((parameter, (change in %, ...)), ...), default the paper's; the other
    arguments as for `ridelog.studies.montecarlo`."""
    check_counts(runs, jobs)
    for param, _ in variants:
        if param not in PARAMETERS:
            raise ConfigError(f"parameter {param}: not one of {', '.join(PARAMETERS)}")
    return run_mismatch(
        scenario, runs, settings_file(settings, scenario), tuple((p, tuple(c)) for p, c in variants), root_seed=seed,
        jobs=jobs, scheduler=scheduler, cache_dir=None if cache is None else str(cache), progress=progress,
        estimators=estimator_names(estimators),
    )


def variants_from_scales(params: tuple[str, ...], scales: tuple[float, ...]) -> tuple[tuple[str, tuple[float, ...]], ...]:
    """Variants for scale factors of parameters (0.5 → -50 %)."""
    return tuple((p, tuple(round((s - 1.0) * 100.0, 10) for s in scales)) for p in params)


def run_mismatch(
    scenario: str, runs: int, settings_path: str, variants: tuple[tuple[str, tuple[float, ...]], ...] = PAPER_VARIANTS,
    root_seed: int = 0, jobs: int = 1, scheduler: str | None = None, cache_dir: str | None = None,
    progress: bool | None = None, estimators: tuple[str, ...] = ("kinetic",),
) -> pd.DataFrame:
    """Average steady-window RMSE per (estimator, variant) (rows) and state (columns), each
    estimator's nominal first; every estimator's model is mismatched the same way."""
    all_variants = tuple(variant(p, c, e) for e in estimators for p, changes in variants for c in changes)
    specs = [
        RunSpec(scenario=scenario, seed=seed, estimators=estimators, settings_path=settings_path, variants=all_variants)
        for seed in spawn_seeds(root_seed, runs)
    ]
    with executor(jobs, scheduler) as pool:
        frames = map_ordered(functools.partial(cached_run, cache_dir=cache_dir), specs, pool, desc=f"mismatch {scenario}",
                             progress=progress)
    df = pd.concat(frames, ignore_index=True)
    curves = error_curves(df)
    steady = steady_rmse(curves, steady_window(df["t"].to_numpy()))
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
    return t.set_index(["estimator", "parameter", "change"]).to_string(float_format=lambda v: f"{v:.4g}", na_rep="")


def write_mismatch_report(table: pd.DataFrame, directory: Path, runs: int, scenario: str) -> Path:
    directory = Path(directory)
    write_tables({"mismatch": side_by_side(table).set_index(["estimator", "parameter", "change_pct"])}, directory)
    text = [
        f"# Parameter mismatch: {scenario}, {runs} runs",
        "",
        "Average RMSE over the steady window (last half of the frames) of the kinetic filter with one",
        "model parameter mismatched (the truth nominal), beside the paper's Tables 3-5.",
        "",
        markdown_table(side_by_side(table), index=False),
    ]
    path = directory / "report.md"
    path.write_text("\n".join(text) + "\n", encoding="utf-8")
    return path


make_callable(__name__, f"{__name__}:study")
