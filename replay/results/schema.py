"""The results table's declared schema: its columns, in order, and each one's dtype, known before any
row is made, from the estimators and the log (docs/replay.md, "Results").

Every estimator's rows have the columns of `ROW_COLUMNS` (`replay.results.rows`), then two per parameter a
self-calibrating estimator declares (`Estimator.parameters`: `param_<name>`, `sd_param_<name>`); where
the log has the truth (/truth/state), the body's truth and error (`true_<state>`, `err_<state>`) and
the NEES; then two per state beyond the body it reports (`Estimator.reported_states`: `<state>`,
`sd_<state>`) and, for an online estimator where the log has that state's truth (`LogTruth`), its truth
and error (an offline estimator's final rows carry no truth of those states). The table's columns are
those of every estimator in turn, each once, where it first appears: the order `results_frame` gives
the rows the engine makes (frame by frame, the estimators in order), so the table and its digest are
those of the table in memory. A row lacking another estimator's float column has NaN there.

The dtypes are pandas' names for what `results_frame` infers of the values: float64, int64, bool and
"str" (text: an object array of str as numpy columns, large_string in Arrow).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ridelog.logformat import topics as T
from ridelog.replay.results.rows import ERR_NAMES, ROAD_TRUTH, ROW_KEYS, TRUE_NAMES, WHEEL_TRUTH, StateTruth

if TYPE_CHECKING:
    import pandas as pd
    import pyarrow as pa

    from ridelog.estimator.base import Estimator
    from ridelog.replay.logfile import LogSummary

FLOAT, INT, BOOL, TEXT = "float64", "int64", "bool", "str"
#: Each dtype's numpy columns (`StreamedResults`' chunks, `RowColumns`).
NUMPY_DTYPES = {FLOAT: np.dtype(np.float64), INT: np.dtype(np.int64), BOOL: np.dtype(np.bool_), TEXT: np.dtype(object)}
_NOT_FLOAT = {"estimator": TEXT, "dof": INT, "iterations": INT, "landmarks": INT, "observed": INT, "rejected": INT,
              "diverged": BOOL, "wheel_rejected": INT}
#: The columns every row has, with their dtypes.
ROW_COLUMNS = tuple((key, _NOT_FLOAT.get(key, FLOAT)) for key in ROW_KEYS)
_BODY_TRUTH = (*(name for pair in zip(TRUE_NAMES, ERR_NAMES) for name in pair), "nees")


class SchemaError(ValueError):
    """Rows that do not fit the declared schema: a column it lacks (an estimator reports what it does
    not declare), a non-float column missing, or values of another kind."""


@dataclass(frozen=True)
class LogTruth:
    """What a log has of the truth for the results: the body's (/truth/state with messages), and the
    states beyond the body whose truth it has (`StateTruth`: the wheel states from /truth/state, the
    road under each tyre from /truth/road, the accelerometer biases from the run metadata)."""

    body: bool = False
    states: frozenset[str] = frozenset()

    @classmethod
    def of(cls, summary: LogSummary) -> LogTruth:
        def has(topic: str) -> bool:
            channel = summary.channels.get(topic)
            return channel is not None and channel.count > 0

        body = has(T.TRUTH_STATE.topic)
        states = set(StateTruth.of_run(summary.metadata.get(T.RUN_METADATA, {})).biases)
        if body:
            states.update(WHEEL_TRUTH)
        if has(T.TRUTH_ROAD.topic):
            states.update(ROAD_TRUTH)
        return cls(body, frozenset(states))


def estimator_columns(estimator: Estimator, truth: LogTruth) -> list[tuple[str, str]]:
    """The columns of an estimator's rows, in the order `replay.results.rows` makes them, with their dtypes."""
    columns = list(ROW_COLUMNS)
    for name in getattr(estimator, "parameters", ()):
        columns += [(f"param_{name}", FLOAT), (f"sd_param_{name}", FLOAT)]
    if truth.body:
        columns += [(name, FLOAT) for name in _BODY_TRUTH]
    known = frozenset() if getattr(estimator, "offline", False) else truth.states
    for name in getattr(estimator, "reported_states", ()):
        columns += [(name, FLOAT), (f"sd_{name}", FLOAT)]
        if name in known:
            columns += [(f"true_{name}", FLOAT), (f"err_{name}", FLOAT)]
    return columns


@dataclass(frozen=True)
class ResultsSchema:
    """The results table's columns (name, dtype) in order, its estimators in order and the offline ones."""

    columns: tuple[tuple[str, str], ...]
    estimators: tuple[str, ...] = ()
    offline: tuple[str, ...] = ()

    @classmethod
    def of(cls, estimators: Sequence[Estimator], summary: LogSummary) -> ResultsSchema:
        """The schema of a replay of the log (its `summary`) through these estimators."""
        return cls.declare(estimators, LogTruth.of(summary))

    @classmethod
    def declare(cls, estimators: Sequence[Estimator], truth: LogTruth = LogTruth()) -> ResultsSchema:
        columns: dict[str, str] = {}
        for estimator in estimators:
            for name, dtype in estimator_columns(estimator, truth):
                if columns.setdefault(name, dtype) != dtype:
                    raise SchemaError(f"estimator {estimator.name}: results column {name!r} is {dtype}, "
                                      f"another estimator's is {columns[name]}")
        return cls(tuple(columns.items()), tuple(e.name for e in estimators),
                   tuple(e.name for e in estimators if getattr(e, "offline", False)))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.columns)

    # -- rows as the table's columns ---------------------------------------------------------------
    def conform(self, rows: Sequence[dict]) -> dict[str, np.ndarray]:
        """Rows (dicts) as the table's numpy columns, each in its dtype (NaN where a row lacks a float
        column); a `SchemaError` for rows that do not fit."""
        if not rows:
            return {name: np.empty(0, NUMPY_DTYPES[dtype]) for name, dtype in self.columns}
        names = set(self.names)
        for row in rows:
            if not row.keys() <= names:
                raise _undeclared(row.keys() - names, row.get("estimator"))
        out = {}
        for name, dtype in self.columns:
            if dtype == FLOAT:
                try:
                    out[name] = np.array([row.get(name, math.nan) for row in rows], dtype=np.float64)
                except (TypeError, ValueError):
                    raise SchemaError(f"results column {name!r}: values that are not numbers") from None
                continue
            try:
                values = [row[name] for row in rows]
            except KeyError:
                raise SchemaError(f"results rows without their {name!r} column") from None
            out[name] = _checked(np.array(values, dtype=object if dtype == TEXT else None), dtype, name)
        return out

    def conform_columns(self, columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Rows given as numpy columns (`RowColumns.columns`) as the table's columns."""
        extra = columns.keys() - set(self.names)
        if extra:
            estimator = columns.get("estimator")
            raise _undeclared(extra, estimator[0] if estimator is not None and len(estimator) else None)
        n = len(next(iter(columns.values()))) if columns else 0
        out = {}
        for name, dtype in self.columns:
            col = columns.get(name)
            if col is None:
                if dtype != FLOAT:
                    raise SchemaError(f"results rows without their {name!r} column")
                col = np.full(n, np.nan)
            out[name] = _checked(col, dtype, name)
        return out

    # -- the table as pandas and Arrow have it ------------------------------------------------------
    def frame(self, chunk: dict[str, np.ndarray] | None = None) -> pd.DataFrame:
        """The columns (an empty table if None) as a DataFrame of the declared dtypes."""
        import pandas as pd

        if chunk is None:
            return pd.DataFrame({name: pd.Series(dtype=dtype) for name, dtype in self.columns})
        return pd.DataFrame({name: pd.Series(chunk[name], dtype=dtype) for name, dtype in self.columns})

    def arrow_schema(self, pandas_metadata: bool = True) -> pa.Schema:
        """The Arrow schema: float64, int64, bool and large_string fields; with the pandas metadata
        `DataFrame.to_parquet` writes for a table of these dtypes (pyarrow's, of the empty table)."""
        import pyarrow as pa

        types = {FLOAT: pa.float64(), INT: pa.int64(), BOOL: pa.bool_(), TEXT: pa.large_string()}
        metadata = pa.Schema.from_pandas(self.frame(), preserve_index=False).metadata if pandas_metadata else None
        return pa.schema([pa.field(name, types[dtype]) for name, dtype in self.columns], metadata=metadata)

    def arrow_batch(self, chunk: dict[str, np.ndarray], schema: pa.Schema, nulls: bool) -> pa.RecordBatch:
        """The chunk as a record batch of `schema` (`arrow_schema`): with `nulls`, NaN floats are nulls,
        as `DataFrame.to_parquet` writes them; without, kept as they are (their bits too)."""
        import pyarrow as pa

        arrays = [pa.array(chunk[f.name], type=f.type, from_pandas=nulls) for f in schema]
        return pa.RecordBatch.from_arrays(arrays, schema=schema)


def _checked(col: np.ndarray, dtype: str, name: str) -> np.ndarray:
    """A column in its declared dtype, if its values are of that kind (ints as floats, say); else a `SchemaError`."""
    kind = col.dtype.kind
    if dtype == FLOAT and kind in "fiu" or dtype == INT and kind in "iu":
        return col.astype(NUMPY_DTYPES[dtype], copy=False)
    if dtype == BOOL and kind == "b":
        return col
    if dtype == TEXT and kind in "OU" and all(isinstance(v, str) for v in col.tolist()):
        return col.astype(object, copy=False)
    raise SchemaError(f"results column {name!r}: values of another kind than its declared {dtype}")


def _undeclared(names, estimator) -> SchemaError:
    who = f"estimator {estimator}" if isinstance(estimator, str) else "an estimator"
    return SchemaError(f"{who} reports results columns it does not declare: {', '.join(sorted(names))} "
                       "(Estimator.parameters, Estimator.reported_states)")


__all__ = ["BOOL", "FLOAT", "INT", "NUMPY_DTYPES", "ROW_COLUMNS", "TEXT", "LogTruth", "ResultsSchema", "SchemaError",
           "estimator_columns"]
