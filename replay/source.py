"""Messages of a log in log-time order, with CRCs checked and memory bounded.

The file is read front to back, record by record (every chunk checked against its CRC: mcap's reader
by default silently returns corrupted chunks). Chunks whose time ranges overlap are merged in groups, so the
messages come out in log-time order whatever the writer did, while memory holds one group of chunks
(one chunk for ridelog's own logs). A file with no summary (a killed recorder) is read the same way
up to its first incomplete record; the damage is reported, not raised. A corrupt chunk raises a
LogError naming the file and the byte offset.
"""

from __future__ import annotations

import io
import struct
import zlib
from dataclasses import dataclass, field
from operator import itemgetter
from pathlib import Path
from typing import Iterator, NamedTuple

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Schema
from mcap.stream_reader import CRCValidationError

from replay.logfile import check_file
from ridelog.errors import LogError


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
    """A message record, without the cost of mcap's record objects."""

    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


_LOG_TIME = itemgetter(2)
_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def _decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "zstd":
        data = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.decompress(chunk.data)
    elif chunk.compression == "":
        data = chunk.data
    else:
        raise ValueError(f"unsupported chunk compression '{chunk.compression}'")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise CRCValidationError(chunk.uncompressed_crc, zlib.crc32(data), chunk)
    return data


def chunk_records(chunk: Chunk, wanted: set[str] | None, status: StreamStatus) -> list[LogMessage]:
    """The messages of a chunk on wanted topics (all if None); schema and channel records registered.

    Parses the records directly (opcode, length, fixed message header) and skips the messages no one
    asked for without building objects: the replay's per-message cost is mostly here.
    """
    data = _decompress(chunk)
    out: list[LogMessage] = []
    keep = status.wanted_ids
    pos, end = 0, len(data)
    head, message_head = _RECORD_HEAD.unpack_from, _MESSAGE_HEAD.unpack_from
    while pos < end:
        opcode, length = head(data, pos)
        body = pos + 9
        pos = body + length
        if opcode == Opcode.MESSAGE:
            cid, seq, log_time, publish_time = message_head(data, body)
            if wanted is None or cid in keep:
                out.append(LogMessage(cid, seq, log_time, publish_time, data[body + 22 : pos]))
        elif opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
            stream = ReadDataStream(io.BytesIO(data[body:pos]))
            record = Channel.read(stream) if opcode == Opcode.CHANNEL else Schema.read(stream)
            _register(record, status)
            if opcode == Opcode.CHANNEL and (wanted is None or record.topic in wanted):
                keep.add(record.id)
    return out


def iter_log_messages(path: str | Path, status: StreamStatus, topics: set[str] | None = None) -> Iterator[LogMessage]:
    """Every message of the log (on `topics`, or all) in log-time order (ties keep file order).

    The records are walked directly (opcode, length): message indexes and the summary are skipped by
    their length, chunks are checked against their CRC and parsed by `chunk_records`.
    """
    path = check_file(path)
    size = path.stat().st_size
    group: list[LogMessage] = []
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
            if opcode == Opcode.CHUNK:
                try:
                    chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
                    inner = chunk_records(chunk, topics, status)
                except Exception as exc:  # noqa: BLE001 - zstd/lz4/CRC/record errors all mean a corrupt chunk
                    raise LogError(f"{path}: corrupt chunk at byte {offset} ({type(exc).__name__}: {exc})") from None
                if group and chunk.message_start_time > group_end:
                    yield from _flush(group, status)
                    group = []
                group.extend(inner)
                group_end = max(group_end, chunk.message_end_time)
            elif opcode == Opcode.MESSAGE:  # an unchunked file
                cid, seq, log_time, publish_time = _MESSAGE_HEAD.unpack_from(body)
                if topics is None or cid in status.wanted_ids:
                    group.append(LogMessage(cid, seq, log_time, publish_time, body[22:]))
                group_end = max(group_end, log_time)
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                try:
                    stream = ReadDataStream(io.BytesIO(body))
                    record = Channel.read(stream) if opcode == Opcode.CHANNEL else Schema.read(stream)
                except Exception as exc:  # noqa: BLE001
                    raise LogError(f"{path}: corrupt record at byte {offset} ({type(exc).__name__})") from None
                _register(record, status)
                if opcode == Opcode.CHANNEL and (topics is None or record.topic in topics):
                    status.wanted_ids.add(record.id)
            elif opcode == Opcode.FOOTER:
                status.complete = True
                offset += 9 + length
                status.readable_bytes = offset
                break
            offset += 9 + length
            status.readable_bytes = offset
    yield from _flush(group, status)


def _register(record, status: StreamStatus) -> None:
    if isinstance(record, Schema):
        status.schemas[record.id] = record
    elif isinstance(record, Channel):
        status.channels[record.id] = record


def _flush(group: list[LogMessage], status: StreamStatus) -> Iterator[LogMessage]:
    group.sort(key=_LOG_TIME)  # stable: equal times keep file order
    for m in group:
        status.messages += 1
        status.last_ns = m.log_time
        yield m
