"""A CRC on each of ridelog's metadata records, which MCAP itself does not protect.

MCAP checks chunks, attachments and the summary section with CRCs, but a metadata record carries
none: a flipped byte in the scenario's name would silently choose other estimator settings. The
recorder seals each of its metadata records with the CRC-32 of the record's name and items
(canonical JSON), stored as one more item; the reader checks it and removes it.
"""

from __future__ import annotations

import json
import zlib

#: The item that holds the CRC.
CRC_KEY = "ridelog.crc32"


def _crc(name: str, items: dict[str, str]) -> str:
    text = json.dumps([name, sorted(items.items())], ensure_ascii=False, separators=(",", ":"))
    return f"{zlib.crc32(text.encode('utf-8')):08x}"


def seal(name: str, items: dict[str, str]) -> dict[str, str]:
    """The items with their CRC added."""
    return {**items, CRC_KEY: _crc(name, items)}


def unseal(name: str, items: dict[str, str]) -> dict[str, str] | None:
    """The items without their CRC if it matches (or if the record has none: a record ridelog did
    not seal); None if the record is damaged."""
    if CRC_KEY not in items:
        return dict(items)
    body = {k: v for k, v in items.items() if k != CRC_KEY}
    return body if items[CRC_KEY] == _crc(name, body) else None
