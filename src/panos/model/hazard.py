"""Moved to :mod:`panos.hazard` (the fall hazard's one home); this path keeps older imports working."""

from __future__ import annotations

from panos.hazard.contexts import KMeans, fit_kmeans
from panos.hazard.model import (
    HazardConfig,
    HazardInputs,
    HazardModel,
    brier_score,
    fall_shares,
    fit_hazard,
    reliability_table,
    row_exposure,
)
from panos.hazard.speeds import rule_speeds

__all__ = [
    "HazardConfig",
    "HazardInputs",
    "HazardModel",
    "KMeans",
    "brier_score",
    "fall_shares",
    "fit_hazard",
    "fit_kmeans",
    "reliability_table",
    "row_exposure",
    "rule_speeds",
]
