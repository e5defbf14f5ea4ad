"""Statistics over Monte Carlo runs: bias and RMSE over time, NEES and NIS with χ² bands."""

from __future__ import annotations

import numpy as np
import pandas as pd
from scipy.stats import chi2

from ridelog.vehicle.halfcar import BODY_STATE


def error_curves(df: pd.DataFrame) -> pd.DataFrame:
    """Per (estimator, t): bias and RMSE of each state over the runs, mean NEES and NIS."""
    records = []
    for (name, t), g in df.groupby(["estimator", "t"], sort=True):
        row = {"estimator": name, "t": t, "runs": len(g)}
        for s in BODY_STATE:
            err = g[f"err_{s}"].to_numpy()
            row[f"bias_{s}"] = float(err.mean())
            row[f"rmse_{s}"] = float(np.sqrt(np.mean(err**2)))
        row["nees"] = float(g["nees"].mean())
        row["nis"] = float(g["nis"].mean()) if g["nis"].notna().any() else float("nan")
        row["dof"] = float(g["dof"].mean())
        records.append(row)
    return pd.DataFrame(records)


def steady_window(times: np.ndarray, fraction: float = 0.5) -> float:
    """First time of the steady-state window: the last `fraction` of the frames (Section 5.2 uses
    the last 25 of 50 frames; docs/studies.md)."""
    times = np.sort(np.unique(times))
    return float(times[int(len(times) * (1.0 - fraction))])


def steady_rmse(curves: pd.DataFrame, t_start: float) -> pd.DataFrame:
    """Average RMSE over the steady window, per estimator (the paper's Table 3-5 figure)."""
    part = curves[curves["t"] >= t_start]
    out = part.groupby("estimator", sort=False)[[f"rmse_{s}" for s in BODY_STATE]].mean()
    out.columns = list(BODY_STATE)
    return out


def nees_band(runs: int, dim: int = 5, level: float = 0.95) -> tuple[float, float]:
    """Bounds of the run-averaged NEES: N·NEES̄ ~ χ²(N·dim)."""
    a = (1.0 - level) / 2
    return chi2.ppf(a, runs * dim) / runs, chi2.ppf(1 - a, runs * dim) / runs


def consistency(df: pd.DataFrame, level: float = 0.95, t_steady: float | None = None) -> pd.DataFrame:
    """Per estimator: mean NEES and NIS, and the share of frames whose run-average is in its band;
    with t_steady, the same over the steady window (t ≥ t_steady) beside them ("steady ...")."""
    rows = []
    for name, g in df.groupby("estimator", sort=False):
        per_t = g.groupby("t")
        t = np.asarray(list(per_t.groups), dtype=float)
        runs = per_t.size().to_numpy()
        nees = per_t["nees"].mean().to_numpy()
        lo, hi = nees_band(runs, 5, level)
        nees_in = (nees >= lo) & (nees <= hi)
        row = {"estimator": name, "runs": int(runs.max()), "mean NEES": float(np.nanmean(nees)),
               "NEES dof": 5, "NEES inside": float(np.mean(nees_in))}
        steady = t >= t_steady if t_steady is not None else None
        if steady is not None and steady.any():
            row.update({"steady mean NEES": float(np.nanmean(nees[steady])), "steady NEES inside": float(np.mean(nees_in[steady]))})
        if g["nis"].notna().any():
            nis_sum = per_t["nis"].sum().to_numpy()
            dof_sum = per_t["dof"].sum().to_numpy()
            a = (1.0 - level) / 2
            ok = dof_sum > 0
            inside = (nis_sum >= chi2.ppf(a, np.maximum(dof_sum, 1))) & (nis_sum <= chi2.ppf(1 - a, np.maximum(dof_sum, 1)))
            row.update({"mean NIS": float(np.nanmean(per_t["nis"].mean())), "mean NIS dof": float(g["dof"].mean()),
                        "NIS inside": float(np.mean(inside[ok])) if ok.any() else float("nan")})
            if steady is not None and (ok & steady).any():
                row["steady NIS inside"] = float(np.mean(inside[ok & steady]))
        rows.append(row)
    return pd.DataFrame(rows).set_index("estimator")
