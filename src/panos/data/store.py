"""The dataset on disk: Parquet shards of sequences plus a ``schema.json`` that names them.

One row is one sequence ``S_t = (I_t, P_t, v_applied_t)`` (docs/model.md) and the stability signals that
go with it. Shards are ordinary Parquet files (pyarrow, pandas, DuckDB and Polars open them); images
are stored as JPEG bytes. ``schema.json`` is the dataset's table of contents: a shard exists for
readers only once it is listed there, and the file is replaced atomically after each shard, so a
killed writer leaves a readable dataset that says it is incomplete instead of one that looks whole.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from pydantic import BaseModel, Field

from panos.config import atomic_write_text

SCHEMA_FILE = "schema.json"
SHARD_DIR = "shards"
TOKEN_DIR = "tokens"
FORMAT_VERSION = 1

#: Scalar columns besides ``image`` and ``proprio``, with their Arrow types.
SCALAR_COLUMNS: dict[str, pa.DataType] = {
    "bag": pa.string(),
    "segment": pa.int32(),
    "stamp_ns": pa.int64(),
    "v_applied": pa.float32(),
    "v_command": pa.float32(),
    "slip": pa.float32(),
    "effort_std": pa.float32(),
    "payload_kg": pa.float32(),
    "time_to_fall_s": pa.float32(),
}
COLUMNS: tuple[str, ...] = ("bag", "segment", "stamp_ns", "image", "proprio", *list(SCALAR_COLUMNS)[3:])


class DatasetError(ValueError):
    """A dataset that cannot be read or appended to; the message names the file and the problem."""


class BagRecord(BaseModel):
    """Provenance of one source bag in the dataset."""

    name: str
    """Unique name of the bag inside the dataset (its file or directory stem)."""
    path: str
    """Path the bag was read from."""
    preset: str
    robot: str
    payload_kg: float | None = None
    sequences: int = 0
    """Sequences written from this bag so far."""
    complete: bool = False
    """True once every readable message of the bag has been ingested."""
    duration_s: float | None = None
    dropped: dict[str, int] = Field(default_factory=dict)
    """Frames dropped, by reason."""
    warnings: list[str] = Field(default_factory=list)
    """Problems found in the bag (truncation, gaps, clock jumps, missing streams)."""
    topics: dict[str, str] = Field(default_factory=dict)
    """Stream name -> topic actually read."""
    fingerprint: str | None = None
    """Identity of the bag by content (:func:`panos.data.bagfiles.bag_fingerprint`); None in datasets
    written before fingerprints were recorded (those are identified by name)."""
    frames_expected: int | None = None
    """Camera frames the bag's index or summary lists (None when it had none usable)."""
    frames_read: int = 0
    """Camera frames actually read."""
    frames_lost: int | None = None
    """Frames listed but never read (``frames_expected - frames_read``) when the index said."""
    error: str | None = None
    """Why the bag was only partly read (``complete`` is then False)."""


class ShardRecord(BaseModel):
    """One Parquet shard listed in the schema."""

    file: str
    """Path relative to the dataset root."""
    bag: str
    rows: int


class DatasetSchema(BaseModel):
    """Everything a reader needs to interpret the shards, and where they came from."""

    format_version: int = FORMAT_VERSION
    proprio_features: list[str]
    """Names of the entries of ``proprio``, in order."""
    proprio_units: list[str]
    """Unit of each proprio feature (same order)."""
    image_size: int
    """Images are stored resized to ``image_size`` × ``image_size``."""
    image_encoding: str = "jpeg"
    preset: str
    robot: str
    bags: list[BagRecord] = Field(default_factory=list)
    shards: list[ShardRecord] = Field(default_factory=list)

    @property
    def sequences(self) -> int:
        """Rows over all listed shards."""
        return sum(s.rows for s in self.shards)

    @property
    def complete(self) -> bool:
        """True when every bag finished ingesting."""
        return all(b.complete for b in self.bags)

    @property
    def dropped(self) -> dict[str, int]:
        """Dropped frames by reason, summed over bags."""
        total: dict[str, int] = {}
        for bag in self.bags:
            for reason, count in bag.dropped.items():
                total[reason] = total.get(reason, 0) + count
        return total

    def bag(self, name: str) -> BagRecord:
        """The record of bag ``name``."""
        for record in self.bags:
            if record.name == name:
                return record
        raise KeyError(name)


def arrow_schema(n_proprio: int) -> pa.Schema:
    """The Arrow schema of every shard for a proprio vector of width ``n_proprio``."""
    fields = [
        pa.field("bag", pa.string()),
        pa.field("segment", pa.int32()),
        pa.field("stamp_ns", pa.int64()),
        pa.field("image", pa.binary()),
        pa.field("proprio", pa.list_(pa.float32(), n_proprio)),
    ]
    fields += [pa.field(name, typ) for name, typ in list(SCALAR_COLUMNS.items())[3:]]
    return pa.schema(fields)


def read_schema(root: str | Path) -> DatasetSchema:
    """Load ``schema.json`` of the dataset at ``root``."""
    path = Path(root) / SCHEMA_FILE
    if not path.is_file():
        raise DatasetError(f"{root}: not a PANOS dataset (no {SCHEMA_FILE})")
    try:
        return DatasetSchema.model_validate_json(path.read_text(encoding="utf-8"))
    except ValueError as exc:
        raise DatasetError(f"{path}: invalid dataset schema: {exc}") from exc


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


class Dataset:
    """Read access to a dataset written by :class:`DatasetWriter`.

    Row order is stable (shards in schema order, rows in file order); the token cache and every
    per-sequence output are indexed by that global row number.
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.schema = read_schema(self.root)
        for shard in self.schema.shards:
            if not (self.root / shard.file).is_file():
                raise DatasetError(f"{self.root}: shard {shard.file} listed in {SCHEMA_FILE} is missing")

    def __len__(self) -> int:
        return self.schema.sequences

    @property
    def proprio_features(self) -> list[str]:
        """Names of the proprio vector's entries."""
        return list(self.schema.proprio_features)

    def _read(self, shard: ShardRecord, columns: Sequence[str]) -> pa.Table:
        path = self.root / shard.file
        try:
            return pq.read_table(path, columns=list(columns))
        except (OSError, pa.ArrowException) as exc:
            raise DatasetError(f"{path}: unreadable shard: {exc}") from exc

    def arrays(self, columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """All rows of the non-image columns as numpy arrays (``proprio`` as (N, d_P) float32)."""
        wanted = [c for c in (columns or [c for c in COLUMNS if c != "image"]) if c != "image"]
        unknown = sorted(set(wanted) - set(COLUMNS))
        if unknown:
            raise DatasetError(f"{self.root}: unknown columns {unknown}; known: {list(COLUMNS)}")
        parts: dict[str, list[np.ndarray]] = {c: [] for c in wanted}
        width = len(self.schema.proprio_features)
        for shard in self.schema.shards:
            table = self._read(shard, wanted)
            for name in wanted:
                col = table.column(name).combine_chunks()
                if name == "proprio":
                    flat = col.flatten().to_numpy(zero_copy_only=False)
                    parts[name].append(np.asarray(flat, dtype=np.float32).reshape(-1, width))
                elif name == "bag":
                    parts[name].append(np.asarray(col.to_pylist(), dtype=object))
                else:
                    parts[name].append(col.to_numpy(zero_copy_only=False))
        out: dict[str, np.ndarray] = {}
        for name in wanted:
            if parts[name]:
                out[name] = np.concatenate(parts[name])
            elif name == "proprio":
                out[name] = np.zeros((0, width), np.float32)
            else:
                out[name] = np.zeros(
                    0, dtype=object if name == "bag" else SCALAR_COLUMNS[name].to_pandas_dtype()
                )
        return out

    def iter_images(self, batch_size: int = 64, start: int = 0) -> Iterator[tuple[np.ndarray, list[bytes]]]:
        """Yield ``(row_indices, encoded_images)`` in row order, from global row ``start`` on.

        Memory stays bounded by one shard plus one batch, however large the dataset.
        """
        offset = 0
        for shard in self.schema.shards:
            if offset + shard.rows <= start:
                offset += shard.rows
                continue
            images = self._read(shard, ["image"]).column("image").to_pylist()
            first = max(0, start - offset)
            for lo in range(first, shard.rows, batch_size):
                hi = min(lo + batch_size, shard.rows)
                yield np.arange(offset + lo, offset + hi), images[lo:hi]
            offset += shard.rows

    @staticmethod
    def decode_image(data: bytes) -> np.ndarray:
        """Decode stored image bytes to an (H, W, 3) uint8 RGB array."""
        from PIL import Image

        with Image.open(io.BytesIO(data)) as image:
            return np.asarray(image.convert("RGB"))

    def bag_names(self) -> list[str]:
        """Bags in the dataset, in ingest order."""
        return [b.name for b in self.schema.bags]


def finite_mask(values: np.ndarray) -> np.ndarray:
    """Rows whose every entry is finite (NaN/inf rows are excluded from training, never fixed up)."""
    arr = np.asarray(values, dtype=np.float64)
    return np.asarray(np.isfinite(arr.reshape(len(arr), -1)).all(axis=1))


def nan_if_none(value: float | None) -> float:
    """``value`` or NaN."""
    return math.nan if value is None else float(value)
