"""Bulk decoding of all-double messages: many payloads of one channel into one array.

Every payload in the fixed layout `DoubleMessageEncoder` writes (each field in field-number order
as its tag byte and little-endian double: 9 bytes a field) is verified tag by tag and its doubles
copied out by compiled code, bit for bit; any other payload (a writer that omits zeros or reorders
fields) goes through the per-message `DoubleMessageDecoder`, i.e. the protobuf runtime. The result
is the same as decoding each message on its own (tests/test_bulk_decode.py).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from google.protobuf.message import DecodeError
from numba import njit

from ridelog.logformat.encoding import DoubleMessageDecoder


class DecodedBlock(NamedTuple):
    """Field values of n messages, (n, fields) in field-number order; rows that protobuf could not
    decode are NaN and listed in `errors` (row → reason), for the caller to raise when it uses them."""

    values: np.ndarray
    errors: dict[int, str]


@njit(cache=True)
def _gather(data: np.ndarray, offset: np.ndarray, length: np.ndarray, tags: np.ndarray, out: np.ndarray,
            fixed: np.ndarray) -> int:
    """Copy the doubles of every fixed-layout payload into `out` (n, 8 × fields bytes); mark which
    were; return how many were not."""
    k = tags.size
    size = 9 * k
    irregular = 0
    for i in range(offset.size):
        o = offset[i]
        ok = length[i] == size
        if ok:
            for j in range(k):
                if data[o + 9 * j] != tags[j]:
                    ok = False
                    break
        fixed[i] = ok
        if not ok:
            irregular += 1
            continue
        for j in range(k):
            src = o + 9 * j + 1
            dst = 8 * j
            for b in range(8):
                out[i, dst + b] = data[src + b]
    return irregular


class BlockDecoder:
    """Decodes the payloads of one all-double message class in bulk."""

    def __init__(self, message_class: type) -> None:
        self.single = DoubleMessageDecoder(message_class)
        self.field_names = self.single.encoder.field_names
        self._tags = np.frombuffer(self.single._tags, dtype=np.uint8)

    def decode(self, data: np.ndarray, offset: np.ndarray, length: np.ndarray) -> DecodedBlock:
        """Decode the payloads `data[offset[i] : offset[i] + length[i]]` (data: uint8 array)."""
        n, k = offset.size, self._tags.size
        raw = np.empty((n, 8 * k), dtype=np.uint8)
        fixed = np.empty(n, dtype=np.bool_)
        irregular = _gather(data, offset, length, self._tags, raw, fixed)
        values = raw.view("<f8")
        errors: dict[int, str] = {}
        if irregular:
            for i in np.flatnonzero(~fixed).tolist():
                payload = data[offset[i] : offset[i] + length[i]].tobytes()
                try:
                    values[i] = self.single.decode(payload)
                except DecodeError as exc:
                    values[i] = np.nan
                    errors[i] = str(exc)
        return DecodedBlock(values, errors)
