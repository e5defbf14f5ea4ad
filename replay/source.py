"""Messages of a log in log-time order, a block at a time, with CRCs checked and memory bounded.

The file is read front to back, record by record (every chunk checked against its CRC: mcap's reader
by default silently returns corrupted chunks). Each decompressed chunk is walked by compiled code
(`replay.records`): the headers of its messages on the wanted channels become columns, their
payloads stay in the chunk's bytes. Chunks whose time ranges overlap are merged in groups and sorted
by log time (stable: equal times keep file order), so a `MessageBlock` holds one group in log-time
order whatever the writer did, and memory holds one group (one chunk for ridelog's own logs). A file
with no summary (a killed recorder) is read the same way up to its first incomplete record; the
damage is reported, not raised. A corrupt chunk raises a LogError naming the file and the byte offset.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Schema
from mcap.stream_reader import CRCValidationError

from ridelog.errors import LogError
from ridelog.replay.logfile import check_file
from ridelog.replay.records import ChunkRecords, walk_chunk


@dataclass
class StreamStatus:
    """Filled while streaming: how far the file was readable."""

    complete: bool = False
    problem: str = ""
    readable_bytes: int = 0
    messages: int = 0
    last_ns: int = 0
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    wanted_ids: set[int] = field(default_factory=set)


class LogMessage(NamedTuple):
    """One message record (the per-message view of a MessageBlock)."""

    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


class MessageBlock(NamedTuple):
    """Messages in log-time order as columns; payload i is data[offset[i] : offset[i] + length[i]]."""

    data: np.ndarray  # uint8: the decompressed records the payloads are in
    channel_id: np.ndarray  # uint16
    sequence: np.ndarray  # uint32
    log_time: np.ndarray  # int64, ns
    publish_time: np.ndarray  # int64, ns
    offset: np.ndarray  # int64
    length: np.ndarray  # int64

    def __len__(self) -> int:
        return self.log_time.size

    def payload(self, i: int) -> bytes:
        start = int(self.offset[i])
        return self.data[start : start + int(self.length[i])].tobytes()

    def rows_of(self) -> dict[int, np.ndarray]:
        """Channel id → the positions of its messages (ascending)."""
        ids = np.unique(self.channel_id)
        if ids.size == 1:
            return {int(ids[0]): np.arange(len(self))}
        return {int(c): np.flatnonzero(self.channel_id == c) for c in ids.tolist()}


_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_COLUMNS = ("channel_id", "sequence", "log_time", "publish_time", "offset", "length")
_ZSTD = zstandard.ZstdDecompressor()


def _decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        data = _ZSTD.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ValueError(f"unsupported chunk compression '{chunk.compression}'")
    if chunk.uncompressed_crc:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise CRCValidationError(chunk.uncompressed_crc, crc, chunk)
    return data


class _Piece(NamedTuple):
    """Messages of one chunk (or of consecutive unchunked records), file order."""

    data: np.ndarray
    columns: tuple[np.ndarray, ...]  # as _COLUMNS


class _Reader:
    """Keeps which channels are wanted, and turns chunks into pieces of wanted messages."""

    def __init__(self, status: StreamStatus, topics: set[str] | None) -> None:
        self.status, self.topics = status, topics
        self.wanted = np.zeros(1 << 16, dtype=np.bool_)  # by channel id

    def register(self, opcode: int, body: bytes | memoryview) -> int | None:
        """Parse and register a Schema or Channel record; the channel id if it is newly wanted."""
        stream = ReadDataStream(io.BytesIO(body))
        if opcode == Opcode.SCHEMA:
            record = Schema.read(stream)
            self.status.schemas[record.id] = record
            return None
        record = Channel.read(stream)
        self.status.channels[record.id] = record
        if (self.topics is None or record.topic in self.topics) and record.id not in self.status.wanted_ids:
            self.status.wanted_ids.add(record.id)
            return record.id
        return None

    def chunk_piece(self, chunk: Chunk) -> _Piece:
        """The chunk's messages on wanted channels (all if no topics); its schemas and channels registered.

        A channel registered inside the chunk is wanted from its record on, as when walking it in order.
        """
        data = np.frombuffer(_decompress(chunk), dtype=np.uint8)
        recs: ChunkRecords = walk_chunk(data)
        from_record: dict[int, int] = {}
        for index, opcode, start, end in recs.others:
            if opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
                cid = self.register(opcode, data[start:end].tobytes())
                if cid is not None:
                    from_record[cid] = index
        columns = (recs.channel_id, recs.sequence, recs.log_time, recs.publish_time, recs.offset, recs.length)
        if self.topics is None:
            return _Piece(data, columns)
        keep = self.wanted[recs.channel_id]
        for cid, index in from_record.items():
            keep |= (recs.channel_id == cid) & (recs.record_index > index)
            self.wanted[cid] = True
        if keep.all():
            return _Piece(data, columns)
        return _Piece(data, tuple(c[keep] for c in columns))

    def sync(self) -> None:
        for cid in self.status.wanted_ids:
            self.wanted[cid] = True


class _Loose:
    """Message records outside chunks (an unchunked file), gathered into one piece."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.heads: list[tuple[int, int, int, int, int, int]] = []

    def add(self, body: bytes) -> None:
        cid, seq, log_time, publish_time = _MESSAGE_HEAD.unpack_from(body)
        self.heads.append((cid, seq, log_time, publish_time, len(self.data), len(body) - 22))
        self.data += body[22:]

    def piece(self) -> _Piece | None:
        if not self.heads:
            return None
        cols = np.array(self.heads, dtype=np.int64).T
        dtypes = (np.uint16, np.uint32, np.int64, np.int64, np.int64, np.int64)
        piece = _Piece(np.frombuffer(bytes(self.data), dtype=np.uint8), tuple(c.astype(d) for c, d in zip(cols, dtypes)))
        self.data, self.heads = bytearray(), []
        return piece


def _block(pieces: list[_Piece], status: StreamStatus) -> MessageBlock | None:
    """One group's pieces as a block in log-time order (stable sort: ties keep file order)."""
    pieces = [p for p in pieces if p.columns[0].size]
    if not pieces:
        return None
    if len(pieces) == 1:
        data, cols = pieces[0]
    else:
        data = np.concatenate([p.data for p in pieces])
        starts = np.cumsum([0] + [p.data.size for p in pieces[:-1]])
        cols = [np.concatenate([p.columns[i] for p in pieces]) for i in range(len(_COLUMNS))]
        cols[4] = np.concatenate([p.columns[4] + s for p, s in zip(pieces, starts.tolist())])
    log_time = cols[2]
    if log_time.size > 1 and not bool(np.all(log_time[1:] >= log_time[:-1])):
        order = np.argsort(log_time, kind="stable")
        cols = [c[order] for c in cols]
    block = MessageBlock(data, *cols)
    status.messages += len(block)
    status.last_ns = int(block.log_time[-1])
    return block


def iter_log_blocks(path: str | Path, status: StreamStatus, topics: set[str] | None = None) -> Iterator[MessageBlock]:
    """The messages of the log (on `topics`, or all) in log-time order, one block per chunk group.

    The records are walked directly (opcode, length): message indexes and the summary are skipped by
    their length, chunks are checked against their CRC and walked by `replay.records.walk_chunk`.
    """
    path = check_file(path)
    size = path.stat().st_size
    reader = _Reader(status, topics)
    loose = _Loose()
    group: list[_Piece] = []
    group_end = -1
    with open(path, "rb") as f:
        f.read(8)  # magic, checked by check_file
        offset = 8
        while True:
            head = f.read(9)
            if len(head) < 9:
                status.problem = f"cut short or damaged after byte {offset} of {size} (no footer)"
                break
            opcode, length = _RECORD_HEAD.unpack(head)
            if length > size - offset - 9:
                status.problem = f"cut short or damaged after byte {offset} of {size} (record of {length} bytes)"
                break
            body = f.read(length)
            if opcode != Opcode.MESSAGE:
                piece = loose.piece()  # the unchunked messages before this record, in file order
                if piece is not None:
                    group.append(piece)
            if opcode == Opcode.CHUNK:
                try:
                    chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
                    piece = reader.chunk_piece(chunk)
                except Exception as exc:  # noqa: BLE001 - zstd/lz4/CRC/record errors all mean a corrupt chunk
                    raise LogError(f"{path}: corrupt chunk at byte {offset} ({type(exc).__name__}: {exc})") from None
                if group and chunk.message_start_time > group_end:
                    block = _block(group, status)
                    group = []
                    if block is not None:
                        yield block
                group.append(piece)
                group_end = max(group_end, chunk.message_end_time)
            elif opcode == Opcode.MESSAGE:  # an unchunked file
                if length < _MESSAGE_HEAD.size:
                    raise LogError(f"{path}: corrupt record at byte {offset} (message shorter than its header)")
                cid, _, log_time, _ = _MESSAGE_HEAD.unpack_from(body)
                if topics is None or cid in status.wanted_ids:
                    loose.add(body)
                group_end = max(group_end, log_time)
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                try:
                    reader.register(opcode, body)
                except Exception as exc:  # noqa: BLE001
                    raise LogError(f"{path}: corrupt record at byte {offset} ({type(exc).__name__})") from None
                reader.sync()
            elif opcode == Opcode.FOOTER:
                status.complete = True
                offset += 9 + length
                status.readable_bytes = offset
                break
            offset += 9 + length
            status.readable_bytes = offset
    piece = loose.piece()
    if piece is not None:
        group.append(piece)
    block = _block(group, status)
    if block is not None:
        yield block


def iter_log_messages(path: str | Path, status: StreamStatus, topics: set[str] | None = None) -> Iterator[LogMessage]:
    """Every message of the log (on `topics`, or all) in log-time order (ties keep file order)."""
    for block in iter_log_blocks(path, status, topics):
        heads = zip(block.channel_id.tolist(), block.sequence.tolist(), block.log_time.tolist(),
                    block.publish_time.tolist())
        for i, (cid, seq, log_time, publish_time) in enumerate(heads):
            yield LogMessage(cid, seq, log_time, publish_time, block.payload(i))
