"""Writing a dataset: shards appended one at a time, each written atomically and then listed in
``schema.json`` (:mod:`panos.data.store` is the format and the reader)."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from panos.config import atomic_write_text
from panos.data.store import (
    SCALAR_COLUMNS,
    SCHEMA_FILE,
    SHARD_DIR,
    BagRecord,
    DatasetError,
    DatasetSchema,
    ShardRecord,
    arrow_schema,
    read_schema,
)


class DatasetWriter:
    """Appends sequences to a dataset, one atomically written shard at a time.

    Args:
        root: dataset directory (created if missing).
        template: schema of what is being written; when the dataset exists, its feature names,
            preset and image size must match (an append never mixes layouts).
    """

    def __init__(self, root: str | Path, template: DatasetSchema) -> None:
        self.root = Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise DatasetError(f"{self.root}: exists and is not a directory; give a dataset directory")
        self.created = False
        """True once this writer has created the dataset (it did not exist before)."""
        if (self.root / SCHEMA_FILE).exists():
            self.schema = read_schema(self.root)
            self._check_compatible(template)
        else:
            # Nothing is written before the first bag: a call that fails before reading anything
            # must not leave an empty dataset stamped with what may be the wrong preset.
            self.schema = template.model_copy(deep=True)
            self.schema.bags = []
            self.schema.shards = []
        self._arrow = arrow_schema(len(self.schema.proprio_features))

    @property
    def arrow(self) -> pa.Schema:
        """The Arrow schema of this dataset's shards."""
        return self._arrow

    @property
    def exists(self) -> bool:
        """True when the dataset is on disk (created by an earlier call or by this writer)."""
        return (self.root / SCHEMA_FILE).is_file()

    def _create(self) -> None:
        if not self.exists:
            self.root.mkdir(parents=True, exist_ok=True)
            self.created = True
        (self.root / SHARD_DIR).mkdir(exist_ok=True)

    def _check_compatible(self, template: DatasetSchema) -> None:
        mine, theirs = self.schema, template
        hint = (
            f"; the dataset is empty (0 sequences, written with preset {mine.preset!r}): delete {self.root} "
            "or give another --out"
            if not mine.sequences
            else f"; ingest into another --out, or use preset {mine.preset!r}"
        )
        if mine.proprio_features != theirs.proprio_features:
            missing = sorted(set(mine.proprio_features) - set(theirs.proprio_features))
            extra = sorted(set(theirs.proprio_features) - set(mine.proprio_features))
            raise DatasetError(
                f"{self.root}: cannot append: proprio features differ "
                f"(dataset has {len(mine.proprio_features)} from preset {mine.preset!r}, new data "
                f"{len(theirs.proprio_features)} from preset {theirs.preset!r}; "
                f"missing in new data: {missing[:8]}, new: {extra[:8]})" + hint
            )
        for key in ("preset", "robot", "image_size", "image_encoding"):
            if getattr(mine, key) != getattr(theirs, key):
                raise DatasetError(
                    f"{self.root}: cannot append: {key} is {getattr(mine, key)!r} in the dataset "
                    f"but {getattr(theirs, key)!r} in the new data" + hint
                )

    def _flush_schema(self) -> None:
        self._create()
        atomic_write_text(self.root / SCHEMA_FILE, self.schema.model_dump_json(indent=2) + "\n")

    def find_bag(self, fingerprint: str | None, name: str) -> BagRecord | None:
        """The record the bag ``(fingerprint, name)`` would replace or duplicate, if any.

        A record with the same fingerprint is the same bag whatever its name. A record of the same
        name is the same bag when it has no fingerprint (older datasets) or is incomplete (a damaged
        copy ingested earlier, whose damage may have touched the fingerprinted bytes).
        """
        if fingerprint is not None:
            for b in self.schema.bags:
                if b.fingerprint == fingerprint:
                    return b
        for b in self.schema.bags:
            if b.name == name and (b.fingerprint is None or fingerprint is None or not b.complete):
                return b
        return None

    def unique_name(self, name: str) -> str:
        """``name``, or ``name-2``, ``name-3``… when another bag of that name is already in."""
        taken = {b.name for b in self.schema.bags}
        if name not in taken:
            return name
        k = 2
        while f"{name}-{k}" in taken:
            k += 1
        return f"{name}-{k}"

    def drop_bag(self, name: str) -> None:
        """Remove bag ``name``'s record and its shards (an incomplete record being replaced)."""
        for shard in [s for s in self.schema.shards if s.bag == name]:
            (self.root / shard.file).unlink(missing_ok=True)
        self.schema.shards = [s for s in self.schema.shards if s.bag != name]
        self.schema.bags = [b for b in self.schema.bags if b.name != name]

    def begin_bag(self, record: BagRecord) -> BagRecord:
        """Register a bag about to be written; a partial earlier attempt of it is discarded."""
        existing = [b for b in self.schema.bags if b.name == record.name]
        if existing and existing[0].complete:
            raise DatasetError(f"{self.root}: bag {record.name!r} is already in the dataset")
        if existing:  # a killed or partial earlier ingest of this bag: drop its shards and start again
            self.drop_bag(record.name)
        record = record.model_copy(update={"complete": False, "sequences": 0})
        self.schema.bags.append(record)
        self._flush_schema()
        return record

    def has_bag(self, name: str) -> bool:
        """True when ``name`` was fully ingested before."""
        return any(b.name == name and b.complete for b in self.schema.bags)

    def remove_if_empty(self) -> bool:
        """Delete the dataset again when this writer created it and wrote no sequence.

        Returns:
            True when it was removed.
        """
        if not self.created or self.schema.sequences:
            return False
        (self.root / SCHEMA_FILE).unlink(missing_ok=True)
        for sub in (self.root / SHARD_DIR, self.root):
            with contextlib.suppress(OSError):  # not empty: someone else's files stay
                sub.rmdir()
        self.created = False
        return True

    def write_shard(self, bag: str, rows: Mapping[str, Any]) -> int:
        """Write one shard of rows for ``bag`` (column -> sequence of values); returns its row count.

        ``proprio`` is (n, d_P); ``image`` a list of encoded bytes; scalar columns sequences of n.
        """
        record = self.schema.bag(bag)
        index = sum(1 for s in self.schema.shards if s.bag == bag)
        shard = write_shard_file(self.root, self._arrow, bag, index, rows, record.payload_kg)
        if shard is None:
            return 0
        self.add_shards(bag, [shard])
        return shard.rows

    def add_shards(self, bag: str, shards: Sequence[ShardRecord]) -> None:
        """List shard files already written (by :func:`write_shard_file`) for ``bag``, in order."""
        record = self.schema.bag(bag)
        for shard in shards:
            if shard.bag != bag or not (self.root / shard.file).is_file():
                raise DatasetError(f"{self.root}: shard {shard.file} of bag {bag!r} is missing")
            self.schema.shards.append(shard)
            record.sequences += shard.rows
        self._flush_schema()

    def finish_bag(
        self,
        bag: str,
        dropped: Mapping[str, int] | None = None,
        warnings: Sequence[str] = (),
        duration_s: float | None = None,
        complete: bool = True,
        **extra: Any,
    ) -> BagRecord:
        """Record the bag's final provenance and whether it was read completely.

        Args:
            bag: the bag's record name.
            dropped: frames dropped, by reason.
            warnings: problems found in the bag.
            duration_s: its log span.
            complete: every message was read (no damage, no read that stopped early).
            extra: other :class:`BagRecord` fields (``frames_expected``, ``frames_lost``, ``error``…).
        """
        record = self.schema.bag(bag)
        record.dropped = dict(dropped or {})
        record.warnings = list(warnings)
        record.duration_s = duration_s
        record.complete = complete
        for key, value in extra.items():
            setattr(record, key, value)
        self._flush_schema()
        return record


def write_shard_file(
    root: str | Path,
    arrow: pa.Schema,
    bag: str,
    index: int,
    rows: Mapping[str, Any],
    payload_kg: float | None = None,
) -> ShardRecord | None:
    """Write shard ``index`` of ``bag`` atomically under ``root/shards``; None for zero rows.

    The shard is not part of the dataset until it is listed in the schema
    (:meth:`DatasetWriter.add_shards`), so parallel writers can produce shards while one process
    owns ``schema.json``.

    Args:
        root: dataset directory.
        arrow: the dataset's :func:`arrow_schema`.
        bag: the bag's record name.
        index: the shard's number within the bag (names are ``<bag>-<index>.parquet``).
        rows: column -> values (``proprio`` (n, d_P), ``image`` encoded bytes, scalars of n).
        payload_kg: fills ``payload_kg`` when ``rows`` has no such column.
    """
    n = len(rows["stamp_ns"])
    if n == 0:
        return None
    width = arrow.field("proprio").type.list_size
    proprio = np.asarray(rows["proprio"], dtype=np.float32).reshape(n, -1)
    if proprio.shape[1] != width:
        raise DatasetError(f"{bag}: proprio width {proprio.shape[1]} != {width} features")
    arrays: dict[str, pa.Array] = {
        "bag": pa.array([bag] * n, pa.string()),
        "image": pa.array(list(rows["image"]), pa.binary()),
        "proprio": pa.FixedSizeListArray.from_arrays(pa.array(proprio.reshape(-1), pa.float32()), width),
    }
    for name, typ in list(SCALAR_COLUMNS.items())[1:]:
        if name in rows:
            values = np.asarray(rows[name])
        elif name == "payload_kg":
            values = np.full(n, np.nan if payload_kg is None else payload_kg)
        else:
            values = np.full(n, np.nan) if pa.types.is_floating(typ) else np.zeros(n)
        arrays[name] = pa.array(values.astype(typ.to_pandas_dtype()), typ)
    table = pa.table([arrays[f.name] for f in arrow], schema=arrow)
    rel = f"{SHARD_DIR}/{_safe(bag)}-{index:05d}.parquet"
    target = Path(root) / rel
    target.parent.mkdir(parents=True, exist_ok=True)
    # Written straight to a temporary file beside the target (not through an in-memory copy of the
    # whole shard), fsynced, then renamed: readers see the old file or the whole new one. Created
    # with mode 0666 & ~umask, so a lab's shared dataset stays readable.
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        with os.fdopen(fd, "wb") as handle:
            pq.write_table(table, handle, compression="zstd")
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return ShardRecord(file=rel, bag=bag, rows=n)


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)
