"""Fast protobuf encoding of many messages whose fields are all singular doubles.

The recorder writes thousands of small all-double messages (truth, road, accelerometer samples) a
simulated second. Encoding them one by one through the protobuf runtime costs more than writing
them; this encoder emits the same wire format for a whole block at once with numpy: every field as
its one-byte tag (field number << 3 | wire type 1, 64-bit) followed by the little-endian double.
Unlike the runtime it also writes fields equal to 0.0; any protobuf decoder reads the result to
the same values (tests/test_logformat.py checks it against the runtime).
"""

from __future__ import annotations

import struct

import numpy as np
from google.protobuf.descriptor import FieldDescriptor

_WIRE_FIXED64 = 1


class DoubleMessageEncoder:
    """Encoder for a message class whose fields are singular doubles numbered 1..15."""

    def __init__(self, message_class: type) -> None:
        fields = sorted(message_class.DESCRIPTOR.fields, key=lambda f: f.number)
        for f in fields:
            if f.type != FieldDescriptor.TYPE_DOUBLE or f.is_repeated or not 1 <= f.number <= 15:
                raise TypeError(f"{message_class.__name__}.{f.name} is not a singular double 1..15")
        self.message_class = message_class
        self.field_names = tuple(f.name for f in fields)
        self._tags = np.array([(f.number << 3) | _WIRE_FIXED64 for f in fields], dtype=np.uint8)

    def encode(self, values: np.ndarray) -> list[bytes]:
        """Encode rows of values (n, fields in field-number order) into n serialized messages."""
        values = np.ascontiguousarray(values, dtype="<f8")
        n, k = values.shape
        if k != len(self._tags):
            raise ValueError(f"{self.message_class.__name__} needs {len(self._tags)} values, got {k}")
        buf = np.empty((n, k, 9), dtype=np.uint8)
        buf[:, :, 0] = self._tags
        buf[:, :, 1:] = values.view(np.uint8).reshape(n, k, 8)
        flat = buf.tobytes()
        size = 9 * k
        return [flat[i : i + size] for i in range(0, n * size, size)]


class DoubleMessageDecoder:
    """The reverse fast path: the field values of an all-double message as a tuple, read directly
    when the bytes have the fixed layout DoubleMessageEncoder writes (every field, in order), through
    the protobuf runtime otherwise (another writer may omit zeros or reorder fields)."""

    def __init__(self, message_class: type) -> None:
        self.encoder = DoubleMessageEncoder(message_class)
        self.message_class = message_class
        n = len(self.encoder.field_names)
        self._size = 9 * n
        self._tags = bytes(self.encoder._tags)
        self._values = struct.Struct("<" + "xd" * n)
        self._tag_bytes = struct.Struct("<" + "B8x" * n)

    def decode(self, data: bytes) -> tuple[float, ...]:
        if len(data) == self._size and bytes(self._tag_bytes.unpack(data)) == self._tags:
            return self._values.unpack(data)
        msg = self.message_class.FromString(data)
        return tuple(getattr(msg, f) for f in self.encoder.field_names)
