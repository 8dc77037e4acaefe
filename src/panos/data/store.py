"""The dataset on disk: Parquet shards of sequences plus a ``schema.json`` that names them.

One row is one sequence ``S_t = (I_t, P_t, v_applied_t)`` (docs/model.md) and the stability signals that
go with it. Shards are ordinary Parquet files (pyarrow, pandas, DuckDB and Polars open them); images
are stored as JPEG bytes. ``schema.json`` is the dataset's table of contents: a shard exists for
readers only once it is listed there, and the file is replaced atomically after each shard, so a
killed writer leaves a readable dataset that says it is incomplete instead of one that looks whole.

Here: the columns, the schema and its records, and the reader (:class:`Dataset`); the writer is
:mod:`panos.data.writer`.
"""

from __future__ import annotations

import io
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from pydantic import BaseModel, Field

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


class Dataset:
    """Read access to a dataset written by :class:`panos.data.writer.DatasetWriter`.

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
