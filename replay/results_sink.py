"""Results streamed out of a replay in bounded batches: the file, the comparison table and the digest
computed as the rows come, never the whole table in memory (docs/replay.md, "Streamed results").

The engine (`replay_log(..., results=sink)`) hands a `ResultsSink` the online estimators' rows every
`batch_frames` frames, frame by frame, the estimators in order within a frame, and the offline
estimators' rows (smoothers: they revise every frame in `finish()`) once, at the end. The table the
sink describes is the one `results_frame` makes of the rows the engine keeps without a sink: the
same rows in the same order (frame by frame, every estimator in order within a frame), columns in
order of first appearance, each column's dtype the one pandas infers from all its values.

`StreamedResults` keeps each batch pickled to a spool file (exact: dtypes and NaN bit patterns as they
are), and notes the columns (where each first appears) and each batch's dtypes. A batch whose rows all
have the same keys, each column's values all floats, all ints, all booleans or all text (the built-in
estimators' rows), is kept as numpy columns, and a table made only of such batches is written without
pandas: Parquet through pyarrow with the schema and pandas metadata pandas gives it, CSV as pandas'
``to_csv`` writes it (`_LightTable`). Any other batch is kept as the DataFrame pandas makes of it,
and the table is then written through pandas.
`finish()` then reads the batches back one at a time, puts the offline rows in their places, casts
every column to the whole table's dtype and writes the batch as a Parquet row group (or CSV lines)
to `<output>.part`, appends each column's bytes to its own spool (the digest hashes the table column
after column) and keeps the frame times and errors the comparison table needs (a few floats per
frame and estimator). Memory: one batch, those floats, and the offline estimators' rows.
"""

from __future__ import annotations

import csv
import hashlib
import json
import pickle
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ridelog.errors import RidelogFailure, UsageError
from ridelog.outputs import write_reason
from ridelog.replay.results import ComparisonFigures, column_bytes, comparison_figures
from ridelog.replay.sinks import ResultsSink
from ridelog.vehicle.halfcar import BODY_STATE

if TYPE_CHECKING:
    import pandas as pd

    from ridelog.replay.rows import RowColumns

#: Frames per batch the engine hands a streaming sink by default (a Parquet row group each).
BATCH_FRAMES = 1000
_ERRORS = tuple(f"err_{state}" for state in BODY_STATE)
#: The dtype of a numpy column of text (an object array of str), pandas' "str" column.
TEXT = np.dtype(object)
_FLOAT, _INT, _BOOL = np.dtype(float), np.dtype(np.int64), np.dtype(bool)


@dataclass(frozen=True)
class ResultsTotals:
    """What the command line reports about the results besides the comparison: rows, estimators
    flagged as diverged (sorted), landmark observations rejected."""

    rows: int = 0
    diverged: tuple[str, ...] = ()
    rejected: int = 0

    @classmethod
    def of(cls, df: pd.DataFrame) -> ResultsTotals:
        """The totals of a results table."""
        if df.empty:
            return cls()
        return cls(len(df), tuple(sorted(df.loc[df["diverged"], "estimator"].unique())), int(df["rejected"].sum()))


@dataclass
class _Comparison:
    """The frame times and errors of each estimator, for `comparison_table`'s numbers bit for bit
    (copies: a view would keep the chunk's whole block of floats alive)."""

    times: list[np.ndarray] = field(default_factory=list)
    errors: dict[str, list[tuple[np.ndarray, np.ndarray]]] = field(default_factory=dict)

    def add(self, chunk: pd.DataFrame) -> None:
        self.times.append(np.unique(chunk["t"].to_numpy()))
        for name, group in chunk.groupby("estimator", sort=False):
            self.errors.setdefault(name, []).append(
                (group["t"].to_numpy(copy=True), np.column_stack([group[c].to_numpy(dtype=float) for c in _ERRORS])))

    def add_columns(self, chunk: dict[str, np.ndarray]) -> None:
        """`add` of a chunk given as numpy columns."""
        t, names = chunk["t"], chunk["estimator"]
        self.times.append(np.unique(t))
        for name in dict.fromkeys(names.tolist()):  # in order of first appearance, as groupby(sort=False)
            pick = names == name
            self.errors.setdefault(name, []).append((t[pick], np.column_stack([chunk[c][pick].astype(float) for c in _ERRORS])))

    def table(self, steady_fraction: float = 0.5) -> ComparisonFigures:
        if not self.times:
            return ComparisonFigures()
        times = np.unique(np.concatenate(self.times))
        groups = []
        for name, parts in self.errors.items():
            t = np.concatenate([p[0] for p in parts])
            err = np.concatenate([p[1] for p in parts])
            groups.append((name, t, {state: err[:, i] for i, state in enumerate(BODY_STATE)}))
        return comparison_figures(groups, times, steady_fraction)


class StreamedResults(ResultsSink):
    """A `ResultsSink` writing the results to `output` (.parquet or .csv, through `<output>.part`,
    renamed by `commit`), or to no file; `finish` gives the comparison table, the digest and the totals
    of the table `results_frame` would have made. The spools go to `spool_dir` (default: the output's
    folder, else the system's temporary folder)."""

    def __init__(self, output: str | Path | None = None, batch_frames: int = BATCH_FRAMES,
                 spool_dir: str | Path | None = None) -> None:
        self.output = Path(output) if output is not None else None
        if self.output is not None and self.output.suffix not in (".parquet", ".csv"):
            raise UsageError(f"{self.output}: results must end in .parquet or .csv")
        if batch_frames < 1:
            raise ValueError("batch_frames must be at least 1")
        self.batch_frames = batch_frames
        if spool_dir is None and self.output is not None:
            spool_dir = self.output.parent
        self._spool_dir = Path(spool_dir) if spool_dir is not None else None
        self._dir: Path | None = None
        self._spool = None
        self._batches: list[int] = []  # rows per spooled batch
        self._first: dict[str, tuple[int, int]] = {}  # column -> (row of the whole table, place in that row)
        self._dtypes: dict[str, list] = {}  # column -> the dtype it had in each batch that has it
        self._online_rows = 0
        self._offline: dict[str, Any] = {}  # name -> its rows as numpy columns or a DataFrame
        self._light = True  # every batch so far as numpy columns
        self.estimators: list[str] = []
        self.offline: list[str] = []

    # -- ResultsSink ---------------------------------------------------------------------------
    def begin(self, estimators: list[str], offline: list[str]) -> None:
        self.estimators, self.offline = list(estimators), list(offline)
        self._online = [i for i, name in enumerate(self.estimators) if name not in self.offline]

    def rows(self, rows: list[dict]) -> None:
        if not rows:
            return
        n_on, n = len(self._online), len(self.estimators)
        start = self._online_rows
        self._see(rows, ((i // n_on) * n + self._online[i % n_on] for i in range(start, start + len(rows))))
        self._online_rows += len(rows)
        self._spool_frame(self._batch(rows))

    def columns(self, rows: RowColumns) -> None:
        """`rows` of a batch given as numpy columns: kept as they are (what `light_columns` makes of their dicts)."""
        if not len(rows):
            return
        n_on, n = len(self._online), len(self.estimators)
        start = self._online_rows
        self._see([dict.fromkeys(rows.keys)], [(start // n_on) * n + self._online[start % n_on]])
        self._online_rows += len(rows)
        self._spool_frame(dict(rows.columns))

    def offline_rows(self, name: str, rows: list[dict]) -> None:
        n, k = len(self.estimators), self.estimators.index(name)
        self._see(rows, (f * n + k for f in range(len(rows))))
        df = self._batch(rows)
        self._note_dtypes(df)
        self._offline[name] = df

    def _batch(self, rows: list[dict]):
        """The rows as numpy columns (`light_columns`), else as the DataFrame pandas makes of them."""
        columns = light_columns(rows)
        if columns is not None:
            return columns
        import pandas as pd

        self._light = False
        return pd.DataFrame(rows)

    # -- what the rows hold --------------------------------------------------------------------
    def _see(self, rows: list[dict], positions) -> None:
        """Note where each column first appears in the whole table (pandas orders the columns so)."""
        first, last = self._first, None
        for row, pos in zip(rows, positions):
            keys = row.keys()
            if keys == last:  # the same columns as the row before: nothing new
                continue
            last = keys
            for place, key in enumerate(row):
                if key not in first or first[key] > (pos, place):
                    first[key] = (pos, place)

    def _note_dtypes(self, df) -> None:
        items = ((name, col.dtype) for name, col in df.items()) if isinstance(df, dict) else df.dtypes.items()
        for name, dtype in items:
            self._dtypes.setdefault(name, []).append(dtype)

    def _spool_frame(self, df: pd.DataFrame) -> None:
        self._note_dtypes(df)
        try:
            if self._spool is None:
                self._dir = Path(tempfile.mkdtemp(prefix=".ridelog-results-", dir=self._spool_dir))
                self._spool = open(self._dir / "batches.pickle", "wb")  # noqa: SIM115 (closed in finish)
            pickle.dump(df, self._spool, protocol=pickle.HIGHEST_PROTOCOL)
        except OSError as exc:
            self._remove_spools()
            raise RidelogFailure(f"{self._spool_dir or tempfile.gettempdir()}: cannot spool results: "
                                 f"{exc.strerror or exc}") from None
        self._batches.append(_length(df))

    def _columns(self) -> tuple[list[str], dict[str, object]]:
        """The whole table's columns, in order, and each one's dtype (numpy dtypes, `TEXT` for text, when
        the table can be written from numpy columns; else pandas dtypes, and `_light` is then False)."""
        columns = sorted(self._first, key=self._first.get)
        parts = len(self._batches) + len(self._offline)  # a column in fewer of them is missing from some rows
        missing = {c: len(self._dtypes.get(c, ())) < parts for c in columns}
        if self._light:
            dtypes = {c: _whole_light_dtype(self._dtypes.get(c, []), missing[c]) for c in columns}
            if all(d is not None for d in dtypes.values()):
                return columns, dtypes
            self._light = False
        text = _pandas_text_dtype()
        return columns, {c: _whole_dtype([text if d is TEXT else d for d in self._dtypes.get(c, [])], missing[c])
                         for c in columns}

    # -- the end -------------------------------------------------------------------------------
    def finish(self) -> StreamedTable:
        """Write the table to `<output>.part` (`commit` puts it in place, `discard` removes it), and give
        its comparison table, digest and totals."""
        columns, dtypes = self._columns()
        part = self._part()
        try:
            if self._spool is not None:
                self._spool.close()
            if self._dir is None:
                self._dir = Path(tempfile.mkdtemp(prefix=".ridelog-results-", dir=self._spool_dir))
            if part is not None:
                part.parent.mkdir(parents=True, exist_ok=True)
            return self._write(columns, dtypes, part)
        except OSError as exc:
            self.discard()
            raise RidelogFailure(f"{self.output}: cannot write results: "
                                 f"{write_reason(exc, part, self.output) if part else exc}") from None
        finally:
            self._remove_spools()

    def commit(self) -> Path | None:
        """Rename `<output>.part` into place (an existing output is replaced only by a complete file)."""
        part = self._part()
        if part is None:
            return None
        try:
            part.replace(self.output)
        except OSError as exc:
            self.discard()
            raise RidelogFailure(f"{self.output}: cannot write results: {write_reason(exc, part, self.output)}") from None
        return self.output

    def discard(self) -> None:
        """Remove the spools and `<output>.part`, leaving the output as it was."""
        self._remove_spools()
        part = self._part()
        if part is not None and part.is_file():
            part.unlink()

    def _part(self) -> Path | None:
        return self.output.with_name(self.output.name + ".part") if self.output is not None else None

    def _remove_spools(self) -> None:
        if self._spool is not None:
            self._spool.close()
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None

    def _chunks(self, columns: list[str], dtypes: dict[str, object]):
        """The whole table, batch by batch: the online rows with the offline ones in their places,
        every column cast to the whole table's dtype."""
        n, n_on = len(self.estimators), len(self._online)
        light = self._light
        offline = [(self.estimators.index(name), df if light else _frame(df)) for name, df in self._offline.items()]
        frames_done = 0

        def chunk(online, frames: int):
            if light:
                return _light_chunk(online, offline, frames_done, frames, n, self._online, columns, dtypes)
            import pandas as pd

            parts, places = [], []
            f = np.arange(frames_done, frames_done + frames)
            if online is not None:
                parts.append(online)
                places.append(((f * n)[:, None] + np.array(self._online)[None, :]).reshape(-1))
            for k, df in offline:
                part = df.iloc[frames_done : frames_done + frames]
                parts.append(part)
                places.append(f[: len(part)] * n + k)
            whole = parts[0] if len(parts) == 1 else pd.concat(parts, ignore_index=True)
            if len(parts) > 1:
                whole = whole.iloc[np.argsort(np.concatenate(places), kind="stable")]
            return _conform(whole.reset_index(drop=True), columns, dtypes)

        if self._batches:
            with open(self._dir / "batches.pickle", "rb") as spool:
                for rows in self._batches:
                    online = pickle.load(spool)
                    if not light:
                        online = _frame(online)
                    assert _length(online) == rows
                    frames = rows // n_on
                    yield chunk(online, frames)
                    frames_done += frames
        total = max((_length(df) for _, df in offline), default=0)
        while frames_done < total:  # offline estimators alone, or frames past the online ones'
            frames = min(self.batch_frames, total - frames_done)
            yield chunk(None, frames)
            frames_done += frames

    def _write(self, columns: list[str], dtypes: dict[str, object], part: Path | None) -> StreamedTable:
        digest = _ColumnDigest(columns, self._dir)
        comparison = _Comparison() if "err_x_c" in columns else None
        rows, rejected, diverged = 0, 0, set()
        writer = csv_file = None
        light = self._light
        try:
            for chunk in self._chunks(columns, dtypes):
                if light:
                    if not _length(chunk):
                        continue
                    if part is not None and self.output.suffix == ".parquet":
                        if writer is None:
                            import pyarrow.parquet as pq

                            schema = _LightTable.arrow_schema(chunk)
                            writer = pq.ParquetWriter(part, schema)
                        writer.write_table(_LightTable.arrow_table(chunk, schema))
                    elif part is not None:
                        if csv_file is None:
                            csv_file = open(part, "w", newline="", encoding="utf-8")  # noqa: SIM115 (closed below)
                        _LightTable.write_csv(chunk, csv_file, header=rows == 0)
                    digest.add(chunk)
                    if comparison is not None:
                        comparison.add_columns(chunk)
                    rows += _length(chunk)
                    if "rejected" in chunk:
                        rejected += int(chunk["rejected"].sum())
                    if "diverged" in chunk:
                        diverged.update(chunk["estimator"][chunk["diverged"].astype(bool)].tolist())
                    continue
                if not len(chunk):
                    continue
                if part is not None and self.output.suffix == ".parquet":
                    import pyarrow as pa
                    import pyarrow.parquet as pq

                    if writer is None:
                        table = pa.Table.from_pandas(chunk, preserve_index=False)
                        schema = table.schema
                        writer = pq.ParquetWriter(part, schema)
                    else:
                        table = pa.Table.from_pandas(chunk, schema=schema, preserve_index=False)
                    writer.write_table(table)
                elif part is not None:
                    if csv_file is None:
                        csv_file = open(part, "w", newline="", encoding="utf-8")  # noqa: SIM115 (closed below)
                    chunk.to_csv(csv_file, index=False, header=rows == 0, float_format="%.17g")
                digest.add(chunk)
                if comparison is not None:
                    comparison.add(chunk)
                rows += len(chunk)
                if "rejected" in chunk:
                    rejected += int(chunk["rejected"].sum())
                if "diverged" in chunk:
                    diverged.update(chunk.loc[chunk["diverged"], "estimator"].unique())
        finally:
            if writer is not None:
                writer.close()
            if csv_file is not None:
                csv_file.close()
        if part is not None and rows == 0:  # no rows: the file an empty table makes
            import pandas as pd

            from ridelog.replay.results import write_table_file

            write_table_file(pd.DataFrame(), part, self.output.suffix)
        totals = ResultsTotals(rows, tuple(sorted(diverged)), rejected) if rows else ResultsTotals()
        return StreamedTable(comparison.table() if comparison is not None else ComparisonFigures(), digest.hexdigest(),
                             totals, self.output)


@dataclass(frozen=True)
class StreamedTable:
    """What `StreamedResults.finish` gives: the comparison's figures, the digest and the totals of the
    results table, and the file written (None if none)."""

    figures: ComparisonFigures
    digest: str
    totals: ResultsTotals
    output: Path | None

    @property
    def comparison(self) -> pd.DataFrame:
        """The comparison table (`comparison_table` of the results table)."""
        return self.figures.frame()


class _ColumnDigest:
    """`results.digest` over a table given batch by batch: each column's bytes go to its own spool
    file, hashed column after column at the end."""

    def __init__(self, columns: list[str], folder: Path) -> None:
        self.columns = columns
        self.folder = folder / "digest"
        self.folder.mkdir(exist_ok=True)
        self.files = {}
        self.text: set[str] = set()
        self.started: set[str] = set()

    def add(self, chunk) -> None:
        for i, name in enumerate(self.columns):
            data, text = column_bytes(chunk[name])
            f = self.files.get(name)
            if f is None:
                f = self.files[name] = open(self.folder / f"{i}", "wb")  # noqa: SIM115 (closed in hexdigest)
            if text and name in self.started:
                f.write(b"\x00")
            self.started.add(name)
            f.write(data)

    def hexdigest(self) -> str:
        h = hashlib.sha256()
        h.update(",".join(self.columns).encode())
        for i, name in enumerate(self.columns):
            f = self.files.pop(name, None)
            if f is None:
                continue
            f.close()
            with open(self.folder / f"{i}", "rb") as data:
                while block := data.read(1 << 20):
                    h.update(block)
        return h.hexdigest()[:16]


def light_columns(rows: list[dict]) -> dict[str, np.ndarray] | None:
    """The rows as numpy columns, each in the dtype pandas infers for it (float64, int64, bool, or
    `TEXT` for str values, pandas' "str"), if every row has the same keys and each column's values are
    all of one of those kinds; else None (pandas makes the table)."""
    if not rows:
        return None
    keys = rows[0].keys()
    if any(row.keys() != keys for row in rows):
        return None
    out = {}
    for key in keys:
        values = [row[key] for row in rows]
        kinds = set(map(type, values))
        if kinds <= {float, np.float64}:
            out[key] = np.array(values, dtype=float)
        elif kinds <= {bool, np.bool_}:
            out[key] = np.array(values, dtype=bool)
        elif kinds <= {int, np.int64}:
            try:
                out[key] = np.array(values, dtype=np.int64)
            except OverflowError:
                return None
        elif kinds == {str}:
            out[key] = np.array(values, dtype=object)
        else:
            return None
    return out


def _length(batch) -> int:
    return len(next(iter(batch.values()))) if isinstance(batch, dict) and batch else len(batch)


def _frame(batch) -> pd.DataFrame:
    """A batch as the DataFrame pandas makes of its rows."""
    if not isinstance(batch, dict):
        return batch
    import pandas as pd

    return pd.DataFrame(batch)


def _pandas_text_dtype():
    import pandas as pd

    return pd.Series(["text"]).dtype


def _whole_light_dtype(dtypes: list, missing: bool):
    """`_whole_dtype` of numpy columns: None where the whole column is no numpy dtype (pandas then)."""
    if not dtypes:
        return _FLOAT
    first = dtypes[0]
    if all(d == first for d in dtypes) and not missing:
        return first
    if all(d in (_FLOAT, _INT) for d in dtypes):
        return _FLOAT
    return None


def _light_chunk(online: dict | None, offline: list[tuple[int, dict]], frames_done: int, frames: int, n: int,
                 online_places: list[int], columns: list[str], dtypes: dict[str, np.dtype]) -> dict[str, np.ndarray]:
    """`StreamedResults._chunks`' chunk of numpy columns: the online rows with the offline ones in their
    places, every column in the whole table's dtype (NaN where a part lacks it)."""
    parts, places = [], []
    f = np.arange(frames_done, frames_done + frames)
    if online is not None:
        parts.append(online)
        places.append(((f * n)[:, None] + np.array(online_places)[None, :]).reshape(-1))
    for k, cols in offline:
        part = {name: col[frames_done : frames_done + frames] for name, col in cols.items()}
        parts.append(part)
        places.append(f[: _length(part)] * n + k)
    order = np.argsort(np.concatenate(places), kind="stable") if len(parts) > 1 else None
    out = {}
    for name in columns:
        want = dtypes[name]
        pieces = [p[name].astype(want, copy=False) if name in p else np.full(_length(p), np.nan) for p in parts]
        col = pieces[0] if len(pieces) == 1 else np.concatenate(pieces)
        out[name] = col if order is None else col[order]
    return out


class _LightTable:
    """A chunk of numpy columns written as pandas writes the DataFrame of the same columns."""

    #: pandas' metadata entry of each dtype: (pandas_type, numpy_type)
    PANDAS_TYPES = {_FLOAT: ("float64", "float64"), _INT: ("int64", "int64"), _BOOL: ("bool", "bool"),
                    TEXT: ("object", "str")}

    @classmethod
    def arrow_schema(cls, chunk: dict[str, np.ndarray]):
        """The schema `pyarrow.Table.from_pandas(df, preserve_index=False)` gives, its pandas metadata too."""
        import importlib.metadata

        import pyarrow as pa

        types = {_FLOAT: pa.float64(), _INT: pa.int64(), _BOOL: pa.bool_(), TEXT: pa.large_string()}
        columns = [{"name": name, "field_name": name, "pandas_type": cls.PANDAS_TYPES[col.dtype][0],
                    "numpy_type": cls.PANDAS_TYPES[col.dtype][1], "metadata": None} for name, col in chunk.items()]
        pandas = {"index_columns": [], "column_indexes": [], "columns": columns, "attributes": {},
                  "creator": {"library": "pyarrow", "version": pa.__version__},
                  "pandas_version": importlib.metadata.version("pandas")}
        return pa.schema([pa.field(name, types[col.dtype]) for name, col in chunk.items()],
                         metadata={b"pandas": json.dumps(pandas).encode("utf8")})

    @staticmethod
    def arrow_table(chunk: dict[str, np.ndarray], schema):
        """The chunk as from_pandas makes it (NaN floats are nulls), the arrays built from their buffers
        (``pyarrow.array`` would import pandas to look for pandas objects)."""
        import pyarrow as pa

        arrays = []
        for col, arrow_field in zip(chunk.values(), schema):
            n, validity, nulls = len(col), None, 0
            if col.dtype == TEXT:
                data = [text.encode("utf-8") for text in col.tolist()]
                offsets = np.zeros(n + 1, dtype=np.int64)
                np.cumsum([len(b) for b in data], out=offsets[1:])
                buffers = [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(data))]
            elif col.dtype == _BOOL:
                buffers = [None, pa.py_buffer(np.packbits(col, bitorder="little"))]
            else:
                if col.dtype == _FLOAT and (missing := np.isnan(col)).any():
                    validity, nulls = pa.py_buffer(np.packbits(~missing, bitorder="little")), int(missing.sum())
                buffers = [validity, pa.py_buffer(np.ascontiguousarray(col))]
            arrays.append(pa.Array.from_buffers(arrow_field.type, n, buffers, null_count=nulls))
        return pa.Table.from_arrays(arrays, schema=schema)

    @staticmethod
    def write_csv(chunk: dict[str, np.ndarray], file, header: bool) -> None:
        """``DataFrame.to_csv(file, index=False, header=header, float_format="%.17g")``."""
        writer = csv.writer(file, lineterminator="\n", quoting=csv.QUOTE_MINIMAL)
        if header:
            writer.writerow(list(chunk))
        texts = []
        for col in chunk.values():
            if col.dtype == _FLOAT:
                texts.append([f"{v:.17g}" if v == v else "" for v in col.tolist()])  # "%.17g", NaN empty
            else:
                texts.append(col.tolist())  # ints, True/False and text as str() writes them
        writer.writerows(zip(*texts))


def _whole_dtype(dtypes: list, missing: bool):
    """The dtype pandas infers for a column from all its values, given its dtype in each batch and
    whether some batch lacks it (values missing: NaN)."""
    import pandas as pd

    if not dtypes:
        return np.dtype(float)
    first = dtypes[0]
    if all(d == first for d in dtypes) and not missing:
        return first
    if all(pd.api.types.is_numeric_dtype(d) and not pd.api.types.is_bool_dtype(d) for d in dtypes):
        return np.dtype(float)
    if all(isinstance(d, pd.StringDtype) and d == first for d in dtypes):
        return first  # missing text is NaN, in the same dtype
    return np.dtype(object)


def _conform(chunk: pd.DataFrame, columns: list[str], dtypes: dict[str, object]) -> pd.DataFrame:
    """The chunk with the whole table's columns, in order, each in the whole table's dtype."""
    import pandas as pd

    out = {}
    n = len(chunk)
    for name in columns:
        want = dtypes[name]
        if name in chunk.columns:
            col = chunk[name]
            out[name] = col if col.dtype == want else col.astype(want)
        else:
            out[name] = pd.Series(np.full(n, np.nan), index=chunk.index).astype(want)
    return pd.DataFrame(out, index=chunk.index)


__all__ = ["BATCH_FRAMES", "ResultsSink", "ResultsTotals", "StreamedResults", "StreamedTable"]
