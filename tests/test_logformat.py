"""The log format: generated protobuf code up to date, the fast encoder equal to the runtime."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ridelog.logformat import messages as pb
from ridelog.logformat.encoding import DoubleMessageEncoder
from ridelog.logformat.generate import generate

HERE = Path(__file__).resolve().parents[1] / "logformat"


def test_generated_code_is_up_to_date(tmp_path):
    assert generate(tmp_path).read_bytes() == (HERE / "ridelog_pb2.py").read_bytes(), (
        "run `python -m logformat.generate` after editing ridelog.proto"
    )


@pytest.mark.parametrize("cls", [pb.TruthState, pb.RoadInput, pb.WheelAcceleration, pb.WheelState])
def test_encoder_round_trips_through_protobuf_runtime(cls):
    enc = DoubleMessageEncoder(cls)
    rng = np.random.default_rng(0)
    values = rng.normal(size=(50, len(enc.field_names))) * 10.0 ** rng.integers(-8, 8, size=(50, len(enc.field_names)))
    values[0] = 0.0
    values[1, 0] = -0.0
    values[2, -1] = np.finfo(float).max
    for row, data in zip(values, enc.encode(values)):
        msg = cls.FromString(data)
        decoded = [getattr(msg, f) for f in enc.field_names]
        np.testing.assert_array_equal(decoded, row)
        if np.all(row != 0.0):  # the runtime omits zero fields; otherwise the bytes are identical
            assert data == cls(**dict(zip(enc.field_names, row.tolist()))).SerializeToString()


def test_encoder_rejects_other_messages():
    with pytest.raises(TypeError):
        DoubleMessageEncoder(pb.LandmarkFrame)


@pytest.mark.parametrize("cls", [pb.TruthState, pb.RoadInput, pb.WheelAcceleration, pb.WheelState])
def test_fast_decoder_reads_both_layouts(cls):
    from ridelog.logformat.encoding import DoubleMessageDecoder

    dec = DoubleMessageDecoder(cls)
    values = np.arange(1.0, len(dec.encoder.field_names) + 1)
    values[0] = 0.0
    fixed = dec.encoder.encode(values[None, :])[0]
    runtime = cls(**dict(zip(dec.encoder.field_names, values.tolist()))).SerializeToString()  # omits the zero
    assert runtime != fixed
    assert dec.decode(fixed) == tuple(values) == dec.decode(runtime)
    nan = dec.encoder.encode(np.full((1, len(values)), np.nan))[0]
    assert all(np.isnan(dec.decode(nan)))
