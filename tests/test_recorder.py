"""The recorder's MCAP logs read back with mcap's own reader and protobuf decoding."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
import tomllib
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from ridelog.logformat import topics as T
from ridelog.recorder.recorder import record
from ridelog.recorder.scenario import load_scenario, scenario_to_dict
from ridelog.replay.logfile import read_summary, scan
from ridelog.vehicle.camera import project_landmarks

ROOT = Path(__file__).resolve().parents[1]


def read_all(path: Path):
    """{topic: [(log_time, publish_time, sequence, decoded)]} in log-time order, and file order times."""
    out = defaultdict(list)
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            out[channel.topic].append((message.log_time, message.publish_time, message.sequence, decoded))
    with open(path, "rb") as f:
        file_order = [m.log_time for _, _, m in make_reader(f, validate_crcs=True).iter_messages(log_time_order=False)]
    return out, file_order


@pytest.fixture(scope="module")
def bump(bump_log):
    return read_all(bump_log)


def test_every_channel_decodes(bump):
    messages, _ = bump
    assert set(messages) == {c.topic for c in T.CHANNELS}
    for topic, items in messages.items():
        spec = next(c for c in T.CHANNELS if c.topic == topic)
        assert all(type(d).DESCRIPTOR.full_name == spec.schema_name for *_, d in items)


def test_counts_equal_rate_times_duration(bump):
    messages, _ = bump
    sc = load_scenario("bump")
    expected = {
        T.TRUTH_STATE.topic: sc.duration * sc.internal_rate_hz,
        T.TRUTH_ROAD.topic: sc.duration * sc.internal_rate_hz,
        T.WHEEL_FRONT_ACCEL.topic: sc.duration * sc.accelerometer.rate_hz,
        T.WHEEL_REAR_ACCEL.topic: sc.duration * sc.accelerometer.rate_hz,
        T.WHEEL_STATE.topic: sc.duration * sc.wheel_state.rate_hz,
        T.CAMERA_LANDMARKS.topic: sc.duration * sc.camera.rate_hz,
        T.CAMERA_INFO.topic: 1, T.MAP_LANDMARKS.topic: 1, T.TRUTH_LANDMARKS.topic: 1,
    }
    assert {k: len(v) for k, v in messages.items()} == {k: round(v) for k, v in expected.items()}


def test_time_order_and_timestamps(bump):
    messages, file_order = bump
    assert file_order == sorted(file_order)  # written in log-time order
    sc = load_scenario("bump")
    frames = messages[T.CAMERA_LANDMARKS.topic]
    assert [t for t, *_ in frames] == [i * 10**8 for i in range(60)]  # 10 Hz from t = 0
    assert [d.frame for *_, d in frames] == list(range(60))
    truth = messages[T.TRUTH_STATE.topic]
    assert [t for t, *_ in truth] == [k * 10**6 for k in range(sc.steps)]
    assert all(t == p for t, p, *_ in truth)  # publish_time = log_time (no latency)
    assert [s for _, _, s, _ in messages[T.WHEEL_FRONT_ACCEL.topic]][:3] == [0, 1, 2]


def test_metadata_and_attachment(bump_log):
    summary = read_summary(bump_log)
    assert summary.complete
    run = summary.metadata[T.RUN_METADATA]
    assert run["scenario"] == "bump" and run["seed"] == "1" and run["ridelog_version"]
    params = summary.scenario_parameters()
    assert params["vehicle.K_f"] == 18000.0 and params["road.kind"] == "bump"
    assert params["landmarks.positions"][0] == [1, -13.75, -15.75, 22.5]
    attached = tomllib.loads(summary.attachments[T.SCENARIO_ATTACHMENT].decode())
    assert attached == tomllib.loads(_toml(load_scenario("bump")))
    for topic, ch in summary.channels.items():
        assert "rate_hz" in ch.metadata and "units" in ch.metadata, topic
    assert summary.channels[T.WHEEL_FRONT_ACCEL.topic].metadata["rate_hz"] == "1000.0"


def _toml(sc) -> str:
    import tomli_w

    return tomli_w.dumps(scenario_to_dict(sc))


def test_attached_scenario_records_the_same_log(bump_log, tmp_path):
    """The attachment is the whole scenario: recording it again gives the same bytes."""
    summary = read_summary(bump_log)
    path = tmp_path / "again.toml"
    path.write_bytes(summary.attachments[T.SCENARIO_ATTACHMENT])
    record(load_scenario(path), tmp_path / "again.mcap", progress=False)
    assert (tmp_path / "again.mcap").read_bytes() == bump_log.read_bytes()


def test_truth_is_consistent_with_camera_and_road(bump):
    messages, _ = bump
    sc = load_scenario("bump")
    truth = messages[T.TRUTH_STATE.topic]
    road = messages[T.TRUTH_ROAD.topic]
    m = messages[T.MAP_LANDMARKS.topic][0][3]
    landmarks = {l.id: (l.x, l.y, l.z) for l in m.landmarks}
    px = sc.camera.image_height / sc.camera.rows
    for t, _, _, frame in messages[T.CAMERA_LANDMARKS.topic][::7]:
        s = truth[t // 10**6][3]
        assert s.z == pytest.approx(sc.speed * t / 1e9)
        ids = [o.id for o in frame.observations]
        X, Y, _ = project_landmarks(np.array([landmarks[i] for i in ids]), s.x_c, s.theta, s.z, sc.camera.geometry, sc.vehicle.h)
        for o, x, y in zip(frame.observations, X[0], Y[0]):
            assert abs(o.x - x) < 6 * 0.5 * px + px  # 0.5 px tracking noise + quantization
            assert abs(o.y - y) < 6 * 0.5 * px + px
    assert max(r.x01 for *_, r in road) == pytest.approx(0.1, rel=1e-3)


@pytest.mark.parametrize("name,ids", [("bump", [1, 2, 3, 4]), ("rough-road", [5, 6, 7, 8])])
def test_paper_landmarks_stay_in_view(name, ids, bump, rough_log):
    """docs/camera.md: the focal length is chosen so the paper's landmarks stay in view all run."""
    messages = bump[0] if name == "bump" else read_all(rough_log)[0]
    for *_, frame in messages[T.CAMERA_LANDMARKS.topic]:
        assert [o.id for o in frame.observations] == ids
        assert all(abs(o.x) <= 1.0 and abs(o.y) <= 1.0 for o in frame.observations)


def test_landmarks_out_of_view_are_not_emitted(tmp_path):
    sc = load_scenario("rough-road", ["camera.focal_length=1.0"])  # the paper's implicit f = 1
    record(sc, tmp_path / "wide.mcap", progress=False)
    frames = [d for *_, d in read_all(tmp_path / "wide.mcap")[0][T.CAMERA_LANDMARKS.topic]]
    counts = [len(f.observations) for f in frames]
    assert counts[0] == 4 and counts[-1] == 0 and counts == sorted(counts, reverse=True)


def test_accelerometer_noise_statistics(rough_log):
    messages, _ = read_all(rough_log)
    sc = load_scenario("rough-road")
    run = read_summary(rough_log).metadata[T.RUN_METADATA]
    truth = np.array([[d.x1_ddot, d.x2_ddot] for *_, d in messages[T.TRUTH_STATE.topic]])
    sigma = sc.accelerometer.noise_density * math.sqrt(sc.accelerometer.rate_hz)
    for col, topic, key in ((0, T.WHEEL_FRONT_ACCEL.topic, "truth.accel_bias_front"),
                            (1, T.WHEEL_REAR_ACCEL.topic, "truth.accel_bias_rear")):
        measured = np.array([d.acceleration for *_, d in messages[topic]])
        err = measured - truth[:, col]
        n = err.size
        assert err.std() == pytest.approx(sigma, rel=4 / math.sqrt(2 * n))
        assert abs(err.mean() - float(run[key])) < 4 * sigma / math.sqrt(n)
        assert abs(np.corrcoef(err[:-1], err[1:])[0, 1]) < 4 / math.sqrt(n)  # white


def test_wheel_state_error_model(rough_log):
    """Section 4.1: uniform errors with variance proportional to the true value."""
    messages, _ = read_all(rough_log)
    sc = load_scenario("rough-road")
    fields = ("x1", "x1_dot", "x2", "x2_dot")
    truth = np.array([[getattr(d, f) for f in fields] for *_, d in messages[T.TRUTH_STATE.topic]])
    noisy = np.array([[getattr(d, f) for f in fields] for *_, d in messages[T.WHEEL_STATE.topic]])
    err = noisy - truth
    c = np.array(sc.wheel_state.variance_ratio)
    assert np.all(np.abs(err) <= np.sqrt(3 * c * np.abs(truth)) + 1e-15)  # uniform, bounded
    c_hat = (err**2).sum(axis=0) / np.abs(truth).sum(axis=0)  # E[e²] = c |x|
    np.testing.assert_allclose(c_hat, c, rtol=0.1)


def test_same_seed_same_bytes_other_seed_differs(tmp_path):
    sc = load_scenario("rough-road", duration=1.0)
    a, b, c = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    record(sc, a, progress=False)
    record(sc, b, progress=False)
    record(load_scenario("rough-road", duration=1.0, seed=99), c, progress=False)
    assert a.read_bytes() == b.read_bytes()
    assert a.read_bytes() != c.read_bytes()


@pytest.mark.slow
def test_no_partial_file_under_the_final_name_and_sigkill_recovery(tmp_path):
    out = tmp_path / "long.mcap"
    partial = tmp_path / "long.mcap.part"
    code = (
        "from ridelog.recorder.recorder import record; from ridelog.recorder.scenario import load_scenario; "
        f"record(load_scenario('rough-road', duration=600.0), {str(out)!r}, progress=False)"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=tmp_path)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # wait for a few flushed seconds
            if partial.exists() and partial.stat().st_size > 600_000:
                break
            time.sleep(0.05)
        assert proc.poll() is None, "recorder finished too early for the test"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not out.exists()  # never a half file under the final name
    recovered = scan(partial)
    assert not recovered.complete and "cut short" in recovered.problem
    truth = recovered.channels[T.TRUTH_STATE.topic].count
    assert truth >= 1000 and truth % 1000 == 0  # whole flushed seconds
    assert recovered.channels[T.CAMERA_LANDMARKS.topic].count == truth // 50
    assert T.RUN_METADATA in recovered.metadata and T.SCENARIO_ATTACHMENT in recovered.attachments
    # the recovered messages decode and are the same as a complete recording of that length
    with open(partial, "rb") as f:
        from mcap.records import Message
        from mcap.stream_reader import StreamReader

        got = []
        try:
            for r in StreamReader(f, validate_crcs=True).records:
                if isinstance(r, Message):
                    got.append((r.channel_id, r.log_time, r.data))
        except Exception:
            pass
    short = tmp_path / "short.mcap"
    record(load_scenario("rough-road", duration=truth / 1000), short, progress=False)
    with open(short, "rb") as f:
        want = [(m.channel_id, m.log_time, m.data) for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert got == want


def test_iso_scenarios_record(tmp_path):
    for name in ("iso-c", "iso-e"):
        summary = record(load_scenario(name, duration=1.0), tmp_path / f"{name}.mcap", progress=False)
        assert summary.messages[T.TRUTH_STATE.topic] == 1000


def test_explicit_initial_state(tmp_path):
    state = [0.0, 0.0, 0.0, 0.0, 0.02, 0.0, 0.01, 0.0]
    sc = load_scenario("bump", ["initial.mode='state'", f"initial.state={state}"], duration=1.0)
    record(sc, tmp_path / "s.mcap", progress=False)
    first = read_all(tmp_path / "s.mcap")[0][T.TRUTH_STATE.topic][0][3]
    assert (first.x_c, first.theta, first.x1) == (0.02, 0.01, 0.0)


def test_run_in_starts_away_from_equilibrium(rough_log):
    first = read_all(rough_log)[0][T.TRUTH_STATE.topic][0][3]
    assert abs(first.x_c_dot) > 1e-3 and abs(first.theta_dot) > 1e-3


# -- memory that does not grow with the duration ------------------------------------------------------------
def test_the_blocks_are_made_one_at_a_time():
    """The simulation's first block costs the same whatever the duration: nothing is allocated for the whole
    run up front (the list of every block's edges was 5.6 GB at --duration 1e8)."""
    import tracemalloc

    from ridelog.recorder.simulation import simulate

    scenario = load_scenario("rough-road", duration=4e6)  # 4·10⁶ blocks of one simulated second
    rng = np.random.default_rng(0)
    tracemalloc.start()
    try:
        first = next(simulate(scenario, rng, 1000))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert first.k[0] == -2000 and first.k.size == 1000  # the run-in's first second
    assert peak < 5e6, peak  # about 0.5 MB; the 4·10⁶ edges alone were ~250 MB


@pytest.mark.slow
def test_the_recorders_memory_does_not_grow_with_the_chunks(tmp_path):
    """One chunk a flush: 100 a simulated second here. mcap's Writer held every chunk's index (~0.7 kB) until the
    end: 0.6 MB more at 10 s than at 1 s; the recorder now spools them to a temporary file."""
    import tracemalloc

    def peak(seconds: float) -> int:
        scenario = load_scenario("bump", ["log.flush_interval=0.01"], duration=seconds)
        tracemalloc.start()
        try:
            record(scenario, tmp_path / f"{seconds:g}.mcap", progress=False)
            return tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()

    short, long = peak(1.0), peak(10.0)
    assert long - short < 150_000, (short, long)
    assert read_summary(tmp_path / "10.mcap").chunks == 1 + 1000  # the set-up records, then one a block
    assert list(tmp_path.iterdir()) and not list(tmp_path.glob("*.part"))


def test_the_block_edges():
    from ridelog.recorder.simulation import block_edges

    assert list(block_edges(-5, 7, 3)) == [(-5, -2), (-2, 0), (0, 3), (3, 6), (6, 7)]
    assert list(block_edges(0, 6, 3)) == [(0, 3), (3, 6)] and list(block_edges(-3, 1, 3)) == [(-3, 0), (0, 1)]


def _write_sample(writer, seconds: int) -> None:
    """What the recorder writes: schemas, channels, metadata, an attachment, messages, a flush per second."""
    writer.start(profile="x", library="test")
    schema = writer.register_schema(name="s", encoding="protobuf", data=b"schema")
    channels = [writer.register_channel(topic=f"/t{i}", message_encoding="protobuf", schema_id=schema) for i in range(3)]
    writer.add_metadata("m", {"a": "b"})
    writer.add_attachment(create_time=0, log_time=0, name="a.toml", media_type="application/toml", data=b"x = 1")
    rng = np.random.default_rng(1)
    for second in range(seconds):
        for step in range(50):
            t = second * 10**9 + step * 2 * 10**7
            for c in channels:
                writer.add_message(c, t, rng.bytes(40), t, second * 50 + step)
        writer.flush()
    writer.finish()


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_the_spooled_writer_writes_mcaps_bytes_and_holds_no_chunk_index(compression, tmp_path):
    """SpooledIndexWriter: the bytes of mcap's Writer (several chunks a flush included), its chunk indexes in
    the spool file, not in memory (mcap's Writer holds ~1 kB a chunk, one chunk a simulated second)."""
    import io
    import tracemalloc

    from mcap.writer import CompressionType, Writer

    from ridelog.recorder.writer import SpooledIndexWriter

    kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    plain = io.BytesIO()
    _write_sample(Writer(plain, chunk_size=3000, compression=kind), 30)
    spooled = io.BytesIO()
    with open(tmp_path / "spool", "w+b") as spool:
        _write_sample(SpooledIndexWriter(spooled, spool, chunk_size=3000, compression=kind), 30)
    assert spooled.getvalue() == plain.getvalue()
    assert make_reader(io.BytesIO(spooled.getvalue()), validate_crcs=True).get_summary().statistics.chunk_count > 30

    def growth(make) -> float:
        """Bytes held per flush, from the 200th to the 2000th flush."""
        writer = make()
        writer.start()
        channel = writer.register_channel(topic="/t", message_encoding="raw", schema_id=0)
        tracemalloc.start()
        try:
            for second in range(2000):
                writer.add_message(channel, second * 10**9, b"0123456789", second * 10**9, second)
                writer.flush()
                if second == 199:
                    before = tracemalloc.get_traced_memory()[0]
            after = tracemalloc.get_traced_memory()[0]
        finally:
            tracemalloc.stop()
        writer.finish()
        return (after - before) / 1800

    with open(tmp_path / "a.mcap", "wb") as out, open(tmp_path / "spool2", "w+b") as spool:
        assert growth(lambda: SpooledIndexWriter(out, spool, compression=kind)) < 20
    with open(tmp_path / "b.mcap", "wb") as out:
        assert growth(lambda: Writer(out, compression=kind)) > 400  # what it saves
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


# -- the disk space a recording needs ------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("name,duration,overrides", [
    ("rough-road", 20.0, []), ("bump", 20.0, []), ("iso-e", 20.0, ["log.flush_interval=0.3"]),
    ("rough-road", 6.0, ["log.compression='none'", "log.chunk_size=20000"]), ("bump", 1.5, []),
])
def test_the_size_estimate_is_close_to_the_log(name, duration, overrides, tmp_path):
    from ridelog.recorder.recorder import estimate_size

    scenario = load_scenario(name, overrides, duration=duration)
    estimate = estimate_size(scenario)
    size = record(scenario, tmp_path / "x.mcap", progress=False).path.stat().st_size
    if duration <= 2.0:  # no longer than the trial: the trial is the log
        assert estimate.log_bytes == size
    assert size <= estimate.log_bytes <= 1.03 * size, (estimate, size)
    assert 0 < estimate.spool_bytes < 0.01 * size  # the chunk indexes, in a temporary file until the end
    assert list(tmp_path.iterdir()) == [tmp_path / "x.mcap"]  # the estimate wrote nothing


def _free_space(monkeypatch, free: int) -> list[str]:
    """shutil.disk_usage reporting `free` bytes; the folders it was asked about."""
    import shutil
    from types import SimpleNamespace

    asked: list[str] = []

    def disk_usage(path):
        asked.append(str(path))
        return SimpleNamespace(total=10**12, used=10**12 - free, free=free)

    monkeypatch.setattr(shutil, "disk_usage", disk_usage)
    return asked


@pytest.mark.slow
def test_the_api_refuses_a_log_the_disk_cannot_hold_before_any_work(monkeypatch, tmp_path):
    import ridelog
    from ridelog.errors import UsageError
    from ridelog.recorder.recorder import estimate_size

    asked = _free_space(monkeypatch, 10**6)
    out = tmp_path / "new" / "sub" / "r.mcap"
    with pytest.raises(UsageError) as info:
        ridelog.record("rough-road", out, duration=60.0)
    assert str(info.value) == (f"{out}: not enough free space: the log needs about 17.1 MB (60 s at 284.8 kB/s), "
                               f"and the folder {tmp_path} has 1.0 MB free")
    assert asked == [str(tmp_path)]  # the folder it goes in, or the nearest one that exists
    assert list(tmp_path.iterdir()) == []  # no folder made, no .part
    needed = estimate_size(load_scenario("rough-road", duration=60.0)).total
    _free_space(monkeypatch, needed)  # just enough
    assert ridelog.record("rough-road", out, duration=60.0) == out and out.stat().st_size <= needed


@pytest.mark.parametrize("duration", [1e12, 4294967.297])
def test_the_api_refuses_a_duration_no_log_can_hold(duration, tmp_path):
    import ridelog
    from ridelog.errors import UsageError

    with pytest.raises(UsageError, match=r"is more than a log can hold: at most 4294967.296 s"):
        ridelog.record("rough-road", tmp_path / "new" / "r.mcap", duration=duration)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("error", [OSError(28, "No space left on device"), MemoryError()], ids=["ENOSPC", "MemoryError"])
def test_a_recording_that_fails_leaves_no_partial_file(error, monkeypatch, tmp_path):
    """A failure after the recording started (a full disk, no memory) removes NAME.part; an older NAME stays."""
    import ridelog
    from ridelog.errors import RidelogFailure
    from ridelog.recorder.recorder import Recorder

    write_block, calls = Recorder._write_block, []

    def failing(self, *args):
        calls.append(1)
        if len(calls) == 3:
            raise error
        write_block(self, *args)

    monkeypatch.setattr(Recorder, "_write_block", failing)
    (tmp_path / "old.mcap").write_bytes(b"an older log")
    expected = RidelogFailure if isinstance(error, OSError) else MemoryError
    for out in (tmp_path / "old.mcap", tmp_path / "new" / "r.mcap"):
        calls.clear()
        with pytest.raises(expected) as info:
            ridelog.record("rough-road", out, duration=5.0)
        if expected is RidelogFailure:
            assert str(info.value) == f"{out}: cannot write: No space left on device"
        assert len(calls) == 3
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["old.mcap"]  # no .part, no folder left
    assert (tmp_path / "old.mcap").read_bytes() == b"an older log"
