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
        h.update(column_bytes(df[name])[0])
    return h.hexdigest()[:16]


def column_bytes(col: pd.Series) -> tuple[bytes, bool]:
    """What `digest` hashes of a column, and whether it is text (a column given in parts is hashed
    as the parts' bytes one after the other, text parts joined by a NUL, as `StreamedResults` does)."""
    if pd.api.types.is_numeric_dtype(col) or pd.api.types.is_bool_dtype(col):
        return np.ascontiguousarray(col.to_numpy()).tobytes(), False
    return "\x00".join(map(str, col.tolist())).encode(), True  # text: the characters, never the object pointers


def comparison_table(df: pd.DataFrame, steady_fraction: float = 0.5) -> pd.DataFrame:
    """RMSE and bias per state and estimator, over the whole run and over the steady-state window
    (the last `steady_fraction` of the frames; Section 5.2 uses the last 25 of 50)."""
    if df.empty or "err_x_c" not in df:
        return pd.DataFrame()
    groups = [(name, group["t"].to_numpy(), {state: group[f"err_{state}"].to_numpy() for state in BODY_STATE})
              for name, group in df.groupby("estimator", sort=False)]
    return comparison_of(groups, np.sort(df["t"].unique()), steady_fraction)


def comparison_of(groups: list[tuple[str, np.ndarray, dict[str, np.ndarray]]], times: np.ndarray,
                  steady_fraction: float = 0.5) -> pd.DataFrame:
    """`comparison_table` from each estimator's frame times and errors per state (its rows in order)
    and the sorted distinct frame times of the whole table."""
    t_steady = times[int(len(times) * (1.0 - steady_fraction))] if len(times) else 0.0
    records = []
    for name, t, errors in groups:
        steady = t >= t_steady
        for window, pick in (("whole", None), ("steady", steady)):
            for state in BODY_STATE:
                err = errors[state] if pick is None else errors[state][pick]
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


def write_table_file(df: pd.DataFrame, path: Path, suffix: str) -> None:
    """The table as a .parquet or .csv (`suffix`) file at path."""
    if suffix == ".parquet":
        df.to_parquet(path, index=False)
    else:
        df.to_csv(path, index=False, float_format="%.17g")


def write_results(df: pd.DataFrame, path: str | Path) -> Path:
    """Parquet for .parquet, CSV for .csv; written to a temporary name, then renamed."""
    path = Path(path)
    if path.suffix not in (".parquet", ".csv"):
        raise UsageError(f"{path}: results must end in .parquet or .csv")
    tmp = path.with_name(path.name + ".part")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        write_table_file(df, tmp, path.suffix)
        tmp.replace(path)  # an existing `path` is replaced only by a complete file
    except OSError as exc:
        if tmp.is_file():
            tmp.unlink()
        raise RidelogFailure(f"{path}: cannot write results: {write_reason(exc, tmp, path)}") from None
    return path
