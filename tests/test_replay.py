"""The replay engine end to end: convergence, comparisons, determinism, ordering, bad input."""

from __future__ import annotations

import dataclasses
import random
import struct
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ridelog.errors import LogError
from ridelog.estimator.config import load_settings, settings_path_for
from ridelog.estimator.registry import DEFAULT_ESTIMATORS, make_estimator
from ridelog.logformat import messages as pb
from ridelog.logformat import topics as T
from ridelog.recorder.recorder import record
from ridelog.recorder.scenario import load_scenario
from ridelog.replay.engine import replay_log
from ridelog.replay.results.table import comparison_table, digest, results_frame
from tests.logtools import rewrite

ROOT = Path(__file__).resolve().parents[1]
BODY = ("x_c", "x_c_dot", "theta", "theta_dot")


def run(log: Path, names=DEFAULT_ESTIMATORS, settings=None, scenario=None):
    settings = settings or load_settings(settings_path_for(scenario or _scenario(log)))
    estimators = [make_estimator(n, settings) for n in names]
    outcome = replay_log(log, estimators, settings, progress=False)
    return results_frame(outcome.rows), outcome


def _scenario(log: Path) -> str:
    from ridelog.replay.logfile import read_summary

    return read_summary(log).metadata[T.RUN_METADATA]["scenario"]


def steady_rmse(df: pd.DataFrame, name: str) -> dict[str, float]:
    part = df[(df["estimator"] == name) & (df["t"] >= df["t"].max() / 2)]
    return {s: float(np.sqrt(np.mean(part[f"err_{s}"] ** 2))) for s in (*BODY, "v")}


@pytest.fixture(scope="module")
def eval_logs(tmp_path_factory):
    """Evaluation logs: seeds other than the tuning seeds (1001-1006)."""
    d = tmp_path_factory.mktemp("eval")
    logs = {}
    for name in ("bump", "rough-road"):
        logs[name] = [record(load_scenario(name, seed=s), d / f"{name}-{s}.mcap", progress=False).path for s in (11, 12, 13)]
    return logs


@pytest.mark.parametrize("scenario", ["bump", "rough-road"])
def test_kinetic_filter_converges_within_its_own_two_sigma(scenario, eval_logs):
    for log in eval_logs[scenario]:
        df, _ = run(log, ("kinetic",))
        late = df[df["t"] >= 0.5]
        for s in (*BODY, "v"):
            inside = np.mean(np.abs(late[f"err_{s}"]) <= 2 * late[f"sd_{s}"])
            assert inside >= 0.8, f"{log.name} {s}: only {inside:.0%} of frames inside 2σ"
        assert not df["diverged"].any()
        assert (df["iterations"] >= 1).all() and (df["landmarks"] == 4).all()


def test_rough_road_kinetic_beats_kinematic_and_direct(eval_logs):
    for log in eval_logs["rough-road"]:
        df, _ = run(log)
        kinetic, kinematic, direct = (steady_rmse(df, n) for n in DEFAULT_ESTIMATORS)
        for s in ("x_c_dot", "theta_dot"):
            assert kinetic[s] < kinematic[s], (log.name, s, kinetic[s], kinematic[s])
        for s in (*BODY, "v"):
            assert kinetic[s] < direct[s], (log.name, s, kinetic[s], direct[s])


def test_rough_road_with_accelerometer_wheel_motion(eval_logs):
    """x_w integrated from the accelerometers (drift-free integrator) still beats the kinematic model."""
    settings = load_settings(ROOT / "data/estimators/accelerometer.toml")
    assert settings.wheel_motion.source == "accelerometer"
    for log in eval_logs["rough-road"]:
        df, outcome = run(log, ("kinetic", "kinematic"), settings)
        kinetic, kinematic = steady_rmse(df, "kinetic"), steady_rmse(df, "kinematic")
        for s in ("x_c_dot", "theta_dot"):
            assert kinetic[s] < kinematic[s], (log.name, s, kinetic[s], kinematic[s])
        assert outcome.counts[T.WHEEL_FRONT_ACCEL.topic] == 2500


def test_results_table_columns_and_truth(rough_log):
    df, _ = run(rough_log)
    assert set(df["estimator"]) == set(DEFAULT_ESTIMATORS)
    assert len(df) == 3 * 50
    for col in ("t", "x_c", "sd_v", "nis", "iterations", "true_theta", "err_theta_dot", "diverged", "rejected"):
        assert col in df
    np.testing.assert_allclose(df["err_x_c"], df["x_c"] - df["true_x_c"])
    assert df.loc[df["estimator"] == "direct", "nis"].isna().all()
    table = comparison_table(df)
    assert ("kinetic", "steady") in table.index and ("rmse", "theta_dot") in table.columns


def test_replay_is_deterministic(rough_log):
    a, _ = run(rough_log)
    b, _ = run(rough_log)
    pd.testing.assert_frame_equal(a, b, check_exact=True)
    assert digest(a) == digest(b)


def test_order_of_channels_and_chunks_does_not_matter(rough_log, tmp_path):
    """Equal timestamps in any channel order, messages shuffled within overlapping chunks: the
    engine still sees log-time order and gives bit-identical results."""
    rng = random.Random(4)

    def shuffle(msgs):
        msgs = list(msgs)
        # reverse channel order at equal timestamps (camera before wheel samples, truth last)
        msgs.sort(key=lambda m: (m.log_time, -m.channel_id))
        # then shuffle within windows of 300 messages: chunks of 250 overlap in time
        out = []
        for i in range(0, len(msgs), 300):
            window = msgs[i : i + 300]
            rng.shuffle(window)
            out.extend(window)
        return out

    shuffled = rewrite(rough_log, tmp_path / "shuffled.mcap", messages=shuffle, flush_every=250)
    a, _ = run(rough_log)
    b, _ = run(shuffled, scenario="rough-road")
    pd.testing.assert_frame_equal(a, b, check_exact=True)


@pytest.mark.slow
def test_truncated_log_replays_what_is_readable(rough_log, tmp_path):
    data = rough_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    df, outcome = run(cut, scenario="rough-road")
    assert not outcome.status.complete and "cut short" in outcome.status.problem
    assert 0 < df["t"].max() < 2.45
    assert outcome.lost_seconds > 0.4
    res = _cli("replay", str(cut), "-o", str(tmp_path / "r.csv"), "--no-progress")
    assert res.returncode == 0 and "warning" in res.stderr and "lost" in res.stderr
    res = _cli("replay", str(cut), "-o", str(tmp_path / "r2.csv"), "--strict")
    assert res.returncode == LogError.exit_code and "incomplete" in res.stderr


@pytest.mark.slow
def test_corrupt_chunk_names_file_and_offset(rough_log, tmp_path):
    data = bytearray(rough_log.read_bytes())
    from mcap.reader import make_reader

    with open(rough_log, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[1]
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF  # inside the compressed records
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(LogError, match=r"bad.mcap: corrupt (chunk|data) at byte \d+"):
        run(bad, scenario="rough-road")
    res = _cli("replay", str(bad))
    assert res.returncode == LogError.exit_code and "Traceback" not in res.stderr and "corrupt" in res.stderr


def test_missing_channel_is_named(tmp_path):
    log = record(load_scenario("rough-road", ["wheel_state.enabled=false"], duration=0.5), tmp_path / "nows.mcap", progress=False).path
    settings = load_settings(settings_path_for("rough-road"))
    assert settings.wheel_motion.source == "wheel-state"
    with pytest.raises(LogError, match=r"missing channel /wheel/state"):
        run(log, settings=settings)
    no_cam = rewrite(log, tmp_path / "nocam.mcap", drop_topics=(T.CAMERA_LANDMARKS.topic,))
    with pytest.raises(LogError, match=r"missing channel /camera/landmarks"):
        run(no_cam, settings=dataclasses.replace(settings, wheel_motion=dataclasses.replace(settings.wheel_motion, source="accelerometer")))


def test_unknown_schema_is_named(rough_log, tmp_path):
    renamed = rewrite(rough_log, tmp_path / "renamed.mcap", schema_name=lambda n: "acme.Frame" if n == "ridelog.LandmarkFrame" else n)
    with pytest.raises(LogError, match=r"/camera/landmarks has schema 'acme.Frame'"):
        run(renamed, scenario="rough-road")


def test_nan_measurements_are_rejected_and_counted(rough_log, tmp_path):
    nan = struct.pack("<d", float("nan"))

    def poison(topic, m):
        if topic == T.WHEEL_STATE.topic and m.sequence % 100 == 7:
            return pb.WheelState(x1=float("nan"), x1_dot=0.1, x2=0.0, x2_dot=float("inf")).SerializeToString()
        if topic == T.CAMERA_LANDMARKS.topic and m.sequence in (10, 20):
            frame = pb.LandmarkFrame.FromString(m.data)
            frame.observations[0].x = float("nan")
            return frame.SerializeToString()
        if topic == T.WHEEL_FRONT_ACCEL.topic and m.sequence == 5:
            return b"\x09" + nan
        return m.data

    poisoned = rewrite(rough_log, tmp_path / "nan.mcap", payload=poison)
    df, outcome = run(poisoned, scenario="rough-road")
    assert outcome.wheel_rejected == 25  # 2500 wheel-state samples, every 100th
    kinetic = df[df["estimator"] == "kinetic"]
    assert kinetic["rejected"].sum() == 2 and kinetic["landmarks"].min() == 3
    assert np.isfinite(kinetic[["x_c", "theta", "v"]].to_numpy()).all() and not kinetic["diverged"].any()
    settings = load_settings(ROOT / "data/estimators/accelerometer.toml")
    _, outcome = run(poisoned, ("kinetic",), settings)
    assert outcome.wheel_rejected == 1


@pytest.mark.slow
def test_diverging_filter_is_flagged_not_a_crash(rough_log, tmp_path):
    """Frames shifted by 50 pixels from frame 20 on: NIS explodes, the filter is flagged."""

    def shift(topic, m):
        if topic == T.CAMERA_LANDMARKS.topic and m.sequence >= 20:
            frame = pb.LandmarkFrame.FromString(m.data)
            for o in frame.observations:
                o.x += 0.05
            return frame.SerializeToString()
        return m.data

    shifted = rewrite(rough_log, tmp_path / "shifted.mcap", payload=shift)
    df, _ = run(shifted, ("kinetic",), scenario="rough-road")
    assert not df.loc[df["t"] < 0.95, "diverged"].any()
    assert df.loc[df["t"] > 1.2, "diverged"].all()
    res = _cli("replay", str(shifted), "--estimator", "kinetic", "-o", str(tmp_path / "s.csv"))
    assert res.returncode == 0 and "diverged: kinetic" in res.stdout


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "ridelog.cli", *args], capture_output=True, text=True, cwd=ROOT)


@pytest.mark.slow
def test_cli_replay_prints_table_and_writes_results(rough_log, tmp_path):
    out = tmp_path / "res.parquet"
    res = _cli("replay", str(rough_log), "-o", str(out), "--no-progress")
    assert res.returncode == 0, res.stderr
    for text in ("kinetic", "kinematic", "direct", "steady", "rmse x_c_dot", "results digest"):
        assert text in res.stdout
    df = pd.read_parquet(out)
    assert len(df) == 150
    first = res.stdout.split("results digest ")[1].strip()
    again = _cli("replay", str(rough_log), "-o", str(tmp_path / "res2.csv"), "--no-progress")
    assert again.stdout.split("results digest ")[1].strip() == first
    assert _cli("replay", str(rough_log), "--estimator", "nope").returncode == 2


# -- the engine's parts ------------------------------------------------------------------------
def test_a_run_of_frames_takes_the_samples_a_take_per_frame_would():
    """`Samples.split_at` and `WheelFeed.take_frames` (a run at once) give what one take per frame gives,
    bit for bit, with the integrators' state carried across the frames."""
    from ridelog.replay.buffers import SampleBuffer
    from ridelog.replay.wheel_feed import WheelFeed

    rng = np.random.default_rng(3)
    times = np.cumsum(rng.integers(1, 3, 400)).astype(np.int64) * 1_000_000
    accel = rng.normal(size=(400, 2))
    accel[17, 0] = np.nan  # a rejected sample
    frame_ns = [int(times[0]) - 1, 50_000_000, 50_000_000, 123_456_789, int(times[-1]) - 1]

    buffers = [SampleBuffer((2,)) for _ in range(2)]
    for buffer in buffers:
        buffer.extend(times, accel)
    one_by_one = [buffers[0].take_until(t) for t in frame_ns]
    for a, b in zip(one_by_one, buffers[1].take_until(max(frame_ns)).split_at(frame_ns)):
        assert np.array_equal(a.times, b.times) and np.array_equal(a.values, b.values, equal_nan=True)

    feeds = [WheelFeed("accelerometer", accelerations=True) for _ in range(2)]
    for feed in feeds:
        feed.start(corner_hz=0.5, dt=1e-3)
        feed.front.extend(times, accel[:, 0])
        feed.rear.extend(times, accel[:, 1])
    spans = [feeds[0].take_until(t) for t in frame_ns]
    run = feeds[1].take_frames(frame_ns)
    assert np.array_equal(run.accelerations.times / 1e9, np.concatenate([s.accel_t for s in run.spans]))
    for a, b in zip(spans, run.spans):
        assert np.array_equal(a.times, b.times) and np.array_equal(a.x_w, b.x_w, equal_nan=True)
        assert np.array_equal(a.accel, b.accel, equal_nan=True) and a.rejected == b.rejected
    assert run.spans[-1].rejected == 1


def test_undecodable_truth_fails_only_where_used():
    from ridelog.logformat.blocks import DecodedBlock
    from ridelog.replay.buffers import TruthBuffer

    buffer = TruthBuffer(2)
    buffer.extend(np.array([10, 20, 30], dtype=np.int64), DecodedBlock(np.arange(6.0).reshape(3, 2), {1: "bad"}), 0)
    assert buffer.at(5) is None
    found = buffer.at(15)
    assert found.log_ns == 10 and found.error is None and found.row.tolist() == [0.0, 1.0]
    assert buffer.at(25) == (20, None, "bad")


def test_encoded_truth_rows_are_what_the_decoded_buffer_finds():
    """`EncodedTruthBuffer.rows_at` (decoded at use, stacked) finds, frame by frame, what `TruthBuffer.at_each`
    (decoded when read) finds, across parts and with frames before the first truth and between rows."""
    from ridelog.logformat import messages as pb
    from ridelog.logformat.blocks import BlockDecoder
    from ridelog.logformat.encoding import DoubleMessageEncoder
    from ridelog.replay.buffers import EncodedTruthBuffer, TruthBuffer

    decoder = BlockDecoder(pb.TruthState)
    encoder = DoubleMessageEncoder(pb.TruthState)
    rng = np.random.default_rng(5)
    encoded, decoded = EncodedTruthBuffer(decoder), TruthBuffer(len(decoder.field_names))
    row = 0

    def extend(part):
        nonlocal row
        times = (np.arange(5) * 10 + 100 * part + 10).astype(np.int64)
        values = rng.normal(size=(5, len(decoder.field_names)))
        payloads = encoder.encode(values)
        data = np.frombuffer(b"".join(payloads), dtype=np.uint8)
        length = np.array([len(p) for p in payloads], dtype=np.int64)
        offset = np.concatenate(([0], np.cumsum(length)[:-1]))
        encoded.extend(times, data, offset, length)
        decoded.extend(times, decoder.decode(data, offset, length), row)
        row += 5

    for part in range(3):
        extend(part)
    for frame_ns in ([0, 5, 10, 25], [25, 99, 130, 131], [260, 400], "more", [405, 520, 521], [700, 705]):
        if frame_ns == "more":  # parts added after the first ones were used: the used ones let go
            for part in (4, 5, 6):
                extend(part)
            continue
        found = encoded.rows_at(frame_ns)
        expected = decoded.at_each(frame_ns)
        assert found.found.tolist() == [e is not None for e in expected] and not found.errors
        for k, e in enumerate(expected):
            if e is not None:
                assert found.log_ns[k] == e.log_ns and np.array_equal(found.values[k], e.row)
        assert [r is None for r in found.as_list()] == [e is None for e in expected]
    assert set(encoded.data) == {2, 3, 4, 5}  # from the part of the oldest row wanted when the last parts came


def test_channel_rows_are_the_blocks_rows_of():
    """The engine's grouping of a block's messages by channel is `MessageBlock.rows_of`'s (a sort)."""
    from ridelog.replay.frame_order import channel_rows
    from ridelog.replay.source import MessageBlock

    rng = np.random.default_rng(8)
    for ids in (rng.choice([3, 9, 40, 700], 500).astype(np.uint16), np.full(7, 5, dtype=np.uint16)):
        n = ids.size
        columns = (np.zeros(n, dtype=d) for d in (np.uint32, np.int64, np.int64, np.int64, np.int64))
        block = MessageBlock(np.zeros(0, np.uint8), ids, *columns)
        expected, got = block.rows_of(), channel_rows(ids)
        assert list(got) == list(expected) and all(np.array_equal(got[c], expected[c]) for c in expected)


def test_engine_keeps_its_public_names():
    from ridelog.replay import engine

    for name in engine.__all__:
        assert hasattr(engine, name), name


def test_result_columns_are_the_rows_the_schema_makes():
    """`result_columns` (the rows as numpy columns) against `result_rows` (dicts) read through the declared
    schema (`ResultsSchema.conform`): the same keys, dtypes and bytes; `ResultRows` cut and joined back as they were."""
    from ridelog.estimator.base import FrameReport, Observation
    from ridelog.replay.reports import EstimatorRun
    from ridelog.replay.results.rows import ResultRows, RowColumns, result_columns, result_rows
    from ridelog.replay.results.schema import LogTruth, ResultsSchema

    rng = np.random.default_rng(3)
    k = 9
    frames = [Observation(t=0.1 * i, ids=np.arange(i % 4), xy=np.zeros((i % 4, 2))) for i in range(k)]
    truths = [rng.normal(size=len(pb.TruthState.DESCRIPTOR.fields)) for _ in range(k)]
    runs = []
    for name in ("a", "b"):
        reports = []
        for i in range(k):
            A = rng.normal(size=(5, 5))
            reports.append(FrameReport(t=0.1 * i, x=rng.normal(size=5), P=A @ A.T + np.eye(5), nis=float(rng.random()),
                                       dof=2 * (i % 4), iterations=i % 3, landmarks=i % 4, rejected=i % 2, diverged=i == 5))
        runs.append(EstimatorRun.of(name, reports))
    wheel_rejected = list(range(k))
    parts = [result_columns(run, frames, truths, wheel_rejected) for run in runs]
    for run, part in zip(runs, parts):
        rows = result_rows(run, frames, truths, wheel_rejected)
        assert part.dicts() == rows
        schema = ResultsSchema.declare([types.SimpleNamespace(name=run.name)], LogTruth(body=True))
        want = schema.conform(rows)
        assert list(want) == list(part.columns) == list(schema.names)
        assert schema.conform_columns(part.columns).keys() == want.keys()
        for key, col in want.items():
            assert part.columns[key].dtype == col.dtype
            assert np.array_equal(part.columns[key], col) if col.dtype == object else \
                np.ascontiguousarray(part.columns[key]).tobytes() == col.tobytes()
    both = RowColumns.interleaved(parts)
    expected = [row for pair in zip(parts[0].dicts(), parts[1].dicts()) for row in pair]
    assert both.dicts() == expected
    kept = ResultRows()
    kept.add(both.cut(0, 5))
    kept.add(both.cut(5, len(both)))
    first = kept.take(7)
    assert isinstance(first, RowColumns) and first.dicts() == expected[:7] and len(kept) == len(expected) - 7
    kept.add(expected[:2])  # rows not alike: read as dicts
    assert kept.take() == expected[7:] + expected[:2] and kept == []
    with_params = EstimatorRun.of("c", [dataclasses.replace(r, parameters={"M_B": (1.0, 0.1)}) for r in runs[0].reports])
    assert result_columns(with_params, frames, truths, wheel_rejected) is None
    assert result_columns(runs[0], frames, [None] + truths[1:], wheel_rejected) is None


@pytest.mark.slow
def test_blocks_of_camera_frames_alone_give_what_visiting_every_stop_gives(rough_log, tmp_path, monkeypatch):
    """`BlockWalk._frames_alone` (a block's frames made ready at once) against `BlockWalk._visit` (every
    stop in order), on time and with camera latency (frames stamped before they arrive), with a sink
    (each block processed as it is read) and without."""
    from ridelog.replay.frame_order import BlockWalk

    late = record(load_scenario("rough-road", ["camera.latency=0.05", "camera.latency_jitter=0.02"], seed=8),
                  tmp_path / "late.mcap", progress=False).path
    settings = load_settings(settings_path_for("rough-road"))
    taken = {"blocks": 0}
    original = BlockWalk._frames_alone

    def counted(self, *args):
        taken["blocks"] += 1
        return original(self, *args)

    class Watch:
        """What a sink sees, in order: the samples it is given and the frames, block by block."""

        truth_decimation = 0

        def __init__(self):
            self.seen = []

        def begin(self, *args):
            pass

        def samples(self, accel_t, accel, wheel_t, x_w, *truth):
            self.seen.append(("samples", len(accel_t), len(wheel_t)))

        def frame(self, frame, truth, reports):
            self.seen.append(("frame", frame.t, tuple(r.x.tobytes() for _, r in reports)))

    def table(log, sinks=()):
        outcome = replay_log(log, [make_estimator(n, settings) for n in DEFAULT_ESTIMATORS], settings, progress=False,
                             sinks=sinks)
        return digest(results_frame(outcome.rows)), [sink.seen for sink in sinks]

    for log in (rough_log, late):
        for with_sink in (False, True):
            monkeypatch.setattr(BlockWalk, "_frames_alone", counted)
            fast = table(log, (Watch(),) if with_sink else ())
            monkeypatch.setattr(BlockWalk, "_frames_alone", lambda self, *args: False)
            slow = table(log, (Watch(),) if with_sink else ())
            assert fast == slow
    assert taken["blocks"] > 0
