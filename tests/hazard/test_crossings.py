"""Per-crossing hazard tables: Wilson intervals, bands and counting crossings from run metrics."""

from __future__ import annotations

import pytest

from panos.hazard.crossings import HazardTable, band_of, hazard_table, runs_from_metrics
from panos.hazard.intervals import wilson


def test_wilson_known_values() -> None:
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = wilson(5, 10)
    assert lo == pytest.approx(1 - hi) and lo == pytest.approx(0.2366, abs=1e-4)
    assert wilson(0, 0) == (0.0, 1.0)
    # 2 % and 8 % of 100 crossings: the intervals barely touch (the plan's sizing rule)
    assert wilson(2, 100)[1] < 0.075 and wilson(8, 100)[0] > 0.04
    with pytest.raises(ValueError):
        wilson(3, 2)


def test_band_of_uses_lower_edges() -> None:
    edges = [0.0, 0.375, 0.625, 0.925]
    assert band_of(0.3, edges) == 0.0
    assert band_of(0.375, edges) == 0.375
    assert band_of(0.6, edges) == 0.375
    assert band_of(1.4, edges) == 0.925
    assert band_of(0.55, []) == 0.55


def _patch(name: str, terrain: str, x0: float, crossed: bool, cmd: float | None = None) -> dict:
    return {
        "name": name,
        "terrain": terrain,
        "x_start": x0,
        "x_end": x0 + 6.0,
        "crossed": crossed,
        "mean_command_mps": cmd,
    }


def test_metrics_runs_count_entered_patches_only() -> None:
    ok = {
        "controller": "constant:0.9",
        "payload_kg": 3.0,
        "fell": False,
        "fall_patch": None,
        "per_patch": [_patch("g", "gravel", 0.0, True), _patch("p", "pebble", 6.0, True)],
    }
    fell = {
        "controller": "constant:0.9",
        "payload_kg": 3.0,
        "fell": True,
        "fall_patch": "g",
        "fall_x_m": 2.0,
        "per_patch": [_patch("g", "gravel", 0.0, False), _patch("p", "pebble", 6.0, False)],
    }
    model = {
        "controller": "model:x",
        "payload_kg": 3.0,
        "fell": False,
        "fall_patch": None,
        "per_patch": [_patch("g", "gravel", 0.0, True, 0.5)],
    }
    table = hazard_table(runs_from_metrics([ok, fell, model]))
    gravel = table.cells[("gravel", 0.9, 3.0)]
    assert (gravel.crossings, gravel.falls) == (2, 1)
    assert gravel.metres == pytest.approx(8.0)  # 6 m crossed + 2 m before the fall
    assert table.cells[("pebble", 0.9, 3.0)].crossings == 1  # the fallen run never reached pebble
    by_cmd = hazard_table(runs_from_metrics([model], speed_of="command"), edges=[0.0, 0.375, 0.625])
    assert by_cmd.cells[("gravel", 0.375, 3.0)].crossings == 1


def test_table_rows_and_markdown() -> None:
    t = HazardTable()
    for fell in (True, False, False, False):
        t.add("pebble", 0.75, 4.5, fell, 6.0)
    row = t.rows()[0]
    assert row["falls"] == 1 and row["crossings"] == 4 and row["rate"] == 0.25
    assert row["ci95"][0] < 0.25 < row["ci95"][1]
    assert row["falls_per_100m"] == pytest.approx(100 / 24)
    assert "| pebble | 0.75 | 4.5 | 1/4 |" in t.markdown()
