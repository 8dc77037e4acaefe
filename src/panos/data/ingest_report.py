"""What ``panos ingest`` reports: per bag, and for the call; the refusal of a bad bag or input."""

from __future__ import annotations

import math
from dataclasses import dataclass, field


class IngestError(ValueError):
    """A bag that cannot be ingested (missing topic, wrong type); the message says which and why."""


@dataclass
class BagResult:
    """What happened to one bag."""

    path: str
    name: str
    sequences: int = 0
    segments: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    error: str | None = None
    skipped: str | None = None
    """Why the bag was not ingested although nothing is wrong with it (already in the dataset)."""
    complete: bool = False
    """Every message of the bag was read (False for a damaged bag read in part)."""
    frames_expected: int | None = None
    frames_read: int = 0
    frames_lost: int | None = None
    replaced: str | None = None
    """Name of the incomplete record this ingest replaced."""
    fingerprint: str | None = None


@dataclass
class IngestReport:
    """What happened to every bag of one ``ingest`` call."""

    dataset: str
    bags: list[BagResult] = field(default_factory=list)

    @property
    def sequences(self) -> int:
        """Sequences written in this call."""
        return sum(b.sequences for b in self.bags)

    @property
    def anything_read(self) -> bool:
        """True when at least one bag could be read or was already in (the command then exits 0)."""
        return any(b.error is None for b in self.bags)


def check_payload(payload_kg: float | None, where: str = "--payload-kg") -> float | None:
    """``payload_kg`` when it is a finite number >= 0 (or None: unknown).

    Raises:
        IngestError: NaN, infinite or negative.
    """
    if payload_kg is None:
        return None
    value = float(payload_kg)
    if not math.isfinite(value) or value < 0:
        raise IngestError(
            f"{where} {payload_kg!r}: a payload must be a finite number of kg >= 0; leave it out when unknown"
        )
    return value
