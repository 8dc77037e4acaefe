"""ROS 1 bags read without rosbags: by their index, or chunk by chunk when the index is unusable.

:class:`Ros1Indexed` reads a bag whose index is intact (faster than rosbags' reader for the topics
ingest wants); :class:`Ros1Scan` reads a recording that was killed or truncated the way ``rosbag
reindex`` would, chunk records in file order, skipping a damaged chunk (:mod:`panos.data.bagio`).
"""

from __future__ import annotations

import bz2
import struct
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

import lz4.frame
from rosbags.interfaces import MessageDefinition, MessageDefinitionFormat

from panos.data.bagfiles import BagError
from panos.data.typestores import Connection, normalize_msgtype

_NS = 1_000_000_000


def _fields(header: bytes) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    pos = 0
    while pos + 4 <= len(header):
        (size,) = struct.unpack_from("<I", header, pos)
        pos += 4
        item = header[pos : pos + size]
        pos += size
        key, _, value = item.partition(b"=")
        out[key.decode("ascii", "replace")] = value
    return out


def _records(buf: bytes) -> Iterator[tuple[dict[str, bytes], bytes]]:
    """ROS 1 records of an in-memory buffer (a decompressed chunk).

    Raises:
        ValueError: a record runs past the end of the buffer (the rest of the chunk is lost).
    """
    pos = 0
    while pos + 4 <= len(buf):
        (hlen,) = struct.unpack_from("<I", buf, pos)
        header = buf[pos + 4 : pos + 4 + hlen]
        pos += 4 + hlen
        if pos + 4 > len(buf):
            raise ValueError(f"record header at chunk offset {pos - 4 - hlen} runs past the chunk")
        (dlen,) = struct.unpack_from("<I", buf, pos)
        data = buf[pos + 4 : pos + 4 + dlen]
        pos += 4 + dlen
        if len(header) < hlen or len(data) < dlen:
            raise ValueError(f"record at chunk offset {pos - 8 - hlen - dlen} runs past the chunk")
        yield _fields(header), data
    if pos != len(buf):
        raise ValueError(f"{len(buf) - pos} stray byte(s) at the end of the chunk")


def _conn_from(fields: dict[str, bytes], data: bytes) -> Connection:
    info = _fields(data)
    (cid,) = struct.unpack("<I", fields["conn"])
    topic = (info.get("topic") or fields.get("topic", b"")).decode("utf-8")
    msgtype = normalize_msgtype(info.get("type", b"").decode("utf-8"))
    msgdef = info.get("message_definition", b"").decode("utf-8", "replace")
    if not topic or not msgtype:
        raise ValueError("connection record without topic or type")
    return Connection(cid, topic, msgtype, MessageDefinition(MessageDefinitionFormat.MSG, msgdef))


class Ros1Scan:
    """Sequential reader of a ROS 1 bag's chunk records, for bags whose index is unusable."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.conns: dict[int, Connection] = {}
        self.counts: Counter[int] = Counter()
        self.spans: dict[int, list[int]] = {}
        self.chunks = 0
        self.damaged: list[str] = []
        """Chunks whose records could not all be read."""
        self.good_bytes = 0
        self.size = path.stat().st_size
        self.problem: str | None = None
        for _ in self._scan(want=None):
            pass

    def _chunks(self, bio: BinaryIO, want: set[int] | None = None) -> Iterator[bytes]:
        magic = bio.readline()
        if not magic.startswith(b"#ROSBAG V2.0"):
            raise BagError(f"{self.path}: not a ROS 1 bag (magic {magic[:13]!r})")
        while True:
            start = bio.tell()
            raw = bio.read(4)
            if not raw:
                return
            try:
                if len(raw) < 4:
                    raise EOFError
                (hlen,) = struct.unpack("<I", raw)
                if start + 8 + hlen > self.size:
                    raise EOFError
                header = bio.read(hlen)
                raw = bio.read(4)
                if len(header) < hlen or len(raw) < 4:
                    raise EOFError
                (dlen,) = struct.unpack("<I", raw)
                if bio.tell() + dlen > self.size:
                    raise EOFError
                data = bio.read(dlen)
                if len(data) < dlen:
                    raise EOFError
            except EOFError:
                self.problem = f"incomplete record at byte {start} (file ends mid-record)"
                return
            fields = _fields(header)
            op = fields.get("op", b"\x00")[:1]
            if op == b"\x05":
                compression = fields.get("compression", b"none").decode("ascii", "replace")
                try:
                    if compression == "none":
                        chunk = data
                    elif compression == "bz2":
                        chunk = bz2.decompress(data)
                    elif compression == "lz4":
                        chunk = lz4.frame.decompress(data)
                    else:
                        raise ValueError(f"unsupported chunk compression {compression!r}")
                except (OSError, ValueError, RuntimeError, EOFError) as exc:
                    # The record's framing is intact: lose this chunk, read on from the next one.
                    self.problem = f"undecodable chunk at byte {start}: {exc}"
                    if want is None:
                        self.damaged.append(self.problem)
                    continue
                self.good_bytes = bio.tell()
                yield chunk
            elif op == b"\x07":
                try:
                    conn = _conn_from(fields, data)
                except (KeyError, ValueError, struct.error) as exc:
                    self.problem = f"unreadable connection record at byte {start}: {exc}"
                    continue
                self.conns.setdefault(conn.key, conn)
            elif op not in (b"\x03", b"\x04", b"\x06"):  # bag header, index data, chunk info
                # A record of no known kind: its header is damaged, and it may have been a chunk.
                self.problem = f"record of unknown kind {op!r} at byte {start} (damaged header)"
                if want is None:
                    self.damaged.append(self.problem)
            self.good_bytes = max(self.good_bytes, bio.tell())

    def _scan(self, want: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
        counting = want is None
        with self.path.open("rb") as bio:
            for chunk in self._chunks(bio, want):
                if counting:
                    self.chunks += 1
                msgs: list[tuple[int, int, bytes]] = []
                try:
                    for fields, data in _records(chunk):
                        op = fields.get("op", b"\x00")[:1]
                        if op == b"\x07":
                            conn = _conn_from(fields, data)
                            self.conns.setdefault(conn.key, conn)
                        elif op == b"\x02":
                            (cid,) = struct.unpack("<I", fields["conn"])
                            sec, nsec = struct.unpack("<II", fields["time"])
                            t = sec * _NS + nsec
                            if cid not in self.conns:
                                raise ValueError(f"message on unknown connection {cid}")
                            if counting:
                                self.counts[cid] += 1
                                span = self.spans.setdefault(cid, [t, t])
                                span[0], span[1] = min(span[0], t), max(span[1], t)
                            elif cid in want:  # type: ignore[operator]
                                msgs.append((t, cid, data))
                        else:
                            raise ValueError(f"unexpected record op {op!r} inside a chunk")
                except (ValueError, KeyError, struct.error, UnicodeDecodeError) as exc:
                    # The chunk's remaining records are lost; the chunks after it are still read.
                    problem = f"damaged chunk {self.chunks if counting else '?'}: {exc}"
                    if counting:
                        self.damaged.append(problem)
                    self.problem = self.problem or problem
                msgs.sort(key=lambda m: m[0])  # rosbag order is log time; a chunk may interleave
                yield from msgs

    def messages(self, want: set[int]) -> Iterator[tuple[int, int, bytes]]:
        """``(log_ns, conn_id, raw)`` of the wanted connections, chunk by chunk."""
        return self._scan(want)


class Ros1Indexed:
    """Chunk-by-chunk reader of an indexed ROS 1 bag, in memory that does not grow with the bag.

    ``rosbags``' reader loads the index entry of every message when it opens a bag (tens of MB for
    an hour of logs); this one reads only the connection and chunk-info records at the end of the
    file (per-connection counts and time spans per chunk) and then streams the chunks in file
    order, sorting each chunk's messages by log time. It refuses (``ValueError``) a bag whose
    index does not add up or whose chunks overlap in time, which the ``rosbags`` reader then takes.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.size = path.stat().st_size
        self.conns: dict[int, Connection] = {}
        self.counts: Counter[int] = Counter()
        self.spans: dict[int, list[int]] = {}
        #: ``(chunk record position, {conn: count})`` in file order.
        self.chunks: list[tuple[int, dict[int, int]]] = []
        with path.open("rb") as bio:
            if not bio.readline().startswith(b"#ROSBAG V2.0"):
                raise ValueError("not a ROS 1 bag")
            fields, _ = self._record(bio)
            if fields.get("op", b"")[:1] != b"\x03":
                raise ValueError("no bag header record")
            index_pos = struct.unpack("<Q", fields["index_pos"][:8])[0]
            conn_count = struct.unpack("<I", fields["conn_count"][:4])[0]
            chunk_count = struct.unpack("<I", fields["chunk_count"][:4])[0]
            if not 0 < index_pos < self.size:
                raise ValueError("no index")
            bio.seek(index_pos)
            infos: list[tuple[int, int, int, dict[int, int]]] = []
            while bio.tell() < self.size:
                fields, data = self._record(bio)
                op = fields.get("op", b"")[:1]
                if op == b"\x07":
                    conn = _conn_from(fields, data)
                    self.conns[conn.key] = conn
                elif op == b"\x06":
                    pos = struct.unpack("<Q", fields["chunk_pos"][:8])[0]
                    sec, nsec = struct.unpack("<II", fields["start_time"][:8])
                    esec, ensec = struct.unpack("<II", fields["end_time"][:8])
                    count = struct.unpack("<I", fields["count"][:4])[0]
                    if len(data) != 8 * count:
                        raise ValueError("chunk info size mismatch")
                    per = dict(struct.iter_unpack("<II", data))
                    infos.append((pos, sec * _NS + nsec, esec * _NS + ensec, per))
                else:
                    raise ValueError(f"unexpected record op {op!r} in the index")
        if len(self.conns) != conn_count or len(infos) != chunk_count:
            raise ValueError("index counts do not match the bag header")
        infos.sort()
        last_end = -1
        for pos, start, end, per in infos:
            if start < last_end:
                raise ValueError("chunks overlap in time")
            last_end = end
            for cid, n in per.items():
                if cid not in self.conns:
                    raise ValueError(f"chunk info names unknown connection {cid}")
                self.counts[cid] += n
                span = self.spans.setdefault(cid, [start, end])
                span[0], span[1] = min(span[0], start), max(span[1], end)
            self.chunks.append((pos, per))

    def _record(self, bio: BinaryIO) -> tuple[dict[str, bytes], bytes]:
        start = bio.tell()
        raw = bio.read(4)
        if len(raw) < 4:
            raise ValueError(f"record at byte {start} cut short")
        (hlen,) = struct.unpack("<I", raw)
        if start + 8 + hlen > self.size:
            raise ValueError(f"record at byte {start} runs past the file")
        header = bio.read(hlen)
        (dlen,) = struct.unpack("<I", bio.read(4))
        if bio.tell() + dlen > self.size:
            raise ValueError(f"record at byte {start} runs past the file")
        return _fields(header), bio.read(dlen)

    def messages(self, want: set[int]) -> Iterator[tuple[int, int, bytes]]:
        """``(log_ns, conn_id, raw)`` of the wanted connections, chunk by chunk.

        Raises:
            ValueError: a chunk that cannot be read or holds other messages than its index says.
        """
        with self.path.open("rb") as bio:
            for pos, per in self.chunks:
                if not any(cid in want for cid in per):
                    continue
                bio.seek(pos)
                fields, data = self._record(bio)
                if fields.get("op", b"")[:1] != b"\x05":
                    raise ValueError(f"no chunk at byte {pos}")
                compression = fields.get("compression", b"none").decode("ascii", "replace")
                if compression == "bz2":
                    data = bz2.decompress(data)
                elif compression == "lz4":
                    data = lz4.frame.decompress(data)
                elif compression != "none":
                    raise ValueError(f"unsupported chunk compression {compression!r}")
                msgs: list[tuple[int, int, bytes]] = []
                seen: Counter[int] = Counter()
                for rec, raw in _records(data):
                    if rec.get("op", b"")[:1] != b"\x02":
                        continue
                    (cid,) = struct.unpack("<I", rec["conn"][:4])
                    sec, nsec = struct.unpack("<II", rec["time"][:8])
                    seen[cid] += 1
                    if cid in want:
                        msgs.append((sec * _NS + nsec, cid, raw))
                if dict(seen) != {k: v for k, v in per.items() if v}:
                    raise ValueError(f"chunk at byte {pos} holds other messages than its index lists")
                msgs.sort(key=lambda m: m[0])
                yield from msgs
