"""Results streamed in small batches (`replay.results.sink.StreamedResults`, `ridelog.replay_log(results=False)`)
give the file, the comparison table, the digest and the totals the table held in memory gives: with
the default estimators, with an offline one (a smoother: its rows come at the end, put back in their
places), with one reporting extra columns, as Parquet and as CSV; the engine hands over bounded batches."""

from __future__ import annotations

import pandas as pd
import pyarrow.parquet as pq
import pytest

import ridelog
from ridelog.api import DEFAULT_ESTIMATORS, IncompleteLog
from ridelog.estimator.config import load_settings
from ridelog.estimator.registry import make_estimator
from ridelog.logformat import topics as T
from ridelog.paths import ESTIMATOR_DIR
from ridelog.replay.engine import replay_log
from ridelog.replay.logfile import read_summary
from ridelog.replay.results.schema import BOOL, FLOAT, INT, NUMPY_DTYPES, ROW_COLUMNS, TEXT, ResultsSchema, SchemaError
from ridelog.replay.results.sink import ResultsTotals, StreamedResults
from ridelog.replay.results.table import comparison_table, digest, results_frame, write_results
from tests.logtools import read_records, rewrite

ACCELEROMETER = ESTIMATOR_DIR / "accelerometer.toml"


def _same_as_in_memory(log, names, settings, tmp_path, batch_frames=7):
    held = ridelog.replay_log(log, names, settings=settings)
    for suffix in (".parquet", ".csv"):
        write_results(held.results, tmp_path / f"held{suffix}")
        run = ridelog.replay_log(log, names, settings=settings, output=tmp_path / f"streamed{suffix}", results=False,
                             batch_frames=batch_frames)
        assert run.results is None and run.output == tmp_path / f"streamed{suffix}"
        assert run.digest == held.digest == digest(held.results)
        pd.testing.assert_frame_equal(run.comparison, held.comparison, check_exact=True)
        assert run.totals == held.totals == ResultsTotals.of(held.results)
    assert (tmp_path / "streamed.csv").read_bytes() == (tmp_path / "held.csv").read_bytes()
    streamed, whole = pq.read_table(tmp_path / "streamed.parquet"), pq.read_table(tmp_path / "held.parquet")
    assert streamed.equals(whole) and streamed.schema.equals(whole.schema, check_metadata=True)
    assert pq.ParquetFile(tmp_path / "streamed.parquet").num_row_groups > 1  # written a batch at a time
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "streamed.parquet"), pd.read_parquet(tmp_path / "held.parquet"),
                                  check_exact=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["held.csv", "held.parquet", "streamed.csv", "streamed.parquet"]
    return held


def test_default_estimators_streamed_in_batches_of_7_frames(rough_log, tmp_path):
    held = _same_as_in_memory(rough_log, DEFAULT_ESTIMATORS, None, tmp_path)
    assert held.digest == "8c8680e865db08cb"


def test_bump_and_accelerometer_settings(bump_log, rough_log, tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    assert _same_as_in_memory(bump_log, DEFAULT_ESTIMATORS, None, tmp_path / "a", batch_frames=1).digest == "0c4a2cbdde2ad318"
    assert _same_as_in_memory(rough_log, DEFAULT_ESTIMATORS, ACCELEROMETER, tmp_path / "b").digest == "9450cdd7b9365be1"


@pytest.mark.slow
def test_an_offline_estimator_first_and_one_with_extra_columns(rough_log, tmp_path):
    """kinetic-smoother's rows come at the end, before the others' in every frame; kinetic-full adds
    columns only its rows have; kinetic-adaptive its parameters."""
    names = ["kinetic-smoother", "kinetic", "kinetic-full", "kinetic-adaptive"]
    held = _same_as_in_memory(rough_log, names, ACCELEROMETER, tmp_path)
    assert list(held.results["estimator"][:4]) == names and "err_x1" in held.results and "param_M_B" in held.results


def test_offline_estimator_alone(rough_log, tmp_path):
    _same_as_in_memory(rough_log, ["kinetic-smoother"], None, tmp_path, batch_frames=11)


def test_the_engine_hands_bounded_batches_and_keeps_no_rows(rough_log):
    settings = load_settings(ESTIMATOR_DIR / "rough-road.toml")

    class Spy(StreamedResults):
        def __init__(self):
            super().__init__(None, batch_frames=7)
            self.sizes, self.offline_sizes, self.as_columns = [], [], 0

        def rows(self, rows):
            self.sizes.append(len(rows))
            super().rows(rows)

        def columns(self, rows):
            self.sizes.append(len(rows))
            self.as_columns += 1
            super().columns(rows)

        def offline_rows(self, name, rows):
            self.offline_sizes.append((name, len(rows)))
            super().offline_rows(name, rows)

    names = ["kinetic", "kinetic-smoother", "direct"]
    spy = Spy()
    outcome = replay_log(rough_log, [make_estimator(n, settings) for n in names], settings, results=spy)
    assert outcome.rows == []
    assert set(spy.sizes[:-1]) == {7 * 2} and 0 < spy.sizes[-1] <= 7 * 2  # two online estimators, 7 frames a batch
    assert spy.as_columns == len(spy.sizes)  # the built-in estimators' rows, all as numpy columns
    frames = sum(spy.sizes) // 2
    assert spy.offline_sizes == [("kinetic-smoother", frames)]
    table = spy.finish()
    df = results_frame(replay_log(rough_log, [make_estimator(n, settings) for n in names], settings).rows)
    assert table.digest == digest(df) and table.totals.rows == len(df) == 3 * frames
    pd.testing.assert_frame_equal(table.comparison, comparison_table(df), check_exact=True)


#: A table of the kinds the schema declares, for the rows below.
SMALL = ResultsSchema((("t", FLOAT), ("estimator", TEXT), ("n", INT), ("ok", BOOL), ("x", FLOAT), ("late", FLOAT)), ("a", "b"))


def test_a_declared_schema_whatever_the_batches_hold(tmp_path):
    """Rows lacking a float column (NaN there, a column no row has all NaN); the columns and dtypes are
    the declared ones; the chunks written as they come, a row group each, none of them spooled."""
    frames = [
        [{"t": 0.0, "estimator": "a", "n": 1, "ok": True, "x": 0.5}, {"t": 0.0, "estimator": "b", "n": 2, "ok": False}],
        [{"t": 0.1, "estimator": "a", "n": 3, "ok": True}, {"t": 0.1, "estimator": "b", "n": 4, "ok": True, "x": -0.0}],
    ]
    whole = results_frame([row for frame in frames for row in frame], SMALL)
    assert list(whole.columns) == list(SMALL.names) and whole["late"].isna().all() and whole["x"].isna().sum() == 2
    assert [str(d) for d in whole.dtypes] == [dtype for _, dtype in SMALL.columns]
    for suffix in (".csv", ".parquet"):
        out = tmp_path / f"r{suffix}"
        sink = StreamedResults(out, batch_frames=1)
        sink.declare(SMALL)
        sink.rows(frames[0])
        assert out.with_name(out.name + ".part").is_file()  # written as it comes
        assert [p.name for p in tmp_path.glob(".ridelog-results-*/*")] == ["digest"]  # no rows spooled
        sink.rows(frames[1])
        table = sink.finish()
        sink.commit()
        assert table.digest == digest(whole) and table.comparison.empty
        write_results(whole, tmp_path / f"whole{suffix}")
        if suffix == ".csv":
            assert out.read_bytes() == (tmp_path / "whole.csv").read_bytes()
        else:
            assert pq.read_table(out).equals(pq.read_table(tmp_path / "whole.parquet"))
            assert pq.read_schema(out).equals(pq.read_schema(tmp_path / "whole.parquet"), check_metadata=True)
            assert pq.ParquetFile(out).num_row_groups == 2


def test_rows_that_do_not_fit_the_schema_are_an_error(tmp_path):
    sink = StreamedResults(None)
    sink.declare(SMALL)
    with pytest.raises(SchemaError, match="estimator a reports results columns it does not declare: extra"):
        sink.rows([{"t": 0.0, "estimator": "a", "n": 1, "ok": True, "extra": 1.0}])
    with pytest.raises(SchemaError, match="without their 'ok' column"):
        sink.rows([{"t": 0.0, "estimator": "a", "n": 1}])
    with pytest.raises(SchemaError, match="'n': values of another kind than its declared int64"):
        sink.rows([{"t": 0.0, "estimator": "a", "n": 1.5, "ok": True}])
    none = SMALL.conform([])  # an offline estimator with no rows
    assert [(name, col.dtype, len(col)) for name, col in none.items()] == [(n, NUMPY_DTYPES[d], 0) for n, d in SMALL.columns]
    sink.discard()
    assert list(tmp_path.iterdir()) == []


def test_values_of_every_kind_are_written_as_pandas_writes_their_table(tmp_path):
    """Floats (NaN, ±inf, -0.0, tiny, long), ints, booleans and text (commas, quotes, a line break),
    an offline estimator's rows put in their places from the spool (an Arrow IPC stream, NaN bits
    kept): the CSV bytes, the Parquet table and schema (pandas metadata) and the digest of pandas' table."""
    texts = ["kinetic", 'a "quoted", text', "plain", "line\nbreak"]
    values = [0.0, -0.0, float("nan"), float("inf"), -float("inf"), 1e-300, 123456789.123456789, -float("nan")]
    rows = [{"t": 0.1 * (i // 2), "estimator": "ab"[i % 2], "n": i - 2, "ok": i % 3 == 0, "x": v, "late": 1 / 3 * i}
            for i, v in enumerate(values)]
    for i, row in enumerate(rows):
        row["estimator"] += texts[i % 4] if row["estimator"] == "a" else ""
    schema = ResultsSchema(SMALL.columns, ("a", "b"), offline=("b",))
    whole = pd.DataFrame(rows)
    for suffix in (".csv", ".parquet"):
        out = tmp_path / f"r{suffix}"
        sink = StreamedResults(out, batch_frames=1, spool_dir=tmp_path / "spool")
        sink.declare(schema)
        for frame in range(len(rows) // 2):
            sink.rows([rows[2 * frame]])
        assert [p.name for p in (tmp_path / "spool").glob("*/*")] == ["online.arrows"]
        sink.offline_rows("b", rows[1::2])
        table = sink.finish()
        sink.commit()
        assert table.digest == digest(whole) and table.totals.rows == len(rows)
        write_results(whole, tmp_path / f"pandas{suffix}")
        if suffix == ".csv":
            assert out.read_bytes() == (tmp_path / "pandas.csv").read_bytes()
        else:
            ours, theirs = pq.read_table(out), pq.read_table(tmp_path / "pandas.parquet")
            assert ours.equals(theirs) and ours.schema.equals(theirs.schema, check_metadata=True)
            assert ours["x"].null_count == 2 and pq.ParquetFile(out).num_row_groups == len(rows) // 2
    assert list((tmp_path / "spool").iterdir()) == []


def test_the_schema_is_declared_from_the_estimators_and_the_log(rough_log, tmp_path):
    """The columns and dtypes `ResultsSchema.of` declares before the replay are those of the table
    pandas makes of the rows: with the truth, without it (kinetic-full's biases still from the run
    metadata), and with the truth only from the fifth frame on (the inferred order differs there: the
    schema gives the table the streamed one is)."""
    settings = load_settings(ACCELEROMETER)
    names = ["kinetic-smoother", "kinetic", "kinetic-full"]
    t_late = read_summary(rough_log).start_ns + 450_000_000
    truth = next(cid for cid, c in read_records(rough_log).channels.items() if c.topic == T.TRUTH_STATE.topic)
    logs = {"truth": rough_log,
            "none": rewrite(rough_log, tmp_path / "none.mcap", drop_topics=(T.TRUTH_STATE.topic, T.TRUTH_ROAD.topic)),
            "late": rewrite(rough_log, tmp_path / "late.mcap",
                            messages=lambda ms: [m for m in ms if m.channel_id != truth or m.log_time >= t_late])}
    for kind, log in logs.items():
        estimators = [make_estimator(n, settings) for n in names]
        schema = ResultsSchema.of(estimators, read_summary(log))
        rows = replay_log(log, estimators, settings).rows
        inferred, declared = results_frame(rows), results_frame(rows, schema)
        assert list(declared.columns) == list(schema.names)
        assert [str(d) for d in declared.dtypes] == [dtype for _, dtype in schema.columns]
        assert ("err_x_c" in schema.names) == (kind != "none") and "true_bias_front" in schema.names
        if kind == "late":
            assert list(inferred.columns) != list(declared.columns)
            pd.testing.assert_frame_equal(inferred[list(declared.columns)], declared, check_exact=True)
        else:
            pd.testing.assert_frame_equal(inferred, declared, check_exact=True)
        sink = StreamedResults(tmp_path / f"{kind}.parquet", batch_frames=7)
        replay_log(log, [make_estimator(n, settings) for n in names], settings, results=sink)
        table = sink.finish()
        sink.commit()
        assert table.digest == digest(declared) and table.comparison.empty == (kind == "none")
        pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / f"{kind}.parquet"), declared, check_exact=True)


def test_no_rows_and_a_failed_strict_replay_leave_nothing(rough_log, tmp_path):
    sink = StreamedResults(tmp_path / "empty.parquet")
    sink.declare(ResultsSchema(ROW_COLUMNS, ("a",)))
    table = sink.finish()
    sink.commit()
    assert table.digest == digest(results_frame([])) and table.totals == ResultsTotals()
    data = rough_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    (tmp_path / "keep.csv").write_text("the user's file\n")
    with pytest.raises(IncompleteLog, match="incomplete log") as caught:
        ridelog.replay_log(cut, "kinetic", settings=ESTIMATOR_DIR / "rough-road.toml", output=tmp_path / "keep.csv",
                       results=False, strict=True)
    assert not caught.value.outcome.status.complete
    assert (tmp_path / "keep.csv").read_text() == "the user's file\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.mcap", "empty.parquet", "keep.csv"]
