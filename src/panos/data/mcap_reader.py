"""MCAP files scanned record by record, for files whose footer or summary is missing or corrupt.

A record that cannot be read is skipped while the framing holds; a length past the end of the file
ends the scan (:mod:`panos.data.bagio`).
"""

from __future__ import annotations

import struct
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import lz4.frame
from rosbags.interfaces import MessageDefinition, MessageDefinitionFormat

from panos.data.bagfiles import BagError
from panos.data.typestores import Connection

try:  # Python 3.14 ships zstd; earlier ones use the backport rosbags depends on
    from compression import zstd  # type: ignore[import-not-found]
except ImportError:  # pragma: no cover - depends on the interpreter
    from backports import zstd  # type: ignore[no-redef]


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
        self.conns: dict[int, Connection] = {}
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
            self.conns.setdefault(cid, Connection(cid, topic, name, MessageDefinition(fmt, text)))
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
