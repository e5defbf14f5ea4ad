"""Results streamed in small batches (`replay.results_sink.StreamedResults`, `ridelog.replay(results=False)`)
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
from ridelog.paths import ESTIMATOR_DIR
from ridelog.replay.engine import replay_log
from ridelog.replay.results import comparison_table, digest, results_frame, write_results
from ridelog.replay.results_sink import ResultsTotals, StreamedResults

ACCELEROMETER = ESTIMATOR_DIR / "accelerometer.toml"


def _same_as_in_memory(log, names, settings, tmp_path, batch_frames=7):
    held = ridelog.replay(log, names, settings=settings)
    for suffix in (".parquet", ".csv"):
        write_results(held.results, tmp_path / f"held{suffix}")
        run = ridelog.replay(log, names, settings=settings, output=tmp_path / f"streamed{suffix}", results=False,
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


def test_columns_and_dtypes_that_change_between_batches(tmp_path):
    """Columns that appear late, ints and booleans missing from some rows, text missing: the columns'
    order and dtypes are those of the whole table, whatever the batches held."""
    frames = [
        [{"t": 0.0, "estimator": "a", "n": 1, "ok": True}, {"t": 0.0, "estimator": "b", "n": 2, "ok": False}],
        [{"t": 0.1, "estimator": "a", "n": 3, "extra": 0.5, "ok": True}, {"t": 0.1, "estimator": "b", "ok": True}],
        [{"t": 0.2, "estimator": "a", "n": 4, "note": "x", "ok": True}, {"t": 0.2, "estimator": "b", "n": 5, "ok": True}],
    ]
    rows = [row for frame in frames for row in frame]
    whole = results_frame(rows)
    for suffix in (".csv", ".parquet"):
        out = tmp_path / f"r{suffix}"
        sink = StreamedResults(out, batch_frames=1)
        sink.begin(["a", "b"], [])
        for frame in frames:
            sink.rows(frame)
        table = sink.finish()
        sink.commit()
        assert table.digest == digest(whole) and table.comparison.empty
        if suffix == ".csv":
            write_results(whole, tmp_path / "whole.csv")
            assert out.read_bytes() == (tmp_path / "whole.csv").read_bytes()
        else:
            read = pd.read_parquet(out)
            assert list(read.columns) == list(whole.columns) == ["t", "estimator", "n", "ok", "extra", "note"]
            assert pq.ParquetFile(out).num_row_groups == 3


def test_no_rows_and_a_failed_strict_replay_leave_nothing(rough_log, tmp_path):
    sink = StreamedResults(tmp_path / "empty.parquet")
    sink.begin(["a"], [])
    table = sink.finish()
    sink.commit()
    assert table.digest == digest(results_frame([])) and table.totals == ResultsTotals()
    data = rough_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    (tmp_path / "keep.csv").write_text("the user's file\n")
    with pytest.raises(IncompleteLog, match="incomplete log") as caught:
        ridelog.replay(cut, "kinetic", settings=ESTIMATOR_DIR / "rough-road.toml", output=tmp_path / "keep.csv",
                       results=False, strict=True)
    assert not caught.value.outcome.status.complete
    assert (tmp_path / "keep.csv").read_text() == "the user's file\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.mcap", "empty.parquet", "keep.csv"]
