"""Open a ridelog MCAP log safely: CRCs checked, truncation detected, errors named.

A complete log is read through its summary section, once its CRC (in the footer) checks. A log
without one (the recorder was killed), or whose summary is damaged, is scanned record by record
with mcap's StreamReader, which yields every complete chunk before the first damaged byte; what
was lost is reported (docs/log-format.md).
"""

from __future__ import annotations

import json
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import zstandard
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from ridelog.errors import LogError
from ridelog.logformat.integrity import unseal

#: What parsing a damaged record's bytes raises (mcap's record classes, struct, zstd, strings, numpy
#: indexing). Caught where records are parsed: each means the file is damaged there, not a bug.
RECORD_ERRORS = (McapError, zstandard.ZstdError, struct.error, ValueError, IndexError, KeyError, EOFError)


@dataclass
class ChannelInfo:
    topic: str
    schema: str
    encoding: str
    metadata: dict[str, str]
    count: int = 0
    first_ns: int | None = None
    last_ns: int | None = None


@dataclass
class LogSummary:
    """What a log holds, from its summary section or, if it has none, from a scan."""

    path: Path
    size: int
    library: str
    channels: dict[str, ChannelInfo] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0
    chunks: int = 0
    complete: bool = True
    problem: str = ""  # why the log is incomplete, and where
    readable_bytes: int = 0

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def scenario_parameters(self) -> dict:
        """The scenario's parameters (dotted keys) from the ridelog.scenario metadata record."""
        record = self.metadata.get("ridelog.scenario", {})
        return {k: json.loads(v) if _is_json(v) else v for k, v in record.items()}


def _is_json(text: str) -> bool:
    try:
        json.loads(text)
    except ValueError:
        return False
    return True


def check_file(path: str | Path) -> Path:
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file")
    if not path.is_file():
        raise LogError(f"{path}: not a file")
    with open(path, "rb") as f:
        magic = f.read(8)
    if magic != b"\x89MCAP0\r\n":
        raise LogError(f"{path}: not an MCAP file (bad magic bytes)")
    return path


_FOOTER = struct.Struct("<BQQQI")  # opcode, length, summary start, summary offset start, summary CRC


def summary_intact(f, size: int) -> bool:
    """Whether the file ends in a footer whose summary CRC (if it has one) matches the summary section."""
    if size < 8 + _FOOTER.size + 8:
        return False
    f.seek(size - 8 - _FOOTER.size)
    opcode, length, start, _, crc = _FOOTER.unpack(f.read(_FOOTER.size))
    if opcode != Opcode.FOOTER or length != _FOOTER.size - 9 or start >= size - 8 - _FOOTER.size:
        return False
    if crc == 0 or start == 0:
        return True
    f.seek(start)
    return zlib.crc32(f.read(size - 8 - 4 - start)) == crc


def read_summary(path: str | Path) -> LogSummary:
    """Summary of a log; falls back to a salvage scan when the summary section is missing or damaged."""
    path = check_file(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        try:
            summary = None
            if summary_intact(f, size):
                f.seek(0)
                reader = make_reader(f, validate_crcs=True)
                header = reader.get_header()
                summary = reader.get_summary()
        except (*RECORD_ERRORS, OSError):
            summary = None  # no usable summary section: the file was cut short, or is damaged
        if summary is None or summary.statistics is None:
            return scan(path)
        out = LogSummary(path=path, size=size, library=header.library, readable_bytes=size)
        stats = summary.statistics
        for cid, ch in summary.channels.items():
            schema = summary.schemas.get(ch.schema_id)
            out.channels[ch.topic] = ChannelInfo(
                topic=ch.topic, schema=schema.name if schema else "", encoding=ch.message_encoding,
                metadata=dict(ch.metadata), count=stats.channel_message_counts.get(cid, 0),
            )
        out.start_ns, out.end_ns, out.chunks = stats.message_start_time, stats.message_end_time, stats.chunk_count
        try:
            for m in reader.iter_metadata():
                out.metadata[m.name] = _checked_metadata(path, m.name, m.metadata)
            for a in reader.iter_attachments():
                out.attachments[a.name] = a.data
        except RECORD_ERRORS as exc:
            raise LogError(f"{path}: damaged metadata or attachment ({type(exc).__name__}: {exc})") from None
    return out


def _checked_metadata(path: Path, name: str, items: dict[str, str]) -> dict[str, str]:
    """A metadata record's items with its CRC checked and removed (logformat/integrity.py)."""
    body = unseal(name, dict(items))
    if body is None:
        raise LogError(f"{path}: damaged metadata record {name!r} (CRC mismatch)")
    return body


def scan(path: str | Path) -> LogSummary:
    """Read a log front to back (no summary needed), stopping at the first damaged record."""
    path = check_file(path)
    out = LogSummary(path=path, size=path.stat().st_size, library="", complete=False)
    schemas: dict[int, Schema] = {}
    by_id: dict[int, ChannelInfo] = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=True, record_size_limit=out.size)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel) and record.id not in by_id:  # the summary lists them again: kept
                    s = schemas.get(record.schema_id)
                    info = ChannelInfo(record.topic, s.name if s else "", record.message_encoding, dict(record.metadata))
                    by_id[record.id] = out.channels[record.topic] = info
                elif isinstance(record, Message):
                    info = by_id.get(record.channel_id)
                    if info is not None:
                        info.count += 1
                        info.first_ns = record.log_time if info.first_ns is None else min(info.first_ns, record.log_time)
                        info.last_ns = record.log_time if info.last_ns is None else max(info.last_ns, record.log_time)
                elif isinstance(record, Metadata):
                    out.metadata[record.name] = _checked_metadata(path, record.name, record.metadata)
                elif isinstance(record, Attachment):
                    out.attachments[record.name] = record.data
                elif isinstance(record, Header):
                    out.library = record.library
                out.readable_bytes = f.tell()
            else:  # the end magic read: a complete file that merely had no summary, or a damaged one
                end = f.tell()
                out.complete = end == out.size
                if not out.complete:
                    out.problem = f"{out.size - end} bytes after the log's end (byte {end} of {out.size})"
        except RECORD_ERRORS as exc:
            out.problem = (
                f"cut short or damaged after byte {out.readable_bytes} of {out.size} "
                f"({type(exc).__name__}{': ' + str(exc) if str(exc) else ''})"
            )
    firsts = [c.first_ns for c in out.channels.values() if c.first_ns is not None]
    lasts = [c.last_ns for c in out.channels.values() if c.last_ns is not None]
    out.start_ns, out.end_ns = (min(firsts), max(lasts)) if firsts else (0, 0)
    return out
