"""Each trained hazard against the constant sweep: cells, the course sum, the table and the plot."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from panos.eval.records import record_from_row
from panos.eval.sweep_calibration import (
    SweepCell,
    course_fall_probability,
    plot_sweep_calibration,
    sweep_calibration,
    sweep_calibration_markdown,
    sweep_calibration_summary,
    sweep_cells,
)


def _run(method: str, payload: float, seed: int, fell: bool) -> Any:
    return record_from_row(
        {
            "method": method,
            "course": "mixed",
            "payload_kg": payload,
            "seed": seed,
            "fell": fell,
            "completion_time_s": 10.0,
        }
    )


class _Model:
    """λ per metre: ``base`` on context 0, ten times it on context 1, doubled per kg."""

    def __init__(self, base: float) -> None:
        self.base = base

    def hazard(self, cluster: np.ndarray, v: np.ndarray, m: np.ndarray) -> np.ndarray:
        return self.base * np.where(np.asarray(cluster) == 1, 10.0, 1.0) * v * 2.0 ** np.asarray(m)


class _Hazard:
    def __init__(self, base: float) -> None:
        self.model = _Model(base)


def test_sweep_cells_pool_every_constant_run_and_skip_the_rest() -> None:
    runs = [_run("constant:0.6", 0.0, s, s < 2) for s in range(8)] + [_run("panos", 0.0, 0, True)]
    runs += [_run("constant:0.6", 3.0, s, False) for s in range(4)]
    assert sweep_cells(runs) == {("mixed", 0.0, 0.6): (2, 8), ("mixed", 3.0, 0.6): (0, 4)}


def test_course_probability_sums_the_hazard_over_the_patches() -> None:
    flat = {t: np.array([1.0, 0.0]) for t in ("concrete", "grass", "gravel", "pebble")}
    p = course_fall_probability(_Hazard(1e-3), flat, "mixed", 0.5, 0.0)  # type: ignore[arg-type]
    assert math.isclose(p, -math.expm1(-1e-3 * 0.5 * 30.0))  # 30 m of context 0
    rough = {**flat, "pebble": np.array([0.0, 1.0])}  # the 6 m of pebble in the rough context
    q = course_fall_probability(_Hazard(1e-3), rough, "mixed", 0.5, 0.0)  # type: ignore[arg-type]
    assert math.isclose(q, -math.expm1(-1e-3 * 0.5 * (24.0 + 60.0)))
    heavy = course_fall_probability(_Hazard(1e-3), rough, "mixed", 0.5, 1.0)  # type: ignore[arg-type]
    assert heavy > q
    missing = {t: w for t, w in flat.items() if t != "gravel"}
    assert math.isnan(course_fall_probability(_Hazard(1e-3), missing, "mixed", 0.5, 0.0))  # type: ignore[arg-type]


def test_table_verdict_and_plot(tmp_path: Path) -> None:
    cells = [
        SweepCell("`panos`", "mixed", 0.0, 0.6, 0.05, 1, 24),  # 1/24: interval 0.7–20 %: inside
        SweepCell("`panos`", "mixed", 0.0, 1.0, 0.02, 12, 24),  # 50 % measured: outside
        SweepCell("`panos`", "mixed", 3.0, 0.6, 0.10, 3, 24),
        SweepCell("`panos`", "mixed", 3.0, 1.0, 0.60, 14, 24),
        SweepCell("`panos`", "mixed", 3.0, 1.2, 0.80, 20, 24),
    ]
    assert [c.inside for c in cells] == [True, False, True, True, True]
    text = sweep_calibration_markdown(cells)
    assert "4/5 cells inside (PASS)" in text and "| mixed | 0 | 1 | 2.00% | 12/24" in text
    assert "| `panos` | 4/5 (needs 80 %) | PASS |" in sweep_calibration_summary(cells)
    worse = [*cells[:2], SweepCell("`panos`", "mixed", 3.0, 1.2, 0.05, 20, 24)]
    assert "FAIL" in sweep_calibration_summary(worse)
    plot_sweep_calibration(cells, tmp_path / "sweep.png")
    assert (tmp_path / "sweep.png").stat().st_size > 1000
    assert sweep_calibration(tmp_path, [_run("constant:0.6", 0.0, 0, False)]) == []  # no trained runs


class _Contexts:
    def __init__(self, k: int, lag_m: float = 0.0) -> None:
        self.kmeans = type("KMeans", (), {"centroids": [[0.0]] * k})()
        self.model = type("HazardModel", (), {"context_lag_m": lag_m})()


def test_a_stored_terrain_mix_outlives_the_training_data(tmp_path: Path) -> None:
    import json

    from panos.eval.sweep_calibration import TERRAIN_MIX_FILE, stored_terrain_mix

    run = tmp_path / "run"
    run.mkdir()
    # the datasets are gone (none named): nothing to compute, nothing stored
    (run / "config.json").write_text(json.dumps({"data": {}}))
    assert stored_terrain_mix(run, _Contexts(2)) == {}  # type: ignore[arg-type]
    assert not (run / TERRAIN_MIX_FILE).exists()
    # a mix kept beside the run is read back without the datasets
    shares = {"pebble": [0.25, 0.75], "concrete": [1.0, 0.0]}
    (run / TERRAIN_MIX_FILE).write_text(json.dumps({"shares": shares}))
    mix = stored_terrain_mix(run, _Contexts(2))  # type: ignore[arg-type]
    assert set(mix) == {"pebble", "concrete"} and np.allclose(mix["pebble"], [0.25, 0.75])
    # one kept for other contexts (a retrained run) is not, nor one kept for other lags: a file
    # written before the lag existed is the frames' own contexts (0 m)
    assert stored_terrain_mix(run, _Contexts(3)) == {}  # type: ignore[arg-type]
    assert stored_terrain_mix(run, _Contexts(2, lag_m=1.0)) == {}  # type: ignore[arg-type]
    (run / TERRAIN_MIX_FILE).write_text(json.dumps({"shares": shares, "context_lag_m": 1.0}))
    assert set(stored_terrain_mix(run, _Contexts(2, lag_m=1.0))) == {"pebble", "concrete"}  # type: ignore[arg-type]
    assert stored_terrain_mix(run, _Contexts(2)) == {}  # type: ignore[arg-type]
