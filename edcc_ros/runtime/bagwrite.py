"""Writing messages into a rosbags ``Writer`` with fewer Python calls: the recorder's hot path.

``rosbags.rosbag2.Writer.write`` costs about 9 us a message here (docs/inprocess.md): it looks
the connection up in a list, and its mcap storage builds each record in a new ``BytesIO``
with a dozen small writes. :class:`FastWriter` writes the same record with one
``struct.pack`` into the open chunk and keeps every counter rosbags keeps (the chunk's
message index and time range, the channel statistics, the writer's counts and time range),
so that closing the bag, and the file it leaves, are exactly those of ``Writer.write``
(``test_bagwrite.py`` compares the bytes). It relies on the members of rosbags 0.11's
``McapWriter`` (pinned in requirements.txt); any other storage (sqlite3) goes through
``Writer.write`` as before.
"""

from __future__ import annotations

import struct
from typing import Any

from rosbags.rosbag2.enums import CompressionMode

#: An mcap Message record's header: opcode 0x05, record length, channel id, sequence,
#: log time, publish time (rosbags writes both times as the reception time).
_MESSAGE = struct.Struct('<BQHIQQ')
#: Record length of a Message without its data: channel id, sequence, two times.
_MESSAGE_FIXED = 2 + 4 + 8 + 8
#: rosbags closes an mcap chunk once it holds more than this [bytes].
_CHUNK_LIMIT = 2**20


class FastWriter:
    """``write(conn, timestamp, data)`` as ``Writer.write`` does it, for an open writer."""

    def __init__(self, writer: Any) -> None:
        self.writer = writer
        storage = writer.storage
        #: the mcap storage whose chunk is written directly, or None (Writer.write)
        self._mcap = storage if writer.compression_mode != CompressionMode.MESSAGE and all(
            hasattr(storage, a) for a in ('chunk', 'close_chunk', 'channel_stats',
                                          'message_start_time')) else None

    def write(self, conn: Any, timestamp: int, data: bytes) -> None:
        """One message (``Writer.write``'s arguments; the connection must be the writer's)."""
        storage = self._mcap
        if storage is None:
            self.writer.write(conn, timestamp, data)
            return
        cid = conn.id
        chunk = storage.chunk
        bio = chunk.bio
        chunk.msgs[cid].append((timestamp, bio.tell()))
        bio.write(_MESSAGE.pack(5, _MESSAGE_FIXED + len(data), cid, 0, timestamp, timestamp))
        bio.write(data)
        if timestamp < chunk.message_start_time:
            chunk.message_start_time = timestamp
        if timestamp > chunk.message_end_time:
            chunk.message_end_time = timestamp
        if timestamp < storage.message_start_time:
            storage.message_start_time = timestamp
        if timestamp > storage.message_end_time:
            storage.message_end_time = timestamp
        storage.channel_stats[cid] += 1
        writer = self.writer
        writer.counts[cid] += 1
        if timestamp < writer.min_timestamp:
            writer.min_timestamp = timestamp
        if timestamp > writer.max_timestamp:
            writer.max_timestamp = timestamp
        if bio.tell() > _CHUNK_LIMIT:
            storage.close_chunk()
