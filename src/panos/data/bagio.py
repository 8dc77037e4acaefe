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

The pieces: a bag's files, its fingerprint and :class:`~panos.data.bagfiles.BagError`
(:mod:`panos.data.bagfiles`); the typestore built from the bag's definitions and the shipped ones,
cached (:mod:`panos.data.typestores`); the three readers that do without rosbags, the ROS 1 bag by
its index or chunk by chunk and the MCAP file record by record (:mod:`panos.data.ros1_reader`,
:mod:`panos.data.mcap_reader`); and here :class:`BagSource`, which picks among them.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.typesys.store import Typestore

from panos.data.bagfiles import BagError, bag_files
from panos.data.mcap_reader import McapScan
from panos.data.ros1_reader import Ros1Indexed, Ros1Scan
from panos.data.typestores import Connection, build_typestore, shipped_typestore

_NS = 1_000_000_000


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
            return shipped_typestore(self.is_ros2, self.spot_flavour)

        self._reader: AnyReader | None = None
        self._scans: list[Ros1Scan | McapScan] = []
        self._stream: Ros1Indexed | None = None
        conns: list[Connection] = []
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

    def _open_readers(self, fallback: Callable[[], Typestore]) -> list[Connection]:
        conns: list[Connection] = []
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
            conns = [Connection(c, c.topic, c.msgtype, c.msgdef) for c in reader.connections]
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

    def _open_scan(self, exc: Exception) -> list[Connection]:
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
        conns: list[Connection] = []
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
            conns += [Connection((index, c.key), c.topic, c.msgtype, c.msgdef) for c in mscan.conns.values()]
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
                mine = {id(c.key): c for c in conns}  # one Connection per connection, not per message
                raw_iter: Iterator[tuple[Connection, int, bytes]] = (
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

    def _scan_iter(
        self, conns: list[Connection], by_key: dict[Any, Connection]
    ) -> Iterator[tuple[Connection, int, bytes]]:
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
