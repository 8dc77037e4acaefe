"""Reading ROS 1 and ROS 2 bags with ``rosbags``, including damaged ones.

:class:`BagSource` opens a ROS 1 ``.bag``, a ROS 2 bag directory (sqlite3 or MCAP) or a bare
``.mcap``/``.db3`` file through ``rosbags``' ``AnyReader`` and deserialises messages with the
definitions embedded in the bag (ROS 1 connection headers, MCAP schemas), falling back to the
shipped definitions (:func:`panos.data.msgs.make_typestore`) for types the bag does not describe.

Damaged input never raises out of iteration:

- a ROS 1 bag without a usable index (recording killed, file truncated) is read the way
  ``rosbag reindex`` would: its chunk records are scanned in file order and every complete chunk is
  used; the warning says how many bytes at the end were lost;
- an MCAP file whose footer or summary is missing or corrupt is scanned record by record; a record
  that cannot be read is skipped while the framing holds (a length past the end of the file ends it);
- a damaged chunk of a scanned ROS 1 bag is skipped and the chunks after it are read;
- whatever lost data is listed in :attr:`BagSource.damage`, so ingest records the bag incomplete;
- any reader error in the middle of a bag ends it there, keeping what was read, with a warning.
"""

from __future__ import annotations

import bz2
import functools
import hashlib
import struct
from collections import Counter
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import lz4.frame
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import MessageDefinition, MessageDefinitionFormat
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from panos.data.msgs import make_typestore

try:  # Python 3.14 ships zstd; earlier ones use the backport rosbags depends on
    from compression import zstd  # type: ignore[import-not-found]
except ImportError:  # pragma: no cover - depends on the interpreter
    from backports import zstd  # type: ignore[no-redef]

_NS = 1_000_000_000


class BagError(ValueError):
    """A bag that cannot be read at all; the message names the file and the reason."""


#: Bytes hashed at each end of every bag file for its fingerprint.
FINGERPRINT_BYTES = 1 << 20
_BAG_FILE_SUFFIXES = (".mcap", ".db3", ".bag")


def bag_files(path: str | Path) -> list[Path]:
    """The data files of a bag: the file itself, or a ROS 2 directory's ``.mcap`` / ``.db3`` files."""
    p = Path(path)
    if p.is_file():
        return [p]
    return (
        sorted(f for f in p.iterdir() if f.is_file() and f.suffix in _BAG_FILE_SUFFIXES) if p.is_dir() else []
    )


def bag_fingerprint(path: str | Path) -> str:
    """Identity of a bag by its content, not its name.

    Hashes the size of every data file and its first and last :data:`FINGERPRINT_BYTES` (the ROS 1
    bag header, connection records and first chunks at the start, the index and connection records
    at the end; an MCAP's header, schemas and first chunks, and its summary). The directory name,
    file names and ``metadata.yaml`` (which repeats the names) are left out, so a renamed copy has the
    same fingerprint. Costs two reads of 1 MiB per file however long the bag.
    """
    digests = []
    for file in bag_files(path):
        h = hashlib.blake2b(digest_size=16)
        size = file.stat().st_size
        h.update(size.to_bytes(8, "little"))
        with file.open("rb") as fh:
            h.update(fh.read(FINGERPRINT_BYTES))
            if size > FINGERPRINT_BYTES:
                fh.seek(max(FINGERPRINT_BYTES, size - FINGERPRINT_BYTES))
                h.update(fh.read(FINGERPRINT_BYTES))
        digests.append(h.hexdigest())
    whole = hashlib.blake2b(digest_size=16)
    for digest in sorted(digests):  # file order must not matter either
        whole.update(digest.encode())
    return whole.hexdigest()


@dataclass
class TopicSummary:
    """One topic of a bag."""

    topic: str
    msgtype: str
    count: int
    start_ns: int | None = None
    end_ns: int | None = None

    @property
    def rate_hz(self) -> float | None:
        """Mean message rate over the topic's own span (None with fewer than two messages)."""
        if self.count < 2 or self.start_ns is None or self.end_ns is None or self.end_ns <= self.start_ns:
            return None
        return (self.count - 1) / ((self.end_ns - self.start_ns) / _NS)


@dataclass
class _Conn:
    """A connection as both readers and scanners describe it."""

    key: Any
    topic: str
    msgtype: str
    msgdef: MessageDefinition


def normalize_msgtype(name: str) -> str:
    """``pkg/Name`` (ROS 1) → ``pkg/msg/Name`` (rosbags' internal name)."""
    parts = name.split("/")
    return name if len(parts) != 2 else f"{parts[0]}/msg/{parts[1]}"


def build_typestore(
    conns: Collection[_Conn],
    fallback: Callable[[], Typestore],
    warnings: list[str],
    embedded: Typestore | None = None,
    shipped_key: object = None,
) -> Typestore:
    """Types embedded in the bag first, then the shipped ones for every type still unknown.

    Args:
        conns: the bag's connections (their definitions are parsed unless ``embedded`` is given).
        fallback: builds the shipped typestore; only called when a connection's type is not embedded
            (building a typestore generates a class per type, which is most of opening a small bag).
        warnings: receives a line per unusable definition.
        embedded: a typestore already built from the bag's definitions (``AnyReader``'s).
        shipped_key: identifies ``fallback``; when given, the store is cached by it and the bag's
            definitions, and a later bag with the same definitions gets the same store.
    """
    key = (shipped_key, tuple(sorted({(c.msgtype, str(c.msgdef.format), c.msgdef.data) for c in conns})))
    cached = _STORES.get(key) if shipped_key is not None else None
    if cached is not None:
        # Same definitions as a bag read before: reuse its typestore, whose (de)serialisers are
        # already generated (generating them is most of the cost of opening a small bag).
        return cached
    warned = len(warnings)
    if embedded is not None:
        store = embedded
    else:
        typs: dict[str, Any] = {}
        for conn in conns:
            fmt, data = conn.msgdef.format, conn.msgdef.data
            if fmt == MessageDefinitionFormat.NONE or not data:
                continue
            try:
                if fmt == MessageDefinitionFormat.MSG:
                    typs.update(get_types_from_msg(data, conn.msgtype))
                else:
                    sep = "=" * 80 + "\n"
                    if data.startswith(f"{sep}IDL: "):
                        for part in data.split(sep)[1:]:
                            typs.update(get_types_from_idl(part.split("\n", 1)[1]))
                    else:
                        typs.update(get_types_from_idl(data))
            except Exception as exc:  # a broken embedded definition: the shipped one may still do
                warnings.append(
                    f"embedded definition of {conn.msgtype} unusable ({exc}); using the shipped one"
                )
        store = get_typestore(Stores.EMPTY)
        try:
            store.register(typs)
        except Exception as exc:
            warnings.append(f"embedded definitions inconsistent ({exc}); using the shipped ones")
            store = get_typestore(Stores.EMPTY)
    if any(c.msgtype not in store.fielddefs for c in conns):
        shipped = fallback()
        store.register({k: v for k, v in shipped.fielddefs.items() if k not in store.fielddefs})
    if shipped_key is not None and len(warnings) == warned:  # only stores built without trouble
        if len(_STORES) >= 16:
            _STORES.pop(next(iter(_STORES)))
        _STORES[key] = store
    return store


#: Typestores by (shipped fallback, the definitions they were built from); see :func:`build_typestore`.
_STORES: dict[tuple[object, tuple[tuple[str, str, str], ...]], Typestore] = {}


@functools.lru_cache(maxsize=8)
def _shipped(ros2: bool, flavour: str | None) -> Typestore:
    """The shipped typestore, built once per process (bags of one run share it)."""
    return make_typestore(ros2, flavour)  # type: ignore[arg-type]


# --------------------------------------------------------------------------- ROS 1 scanning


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


def _conn_from(fields: dict[str, bytes], data: bytes) -> _Conn:
    info = _fields(data)
    (cid,) = struct.unpack("<I", fields["conn"])
    topic = (info.get("topic") or fields.get("topic", b"")).decode("utf-8")
    msgtype = normalize_msgtype(info.get("type", b"").decode("utf-8"))
    msgdef = info.get("message_definition", b"").decode("utf-8", "replace")
    if not topic or not msgtype:
        raise ValueError("connection record without topic or type")
    return _Conn(cid, topic, msgtype, MessageDefinition(MessageDefinitionFormat.MSG, msgdef))


class Ros1Scan:
    """Sequential reader of a ROS 1 bag's chunk records, for bags whose index is unusable."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.conns: dict[int, _Conn] = {}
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
        self.conns: dict[int, _Conn] = {}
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


# --------------------------------------------------------------------------- MCAP scanning

_MCAP_MAGIC = b"\x89MCAP0\r\n"


def _mcap_str(buf: bytes, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    return buf[pos + 4 : pos + 4 + n].decode("utf-8", "replace"), pos + 4 + n


class McapScan:
    """Sequential reader of an MCAP file whose summary is unusable: unreadable records are skipped
    (and reported) as long as their framing holds; a length running past the file ends the scan."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, tuple[str, str, str]] = {}
        self.conns: dict[int, _Conn] = {}
        self.counts: Counter[int] = Counter()
        self.spans: dict[int, list[int]] = {}
        self.problem: str | None = None
        self.damaged: list[str] = []
        """Records that could not be read (each lost, the scan went on)."""
        for _ in self._scan(None):
            pass

    def _inner(self, op: int, body: bytes) -> tuple[int, int, bytes] | None:
        if op == 0x03:
            (sid,) = struct.unpack_from("<H", body, 0)
            name, pos = _mcap_str(body, 2)
            enc, pos = _mcap_str(body, pos)
            (n,) = struct.unpack_from("<I", body, pos)
            self.schemas[sid] = (name, enc, body[pos + 4 : pos + 4 + n].decode("utf-8", "replace"))
        elif op == 0x04:
            cid, sid = struct.unpack_from("<HH", body, 0)
            topic, _ = _mcap_str(body, 4)
            name, enc, text = self.schemas.get(sid, ("", "", ""))
            fmt = {"ros2msg": MessageDefinitionFormat.MSG, "ros2idl": MessageDefinitionFormat.IDL}.get(
                enc, MessageDefinitionFormat.NONE
            )
            self.conns.setdefault(cid, _Conn(cid, topic, name, MessageDefinition(fmt, text)))
        elif op == 0x05:
            cid, _seq, log_time, _pub = struct.unpack_from("<HIQQ", body, 0)
            return log_time, cid, body[22:]
        return None

    def _records(self, buf: bytes, pos: int, end: int) -> Iterator[tuple[int, bytes, int]]:
        while pos + 9 <= end:
            op = buf[pos]
            (n,) = struct.unpack_from("<Q", buf, pos + 1)
            if pos + 9 + n > end:
                raise EOFError(f"record at byte {pos} runs past the end")
            yield op, buf[pos + 9 : pos + 9 + n], pos
            pos += 9 + n

    def _scan(self, want: set[int] | None) -> Iterator[tuple[int, int, bytes]]:
        # Counting (want None) streams the file once to learn its topics; reading streams it again.
        counting = want is None
        size = self.path.stat().st_size
        with self.path.open("rb") as bio:
            if bio.read(8) != _MCAP_MAGIC:
                raise BagError(f"{self.path}: not an MCAP file (bad magic)")
            while True:
                start = bio.tell()
                head = bio.read(9)
                if len(head) < 9:
                    if head:
                        self.problem = f"file ends mid-record at byte {start}"
                    return
                op = head[0]
                (n,) = struct.unpack_from("<Q", head, 1)
                if op in (0x02, 0x0F):  # footer / data end: the data section is over
                    return
                if start + 9 + n > size:  # a damaged length: never allocate past the file
                    self.problem = f"record at byte {start} runs past the end of the file"
                    return
                body = bio.read(n)
                if len(body) < n:
                    self.problem = f"file ends mid-record at byte {start}"
                    return
                try:
                    out: list[tuple[int, int, bytes]] = []
                    if op == 0x06:
                        _s, _e, usize, _crc = struct.unpack_from("<QQQI", body, 0)
                        comp, pos = _mcap_str(body, 28)
                        (clen,) = struct.unpack_from("<Q", body, pos)
                        payload = body[pos + 8 : pos + 8 + clen]
                        if comp == "zstd":
                            payload = zstd.decompress(payload)
                        elif comp == "lz4":
                            payload = lz4.frame.decompress(payload)
                        elif comp:
                            raise ValueError(f"unsupported chunk compression {comp!r}")
                        if len(payload) != usize:
                            raise ValueError("chunk size mismatch")
                        for iop, ibody, _ in self._records(payload, 0, len(payload)):
                            got = self._inner(iop, ibody)
                            if got is not None:
                                out.append(got)
                    else:
                        got = self._inner(op, body)
                        if got is not None:
                            out.append(got)
                except Exception as exc:
                    # The record's framing held (its length fit the file): lose it, read on.
                    self.problem = f"unreadable record at byte {start}: {exc}"
                    if counting:
                        self.damaged.append(self.problem)
                    continue
                if not 0x01 <= op <= 0x0F and counting:
                    self.problem = f"record of unknown kind 0x{op:02x} at byte {start} (damaged header)"
                    self.damaged.append(self.problem)
                out.sort(key=lambda m: m[0])
                for t, cid, raw in out:
                    if counting:
                        self.counts[cid] += 1
                        span = self.spans.setdefault(cid, [t, t])
                        span[0], span[1] = min(span[0], t), max(span[1], t)
                    elif cid in want:  # type: ignore[operator]
                        yield t, cid, raw

    def messages(self, want: set[int]) -> Iterator[tuple[int, int, bytes]]:
        """``(log_ns, channel_id, raw)`` of the wanted channels up to the first bad record."""
        return self._scan(want)


# --------------------------------------------------------------------------- the source


@dataclass
class BagSource:
    """One bag, opened for listing and reading (see the module doc for damaged input).

    Args:
        path: a ``.bag`` file, a ROS 2 bag directory, or a ``.mcap`` / ``.db3`` file.
        spot_flavour: ``spot_msgs`` layout of the fallback typestore (the preset's).
    """

    path: Path
    spot_flavour: str | None = None
    warnings: list[str] = field(default_factory=list)
    damage: list[str] = field(default_factory=list)
    """Problems that lost data (unreadable records, bytes past the last complete chunk, a read that
    stopped early): a bag with any is only partly read. Also listed in :attr:`warnings`."""

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such file or directory")
        if self.path.is_dir() and not (self.path / "metadata.yaml").is_file() and not bag_files(self.path):
            raise BagError(
                f"{self.path}: not a bag: the directory has no metadata.yaml and no .mcap/.db3 file "
                "(expected a ROS 2 bag directory, a .mcap/.db3 file or a ROS 1 .bag file)"
            )
        self.is_ros2 = self.path.is_dir() or self.path.suffix in {".mcap", ".db3"}
        if not self.is_ros2 and self.path.suffix != ".bag":
            raise BagError(
                f"{self.path}: not a bag (expected a .bag file, a ROS 2 bag directory, .mcap or .db3)"
            )
        self.name = self.path.stem if self.path.is_file() else self.path.name

        def fallback() -> Typestore:
            return _shipped(self.is_ros2, self.spot_flavour)

        self._reader: AnyReader | None = None
        self._scans: list[Ros1Scan | McapScan] = []
        self._stream: Ros1Indexed | None = None
        conns: list[_Conn] = []
        embedded: Typestore | None = None
        if not self.is_ros2:
            try:
                self._stream = Ros1Indexed(self.path)
            except (ValueError, KeyError, OSError, struct.error, UnicodeDecodeError):
                self._stream = None  # rosbags' reader (or the scanner) decides what is wrong
        if self._stream is not None:
            self.kind = "ros1"
            conns = list(self._stream.conns.values())
        else:
            conns = self._open_readers(fallback)
        self._conns = conns
        self.typestore = build_typestore(
            conns, fallback, self.warnings, embedded, shipped_key=(self.is_ros2, self.spot_flavour)
        )
        self.topics = self._summaries()

    def _open_readers(self, fallback: Callable[[], Typestore]) -> list[_Conn]:
        conns: list[_Conn] = []
        try:
            try:
                reader = AnyReader([self.path])
                reader.open()
            except AnyReaderError as exc:
                if "no type definitions" not in str(exc):
                    raise
                reader = AnyReader([self.path], default_typestore=fallback())
                reader.open()
            self._reader = reader
            conns = [_Conn(c, c.topic, c.msgtype, c.msgdef) for c in reader.connections]
            self.kind = "ros1" if not self.is_ros2 else self._storage_kind()
        except Exception as exc:
            conns = self._open_scan(exc)
        return conns

    @property
    def indexed(self) -> bool:
        """True when the bag was opened through its index or summary (its counts are what it holds)."""
        return not self._scans

    def _storage_kind(self) -> str:
        if self.path.suffix == ".mcap" or (self.path.is_dir() and any(self.path.glob("*.mcap"))):
            return "mcap"
        return "sqlite3"

    def _open_scan(self, exc: Exception) -> list[_Conn]:
        reason = str(exc) or type(exc).__name__
        if not self.is_ros2:
            self.kind = "ros1"
            try:
                scan = Ros1Scan(self.path)
            except (OSError, BagError) as err:
                raise BagError(f"{self.path}: unreadable ROS 1 bag: {err}") from None
            lost = scan.size - scan.good_bytes
            self.warnings.append(
                f"{self.path.name}: index unusable ({reason}); recovered {scan.chunks} complete chunk(s) "
                f"by scanning"
                + (f", lost the last {lost} bytes: {scan.problem}" if lost or scan.problem else "")
            )
            if lost > 0 or scan.problem:
                self.damage.append(
                    f"{self.path.name}: lost the last {lost} bytes"
                    + (f" ({scan.problem})" if scan.problem else "")
                )
            self._scans = [scan]
            return [c for c in scan.conns.values()]
        files = [self.path] if self.path.suffix == ".mcap" else sorted(self.path.glob("*.mcap"))
        if not files:
            raise BagError(f"{self.path}: cannot open bag: {reason}")
        self.kind = "mcap"
        conns: list[_Conn] = []
        for index, file in enumerate(files):
            try:
                mscan = McapScan(file)
            except (OSError, BagError) as err:
                raise BagError(f"{file}: unreadable MCAP: {err}") from None
            self.warnings.append(
                f"{file.name}: summary unusable ({reason}); scanned records"
                + (f" up to the damage: {mscan.problem}" if mscan.problem else "")
            )
            if mscan.problem:
                self.damage.append(f"{file.name}: read up to the damage only: {mscan.problem}")
            self._scans.append(mscan)
            conns += [_Conn((index, c.key), c.topic, c.msgtype, c.msgdef) for c in mscan.conns.values()]
        return conns

    def _summaries(self) -> dict[str, TopicSummary]:
        out: dict[str, TopicSummary] = {}
        if self._reader is not None:
            for topic, info in self._reader.topics.items():
                out[topic] = TopicSummary(topic, info.msgtype or "?", info.msgcount)
            # Per-topic spans need a pass over the index; the bag's overall span is a good enough
            # stand-in for the rate of a steady topic.
            start, end = self._reader.start_time, self._reader.end_time
            for summary in out.values():
                summary.start_ns, summary.end_ns = start, end
            return out
        for scan in [*self._scans, *([self._stream] if self._stream else [])]:
            for key, conn in scan.conns.items():
                count = scan.counts.get(key, 0)
                span = scan.spans.get(key)
                prev = out.get(conn.topic)
                if prev is None:
                    out[conn.topic] = TopicSummary(
                        conn.topic, conn.msgtype, count, span[0] if span else None, span[1] if span else None
                    )
                else:
                    prev.count += count
        return out

    def messages(self, topics: Collection[str]) -> Iterator[tuple[str, int, Any]]:
        """Deserialised messages of ``topics`` in log order: ``(topic, log_ns, msg)``.

        Stops (with a warning in :attr:`warnings`) at the first unreadable or undecodable message.
        """
        wanted = set(topics)
        conns = [c for c in self._conns if c.topic in wanted]
        by_key = {c.key: c for c in conns} if self._reader is None else {}
        deser = self.typestore.deserialize_cdr if self.is_ros2 else self.typestore.deserialize_ros1
        count = 0
        last = 0
        try:
            if self._reader is not None:
                mine = {id(c.key): c for c in conns}  # one _Conn per connection, not per message
                raw_iter: Iterator[tuple[_Conn, int, bytes]] = (
                    (
                        (mine[id(c)], t, raw)
                        for c, t, raw in self._reader.messages(connections=[c.key for c in conns])
                    )
                    if conns
                    else iter(())
                )
            elif self._stream is not None:
                stream = self._stream
                raw_iter = ((by_key[cid], t, raw) for t, cid, raw in stream.messages({c.key for c in conns}))
            else:
                raw_iter = self._scan_iter(conns, by_key)
            for conn, t, raw in raw_iter:
                msg = deser(raw, conn.msgtype)
                count += 1
                last = t
                yield conn.topic, t, msg
        except GeneratorExit:
            raise
        except Exception as exc:
            line = (
                f"{self.path.name}: reading stopped after {count} message(s)"
                + (f" at log time {last / _NS:.3f} s" if count else "")
                + f": {type(exc).__name__}: {exc}"
            )
            self.warnings.append(line)
            self.damage.append(line)
        for scan in self._scans:
            if scan.problem and not any(scan.problem in w for w in self.warnings):
                self.warnings.append(f"{scan.path.name}: {scan.problem}")
            if scan.problem and not any(scan.problem in d for d in self.damage):
                self.damage.append(f"{scan.path.name}: {scan.problem}")

    def _scan_iter(self, conns: list[_Conn], by_key: dict[Any, _Conn]) -> Iterator[tuple[_Conn, int, bytes]]:
        for index, scan in enumerate(self._scans):
            if isinstance(scan, McapScan):
                want = {c.key[1] for c in conns if c.key[0] == index}
                for t, cid, raw in scan.messages(want):
                    yield by_key[(index, cid)], t, raw
            else:
                want = {c.key for c in conns}
                for t, cid, raw in scan.messages(want):
                    yield by_key[cid], t, raw

    def close(self) -> None:
        """Release the reader."""
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self) -> BagSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
