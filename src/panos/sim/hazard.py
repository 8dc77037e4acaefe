"""Moved to :mod:`panos.hazard.crossings` (the fall hazard's one home); this path keeps older
imports working."""

from __future__ import annotations

from panos.hazard.crossings import (
    Z95,
    HazardCell,
    HazardTable,
    band_of,
    crossings_from_runs,
    wilson_interval,
)

__all__ = ["Z95", "HazardCell", "HazardTable", "band_of", "crossings_from_runs", "wilson_interval"]
