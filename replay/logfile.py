"""Open a ridelog MCAP log safely: CRCs checked, truncation detected, errors named.

A complete log is read through its summary section. A log without one (the recorder was killed)
is scanned record by record with mcap's StreamReader, which yields every complete chunk before
the cut; what was lost is reported (docs/log-format.md).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from ridelog.errors import LogError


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


def read_summary(path: str | Path) -> LogSummary:
    """Summary of a log; falls back to a salvage scan when the summary section is missing."""
    path = check_file(path)
    size = path.stat().st_size
    with open(path, "rb") as f:
        try:
            reader = make_reader(f, validate_crcs=True)
            header = reader.get_header()
            summary = reader.get_summary()
        except (McapError, ValueError, EOFError, OSError):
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
                out.metadata[m.name] = dict(m.metadata)
            for a in reader.iter_attachments():
                out.attachments[a.name] = a.data
        except (McapError, ValueError) as exc:
            raise LogError(f"{path}: damaged metadata or attachment: {exc}") from None
    return out


def scan(path: str | Path) -> LogSummary:
    """Read a log front to back (no summary needed), stopping at the first damaged record."""
    path = check_file(path)
    out = LogSummary(path=path, size=path.stat().st_size, library="", complete=False)
    schemas: dict[int, Schema] = {}
    by_id: dict[int, ChannelInfo] = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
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
                    out.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    out.attachments[record.name] = record.data
                out.readable_bytes = f.tell()
            else:
                out.complete = True  # a complete file that merely had no summary
        except (McapError, ValueError, EOFError) as exc:
            out.problem = (
                f"cut short or damaged after byte {out.readable_bytes} of {out.size} "
                f"({type(exc).__name__}{': ' + str(exc) if str(exc) else ''})"
            )
        try:
            out.library = reader.header.library if getattr(reader, "header", None) else ""
        except Exception:  # noqa: BLE001 - the header is informative only
            out.library = ""
    firsts = [c.first_ns for c in out.channels.values() if c.first_ns is not None]
    lasts = [c.last_ns for c in out.channels.values() if c.last_ns is not None]
    out.start_ns, out.end_ns = (min(firsts), max(lasts)) if firsts else (0, 0)
    return out
