"""The records of a decompressed MCAP chunk, walked by compiled code into columns.

A chunk's records are `opcode (u8) | length (u64) | body`; a Message body is `channel id (u16) |
sequence (u32) | log time (u64) | publish time (u64) | data`. `walk_chunk` finds every record in
one pass and returns the Message headers as arrays (with the offset and length of each payload in
the chunk) and the other records (Schema, Channel, ...) by offset, for Python to parse: a chunk
holds thousands of messages and at most a few others.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

_MESSAGE = 0x05
_HEAD = 9  # opcode + length
_MESSAGE_HEAD = 22  # channel id, sequence, log time, publish time

#: Error codes of `_walk` (0: none).
_ERRORS = {
    1: "record header cut short",
    2: "record runs past the end of the chunk",
    3: "message record shorter than its header",
}


class MessageHeads(NamedTuple):
    """The Message headers of a chunk as columns (file order): what `_walk` fills."""

    channel_id: np.ndarray  # uint16
    sequence: np.ndarray  # uint32
    log_time: np.ndarray  # int64, ns
    publish_time: np.ndarray  # int64, ns
    offset: np.ndarray  # int64: payload start in the chunk
    length: np.ndarray  # int64: payload length
    record_index: np.ndarray  # int64: index of each message among all the chunk's records

    @classmethod
    def empty(cls, n: int) -> MessageHeads:
        return cls(np.empty(n, np.uint16), np.empty(n, np.uint32), *(np.empty(n, np.int64) for _ in range(5)))


class OtherRecords(NamedTuple):
    """The chunk's other records (Schema, Channel, ...) as columns: what `_walk` fills."""

    record_index: np.ndarray  # int64: index among all the chunk's records
    opcode: np.ndarray  # uint8
    start: np.ndarray  # int64: body start in the chunk
    end: np.ndarray  # int64: body end

    @classmethod
    def empty(cls, n: int) -> OtherRecords:
        return cls(np.empty(n, np.int64), np.empty(n, np.uint8), np.empty(n, np.int64), np.empty(n, np.int64))


class ChunkRecords(NamedTuple):
    """A chunk's records: the Message headers as columns (file order), the other records by position."""

    heads: MessageHeads
    others: list[tuple[int, int, int, int]]  # (record index, opcode, body start, body end)


class RecordError(ValueError):
    """The chunk's records do not fit together (a corrupt chunk)."""


@njit(cache=True)
def _u64(data: np.ndarray, p: int) -> int:
    """Little-endian u64 at p, or -1 if it does not fit in an int64."""
    if data[p + 7] >= 0x80:
        return -1
    v = 0
    for k in range(7, -1, -1):
        v = (v << 8) | np.int64(data[p + k])
    return v


@njit(cache=True)
def _walk(data: np.ndarray, fill: bool, heads: MessageHeads, others: OtherRecords) -> tuple[int, int, int, int]:
    """(error code, byte of the error, messages, other records); fills `heads` and `others` if `fill`."""
    end = data.size
    pos = 0
    n = 0
    k = 0
    r = 0
    while pos < end:
        if end - pos < _HEAD:
            return 1, pos, n, k
        opcode = data[pos]
        size = _u64(data, pos + 1)
        body = pos + _HEAD
        if size < 0 or size > end - body:
            return 2, pos, n, k
        if opcode == _MESSAGE:
            if size < _MESSAGE_HEAD:
                return 3, pos, n, k
            if fill:
                heads.channel_id[n] = np.int64(data[body]) | (np.int64(data[body + 1]) << 8)
                s = 0
                for b in range(3, -1, -1):
                    s = (s << 8) | np.int64(data[body + 2 + b])
                heads.sequence[n] = s
                heads.log_time[n] = _u64(data, body + 6)
                heads.publish_time[n] = _u64(data, body + 14)
                heads.offset[n] = body + _MESSAGE_HEAD
                heads.length[n] = size - _MESSAGE_HEAD
                heads.record_index[n] = r
            n += 1
        else:
            if fill:
                others.record_index[k] = r
                others.opcode[k] = opcode
                others.start[k] = body
                others.end[k] = body + size
            k += 1
        pos = body + size
        r += 1
    return 0, pos, n, k


def walk_chunk(data: np.ndarray) -> ChunkRecords:
    """The records of a decompressed chunk (uint8 array); RecordError if they do not fit together."""
    # one pass into arrays of the most records the chunk can hold (a message record is at least
    # _HEAD + _MESSAGE_HEAD bytes, any other at least _HEAD), cut to what it holds
    most_messages, most_others = data.size // (_HEAD + _MESSAGE_HEAD) + 1, data.size // _HEAD + 1
    heads, others = MessageHeads.empty(most_messages), OtherRecords.empty(most_others)
    code, at, n, k = _walk(data, True, heads, others)
    if code:
        raise RecordError(f"{_ERRORS[code]} at byte {at} of {data.size}")
    return ChunkRecords(MessageHeads(*(c[:n] for c in heads)), others=list(zip(*(o[:k].tolist() for o in others))))
