"""What `StreamedResults` makes of the results table chunk by chunk (numpy columns in the declared
schema, `replay.results.schema`): the file, the digest, the comparison's numbers and the totals.

- `TableFile`: Parquet, a row group a chunk through `pyarrow.parquet.ParquetWriter` (the Arrow schema and
  pandas metadata `DataFrame.to_parquet` writes for the declared dtypes, NaN floats as nulls), or CSV,
  the chunk's lines as pandas' ``to_csv`` writes them (the header once).
- `ColumnDigest`: `results.digest` over the chunks: each column's bytes appended to its own spool file,
  hashed column after column at the end.
- `Comparison`: the frame times and errors `comparison_table` needs, bit for bit.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ridelog.replay.results.table import ComparisonFigures, column_bytes, comparison_figures
from ridelog.vehicle.halfcar import BODY_STATE

if TYPE_CHECKING:
    from ridelog.replay.results.schema import ResultsSchema

_ERRORS = tuple(f"err_{state}" for state in BODY_STATE)


def chunk_length(chunk: dict[str, np.ndarray]) -> int:
    return len(next(iter(chunk.values()))) if chunk else 0


class TableFile:
    """The table written to `path` (.parquet or .csv: `suffix`) chunk by chunk, opened by the first."""

    def __init__(self, path: Path, suffix: str, schema: ResultsSchema) -> None:
        self.path, self.suffix, self.schema = path, suffix, schema
        self.rows = 0
        self._parquet = self._csv = self._arrow_schema = None

    def write(self, chunk: dict[str, np.ndarray]) -> None:
        if self.suffix == ".parquet":
            import pyarrow as pa
            import pyarrow.parquet as pq

            if self._parquet is None:
                self._arrow_schema = self.schema.arrow_schema()
                self._parquet = pq.ParquetWriter(self.path, self._arrow_schema)
            batch = self.schema.arrow_batch(chunk, self._arrow_schema, nulls=True)
            self._parquet.write_table(pa.Table.from_batches([batch]))
        else:
            if self._csv is None:
                self._csv = open(self.path, "w", newline="", encoding="utf-8")  # noqa: SIM115 (closed in close)
            self.schema.frame(chunk).to_csv(self._csv, index=False, header=self.rows == 0, float_format="%.17g")
        self.rows += chunk_length(chunk)

    def close(self) -> None:
        """Close the file; with no rows written, write the file an empty table makes (`results_frame([])`'s)."""
        self._close_writers()
        if self.rows == 0:
            import pandas as pd

            from ridelog.replay.results.table import write_table_file

            write_table_file(pd.DataFrame(), self.path, self.suffix)

    def _close_writers(self) -> None:
        parquet, csv_file, self._parquet, self._csv = self._parquet, self._csv, None, None
        try:
            if parquet is not None:
                parquet.close()
        finally:
            if csv_file is not None:
                csv_file.close()

    def abandon(self) -> None:
        """Close the file, written or not (the caller removes it)."""
        try:
            self._close_writers()
        except OSError:
            pass


class ColumnDigest:
    """`results.digest` of a table given chunk by chunk: each column's bytes go to its own file in
    `folder`, hashed column after column at the end (text parts joined by a NUL, as `column_bytes` says)."""

    #: The digest of a table with no rows: that of `results_frame([])`, which has no columns either.
    EMPTY = hashlib.sha256(b"").hexdigest()[:16]

    def __init__(self, columns: tuple[str, ...], folder: Path) -> None:
        self.columns = columns
        self.folder = folder / "digest"
        self.folder.mkdir(exist_ok=True)
        self.files: dict[str, object] = {}
        self.started: set[str] = set()

    def add(self, chunk: dict[str, np.ndarray]) -> None:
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
        self.close()
        for i, name in enumerate(self.columns):
            if name not in self.started:
                continue
            with open(self.folder / f"{i}", "rb") as data:
                while block := data.read(1 << 20):
                    h.update(block)
        return h.hexdigest()[:16]

    def close(self) -> None:
        files, self.files = self.files, {}
        for f in files.values():
            f.close()


@dataclass
class Comparison:
    """The frame times and errors of each estimator, for `comparison_table`'s numbers bit for bit
    (copies: a view would keep the chunk's whole block of floats alive)."""

    times: list[np.ndarray] = field(default_factory=list)
    errors: dict[str, list[tuple[np.ndarray, np.ndarray]]] = field(default_factory=dict)

    def add(self, chunk: dict[str, np.ndarray]) -> None:
        t, names = chunk["t"], chunk["estimator"]
        self.times.append(np.unique(t))
        for name in dict.fromkeys(names.tolist()):  # in order of first appearance, as groupby(sort=False)
            pick = names == name
            self.errors.setdefault(name, []).append((t[pick], np.column_stack([chunk[c][pick] for c in _ERRORS])))

    def figures(self, steady_fraction: float = 0.5) -> ComparisonFigures:
        if not self.times:
            return ComparisonFigures()
        times = np.unique(np.concatenate(self.times))
        groups = []
        for name, parts in self.errors.items():
            t = np.concatenate([p[0] for p in parts])
            err = np.concatenate([p[1] for p in parts])
            groups.append((name, t, {state: err[:, i] for i, state in enumerate(BODY_STATE)}))
        return comparison_figures(groups, times, steady_fraction)


@dataclass
class Totals:
    """Rows, the estimators flagged as diverged, the landmark observations rejected, chunk by chunk."""

    rows: int = 0
    rejected: int = 0
    diverged: set[str] = field(default_factory=set)

    def add(self, chunk: dict[str, np.ndarray]) -> None:
        self.rows += chunk_length(chunk)
        if "rejected" in chunk:
            self.rejected += int(chunk["rejected"].sum())
        if "diverged" in chunk:
            self.diverged.update(chunk["estimator"][chunk["diverged"]].tolist())
