"""Results streamed out of a replay in bounded batches: the file, the comparison table and the digest
computed as the rows come, never the whole table in memory (docs/replay.md, "Streamed results").

The engine (`replay_log(..., results=sink)`) begins the sink with the estimators and the log's summary,
from which the table's schema is declared (`replay.results.schema.ResultsSchema`: its columns, in order, and
their dtypes), then hands it the online estimators' rows every `batch_frames` frames, frame by frame,
the estimators in order within a frame, and the offline estimators' rows (smoothers: they revise every
frame in `finish()`) once, at the end. Each batch becomes the schema's numpy columns (a chunk).

Without offline estimators a chunk is final as it comes: it is written at once, a Parquet row group
or CSV lines to `<output>.part` (`table_parts.TableFile`), and added to the digest (each column's bytes
appended to its own spool file: the digest hashes the table column after column), the comparison's
numbers (a few floats per frame and estimator) and the totals. With offline estimators the online
chunks are spooled as an Arrow IPC stream (floats as they are, NaN bits too) and read back one at a
time in `finish()`, the offline rows put in their places, then written as above. Memory: a chunk, the
comparison's floats, and the offline estimators' rows.

`commit` renames `<output>.part` into place; `discard` (a failed or interrupted replay) removes it and
the spools, leaving an existing output as it was.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ridelog.errors import RidelogFailure, UsageError
from ridelog.outputs import write_reason
from ridelog.replay.results.parts import ColumnDigest, Comparison, TableFile, Totals, chunk_length
from ridelog.replay.results.schema import ResultsSchema
from ridelog.replay.results.table import ComparisonFigures
from ridelog.replay.sinks import ResultsSink

if TYPE_CHECKING:
    import pandas as pd

    from ridelog.estimator.base import Estimator
    from ridelog.replay.logfile import LogSummary
    from ridelog.replay.results.rows import RowColumns

#: Frames per batch the engine hands a streaming sink by default (a Parquet row group each).
BATCH_FRAMES = 1000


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


class StreamedResults(ResultsSink):
    """A `ResultsSink` writing the results to `output` (.parquet or .csv, through `<output>.part`,
    renamed by `commit`), or to no file; `finish` gives the comparison table, the digest and the totals
    of the table `results_frame` makes of the same rows. The spools go to `spool_dir` (default: the
    output's folder, else the system's temporary folder)."""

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
        self.schema = ResultsSchema(())
        self._online: list[int] = []  # the places of the online estimators among the estimators
        self._dir: Path | None = None  # the spool folder, made when first needed
        self._spool: _ChunkSpool | None = None  # the online chunks, with offline estimators
        self._offline: dict[str, dict[str, np.ndarray]] = {}  # name -> its rows as the table's columns
        self._file: TableFile | None = None
        self._digest: ColumnDigest | None = None
        self._comparison: Comparison | None = None
        self._totals = Totals()

    # -- ResultsSink ---------------------------------------------------------------------------
    def begin(self, estimators: list[Estimator], summary: LogSummary) -> None:
        self.declare(ResultsSchema.of(estimators, summary))

    def declare(self, schema: ResultsSchema) -> None:
        """Take rows of this schema (what `begin` declares from the estimators and the log)."""
        self.schema = schema
        self._online = [i for i, name in enumerate(schema.estimators) if name not in schema.offline]
        self._comparison = Comparison() if "err_x_c" in schema.names else None

    def rows(self, rows: list[dict]) -> None:
        if rows:
            self._online_chunk(self.schema.conform(rows))

    def columns(self, rows: RowColumns) -> None:
        """`rows` of a batch given as numpy columns (the built-in estimators' rows)."""
        if len(rows):
            self._online_chunk(self.schema.conform_columns(rows.columns))

    def offline_rows(self, name: str, rows: list[dict]) -> None:
        self._offline[name] = self.schema.conform(rows)

    def _online_chunk(self, chunk: dict[str, np.ndarray]) -> None:
        if not self.schema.offline:
            self._emit(chunk)
            return
        if self._spool is None:
            self._spool = _ChunkSpool(self._folder() / "online.arrows", self.schema)
        self._spooling(self._spool.add, chunk)

    # -- the table, chunk by chunk ---------------------------------------------------------------
    def _emit(self, chunk: dict[str, np.ndarray]) -> None:
        """A chunk of the final table: to the file, the digest, the comparison and the totals."""
        if not chunk_length(chunk):
            return
        if self.output is not None:
            if self._file is None:
                self._file = self._writing(self._open_file)
            self._writing(self._file.write, chunk)
        if self._digest is None:
            self._digest = self._spooling(ColumnDigest, self.schema.names, self._folder())
        self._spooling(self._digest.add, chunk)
        if self._comparison is not None:
            self._comparison.add(chunk)
        self._totals.add(chunk)

    def _open_file(self) -> TableFile:
        part = self._part()
        part.parent.mkdir(parents=True, exist_ok=True)
        return TableFile(part, self.output.suffix, self.schema)

    def _folder(self) -> Path:
        if self._dir is None:
            if self._spool_dir is not None:  # the output's folder may be one still to make
                self._spooling(self._spool_dir.mkdir, parents=True, exist_ok=True)
            self._dir = Path(self._spooling(tempfile.mkdtemp, prefix=".ridelog-results-", dir=self._spool_dir))
        return self._dir

    def _spooling(self, call, *args, **kwargs):
        """`call(...)`, an OSError of the spools as a one-line failure (after removing what was written)."""
        try:
            return call(*args, **kwargs)
        except OSError as exc:
            self.discard()
            raise RidelogFailure(f"{self._spool_dir or tempfile.gettempdir()}: cannot spool results: "
                                 f"{exc.strerror or exc}") from None

    def _writing(self, call, *args):
        """`call(...)`, an OSError of the output as a one-line failure naming it (never `<output>.part`)."""
        try:
            return call(*args)
        except OSError as exc:
            self.discard()
            raise RidelogFailure(f"{self.output}: cannot write results: {write_reason(exc, self._part(), self.output)}") from None

    # -- the end -------------------------------------------------------------------------------
    def finish(self) -> StreamedTable:
        """Write the rest of the table to `<output>.part` (`commit` puts it in place, `discard` removes
        it), and give its comparison table, digest and totals."""
        try:
            if self._spool is not None or self._offline:
                self._spooling(self._emit_merged)  # an OSError here: reading the spool back
            if self.output is not None:
                if self._file is None:
                    self._file = self._writing(self._open_file)
                self._writing(self._file.close)
            text = self._spooling(self._digest.hexdigest) if self._digest is not None else ColumnDigest.EMPTY
        finally:
            self._remove_spools()
        totals = self._totals
        figures = self._comparison.figures() if self._comparison is not None else ComparisonFigures()
        summary = ResultsTotals(totals.rows, tuple(sorted(totals.diverged)), totals.rejected) if totals.rows else ResultsTotals()
        return StreamedTable(figures, text, summary, self.output)

    def _emit_merged(self) -> None:
        for chunk in self._merged():
            self._emit(chunk)

    def _merged(self):
        """The whole table, chunk by chunk: each online chunk with the offline rows of its frames in
        their places (frame by frame, the estimators in order), then the frames past the online ones."""
        n, n_online = len(self.schema.estimators), len(self._online)
        offline = [(self.schema.estimators.index(name), cols) for name, cols in self._offline.items()]
        done = 0
        for online in self._spool.chunks() if self._spool is not None else ():
            frames = chunk_length(online) // n_online
            yield _placed(online, offline, range(done, done + frames), n, self._online, self.schema.names)
            done += frames
        total = max((chunk_length(cols) for _, cols in offline), default=0)
        while done < total:  # offline estimators alone, or frames past the online ones'
            frames = min(self.batch_frames, total - done)
            yield _placed(None, offline, range(done, done + frames), n, self._online, self.schema.names)
            done += frames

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
        if self._file is not None:
            self._file.abandon()
        self._remove_spools()
        part = self._part()
        if part is not None and part.is_file():
            part.unlink()

    def _part(self) -> Path | None:
        return self.output.with_name(self.output.name + ".part") if self.output is not None else None

    def _remove_spools(self) -> None:
        if self._digest is not None:
            self._digest.close()
        if self._spool is not None:
            self._spool.close()
        if self._dir is not None:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._dir = None


class _ChunkSpool:
    """Chunks kept on disk until the end: an Arrow IPC stream of the schema's columns, the floats as they
    are (no nulls: NaN bits kept), read back one chunk at a time."""

    def __init__(self, path: Path, schema: ResultsSchema) -> None:
        self.path, self.schema = path, schema
        self._arrow = schema.arrow_schema(pandas_metadata=False)
        self._file = self._writer = None

    def add(self, chunk: dict[str, np.ndarray]) -> None:
        import pyarrow as pa

        if self._writer is None:
            self._file = pa.OSFile(str(self.path), "wb")
            self._writer = pa.ipc.new_stream(self._file, self._arrow)
        self._writer.write_batch(self.schema.arrow_batch(chunk, self._arrow, nulls=False))

    def chunks(self):
        import pyarrow as pa

        self.close()
        if not self.path.is_file():
            return
        with pa.OSFile(str(self.path), "rb") as source:
            for batch in pa.ipc.open_stream(source):
                yield {name: batch.column(i).to_numpy(zero_copy_only=False) for i, name in enumerate(self.schema.names)}

    def close(self) -> None:
        writer, f, self._writer, self._file = self._writer, self._file, None, None
        try:
            if writer is not None:
                writer.close()
        finally:
            if f is not None:
                f.close()


def _placed(online: dict[str, np.ndarray] | None, offline: list[tuple[int, dict[str, np.ndarray]]], frames: range,
            n: int, online_places: list[int], names: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The rows of these frames: the online ones (if any) and each offline estimator's (at its place k
    among the n estimators), in the table's order (row f * n + place)."""
    f = np.arange(frames.start, frames.stop)
    parts, places = [], []
    if online is not None:
        parts.append(online)
        places.append(((f * n)[:, None] + np.array(online_places)[None, :]).reshape(-1))
    for k, cols in offline:
        part = {name: col[frames.start : frames.stop] for name, col in cols.items()}
        parts.append(part)
        places.append(f[: chunk_length(part)] * n + k)
    if len(parts) == 1:
        return parts[0]
    order = np.argsort(np.concatenate(places), kind="stable")
    return {name: np.concatenate([p[name] for p in parts])[order] for name in names}


__all__ = ["BATCH_FRAMES", "ResultsSink", "ResultsTotals", "StreamedResults", "StreamedTable"]
