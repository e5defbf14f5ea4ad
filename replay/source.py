"""Messages of a log in log-time order, a block at a time, with CRCs checked and memory bounded.

The file is read front to back, record by record (every chunk checked against its CRC: mcap's reader
by default silently returns corrupted chunks). Each decompressed chunk is walked by compiled code
(`replay.records`): the headers of its messages on the wanted channels become columns, their
payloads stay in the chunk's bytes. Chunks whose time ranges overlap are merged in groups and sorted
by log time (stable: equal times keep file order), so a `MessageBlock` holds one group in log-time
order whatever the writer did, and memory holds one group (one chunk for ridelog's own logs).

Damage (docs/log-format.md): a file cut short, or whose records stop fitting together (a length,
opcode or record that cannot be right), is read up to the last intact record before it and the
damage is reported in the `StreamStatus`, not raised; so is a chunk repeated (skipped) or one whose
messages come after later ones were read (those messages dropped). A chunk that fails its CRC or does
not decompress raises a LogError naming the file and the byte offset.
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
from mcap.records import Channel, Chunk, Header, Schema
from mcap.stream_reader import CRCValidationError

from ridelog.errors import LogError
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


_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_COLUMNS = ("channel_id", "sequence", "log_time", "publish_time", "offset", "length")
_ZSTD = zstandard.ZstdDecompressor()


#: Opcodes MCAP defines (0x01-0x0F) or leaves to extensions (0x80-0xFF): any other is a damaged record header.
_KNOWN_OPCODES = frozenset(range(0x01, 0x10)) | frozenset(range(0x80, 0x100))


def _decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        data = _ZSTD.decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        try:
            data = lz4.frame.decompress(chunk.data)
        except RuntimeError as exc:  # lz4's only error type
            raise ValueError(f"lz4: {exc}") from None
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


class _ChunkPiece(NamedTuple):
    """A chunk's wanted messages, and the log-time range of all its messages (None if it has none)."""

    piece: _Piece
    times: tuple[int, int] | None


def _read_exactly(cls, body: bytes | memoryview):
    """A record of class `cls` that fills its body exactly; ValueError if it does not."""
    stream = ReadDataStream(io.BytesIO(body))
    record = cls.read(stream)
    if stream.count != len(body):
        raise ValueError(f"{cls.__name__} record of {len(body)} bytes holds {stream.count}")
    return record


class _Reader:
    """Keeps which channels are wanted, and turns chunks into pieces of wanted messages."""

    def __init__(self, status: StreamStatus, topics: set[str] | None) -> None:
        self.status, self.topics = status, topics
        self.wanted = np.zeros(1 << 16, dtype=np.bool_)  # by channel id
        self.known = np.zeros(1 << 16, dtype=np.bool_)  # by channel id: its Channel record was read

    def register(self, opcode: int, body: bytes | memoryview) -> int | None:
        """Parse and register a Schema or Channel record; the channel id if it is newly wanted."""
        if opcode == Opcode.SCHEMA:
            record = _read_exactly(Schema, body)
            self.status.schemas[record.id] = record
            return None
        record = _read_exactly(Channel, body)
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
        data = np.frombuffer(_decompress(chunk), dtype=np.uint8)
        recs: ChunkRecords = walk_chunk(data)
        from_record: dict[int, int] = {}
        for index, opcode, start, end in recs.others:
            if opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
                cid = self.register(opcode, data[start:end].tobytes())
                if cid is not None:
                    from_record[cid] = index
        times = (int(recs.log_time.min()), int(recs.log_time.max())) if recs.log_time.size else None
        unknown = ~self.known[recs.channel_id]
        if unknown.any():  # messages before their channel's record (a chunk out of place): lost
            self.status.unknown_channel += int(np.count_nonzero(unknown))
            self.status.lost_at(int(recs.log_time[unknown].min()))
        columns = (recs.channel_id, recs.sequence, recs.log_time, recs.publish_time, recs.offset, recs.length)
        if self.topics is None:
            return _ChunkPiece(_Piece(data, columns), times)
        keep = self.wanted[recs.channel_id]
        for cid, index in from_record.items():
            keep |= (recs.channel_id == cid) & (recs.record_index > index)
            self.wanted[cid] = True
        if keep.all():
            return _ChunkPiece(_Piece(data, columns), times)
        kept = np.flatnonzero(keep)
        return _ChunkPiece(_Piece(data, tuple(c[kept] for c in columns)), times)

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


_CHUNK_HEAD = struct.Struct("<QQQII")  # start and end time, uncompressed size and CRC, compression length


def _read_chunk(body: bytes) -> Chunk:
    """A Chunk record that fills its body exactly (its records not copied); ValueError if it does not."""
    start, end, size, crc, name_length = _CHUNK_HEAD.unpack_from(body)
    name_end = _CHUNK_HEAD.size + name_length
    (length,) = struct.unpack_from("<Q", body, name_end)
    if name_end + 8 + length != len(body):
        raise ValueError(f"chunk record of {len(body)} bytes holds {name_end + 8 + length}")
    compression = str(body[_CHUNK_HEAD.size : name_end], "utf-8")
    return Chunk(compression=compression, data=memoryview(body)[name_end + 8 :], message_end_time=end,
                 message_start_time=start, uncompressed_crc=crc, uncompressed_size=size)


class _Damage(Exception):
    """The record at `offset` cannot be right: the file is read up to it."""

    def __init__(self, offset: int, why: str) -> None:
        super().__init__(why)
        self.offset, self.why = offset, why


#: The records `iter_log_blocks` reads the bodies of; the others (message indexes, the summary) are skipped by seeking.
_READ = frozenset((Opcode.HEADER, Opcode.FOOTER, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.CHUNK))


def _records(f, size: int) -> Iterator[tuple[int, int, int, bytes | None]]:
    """(offset, opcode, length, body) of each record after the magic, up to and including the footer;
    the body None for a record not in `_READ` (skipped by seeking).

    Raises `_Damage` where a record header cannot be right: cut short, an opcode MCAP does not
    define, a length past the end of the file, a first record that is not the header, a footer that
    does not end the file."""
    offset = 8
    while True:
        head = f.read(9)
        if len(head) < 9:
            raise _Damage(offset, "no footer")
        opcode, length = _RECORD_HEAD.unpack(head)
        if opcode not in _KNOWN_OPCODES:
            raise _Damage(offset, f"unknown record opcode 0x{opcode:02x}")
        if length > size - offset - 9:
            raise _Damage(offset, f"record of {length} bytes")
        if (offset == 8) != (opcode == Opcode.HEADER):
            raise _Damage(offset, "no header record" if offset == 8 else "a second header record")
        if opcode == Opcode.FOOTER and offset + 9 + length != size - 8:
            raise _Damage(offset, "a footer before the end of the file")
        if opcode in _READ:
            yield offset, opcode, length, f.read(length)
        else:
            f.seek(length, io.SEEK_CUR)
            yield offset, opcode, length, None
        offset += 9 + length
        if opcode == Opcode.FOOTER:
            return


def iter_log_blocks(path: str | Path, status: StreamStatus, topics: set[str] | None = None) -> Iterator[MessageBlock]:
    """The messages of the log (on `topics`, or all) in log-time order, one block per chunk group.

    The records are walked directly (opcode, length): message indexes and the summary are skipped by
    their length, chunks are checked against their CRC and walked by `replay.records.walk_chunk`.
    Reading stops at the first damaged record (`status.problem` says where); a chunk repeated is
    skipped, the messages of a chunk older than ones already yielded are dropped (both noted).
    """
    path = check_file(path)
    size = path.stat().st_size
    reader = _Reader(status, topics)
    loose = _Loose()
    group: list[_Piece] = []
    group_end = -1
    yielded_end: int | None = None  # the last log time of the blocks yielded
    seen: set[tuple[int, int, int, int]] = set()  # (CRC, size, start, end) of the chunks read
    first_repeat = first_older = 0  # the byte of the first chunk repeated, and of the first out of order
    footer = False
    with open(path, "rb") as f:
        f.read(8)  # magic, checked by check_file
        try:
            for offset, opcode, length, body in _records(f, size):
                if opcode != Opcode.MESSAGE:
                    piece = loose.piece()  # the unchunked messages before this record, in file order
                    if piece is not None:
                        group.append(piece)
                if opcode == Opcode.CHUNK:
                    try:
                        chunk = _read_chunk(body)
                    except RECORD_ERRORS as exc:
                        raise _Damage(offset, f"damaged chunk record: {exc}") from None
                    key = (chunk.uncompressed_crc, chunk.uncompressed_size, chunk.message_start_time, chunk.message_end_time)
                    if chunk.uncompressed_crc and key in seen:
                        status.duplicate_chunks += 1
                        first_repeat = first_repeat or offset
                    else:
                        seen.add(key)
                        try:
                            piece, times = reader.chunk_piece(chunk)
                        except RECORD_ERRORS as exc:  # CRC, zstd/lz4, records that do not fit, Schema/Channel
                            raise LogError(f"{path}: corrupt chunk at byte {offset} ({type(exc).__name__}: {exc})") from None
                        if times is not None:
                            if yielded_end is not None and times[0] <= yielded_end:
                                piece = _drop_older(piece, yielded_end, status)
                                first_older = first_older or offset
                            if group and times[0] > group_end:
                                block = _block(group, status)
                                group = []
                                yielded_end = group_end
                                if block is not None:
                                    yield block
                            group_end = max(group_end, times[1])
                        group.append(piece)
                elif opcode == Opcode.MESSAGE:  # an unchunked file
                    if len(body) < _MESSAGE_HEAD.size:
                        raise _Damage(offset, "a message record shorter than its header")
                    cid, _, log_time, _ = _MESSAGE_HEAD.unpack_from(body)
                    if topics is None or cid in status.wanted_ids:
                        loose.add(body)
                    group_end = max(group_end, log_time)
                elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                    try:
                        reader.register(opcode, body)
                    except RECORD_ERRORS as exc:
                        raise _Damage(offset, f"damaged {'schema' if opcode == Opcode.SCHEMA else 'channel'} record: {exc}") from None
                    reader.sync()
                elif opcode == Opcode.HEADER:
                    try:
                        _read_exactly(Header, body)
                    except RECORD_ERRORS as exc:
                        raise _Damage(offset, f"damaged header record: {exc}") from None
                elif opcode == Opcode.FOOTER:
                    footer = True
                status.readable_bytes = offset + 9 + length
        except _Damage as damage:
            status.note(f"cut short or damaged after byte {damage.offset} of {size} ({damage.why})")
    if status.duplicate_chunks:
        status.note(f"repeated chunks skipped: {status.duplicate_chunks} (the first at byte {first_repeat})")
    if status.out_of_order:
        status.note(f"messages older than ones already read dropped: {status.out_of_order} "
                    f"(a chunk out of place, the first at byte {first_older})")
    if status.unknown_channel:
        status.note(f"messages before the record of their channel dropped: {status.unknown_channel}")
    status.complete = footer and not status.problem
    piece = loose.piece()
    if piece is not None:
        group.append(piece)
    block = _block(group, status)
    if block is not None:
        yield block


def _drop_older(piece: _Piece, yielded_end: int, status: StreamStatus) -> _Piece:
    """The piece without its messages at or before `yielded_end` (they belong to blocks already yielded)."""
    log_time = piece.columns[2]
    keep = log_time > yielded_end
    dropped = int(keep.size - np.count_nonzero(keep))
    if dropped:
        status.out_of_order += dropped
        status.lost_at(int(log_time[~keep].min()))
    return _Piece(piece.data, tuple(c[keep] for c in piece.columns))


def iter_log_messages(path: str | Path, status: StreamStatus, topics: set[str] | None = None) -> Iterator[LogMessage]:
    """Every message of the log (on `topics`, or all) in log-time order (ties keep file order)."""
    for block in iter_log_blocks(path, status, topics):
        heads = zip(block.channel_id.tolist(), block.sequence.tolist(), block.log_time.tolist(),
                    block.publish_time.tolist())
        for i, (cid, seq, log_time, publish_time) in enumerate(heads):
            yield LogMessage(cid, seq, log_time, publish_time, block.payload(i))
