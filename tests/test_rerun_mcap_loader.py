"""Rerun's own MCAP loader (Rust, protobuf decoder) reads every channel of a ridelog log."""

from __future__ import annotations

from collections import Counter

import pytest
import rerun.chunk as rc
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from ridelog.logformat import topics as T


def test_rerun_decodes_every_channel(rough_log):
    reader = rc.McapReader(rough_log, timeline_type="duration_ns", decoders=["protobuf"])
    rows: Counter = Counter()
    first_truth = None
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        entity = batch.schema.metadata[b"rerun:entity_path"].decode()
        rows[entity] += batch.num_rows
        column = [f.name for f in batch.schema].index
        for spec in T.CHANNELS:
            if spec.topic == entity:
                values = batch.column(column(f"{spec.schema_name}:message"))
                assert values.null_count == 0
                if entity == T.TRUTH_STATE.topic and first_truth is None:
                    first_truth = values[0].as_py()[0]
    with open(rough_log, "rb") as f:
        counts = Counter(c.topic for _, c, _ in make_reader(f, validate_crcs=True).iter_messages())
        f.seek(0)
        _, _, _, truth0 = next(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=[T.TRUTH_STATE.topic]))
    assert rows == counts
    assert first_truth["x_c"] == pytest.approx(truth0.x_c, rel=0, abs=0)
    assert first_truth["theta_dot"] == truth0.theta_dot
