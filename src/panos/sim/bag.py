"""The simulator's bag writer: ROS 2 MCAP through rosbags, with a batched record path.

rosbags' MCAP writer spends ~25 µs of Python per message on records it builds field by field;
at ~1,200 messages per simulated second that was a fifth of a collection's CPU. :class:`BagSink`
keeps rosbags for everything that is not a message record (header, schemas, channels, chunk and
summary records, ``metadata.yaml``) and appends the message records of a tick itself, in the very
format and chunking rosbags uses, so the file is byte for byte the one rosbags writes (tested);
on any other storage plugin or compression it falls back to rosbags' own ``write``.
"""

from __future__ import annotations

import struct
from collections import defaultdict
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter, PendingChunk
from rosbags.rosbag2.writer import CompressionMode

from panos.data.topics import TOPIC_CAMERA
from panos.sim.cdr import RawMessage, TickPacker
from panos.sim.messages import TOPIC_TYPES, Message, MessageFactory
from panos.sim.session import TickOutput

_MESSAGE_OPCODE = 0x05
#: opcode, record length, channel id, sequence, log time, publish time (MCAP "Message" record)
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = 2 + 4 + 8 + 8
#: rosbags closes a chunk once its buffer passes this many bytes
_CHUNK_BYTES = 2**20


class BagSink:
    """Serialises a session's messages into an MCAP bag, one connection per topic.

    Args:
        path: bag directory to create.
        factory: the session's message factory (its typestore and message classes).
    """

    def __init__(self, path: Path, factory: MessageFactory) -> None:
        self.writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.typestore = factory.typestore
        self.packer = TickPacker(factory)
        self.connections: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

    def open(self, custom: dict[str, str], camera: bool) -> None:
        """Open the bag with ``custom`` metadata and a connection per simulator topic."""
        for key, value in custom.items():
            self.writer.set_custom_data(key, value)
        self.writer.open()
        for topic, msgtype in TOPIC_TYPES.items():
            if topic == TOPIC_CAMERA and not camera:
                continue
            self.connections[topic] = self.writer.add_connection(topic, msgtype, typestore=self.typestore)
            self.counts[topic] = 0

    def write(self, messages: list[Message]) -> None:
        """Write message objects (metadata, events) through the generic serializer."""
        self.write_raw(
            [
                (topic, bytes(self.typestore.serialize_cdr(msg, msg.__msgtype__)), ns)
                for topic, msg, ns in messages
            ]
        )

    def write_tick(self, tick: TickOutput) -> None:
        """Write one tick's messages, packed from its record without building message objects."""
        if tick.record is not None:
            self.write_raw(tick.record.emit(self.packer))

    def write_raw(self, messages: list[RawMessage]) -> None:
        """Write already serialised messages, in order."""
        storage = self.writer.storage
        if not isinstance(storage, McapWriter) or self.writer.compression_mode == CompressionMode.MESSAGE:
            for topic, data, ns in messages:
                self.writer.write(self.connections[topic], ns, data)
                self.counts[topic] += 1
            return
        # Writer.write + McapWriter.write, one record at a time without their per-field writes
        writer = self.writer
        if messages:
            stamps = [ns for _, _, ns in messages]
            writer.min_timestamp = min(writer.min_timestamp, *stamps)
            writer.max_timestamp = max(writer.max_timestamp, *stamps)
        writer_counts, stats, head = writer.counts, storage.channel_stats, _MESSAGE_HEAD
        for topic, data, ns in messages:
            cid = self.connections[topic].id
            chunk = storage.chunk
            bio = chunk.bio
            storage.message_start_time = min(ns, storage.message_start_time)
            storage.message_end_time = max(ns, storage.message_end_time)
            stats[cid] += 1
            chunk.message_start_time = min(ns, chunk.message_start_time)
            chunk.message_end_time = max(ns, chunk.message_end_time)
            chunk.msgs[cid].append((ns, bio.tell()))
            bio.write(head.pack(_MESSAGE_OPCODE, _MESSAGE_FIELDS + len(data), cid, 0, ns, ns))
            bio.write(data)
            if bio.tell() > _CHUNK_BYTES:
                _close_chunk(storage)
            writer_counts[cid] += 1
            self.counts[topic] += 1

    def close(self) -> None:
        """Finish the bag (summary, metadata.yaml)."""
        storage = self.writer.storage
        if isinstance(storage, McapWriter) and storage.chunk.bio.tell():
            _close_chunk(storage)
        self.writer.close()


def _close_chunk(storage: McapWriter) -> None:
    """``McapWriter.close_chunk`` with its message index packed by numpy, not 16 bytes at a time."""
    chunk = storage.chunk
    uncompressed = chunk.bio.getvalue()
    compressed = storage.compressor(uncompressed)
    compression = storage.compression.encode()
    bio = storage.bio
    chunk_start = bio.tell()
    record = b"".join(
        [
            struct.pack("<QQQI", chunk.message_start_time, chunk.message_end_time, len(uncompressed), 0),
            struct.pack("<I", len(compression)),
            compression,
            struct.pack("<Q", len(compressed)),
            compressed,
        ]
    )
    bio.write(struct.pack("<BQ", 0x06, len(record)))
    bio.write(record)
    chunk_end = bio.tell()
    offsets: list[tuple[int, int]] = []
    for cid, msgs in chunk.msgs.items():
        offsets.append((cid, bio.tell()))
        index = np.array(msgs, dtype="<u8").tobytes()
        body = struct.pack("<HI", cid, len(index)) + index
        bio.write(struct.pack("<BQ", 0x07, len(body)))
        bio.write(body)
    summary = BytesIO()
    summary.write(
        struct.pack(
            "<QQQQI",
            chunk.message_start_time,
            chunk.message_end_time,
            chunk_start,
            chunk_end - chunk_start,
            len(offsets) * 10,
        )
    )
    for cid, offset in offsets:
        summary.write(struct.pack("<HQ", cid, offset))
    summary.write(struct.pack("<Q", bio.tell() - chunk_end))
    summary.write(struct.pack("<I", len(compression)) + compression)
    summary.write(struct.pack("<QQ", len(compressed), len(uncompressed)))
    storage.chunks.append(summary)
    storage.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
