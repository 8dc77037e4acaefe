"""Training data: datasets + token caches → validated, split, normalised per-sequence tensors.

Rows with a NaN/inf anywhere the model or the loss reads (tokens, proprio, ``v_applied``, ``slip``)
are counted and excluded, never repaired. The validation split takes whole bags, so a bag's
correlated neighbouring frames never sit on both sides; with a single bag it falls back to its
contiguous segments, or to contiguous blocks of rows.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from panos.data.contexts import pool_tokens
from panos.data.store import COLUMNS, Dataset
from panos.features.backbones import Backbone
from panos.features.cache import ProgressFn, ensure_tokens, load_tokens
from panos.model.spec import SchemaMismatchError

#: Columns the loss or the report reads: every dataset column but the image.
ARRAY_COLUMNS = tuple(c for c in COLUMNS if c != "image")
#: Columns that must be finite for a row to be trained on.
REQUIRED_FINITE = ("proprio", "v_applied", "slip")


class TokenStore:
    """Row-indexed access to the token caches of one or more datasets.

    Small caches are copied into memory (float16) for fast random gathers; large ones stay
    memory-mapped and each batch reads its rows (sorted, for sequential page access).
    """

    def __init__(self, caches: Sequence[np.ndarray], max_ram_gb: float) -> None:
        total = sum(c.nbytes for c in caches)
        self.in_memory = total <= max_ram_gb * 2**30
        if self.in_memory:
            self._ram: torch.Tensor | None = torch.from_numpy(np.concatenate([np.asarray(c) for c in caches]))
            self._caches: list[np.ndarray] = []
        else:
            self._ram = None
            self._caches = list(caches)
        sizes = [len(c) for c in caches]
        self.offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def get(self, rows: np.ndarray) -> torch.Tensor:
        """Tokens of global ``rows`` as float32 (len(rows), n_v, d_v), in the order given."""
        if self._ram is not None:
            return self._ram[torch.from_numpy(np.asarray(rows, np.int64))].float()
        order = np.argsort(rows)
        sorted_rows = np.asarray(rows)[order]
        parts = []
        which = np.searchsorted(self.offsets, sorted_rows, side="right") - 1
        for d in np.unique(which):
            local = sorted_rows[which == d] - self.offsets[d]
            parts.append(np.asarray(self._caches[d][local], np.float32))
        out = np.empty((len(rows), *parts[0].shape[1:]), np.float32)
        out[order] = np.concatenate(parts)
        return torch.from_numpy(out)

    def finite_rows(self, chunk: int = 2048) -> np.ndarray:
        """Bool (N,): rows whose every token value is finite."""
        ok = np.empty(len(self), bool)
        for lo in range(0, len(self), chunk):
            rows = np.arange(lo, min(lo + chunk, len(self)))
            ok[rows] = torch.isfinite(self.get(rows)).flatten(1).all(dim=1).numpy()
        return ok

    def pooled(self, rows: np.ndarray, chunk: int = 2048) -> np.ndarray:
        """(len(rows), 2·d_v) float64: :func:`panos.data.contexts.pool_tokens` of each row's tokens."""
        out = [pool_tokens(self.get(rows[lo : lo + chunk]).numpy()) for lo in range(0, len(rows), chunk)]
        return np.concatenate(out) if out else np.zeros((0, 0), np.float64)


@dataclass
class SequenceData:
    """Every row of the training datasets, with validity and provenance."""

    arrays: dict[str, np.ndarray]
    """Concatenated dataset columns; ``bag`` is qualified by dataset when several are given."""
    tokens: TokenStore
    valid: np.ndarray
    """Bool (N,): rows that are finite everywhere the model and loss read."""
    non_finite: dict[str, int] = field(default_factory=dict)
    """Excluded rows by the column that was not finite (a row may count under several)."""
    proprio_features: list[str] = field(default_factory=list)
    proprio_units: list[str] = field(default_factory=list)
    preset: str = ""
    robot: str = ""
    datasets: list[str] = field(default_factory=list)

    @property
    def excluded(self) -> int:
        """Rows excluded for non-finite values."""
        return int((~self.valid).sum())


def load_sequences(
    dataset_dirs: Sequence[str | Path],
    backbone: Backbone,
    max_ram_gb: float = 8.0,
    extract: bool = True,
    batch_size: int = 32,
    progress: ProgressFn | None = None,
) -> SequenceData:
    """Load datasets (same proprio features) with their tokens for ``backbone``.

    Args:
        dataset_dirs: dataset roots.
        backbone: tokens come from its cache; extracted first when missing and ``extract``.
        max_ram_gb: see :class:`TokenStore`.
        extract: compute missing tokens (False: require a finished cache).
        batch_size: images per forward pass when extracting.
        progress: extraction progress callback.

    Raises:
        SchemaMismatchError: the datasets' proprio features differ (the message names them).
    """
    if not dataset_dirs:
        raise ValueError("no dataset given")
    datasets = [Dataset(d) for d in dataset_dirs]
    first = datasets[0]
    for other in datasets[1:]:
        if other.proprio_features != first.proprio_features:
            missing = sorted(set(first.proprio_features) - set(other.proprio_features))
            extra = sorted(set(other.proprio_features) - set(first.proprio_features))
            raise SchemaMismatchError(
                f"{other.root}: proprio features differ from {first.root}: missing {missing[:10]}, "
                f"unexpected {extra[:10]}" + ("" if missing or extra else " (order differs)")
            )
    caches = []
    for d in datasets:
        if extract:
            caches.append(ensure_tokens(d.root, backbone, batch_size=batch_size, progress=progress))
        else:
            caches.append(load_tokens(d.root, backbone.key))
    parts = [d.arrays(list(ARRAY_COLUMNS)) for d in datasets]
    if len(datasets) > 1:  # bag names are unique within a dataset, not across datasets
        for i, (d, p) in enumerate(zip(datasets, parts, strict=True)):
            p["bag"] = np.asarray([f"{i}:{d.root.name}/{b}" for b in p["bag"]], dtype=object)
    arrays = {c: np.concatenate([p[c] for p in parts]) for c in ARRAY_COLUMNS}
    tokens = TokenStore(caches, max_ram_gb)
    checks = {c: _finite_rows(arrays[c]) for c in REQUIRED_FINITE}
    checks["tokens"] = tokens.finite_rows()
    valid = np.logical_and.reduce(list(checks.values()))
    return SequenceData(
        arrays=arrays,
        tokens=tokens,
        valid=valid,
        non_finite={k: int((~v).sum()) for k, v in checks.items()},
        proprio_features=first.proprio_features,
        proprio_units=list(first.schema.proprio_units),
        preset=first.schema.preset,
        robot=first.schema.robot,
        datasets=[str(d.root) for d in datasets],
    )


def _finite_rows(values: np.ndarray) -> np.ndarray:
    arr = np.asarray(values, np.float64)
    return np.asarray(np.isfinite(arr.reshape(len(arr), -1)).all(axis=1))


@dataclass(frozen=True)
class Split:
    """Row indices of the training and validation sets."""

    train: np.ndarray
    val: np.ndarray
    train_bags: list[str]
    val_bags: list[str]
    method: str
    """``bags``, ``segments`` or ``blocks``."""


def split_rows(
    bag: np.ndarray, segment: np.ndarray, valid: np.ndarray, val_fraction: float, seed: int
) -> Split:
    """Validation split by whole bags; one bag: by segments; one segment: by contiguous blocks.

    Groups are drawn in a seeded random order until the validation set holds ``val_fraction`` of
    the valid rows; at least one group always stays in training.
    """
    rows = np.flatnonzero(valid)
    bags = sorted({str(b) for b in bag[rows]})
    if val_fraction <= 0.0 or len(rows) < 2:
        return Split(rows, rows[:0], bags, [], "none")
    if len(bags) > 1:
        keys, method = np.asarray([str(b) for b in bag[rows]]), "bags"
    elif len(np.unique(segment[rows])) > 1:
        keys, method = np.asarray([str(s) for s in segment[rows]]), "segments"
    else:
        blocks = min(10, len(rows))
        keys, method = np.asarray([str(i * blocks // len(rows)) for i in range(len(rows))]), "blocks"
    groups = sorted(set(keys.tolist()))
    order = np.random.default_rng(seed).permutation(len(groups))
    target = val_fraction * len(rows)
    chosen: list[str] = []
    count = 0
    for g in order:
        if len(chosen) >= len(groups) - 1 or count >= target:
            break
        size = int((keys == groups[g]).sum())
        if chosen and count + size > 1.5 * target:
            continue  # a huge bag would swallow the training set; try a smaller one
        chosen.append(groups[g])
        count += size
    is_val = np.isin(keys, chosen)
    val_bags = sorted({str(b) for b in bag[rows[is_val]]}) if method == "bags" else []
    train_bags = sorted({str(b) for b in bag[rows[~is_val]]})
    return Split(rows[~is_val], rows[is_val], train_bags, val_bags, method)
