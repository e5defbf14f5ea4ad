"""Messages of a log in log-time order, a block at a time, with CRCs checked and memory bounded.

The file is read front to back, record by record (`replay.file_records`; every chunk checked
against its CRC: mcap's reader by default silently returns corrupted chunks). Each decompressed
chunk is walked by compiled code (`replay.records`): the headers of its messages on the wanted
channels become columns, their payloads stay in the chunk's bytes. Chunks whose time ranges overlap are merged in groups and sorted
by log time (stable: equal times keep file order), so a `MessageBlock` holds one group in log-time
order whatever the writer did, and memory holds one group (one chunk for ridelog's own logs).

Damage (docs/log-format.md): a file cut short, or whose records stop fitting together (a length,
opcode or record that cannot be right), is read up to the last intact record before it and the
damage is reported in the `StreamStatus`, not raised; so is a chunk repeated (skipped) or one whose
messages come after later ones were read (those messages dropped). A chunk that fails its CRC or does
not decompress raises a LogError naming the file and the byte offset.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Header, Schema

from ridelog.errors import LogError
from ridelog.replay.file_records import Damage, decompress, read_chunk, read_exactly, records
from ridelog.replay.logfile import RECORD_ERRORS, check_file
from ridelog.replay.records import ChunkRecords, walk_chunk


@dataclass
class StreamStatus:
    """Filled while streaming: how far the file was readable, and what was damaged.

    `complete`: read to its footer with nothing damaged, skipped or dropped; `problem`: what was
    not (each problem, in file order, joined by "; ")."""

    complete: bool = False
    problem: str = ""
    readable_bytes: int = 0
    messages: int = 0
    last_ns: int = 0
    duplicate_chunks: int = 0  # chunks identical to one already read, skipped
    out_of_order: int = 0  # messages older than ones already read (a chunk out of place), dropped
    unknown_channel: int = 0  # messages on a channel whose record had not been read, dropped
    first_lost_ns: int | None = None  # the earliest log time of a message dropped (None: none)
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    wanted_ids: set[int] = field(default_factory=set)

    def lost_at(self, log_ns: int) -> None:
        """A message at log_ns was dropped."""
        self.first_lost_ns = log_ns if self.first_lost_ns is None else min(self.first_lost_ns, log_ns)

    def note(self, problem: str) -> None:
        """Record a problem (the log is then not complete)."""
        self.problem = f"{self.problem}; {problem}" if self.problem else problem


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


_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


class _Columns(NamedTuple):
    """Message headers as columns, as a MessageBlock holds them after its data."""

    channel_id: np.ndarray  # uint16
    sequence: np.ndarray  # uint32
    log_time: np.ndarray  # int64, ns
    publish_time: np.ndarray  # int64, ns
    offset: np.ndarray  # int64: payload start in the piece's data
    length: np.ndarray  # int64


class _Piece(NamedTuple):
    """Messages of one chunk (or of consecutive unchunked records), file order."""

    data: np.ndarray
    columns: _Columns


class _ChunkPiece(NamedTuple):
    """A chunk's wanted messages, and the log-time range of all its messages (None if it has none)."""

    piece: _Piece
    times: tuple[int, int] | None


class _Reader:
    """Keeps which channels are wanted, and turns chunks into pieces of wanted messages."""

    def __init__(self, status: StreamStatus, topics: set[str] | None) -> None:
        self.status, self.topics = status, topics
        self.wanted = np.zeros(1 << 16, dtype=np.bool_)  # by channel id
        self.known = np.zeros(1 << 16, dtype=np.bool_)  # by channel id: its Channel record was read

    def register(self, opcode: int, body: bytes | memoryview) -> int | None:
        """Parse and register a Schema or Channel record; the channel id if it is newly wanted."""
        if opcode == Opcode.SCHEMA:
            record = read_exactly(Schema, body)
            self.status.schemas[record.id] = record
            return None
        record = read_exactly(Channel, body)
        self.status.channels[record.id] = record
        self.known[record.id] = True
        if (self.topics is None or record.topic in self.topics) and record.id not in self.status.wanted_ids:
            self.status.wanted_ids.add(record.id)
            return record.id
        return None

    def chunk_piece(self, chunk: Chunk) -> _ChunkPiece:
        """The chunk's messages on wanted channels (all if no topics); its schemas and channels registered.

        A channel registered inside the chunk is wanted from its record on, as when walking it in order.
        The time range is that of the messages themselves (the chunk's header is not covered by its CRC).
        """
        data = np.frombuffer(decompress(chunk), dtype=np.uint8)
        recs: ChunkRecords = walk_chunk(data)
        heads = recs.heads
        from_record: dict[int, int] = {}
        for index, opcode, start, end in recs.others:
            if opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
                cid = self.register(opcode, data[start:end].tobytes())
                if cid is not None:
                    from_record[cid] = index
        times = (int(heads.log_time.min()), int(heads.log_time.max())) if heads.log_time.size else None
        unknown = ~self.known[heads.channel_id]
        if unknown.any():  # messages before their channel's record (a chunk out of place): lost
            self.status.unknown_channel += int(np.count_nonzero(unknown))
            self.status.lost_at(int(heads.log_time[unknown].min()))
        columns = _Columns(heads.channel_id, heads.sequence, heads.log_time, heads.publish_time, heads.offset, heads.length)
        if self.topics is None:
            return _ChunkPiece(_Piece(data, columns), times)
        keep = self.wanted[heads.channel_id]
        for cid, index in from_record.items():
            keep |= (heads.channel_id == cid) & (heads.record_index > index)
            self.wanted[cid] = True
        if keep.all():
            return _ChunkPiece(_Piece(data, columns), times)
        kept = np.flatnonzero(keep)
        return _ChunkPiece(_Piece(data, _Columns(*(c[kept] for c in columns))), times)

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
        piece = _Piece(np.frombuffer(bytes(self.data), dtype=np.uint8), _Columns(*(c.astype(d) for c, d in zip(cols, dtypes))))
        self.data, self.heads = bytearray(), []
        return piece


def _block(pieces: list[_Piece], status: StreamStatus) -> MessageBlock | None:
    """One group's pieces as a block in log-time order (stable sort: ties keep file order)."""
    pieces = [p for p in pieces if p.columns.channel_id.size]
    if not pieces:
        return None
    if len(pieces) == 1:
        data, cols = pieces[0]
    else:
        data = np.concatenate([p.data for p in pieces])
        starts = np.cumsum([0] + [p.data.size for p in pieces[:-1]])
        cols = _Columns(*(np.concatenate(parts) for parts in zip(*(p.columns for p in pieces))))
        cols = cols._replace(offset=np.concatenate([p.columns.offset + s for p, s in zip(pieces, starts.tolist())]))
    log_time = cols.log_time
    if log_time.size > 1 and not bool(np.all(log_time[1:] >= log_time[:-1])):
        order = np.argsort(log_time, kind="stable")
        cols = _Columns(*(c[order] for c in cols))
    block = MessageBlock(data, *cols)
    status.messages += len(block)
    status.last_ns = int(block.log_time[-1])
    return block


class _LogWalk:
    """What `iter_log_blocks` keeps from record to record: the group of chunks whose time ranges
    overlap (a block once a chunk starts after it), the chunks read, and what was damaged."""

    def __init__(self, path: Path, status: StreamStatus, topics: set[str] | None) -> None:
        self.path, self.status, self.topics = path, status, topics
        self.reader = _Reader(status, topics)
        self.loose = _Loose()
        self.group: list[_Piece] = []
        self.group_end = -1
        self.yielded_end: int | None = None  # the last log time of the blocks yielded
        self.seen: set[tuple[int, int, int, int]] = set()  # (CRC, size, start, end) of the chunks read
        self.first_repeat = self.first_older = 0  # the byte of the first chunk repeated, and of the first out of order
        self.footer = False

    def record(self, offset: int, opcode: int, body: bytes | None) -> MessageBlock | None:
        """Take the record at `offset`; the block of the group it ends, if any. `Damage` if it cannot be right."""
        if opcode != Opcode.MESSAGE:
            self._gather_loose()  # the unchunked messages before this record, in file order
        if opcode == Opcode.CHUNK:
            return self._chunk(offset, body)
        if opcode == Opcode.MESSAGE:  # an unchunked file
            if len(body) < _MESSAGE_HEAD.size:
                raise Damage(offset, "a message record shorter than its header")
            cid, _, log_time, _ = _MESSAGE_HEAD.unpack_from(body)
            if self.topics is None or cid in self.status.wanted_ids:
                self.loose.add(body)
            self.group_end = max(self.group_end, log_time)
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
            try:
                self.reader.register(opcode, body)
            except RECORD_ERRORS as exc:
                raise Damage(offset, f"damaged {'schema' if opcode == Opcode.SCHEMA else 'channel'} record: {exc}") from None
            self.reader.sync()
        elif opcode == Opcode.HEADER:
            try:
                read_exactly(Header, body)
            except RECORD_ERRORS as exc:
                raise Damage(offset, f"damaged header record: {exc}") from None
        elif opcode == Opcode.FOOTER:
            self.footer = True
        return None

    def _chunk(self, offset: int, body: bytes) -> MessageBlock | None:
        """A chunk record: its wanted messages join the group (a repeated chunk skipped, messages older than
        the blocks yielded dropped); the group before it as a block if the chunk starts after it."""
        try:
            chunk = read_chunk(body)
        except RECORD_ERRORS as exc:
            raise Damage(offset, f"damaged chunk record: {exc}") from None
        key = (chunk.uncompressed_crc, chunk.uncompressed_size, chunk.message_start_time, chunk.message_end_time)
        if chunk.uncompressed_crc and key in self.seen:
            self.status.duplicate_chunks += 1
            self.first_repeat = self.first_repeat or offset
            return None
        self.seen.add(key)
        try:
            piece, times = self.reader.chunk_piece(chunk)
        except RECORD_ERRORS as exc:  # CRC, zstd/lz4, records that do not fit, Schema/Channel
            raise LogError(f"{self.path}: corrupt chunk at byte {offset} ({type(exc).__name__}: {exc})") from None
        block = None
        if times is not None:
            if self.yielded_end is not None and times[0] <= self.yielded_end:
                piece = _drop_older(piece, self.yielded_end, self.status)
                self.first_older = self.first_older or offset
            if self.group and times[0] > self.group_end:
                block = _block(self.group, self.status)
                self.group = []
                self.yielded_end = self.group_end
            self.group_end = max(self.group_end, times[1])
        self.group.append(piece)
        return block

    def _gather_loose(self) -> None:
        piece = self.loose.piece()
        if piece is not None:
            self.group.append(piece)

    def finish(self) -> MessageBlock | None:
        """After the last record read: the problems noted, and the last group as a block."""
        status = self.status
        if status.duplicate_chunks:
            status.note(f"repeated chunks skipped: {status.duplicate_chunks} (the first at byte {self.first_repeat})")
        if status.out_of_order:
            status.note(f"messages older than ones already read dropped: {status.out_of_order} "
                        f"(a chunk out of place, the first at byte {self.first_older})")
        if status.unknown_channel:
            status.note(f"messages before the record of their channel dropped: {status.unknown_channel}")
        status.complete = self.footer and not status.problem
        self._gather_loose()
        return _block(self.group, status)


def iter_log_blocks(path: str | Path, status: StreamStatus, topics: set[str] | None = None) -> Iterator[MessageBlock]:
    """The messages of the log (on `topics`, or all) in log-time order, one block per chunk group.

    The records are walked directly (opcode, length): message indexes and the summary are skipped by
    their length, chunks are checked against their CRC and walked by `replay.records.walk_chunk`.
    Reading stops at the first damaged record (`status.problem` says where); a chunk repeated is
    skipped, the messages of a chunk older than ones already yielded are dropped (both noted).
    """
    path = check_file(path)
    size = path.stat().st_size
    walk = _LogWalk(path, status, topics)
    with open(path, "rb") as f:
        f.read(8)  # magic, checked by check_file
        try:
            for offset, opcode, length, body in records(f, size):
                block = walk.record(offset, opcode, body)
                if block is not None:
                    yield block
                status.readable_bytes = offset + 9 + length
        except Damage as damage:
            status.note(f"cut short or damaged after byte {damage.offset} of {size} ({damage.why})")
    block = walk.finish()
    if block is not None:
        yield block


def _drop_older(piece: _Piece, yielded_end: int, status: StreamStatus) -> _Piece:
    """The piece without its messages at or before `yielded_end` (they belong to blocks already yielded)."""
    log_time = piece.columns.log_time
    keep = log_time > yielded_end
    dropped = int(keep.size - np.count_nonzero(keep))
    if dropped:
        status.out_of_order += dropped
        status.lost_at(int(log_time[~keep].min()))
    return _Piece(piece.data, _Columns(*(c[keep] for c in piece.columns)))


def iter_log_messages(path: str | Path, status: StreamStatus, topics: set[str] | None = None) -> Iterator[LogMessage]:
    """Every message of the log (on `topics`, or all) in log-time order (ties keep file order)."""
    for block in iter_log_blocks(path, status, topics):
        heads = zip(block.channel_id.tolist(), block.sequence.tolist(), block.log_time.tolist(),
                    block.publish_time.tolist())
        for i, (cid, seq, log_time, publish_time) in enumerate(heads):
            yield LogMessage(cid, seq, log_time, publish_time, block.payload(i))
