"""The contract between the recorder (which writes logs) and the replay (which reads them):
protobuf messages (ridelog.proto), topic names, and the per-channel metadata keys."""

from ridelog.logformat import ridelog_pb2 as messages
from ridelog.logformat.topics import CHANNELS, ChannelSpec

__all__ = ["CHANNELS", "ChannelSpec", "messages"]
