"""Results of a replay as pandas tables: per-frame rows, the comparison table, a digest.

The comparison's figures (`ComparisonFigures`) and their text need no pandas: the command line prints
them without importing it; `ComparisonFigures.frame` is the pandas table."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ridelog.errors import RidelogFailure, UsageError
from ridelog.outputs import write_reason
from ridelog.vehicle.halfcar import BODY_STATE

if TYPE_CHECKING:
    import pandas as pd

    from ridelog.replay.results.schema import ResultsSchema

#: The comparison table's statistics, in the order of its columns (each over the BODY_STATE states).
STATISTICS = ("rmse", "bias")


def results_frame(rows: list[dict], schema: ResultsSchema | None = None) -> pd.DataFrame:
    """One row per (frame, estimator): the columns in order of first appearance, each in the dtype pandas
    infers; with the table's declared `schema` (`replay.results.schema`), its columns and dtypes (the table
    `StreamedResults` writes of the same rows; the same table for the rows of a log with its truth)."""
    import pandas as pd

    if schema is not None and len(rows):
        return schema.frame(schema.conform(list(rows)))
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


def column_bytes(col: pd.Series | np.ndarray) -> tuple[bytes, bool]:
    """What `digest` hashes of a column (a pandas column, or a numpy one: numbers, booleans or an object
    array of text), and whether it is text (a column given in parts is hashed as the parts' bytes one
    after the other, text parts joined by a NUL, as `StreamedResults` does)."""
    if isinstance(col, np.ndarray):
        if col.dtype.kind in "biuf":
            return np.ascontiguousarray(col).tobytes(), False
        return "\x00".join(map(str, col.tolist())).encode(), True
    import pandas as pd

    if pd.api.types.is_numeric_dtype(col) or pd.api.types.is_bool_dtype(col):
        return np.ascontiguousarray(col.to_numpy()).tobytes(), False
    return "\x00".join(map(str, col.tolist())).encode(), True  # text: the characters, never the object pointers


def comparison_table(df: pd.DataFrame, steady_fraction: float = 0.5) -> pd.DataFrame:
    """RMSE and bias per state and estimator, over the whole run and over the steady-state window
    (the last `steady_fraction` of the frames; Section 5.2 uses the last 25 of 50)."""
    return table_figures(df, steady_fraction).frame()


def table_figures(df: pd.DataFrame, steady_fraction: float = 0.5) -> ComparisonFigures:
    """`comparison_table`'s figures."""
    if df.empty or "err_x_c" not in df:
        return ComparisonFigures()
    groups = [(name, group["t"].to_numpy(), {state: group[f"err_{state}"].to_numpy() for state in BODY_STATE})
              for name, group in df.groupby("estimator", sort=False)]
    return comparison_figures(groups, np.sort(df["t"].unique()), steady_fraction)


@dataclass(frozen=True)
class ComparisonFigures:
    """RMSE and bias per estimator, window and state: `records` as (estimator, window, state, rmse,
    bias), estimator by estimator, "whole" then "steady", the states in BODY_STATE order."""

    records: tuple[tuple[str, str, str, float, float], ...] = ()

    @property
    def empty(self) -> bool:
        return not self.records

    def frame(self) -> pd.DataFrame:
        """The comparison table: rows (estimator, window), columns (statistic, state)."""
        import pandas as pd

        if not self.records:
            return pd.DataFrame()
        table = pd.DataFrame([dict(zip(("estimator", "window", "state", *STATISTICS), r)) for r in self.records])
        wide = table.pivot_table(index=["estimator", "window"], columns="state", values=list(STATISTICS), sort=False)
        return wide.reindex(columns=pd.MultiIndex.from_product([list(STATISTICS), list(BODY_STATE)]))

    def rows(self) -> list[tuple[str, str, list[float]]]:
        """The table's rows as `frame` has them: (estimator, window, the values column by column); a
        row whose values are all NaN is left out, as pandas' pivot leaves it out."""
        # the pivot's mean of one value is the value, but -0.0 comes out as 0.0 when any value is NaN
        zero = [0.0 if any(v != v for r in self.records for v in r[3:]) else -0.0] * len(STATISTICS)
        cells: dict[tuple[str, str], dict[tuple[str, str], float]] = {}
        for estimator, window, state, *values in self.records:
            row = cells.setdefault((estimator, window), {})
            for stat, value, z in zip(STATISTICS, values, zero):
                row[(stat, state)] = value + z
        out = []
        for (estimator, window), row in cells.items():
            values = [row.get((stat, state), float("nan")) for stat in STATISTICS for state in BODY_STATE]
            if not all(v != v for v in values):
                out.append((estimator, window, values))
        return out


def comparison_figures(groups: list[tuple[str, np.ndarray, dict[str, np.ndarray]]], times: np.ndarray,
                       steady_fraction: float = 0.5) -> ComparisonFigures:
    """The comparison from each estimator's frame times and errors per state (its rows in order) and the
    sorted distinct frame times of the whole table, without pandas (`ComparisonFigures.frame` makes the table)."""
    t_steady = times[int(len(times) * (1.0 - steady_fraction))] if len(times) else 0.0
    records = []
    for name, t, errors in groups:
        steady = t >= t_steady
        for window, pick in (("whole", None), ("steady", steady)):
            for state in BODY_STATE:
                err = errors[state] if pick is None else errors[state][pick]
                records.append((name, window, state, float(np.sqrt(np.mean(err**2))), float(np.mean(err))))
    return ComparisonFigures(tuple(records))


def format_comparison(table: pd.DataFrame | ComparisonFigures) -> str:
    """The comparison table as text (pandas' ``to_string`` of the flattened table, values as %.3g)."""
    if isinstance(table, ComparisonFigures):
        return format_figures(table)
    if table.empty:
        return _NO_TRUTH
    flat = table.copy()
    flat.columns = [f"{stat} {state}" for stat, state in flat.columns]
    return flat.to_string(float_format=lambda v: f"{v:.3g}")


_NO_TRUTH = "(no truth in the log: no comparison table)"


def format_figures(figures: ComparisonFigures) -> str:
    """`format_comparison` of the figures' table, character for character, without pandas: the index
    left-aligned and shown once per estimator, each column right-aligned to its widest value or its
    header and a space, one space between columns (tests/test_imports.py compares the two)."""
    rows = figures.rows()
    if not rows:
        return _NO_TRUTH
    headers = [f"{stat} {state}" for stat in STATISTICS for state in BODY_STATE]
    columns = [["NaN" if v != v else f"{v:.3g}" for v in column] for column in zip(*(values for _, _, values in rows))]
    names = [name if i == 0 or name != rows[i - 1][0] else "" for i, (name, _, _) in enumerate(rows)]
    windows = [window for _, window, _ in rows]
    w_name, w_window = max(len("estimator"), *map(len, names)), max(len("window"), *map(len, windows))
    widths = [max(len(h) + 1, *map(len, c)) for h, c in zip(headers, columns)]
    first = " " * (w_name + 1 + w_window) + "".join(" " + h.rjust(w) for h, w in zip(headers, widths))
    lines = [first, f"{'estimator'.ljust(w_name)} {'window'.ljust(w_window)}".ljust(len(first))]
    for i in range(len(rows)):
        lines.append(f"{names[i].ljust(w_name)} {windows[i].ljust(w_window)}"
                     + "".join(" " + c[i].rjust(w) for c, w in zip(columns, widths)))
    return "\n".join(lines)


def write_table_file(df: pd.DataFrame, path: Path, suffix: str) -> None:
    """The table as a .parquet or .csv (`suffix`) file at path."""
    if suffix == ".parquet":
        df.to_parquet(path, index=False)  # the schema and pandas metadata results_sink.py writes too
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
