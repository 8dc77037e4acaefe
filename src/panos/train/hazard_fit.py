"""Moved to :mod:`panos.hazard.fit` (the fall hazard's one home); this path keeps older imports
working (the training loop and ``benchmarks/hazard_data.py`` import from here)."""

from __future__ import annotations

from panos.hazard.fit import (
    PayloadHazard,
    _command_speed,
    _groups,
    fit_payload_hazard,
    hazard_report,
    payload_report,
    write_reliability_plot,
)

__all__ = [
    "PayloadHazard",
    "_command_speed",
    "_groups",
    "fit_payload_hazard",
    "hazard_report",
    "payload_report",
    "write_reliability_plot",
]
