"""Results of a replay as pandas tables: per-frame rows, the comparison table, a digest."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pandas as pd

from ridelog.errors import RidelogFailure, UsageError
from ridelog.outputs import write_reason
from ridelog.vehicle.halfcar import BODY_STATE


def results_frame(rows: list[dict]) -> pd.DataFrame:
    """One row per (frame, estimator), columns in a fixed order."""
    df = pd.DataFrame(rows)
    if df.empty:
        return df
    return df.reset_index(drop=True)


def digest(df: pd.DataFrame) -> str:
    """Short hash of the results' exact values (like ArduPilot's check_replay): equal digests mean
    bit-identical results."""
    h = hashlib.sha256()
    h.update(",".join(df.columns).encode())
    for name in df.columns:
        col = df[name]
        if pd.api.types.is_numeric_dtype(col) or pd.api.types.is_bool_dtype(col):
            h.update(np.ascontiguousarray(col.to_numpy()).tobytes())
        else:  # text: hash the characters, never the object pointers
            h.update("\x00".join(map(str, col.tolist())).encode())
    return h.hexdigest()[:16]


def comparison_table(df: pd.DataFrame, steady_fraction: float = 0.5) -> pd.DataFrame:
    """RMSE and bias per state and estimator, over the whole run and over the steady-state window
    (the last `steady_fraction` of the frames; Section 5.2 uses the last 25 of 50)."""
    if df.empty or "err_x_c" not in df:
        return pd.DataFrame()
    times = np.sort(df["t"].unique())
    t_steady = times[int(len(times) * (1.0 - steady_fraction))] if len(times) else 0.0
    records = []
    for name, group in df.groupby("estimator", sort=False):
        for window, part in (("whole", group), ("steady", group[group["t"] >= t_steady])):
            for state in BODY_STATE:
                err = part[f"err_{state}"].to_numpy()
                records.append(
                    {"estimator": name, "window": window, "state": state,
                     "rmse": float(np.sqrt(np.mean(err**2))), "bias": float(np.mean(err))}
                )
    table = pd.DataFrame(records)
    wide = table.pivot_table(index=["estimator", "window"], columns="state", values=["rmse", "bias"], sort=False)
    wide = wide.reindex(columns=pd.MultiIndex.from_product([["rmse", "bias"], list(BODY_STATE)]))
    return wide


def format_comparison(table: pd.DataFrame) -> str:
    if table.empty:
        return "(no truth in the log: no comparison table)"
    flat = table.copy()
    flat.columns = [f"{stat} {state}" for stat, state in flat.columns]
    return flat.to_string(float_format=lambda v: f"{v:.3g}")


def write_results(df: pd.DataFrame, path: str | Path) -> Path:
    """Parquet for .parquet, CSV for .csv; written to a temporary name, then renamed."""
    path = Path(path)
    if path.suffix not in (".parquet", ".csv"):
        raise UsageError(f"{path}: results must end in .parquet or .csv")
    tmp = path.with_name(path.name + ".part")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if path.suffix == ".parquet":
            df.to_parquet(tmp, index=False)
        else:
            df.to_csv(tmp, index=False, float_format="%.17g")
        tmp.replace(path)  # an existing `path` is replaced only by a complete file
    except OSError as exc:
        if tmp.is_file():
            tmp.unlink()
        raise RidelogFailure(f"{path}: cannot write results: {write_reason(exc, tmp, path)}") from None
    return path
