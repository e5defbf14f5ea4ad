"""mcap's Writer with its chunk indexes in a temporary file, so that its memory does not grow with the log.

mcap's `Writer` keeps one `ChunkIndex` per chunk (about 1 kB of Python objects each) until `finish`
writes them all in the summary section, which it builds in memory too. The recorder closes a chunk at
every flush, once per simulated second, so that is 3.6 MB an hour of log, 1 GB in twelve days. This
writer moves each chunk index to `spool` (a temporary file), serialized as the summary holds it, after
every flush, and its `finish` writes the summary section with the chunk indexes copied from the spool in
blocks. The file's bytes are those mcap's Writer writes (the tests' golden digests hold them).

It uses the Writer's private state (name-mangled attributes), checked when the writer is made; mcap is
pinned in requirements.lock.
"""

from __future__ import annotations

import struct
import zlib
from typing import IO, Any

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import DataEnd, Footer, SummaryOffset
from mcap.writer import MCAP0_MAGIC, IndexType, Writer

#: The private attributes of mcap's Writer this class reads (mcap 1.6).
_PRIVATE = (
    "chunk_indices", "record_builder", "stream", "data_section_crc", "schemas", "channels", "statistics",
    "attachment_indexes", "metadata_indexes", "summary_offsets", "index_types", "repeat_schemas",
    "repeat_channels", "use_statistics", "use_summary_offsets", "enable_crcs", "should_close",
)
_COPY_BLOCK = 1 << 20  # bytes of the spool copied at a time


class SpooledIndexWriter(Writer):
    """A `Writer` whose chunk indexes wait in `spool` (a binary file open for writing and reading), not in memory."""

    def __init__(self, output: IO[bytes], spool: IO[bytes], **kwargs: Any) -> None:
        super().__init__(output, **kwargs)
        missing = [name for name in _PRIVATE if not hasattr(self, f"_Writer__{name}")]
        if missing or not hasattr(self, "_Writer__finalize_chunk"):
            raise RuntimeError(f"mcap's Writer has changed (no {', '.join(missing) or '__finalize_chunk'}): "
                               "see recorder/writer.py")
        self._spool = spool
        self.spooled = 0  # bytes of chunk indexes in the spool

    def _private(self, name: str) -> Any:
        return getattr(self, f"_Writer__{name}")

    def flush(self) -> None:
        super().flush()
        self._spool_chunk_indexes()

    def _spool_chunk_indexes(self) -> None:
        indexes = self._private("chunk_indices")  # the Writer's own list: emptied here
        if not indexes:
            return
        builder = RecordBuilder()
        for index in indexes:
            index.write(builder)
        data = builder.end()
        self._spool.write(data)
        self.spooled += len(data)
        indexes.clear()

    def finish(self) -> None:
        """`Writer.finish`, the summary section written as it is made and the chunk indexes copied from the spool."""
        self._Writer__finalize_chunk()
        self._spool_chunk_indexes()
        builder, stream = self._private("record_builder"), self._private("stream")
        DataEnd(self._private("data_section_crc")).write(builder)
        self._Writer__flush()

        summary = _SummaryStream(stream)
        offsets: list[SummaryOffset] = self._private("summary_offsets")
        index_types = self._private("index_types")

        def group(opcode: Opcode, records=(), spooled: bool = False) -> None:
            start = summary.count
            if spooled:
                self._copy_spool(summary)
            else:
                part = RecordBuilder()
                for record in records:
                    record.write(part)
                summary.write(part.end())
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary.start + start,
                                         group_length=summary.count - start))

        if self._private("repeat_schemas"):
            group(Opcode.SCHEMA, self._private("schemas").values())
        if self._private("repeat_channels"):
            group(Opcode.CHANNEL, self._private("channels").values())
        if self._private("use_statistics"):
            group(Opcode.STATISTICS, [self._private("statistics")])
        if index_types & IndexType.CHUNK:
            group(Opcode.CHUNK_INDEX, spooled=True)
        if index_types & IndexType.ATTACHMENT:
            group(Opcode.ATTACHMENT_INDEX, self._private("attachment_indexes"))
        if index_types & IndexType.METADATA:
            group(Opcode.METADATA_INDEX, self._private("metadata_indexes"))

        use_offsets = self._private("use_summary_offsets")
        summary_offset_start = summary.start + summary.count if use_offsets else 0
        if use_offsets:
            part = RecordBuilder()
            for offset in offsets:
                offset.write(part)
            summary.write(part.end())

        summary_start = 0 if summary.count == 0 else summary.start
        summary_crc = 0
        if self._private("enable_crcs"):
            summary_crc = zlib.crc32(
                struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), summary.crc
            )
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
               summary_crc=summary_crc).write(builder)
        self._Writer__flush()
        stream.write(MCAP0_MAGIC)
        if self._private("should_close"):
            stream.close()

    def _copy_spool(self, summary: _SummaryStream) -> None:
        self._spool.flush()
        self._spool.seek(0)
        left = self.spooled
        while left > 0:
            data = self._spool.read(min(left, _COPY_BLOCK))
            if not data:
                raise OSError("the temporary file of the log's chunk indexes was cut short")
            summary.write(data)
            left -= len(data)


class _SummaryStream:
    """The summary section as it is written: its start in the file, its length so far and its CRC."""

    def __init__(self, stream: IO[bytes]) -> None:
        self._stream = stream
        self.start = stream.tell()
        self.count = 0
        self.crc = 0

    def write(self, data: bytes) -> None:
        self._stream.write(data)
        self.count += len(data)
        self.crc = zlib.crc32(data, self.crc)
