"""Messages of a log in log-time order, with CRCs checked and memory bounded.

The file is read front to back with mcap's StreamReader (CRC validation on; the reader's default
silently returns corrupted chunks). Chunks whose time ranges overlap are merged in groups, so the
messages come out in log-time order whatever the writer did, while memory holds one group of chunks
(one chunk for ridelog's own logs). A file with no summary (a killed recorder) is read the same way
up to its first incomplete record; the damage is reported, not raised. A corrupt chunk raises a
LogError naming the file and the byte offset.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, DataEnd, Footer, Message, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk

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


def iter_log_messages(path: str | Path, status: StreamStatus) -> Iterator[Message]:
    """Every message of the log in log-time order (ties keep file order)."""
    path = check_file(path)
    group: list[Message] = []
    group_end = -1
    with open(path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True, validate_crcs=True)
        records = reader.records
        offset = f.tell()
        while True:
            try:
                record = next(records)
            except StopIteration:
                status.complete = True
                break
            except CRCValidationError as exc:
                raise LogError(f"{path}: corrupt data at byte {offset} ({exc})") from None
            except (McapError, EOFError, ValueError) as exc:
                status.problem = (
                    f"cut short or damaged after byte {offset} of {path.stat().st_size} ({type(exc).__name__})"
                )
                break
            if isinstance(record, Chunk):
                try:
                    inner = breakup_chunk(record, validate_crc=True)
                except Exception as exc:  # noqa: BLE001 - zstd/lz4/CRC errors all mean a corrupt chunk
                    raise LogError(f"{path}: corrupt chunk at byte {offset} ({type(exc).__name__}: {exc})") from None
                if group and record.message_start_time > group_end:
                    yield from _flush(group, status)
                    group = []
                for r in inner:
                    if isinstance(r, Message):
                        group.append(r)
                    else:
                        _register(r, status)
                group_end = max(group_end, record.message_end_time)
            elif isinstance(record, Message):  # an unchunked file
                group.append(record)
                group_end = max(group_end, record.log_time)
            elif isinstance(record, (DataEnd, Footer)):
                pass
            else:
                _register(record, status)
            offset = f.tell()
            status.readable_bytes = offset
    yield from _flush(group, status)


def _register(record, status: StreamStatus) -> None:
    if isinstance(record, Schema):
        status.schemas[record.id] = record
    elif isinstance(record, Channel):
        status.channels[record.id] = record


def _flush(group: list[Message], status: StreamStatus) -> Iterator[Message]:
    group.sort(key=lambda m: m.log_time)  # stable: equal times keep file order
    for m in group:
        status.messages += 1
        status.last_ns = m.log_time
        yield m
