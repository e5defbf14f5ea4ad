"""Bulk reading: the compiled chunk walk and the per-channel array decode equal the per-message
reference (mcap's reader, the protobuf runtime) on recorded logs, whatever the chunking or layout."""

from __future__ import annotations

import struct

import numpy as np
import pytest
import zstandard
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

from ridelog.errors import LogError
from ridelog.estimator.config import ESTIMATOR_DIR as ESTIMATORS
from ridelog.estimator.config import load_settings, settings_path_for
from ridelog.estimator.registry import DEFAULT_ESTIMATORS, make_estimator
from ridelog.logformat import messages as pb
from ridelog.logformat import topics as T
from ridelog.logformat.blocks import BlockDecoder
from ridelog.replay.engine import replay_log
from ridelog.replay.records import RecordError, walk_chunk
from ridelog.replay.results.table import digest, results_frame
from ridelog.replay.source import StreamStatus, iter_log_blocks, iter_log_messages
from tests.logtools import read_records, rewrite

DOUBLE_CHANNELS = {  # topic -> message class of the all-double channels
    T.TRUTH_STATE.topic: pb.TruthState, T.TRUTH_ROAD.topic: pb.RoadInput,
    T.WHEEL_FRONT_ACCEL.topic: pb.WheelAcceleration, T.WHEEL_REAR_ACCEL.topic: pb.WheelAcceleration,
    T.WHEEL_STATE.topic: pb.WheelState,
}


def _chunks(path):
    with open(path, "rb") as f:
        return [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]


def _decompress(chunk: Chunk) -> bytes:
    return zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)


def _reference_walk(data: bytes) -> list[tuple]:
    """(channel id, sequence, log time, publish time, payload) of every Message record, with struct."""
    out, pos = [], 0
    while pos < len(data):
        opcode, length = struct.unpack_from("<BQ", data, pos)
        if opcode == 0x05:
            head = struct.unpack_from("<HIQQ", data, pos + 9)
            out.append((*head, data[pos + 31 : pos + 9 + length]))
        pos += 9 + length
    return out


def test_chunk_walk_equals_a_record_by_record_walk(rough_log):
    chunks = _chunks(rough_log)
    assert len(chunks) >= 3
    for chunk in chunks:
        raw = _decompress(chunk)
        recs = walk_chunk(np.frombuffer(raw, dtype=np.uint8))
        heads = recs.heads
        got = [(c, s, lt, pt, raw[o : o + n]) for c, s, lt, pt, o, n in zip(
            heads.channel_id.tolist(), heads.sequence.tolist(), heads.log_time.tolist(), heads.publish_time.tolist(),
            heads.offset.tolist(), heads.length.tolist())]
        assert got == _reference_walk(raw)
        assert all(op in (0x03, 0x04) for _, op, _, _ in recs.others)  # schemas and channels only
    assert walk_chunk(np.frombuffer(_decompress(chunks[0]), dtype=np.uint8)).others  # registered in chunk 1


@pytest.mark.parametrize("data, reason", [
    (b"\x05\x01\x00", "record header cut short"),
    (b"\x05" + struct.pack("<Q", 40) + b"\x00" * 30, "runs past the end"),
    (b"\x05" + struct.pack("<Q", 10) + b"\x00" * 10, "shorter than its header"),
    (b"\x05" + b"\xff" * 8 + b"\x00" * 30, "runs past the end"),
])
def test_chunk_walk_rejects_records_that_do_not_fit(data, reason):
    with pytest.raises(RecordError, match=reason):
        walk_chunk(np.frombuffer(data, dtype=np.uint8))


def _channel_payloads(path):
    """topic -> list of payloads, file order, from mcap's own reader."""
    log = read_records(path)
    out: dict[str, list[bytes]] = {}
    for m in log.messages:
        out.setdefault(log.channels[m.channel_id].topic, []).append(m.data)
    return out


def _assert_bulk_equals_runtime(cls, payloads: list[bytes]):
    data = np.frombuffer(b"".join(payloads), dtype=np.uint8)
    lengths = np.array([len(p) for p in payloads], dtype=np.int64)
    offsets = np.concatenate(([0], np.cumsum(lengths)[:-1])).astype(np.int64)
    block = BlockDecoder(cls).decode(data, offsets, lengths)
    names = [f.name for f in sorted(cls.DESCRIPTOR.fields, key=lambda f: f.number)]
    expected = np.array([[getattr(cls.FromString(p), n) for n in names] for p in payloads]).reshape(-1, len(names))
    assert block.values.shape == expected.shape and not block.errors
    np.testing.assert_array_equal(block.values.view(np.uint64), expected.view(np.uint64))  # bit for bit, NaN too


@pytest.mark.parametrize("topic", sorted(DOUBLE_CHANNELS))
def test_bulk_decode_equals_protobuf_on_a_recorded_log(rough_log, topic):
    payloads = _channel_payloads(rough_log)[topic]
    assert len(payloads) == 2500 and len(set(map(len, payloads))) == 1  # the recorder's fixed layout
    _assert_bulk_equals_runtime(DOUBLE_CHANNELS[topic], payloads)


def _relayout(data: bytes, i: int) -> bytes:
    """The same values in another valid protobuf layout, three ways in turn: fields in reverse
    order, fields rotated by one, an unknown varint field appended (skipped by decoders)."""
    fields = [data[j : j + 9] for j in range(0, len(data), 9)]
    if i % 3 == 0:
        return b"".join(reversed(fields))
    if i % 3 == 1:
        return b"".join(fields[1:] + fields[:1])
    return data + b"\x78\x00"  # field 15, varint 0


@pytest.fixture(scope="module")
def mixed_log(rough_log, tmp_path_factory):
    """The rough-road log with every other all-double message in another layout (mixed lengths)."""
    def mix(topic, m):
        if topic in DOUBLE_CHANNELS and m.sequence % 2 == 0:
            return _relayout(m.data, m.sequence // 2)
        return m.data

    return rewrite(rough_log, tmp_path_factory.mktemp("mixed") / "mixed.mcap", payload=mix)


@pytest.mark.parametrize("topic", sorted(DOUBLE_CHANNELS))
def test_bulk_decode_falls_back_on_mixed_layouts(mixed_log, topic):
    payloads = _channel_payloads(mixed_log)[topic]
    assert len(set(map(len, payloads))) >= 2
    _assert_bulk_equals_runtime(DOUBLE_CHANNELS[topic], payloads)


def test_undecodable_payload_is_reported_per_row():
    good = BlockDecoder(pb.WheelState).single.encoder.encode(np.ones((2, 4)))
    payloads = [good[0], b"\x09\x01", good[1]]  # a fixed64 field cut short
    data = np.frombuffer(b"".join(payloads), dtype=np.uint8)
    lengths = np.array([len(p) for p in payloads], dtype=np.int64)
    block = BlockDecoder(pb.WheelState).decode(data, np.array([0, 36, 38]), lengths)
    assert list(block.errors) == [1] and np.isnan(block.values[1]).all()
    np.testing.assert_array_equal(block.values[[0, 2]], np.ones((2, 4)))


class _Collect:
    """A sink keeping everything it is given (samples concatenated, frames in order)."""

    truth_decimation = 7

    def __init__(self) -> None:
        self.samples_in: list[tuple] = []
        self.frames: list[tuple] = []

    def begin(self, *args) -> None:
        pass

    def samples(self, *arrays) -> None:
        self.samples_in.append(tuple(np.array(a) for a in arrays))

    def frame(self, frame, truth, reports) -> None:
        self.frames.append((frame.t, frame.ids.tolist(), frame.xy.tolist(), None if truth is None else truth.tolist()))


def _replay(log, config="rough-road.toml"):
    settings = load_settings(ESTIMATORS / config)
    sink = _Collect()
    outcome = replay_log(log, [make_estimator(n, settings) for n in DEFAULT_ESTIMATORS], settings, progress=False,
                         sinks=(sink,))
    return digest(results_frame(outcome.rows)), sink, outcome


def _same_replay(a, b):
    (da, sa, oa), (db, sb, ob) = a, b
    assert da == db
    assert sa.frames == sb.frames
    assert len(sa.samples_in) == len(sb.samples_in)
    for x, y in zip(sa.samples_in, sb.samples_in):
        for u, v in zip(x, y):
            assert u.shape == v.shape
            np.testing.assert_array_equal(u.view(np.uint8), v.view(np.uint8))
    assert oa.counts == ob.counts and oa.wheel_rejected == ob.wheel_rejected


@pytest.mark.parametrize("config", ["rough-road.toml", "accelerometer.toml"])
def test_replay_of_mixed_layouts_is_bit_identical(rough_log, mixed_log, config):
    _same_replay(_replay(rough_log, config), _replay(mixed_log, config))


def _unchunked(src, dst):
    """The log rewritten without chunks (every record at the top level)."""
    log = read_records(src)
    with open(dst, "wb") as f:
        w = Writer(f, use_chunking=False)
        w.start()
        sid = {i: w.register_schema(s.name, s.encoding, s.data) for i, s in log.schemas.items()}
        cid = {i: w.register_channel(c.topic, c.message_encoding, sid[c.schema_id], dict(c.metadata))
               for i, c in log.channels.items()}
        for m in log.metadata:
            w.add_metadata(m.name, dict(m.metadata))
        for m in log.messages:
            w.add_message(cid[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    return dst


@pytest.mark.parametrize("layout", ["one message a chunk", "7 messages a chunk", "unchunked"])
@pytest.mark.slow
def test_chunk_boundaries_do_not_change_the_replay(rough_log, tmp_path, layout):
    """Frames and samples with equal timestamps split over chunks, channels split mid-chunk, no
    chunks at all: the same results, the same samples for the sinks."""
    if layout == "unchunked":
        log = _unchunked(rough_log, tmp_path / "flat.mcap")
    else:
        log = rewrite(rough_log, tmp_path / "small.mcap", flush_every=1 if layout.startswith("one") else 7)
    _same_replay(_replay(rough_log), _replay(log))


def test_blocks_are_chunk_groups_in_log_time_order(rough_log):
    """A block holds one group of time-overlapping chunks (memory is bounded by the largest group):
    for ridelog's logs one flush interval, the first chunk (t = 0: camera, map) joining the next."""
    status = StreamStatus()
    blocks = list(iter_log_blocks(rough_log, status))
    groups: list[list[Chunk]] = []
    for chunk in _chunks(rough_log):
        if groups and chunk.message_start_time <= max(c.message_end_time for c in groups[-1]):
            groups[-1].append(chunk)
        else:
            groups.append([chunk])
    assert [len(g) for g in groups] == [2, 1, 1]
    assert [b.data.size for b in blocks] == [sum(c.uncompressed_size for c in g) for g in groups]
    with open(rough_log, "rb") as f:
        reference = [(m.channel_id, m.sequence, m.log_time, m.publish_time, m.data)
                     for _, c, m in make_reader(f).iter_messages(log_time_order=True)]
    assert [tuple(m) for m in iter_log_messages(rough_log, StreamStatus())] == reference
    assert status.complete and status.messages == len(reference)


def test_topics_not_read_are_not_in_the_blocks(rough_log):
    status = StreamStatus()
    wanted = {T.CAMERA_LANDMARKS.topic, T.TRUTH_STATE.topic}
    with open(rough_log, "rb") as f:
        ids = {cid for cid, c in make_reader(f).get_summary().channels.items() if c.topic in wanted}
    seen = set()
    for block in iter_log_blocks(rough_log, status, wanted):
        seen |= set(block.channel_id.tolist())
    assert seen == ids and status.messages == 2550


def test_undecodable_sample_names_channel_and_time(rough_log, tmp_path):
    def damage(topic, seq):
        return lambda t, m: b"\x09\x01" if (t, m.sequence) == (topic, seq) else m.data

    bad_state = rewrite(rough_log, tmp_path / "state.mcap", payload=damage(T.WHEEL_STATE.topic, 1234))
    with pytest.raises(LogError, match=r"state.mcap: undecodable /wheel/state message at t = 1.234000 s"):
        _replay(bad_state)
    # a truth message no frame uses (between frames) is never needed, as before; the one a frame uses fails
    settings = load_settings(settings_path_for("rough-road"))
    between = rewrite(rough_log, tmp_path / "between.mcap", payload=damage(T.TRUTH_STATE.topic, 1234))
    replay_log(between, [make_estimator("direct", settings)], settings, progress=False)
    at_frame = rewrite(rough_log, tmp_path / "at.mcap", payload=damage(T.TRUTH_STATE.topic, 1250))
    with pytest.raises(LogError, match=r"undecodable /truth/state message at t = 1.250000 s"):
        replay_log(at_frame, [make_estimator("direct", settings)], settings, progress=False)


def _record(opcode: int, body: bytes) -> bytes:
    return struct.pack("<BQ", opcode, len(body)) + body


def _string(text: str) -> bytes:
    return struct.pack("<I", len(text)) + text.encode()


def test_chunk_whose_records_do_not_fit_is_a_corrupt_chunk(tmp_path):
    """A chunk that passes its CRC but whose records overrun it: a corrupt chunk, named with its offset."""
    records = _record(0x05, struct.pack("<HIQQ", 1, 0, 0, 0) + b"\x00" * 8)[:-4]  # message cut short
    chunk = struct.pack("<QQQI", 0, 0, len(records), 0) + _string("") + struct.pack("<Q", len(records)) + records
    magic = b"\x89MCAP0\r\n"
    header = _record(0x01, _string("") + _string("test"))
    path = tmp_path / "bad-records.mcap"
    path.write_bytes(magic + header + _record(0x06, chunk) + _record(0x02, struct.pack("<QQI", 0, 0, 0)) + magic)
    with pytest.raises(LogError, match=rf"bad-records.mcap: corrupt chunk at byte {len(magic + header)} "
                                       r"\(RecordError: record runs past the end of the chunk"):
        list(iter_log_blocks(path, StreamStatus()))
