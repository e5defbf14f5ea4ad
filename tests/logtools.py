"""Test helpers: read a log's records and write them back changed (reordered, corrupted, ...)."""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import NamedTuple

from mcap.reader import make_reader
from mcap.writer import Writer


class LogRecords(NamedTuple):
    """A log's mcap records."""

    schemas: dict  # id -> Schema
    channels: dict  # id -> Channel
    messages: list  # Message records, file order
    metadata: list
    attachments: list


def read_records(path: Path) -> LogRecords:
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        messages = [m for _, _, m in reader.iter_messages(log_time_order=False)]
        metadata = list(reader.iter_metadata())
        attachments = list(reader.iter_attachments())
    return LogRecords(summary.schemas, summary.channels, messages, metadata, attachments)


def rewrite(
    src: Path, dst: Path, messages: Callable[[list], Iterable] | None = None,
    schema_name: Callable[[str], str] | None = None, drop_topics: tuple[str, ...] = (),
    chunk_size: int = 1 << 20, flush_every: int | None = None, payload: Callable[[str, object], bytes] | None = None,
    log_time: Callable[[str, object], int] | None = None,
) -> Path:
    """Copy a log, letting the caller reorder/replace messages, change payloads and rename schemas.

    `messages` maps the list of mcap Message records (file order) to the records to write, in the
    order to write them; `payload(topic, message)` gives the data to write for a message (changed
    or its own); `log_time(topic, message)` the log time to write it with (changed or its own);
    `flush_every` closes a chunk after that many messages.
    """
    log = read_records(src)
    schemas, channels, msgs = log.schemas, log.channels, log.messages
    with open(dst, "wb") as f:
        w = Writer(f, chunk_size=chunk_size)
        w.start()
        schema_ids = {}
        for sid, s in schemas.items():
            name = schema_name(s.name) if schema_name else s.name
            schema_ids[sid] = w.register_schema(name, s.encoding, s.data)
        channel_ids = {}
        for cid, c in channels.items():
            if c.topic in drop_topics:
                continue
            channel_ids[cid] = w.register_channel(c.topic, c.message_encoding, schema_ids[c.schema_id], dict(c.metadata))
        for m in log.metadata:
            w.add_metadata(m.name, dict(m.metadata))
        for a in log.attachments:
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        out = messages(msgs) if messages else msgs
        for i, m in enumerate(out):
            if m.channel_id not in channel_ids:
                continue
            data = payload(channels[m.channel_id].topic, m) if payload else m.data
            t = log_time(channels[m.channel_id].topic, m) if log_time else m.log_time
            w.add_message(channel_ids[m.channel_id], t, data, m.publish_time, m.sequence)
            if flush_every and (i + 1) % flush_every == 0:
                w.flush()
        w.finish()
    return dst


class FileRecord(NamedTuple):
    """One top-level record of an MCAP file: where it starts, its opcode, and its bytes (header included)."""

    offset: int
    opcode: int
    raw: bytes


def file_records(data: bytes) -> tuple[list[FileRecord], bytes]:
    """The records between the leading magic and the trailing one, and that trailing magic."""
    records, pos = [], 8
    while pos + 9 <= len(data) - 8:
        opcode, length = struct.unpack_from("<BQ", data, pos)
        records.append(FileRecord(pos, opcode, data[pos : pos + 9 + length]))
        pos += 9 + length
    return records, data[pos:]
