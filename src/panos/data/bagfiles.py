"""A bag's files and its identity by content, and the error of a bag that cannot be read."""

from __future__ import annotations

import hashlib
from pathlib import Path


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
