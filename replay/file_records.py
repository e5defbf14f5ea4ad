"""The records of an MCAP file one by one, as `replay.source` reads them: each record's header
checked (`records`), a chunk's body taken apart without copying (`read_chunk`) and decompressed
with its CRC checked (`decompress`).

A record header that cannot be right raises `Damage` (the file is then read up to it); a record
body that does not parse raises one of `logfile.RECORD_ERRORS`.
"""

from __future__ import annotations

import io
import struct
import zlib
from collections.abc import Iterator

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Chunk
from mcap.stream_reader import CRCValidationError

_RECORD_HEAD = struct.Struct("<BQ")  # opcode, length
_CHUNK_HEAD = struct.Struct("<QQQII")  # start and end time, uncompressed size and CRC, compression length
_ZSTD = zstandard.ZstdDecompressor()

#: Opcodes MCAP defines (0x01-0x0F) or leaves to extensions (0x80-0xFF): any other is a damaged record header.
_KNOWN_OPCODES = frozenset(range(0x01, 0x10)) | frozenset(range(0x80, 0x100))
#: The records `records` reads the bodies of; the others (message indexes, the summary) are skipped by seeking.
_READ = frozenset((Opcode.HEADER, Opcode.FOOTER, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.CHUNK))


class Damage(Exception):
    """The record at `offset` cannot be right: the file is read up to it."""

    def __init__(self, offset: int, why: str) -> None:
        super().__init__(why)
        self.offset, self.why = offset, why


def decompress(chunk: Chunk) -> bytes:
    """The chunk's records, decompressed and checked against its CRC (CRCValidationError if they fail)."""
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


def read_exactly(cls, body: bytes | memoryview):
    """A record of class `cls` that fills its body exactly; ValueError if it does not."""
    stream = ReadDataStream(io.BytesIO(body))
    record = cls.read(stream)
    if stream.count != len(body):
        raise ValueError(f"{cls.__name__} record of {len(body)} bytes holds {stream.count}")
    return record


def read_chunk(body: bytes) -> Chunk:
    """A Chunk record that fills its body exactly (its records not copied); ValueError if it does not."""
    start, end, size, crc, name_length = _CHUNK_HEAD.unpack_from(body)
    name_end = _CHUNK_HEAD.size + name_length
    (length,) = struct.unpack_from("<Q", body, name_end)
    if name_end + 8 + length != len(body):
        raise ValueError(f"chunk record of {len(body)} bytes holds {name_end + 8 + length}")
    compression = str(body[_CHUNK_HEAD.size : name_end], "utf-8")
    return Chunk(compression=compression, data=memoryview(body)[name_end + 8 :], message_end_time=end,
                 message_start_time=start, uncompressed_crc=crc, uncompressed_size=size)


def records(f, size: int) -> Iterator[tuple[int, int, int, bytes | None]]:
    """(offset, opcode, length, body) of each record after the magic, up to and including the footer;
    the body None for a record not in `_READ` (skipped by seeking).

    Raises `Damage` where a record header cannot be right: cut short, an opcode MCAP does not
    define, a length past the end of the file, a first record that is not the header, a footer that
    does not end the file."""
    offset = 8
    while True:
        head = f.read(9)
        if len(head) < 9:
            raise Damage(offset, "no footer")
        opcode, length = _RECORD_HEAD.unpack(head)
        if opcode not in _KNOWN_OPCODES:
            raise Damage(offset, f"unknown record opcode 0x{opcode:02x}")
        if length > size - offset - 9:
            raise Damage(offset, f"record of {length} bytes")
        if (offset == 8) != (opcode == Opcode.HEADER):
            raise Damage(offset, "no header record" if offset == 8 else "a second header record")
        if opcode == Opcode.FOOTER and offset + 9 + length != size - 8:
            raise Damage(offset, "a footer before the end of the file")
        if opcode in _READ:
            yield offset, opcode, length, f.read(length)
        else:
            f.seek(length, io.SEEK_CUR)
            yield offset, opcode, length, None
        offset += 9 + length
        if opcode == Opcode.FOOTER:
            return
