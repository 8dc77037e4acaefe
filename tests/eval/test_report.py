"""Report building on synthetic results: Table I, oracle derivation, excess-jerk fit, targets, files."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from panos.eval import report as rp
from panos.metrics.stability import IMU_NAMES

PATCHES = ("concrete", "grass", "gravel", "pebble", "concrete2")
SPEEDS = (0.3, 0.45, 0.6, 0.9, 1.2)
IMU_SCALE = {"FR": 1.0, "FL": 1.1, "HR": 0.9, "HL": 0.95, "HC": 1.05}


def _run(
    method: str, payload: float, seed: int, speed: float, jerk: float, fell_on: int | None = None
) -> dict[str, Any]:
    """One fake simulator metrics row; ``fell_on`` = index of the patch it fell on."""
    patches = [
        {"name": name, "terrain": name.rstrip("2"), "crossed": fell_on is None or k < fell_on}
        for k, name in enumerate(PATCHES)
    ]
    return {
        "method": method,
        "course": "mixed",
        "payload_kg": payload,
        "seed": seed,
        "fell": fell_on is not None,
        "completed": fell_on is None,
        "completion_time_s": 30.0 / speed if fell_on is None else None,
        "mean_speed_mps": speed,
        "jerk": {imu: jerk * IMU_SCALE[imu] for imu in IMU_NAMES},
        "mean_jerk": jerk * float(np.mean(list(IMU_SCALE.values()))),
        "vibration_cost_cm": 0.5 + speed,
        "mean_slip_mps": 0.1 * speed,
        "per_patch": patches,
    }


def _sweep(payload: float) -> list[dict[str, Any]]:
    """Constant sweep where, with payload, speeds ≥ 0.9 fall on the pebble patch (3) in seed 1,
    1.2 also on gravel (2) in seed 0; without payload nothing falls."""
    rows = []
    for v in SPEEDS:
        for seed in range(3):
            fell = None
            if payload > 0 and v >= 0.9 and seed == 1:
                fell = 3
            if payload > 0 and v >= 1.2 and seed == 0:
                fell = 2
            rows.append(_run(rp.constant_method(v), payload, seed, v, jerk=2.0 + 4.0 * v, fell_on=fell))
    return rows


@pytest.fixture
def rows() -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    for payload in (0.0, 3.0, 5.0):
        out += _sweep(payload)
        for seed in range(3):
            # panos: 0.8 m/s mean, jerk 1.0 above the constant curve at its speed.
            out.append(_run("panos", payload, seed, 0.8, jerk=2.0 + 4.0 * 0.8 + 1.0))
            # panos-careful: slow and smooth.
            out.append(_run("panos-careful", payload, seed, 0.5, jerk=1.0))
            out.append(_run("oracle-terrain", payload, seed, 0.85, jerk=5.0))
            out.append(
                _run(
                    "extero-only",
                    payload,
                    seed,
                    0.7,
                    jerk=5.0,
                    fell_on=3 if seed == 0 and payload == 5 else None,
                )
            )
            out.append(_run("pca-vision", payload, seed, 0.75, jerk=5.0))
            fell = 3 if payload > 0 and seed == 1 else None
            out.append(_run(rp.constant_method(1.0), payload, seed, 1.0, jerk=6.0, fell_on=fell))
    return out


def test_oracle_speed_is_fastest_speed_without_falls(rows: list[dict[str, Any]]) -> None:
    speeds = rp.derive_oracle_speeds(rows)
    assert speeds[("mixed", 0.0)] == 1.2
    assert speeds[("mixed", 3.0)] == 0.6
    oracle = rp.oracle_rows(rows)
    assert {r["source_method"] for r in oracle if r["payload_kg"] == 3.0} == {"constant:0.6"}
    assert len([r for r in oracle if r["payload_kg"] == 3.0]) == 3


def test_oracle_speed_when_every_speed_falls() -> None:
    rows = [_run(rp.constant_method(v), 1.0, 0, v, 1.0, fell_on=1) for v in (0.5, 0.8)]
    assert rp.derive_oracle_speeds(rows)[("mixed", 1.0)] == 0.5


def test_terrain_schedule_per_patch(rows: list[dict[str, Any]]) -> None:
    sched = rp.derive_terrain_schedules(rows)
    assert sched[("mixed", 0.0)] == [1.2] * 5
    # With payload: gravel (2) safe up to 1.0 (1.2 fell there), pebble (3) up to 0.6; concrete2 (4)
    # was reached and crossed at 1.2 by seed 2, so it is fast again.
    assert sched[("mixed", 3.0)] == [1.2, 1.2, 1.0, 0.6, 1.2]
    assert rp.schedule_spec(sched[("mixed", 3.0)]) == "schedule:1.2,1.2,1,0.6,1.2"


def test_excess_jerk_fit(rows: list[dict[str, Any]]) -> None:
    fits = rp.fit_jerk_speed(rows)
    a, b = fits[("mixed", 3.0)]
    assert a == pytest.approx(2.0) and b == pytest.approx(4.0)
    excess = rp.excess_jerk(rows, fits)
    # mean over IMUs of the scale factors multiplies every jerk; the fit absorbs it.
    scale = float(np.mean(list(IMU_SCALE.values())))
    assert excess["panos"] == pytest.approx(1.0 * scale)
    assert excess["constant:0.6"] == pytest.approx(0.0, abs=1e-9)


def test_table_one_numbers(rows: list[dict[str, Any]]) -> None:
    data = rp.build_report_data(rows, unseen_payloads=[5.0])
    s = data.stats_with["panos"]
    expected = 2.0 + 4.0 * 0.8 + 1.0
    for imu in IMU_NAMES:
        assert s.jerk[imu] == pytest.approx(expected * IMU_SCALE[imu])
    table = rp.table_one(data)
    assert "| panos |" in table
    assert f"{expected * IMU_SCALE['FR']:.2f}" in table.split("| panos |")[1].split("\n")[0]
    assert data.methods.index("constant:0.3") < data.methods.index("oracle") < data.methods.index("panos")


def test_improvement_and_targets(rows: list[dict[str, Any]]) -> None:
    data = rp.build_report_data(rows, unseen_payloads=[5.0])
    targets = {t.name: t for t in data.targets}
    assert targets["panos: no falls"].passed is True
    # panos 30/0.8 = 37.5 s; oracle with payload 30/0.6 = 50 s → 0.75 ≤ 0.85.
    assert targets["panos time vs oracle, 3 kg"].passed is True
    # vs oracle-terrain 30/0.85 = 35.3 s → 1.0625 ≤ 1.1.
    assert targets["panos time vs oracle-terrain, 5 kg (unseen)"].passed is True
    careful = targets["panos-careful jerk vs constant:1.0, with payload"]
    # jerk: 1.0·s vs 6.0·s → 83% lower; time 60 s vs oracle 50 s = 1.2 ≤ 1.3.
    assert careful.passed is True and "+83.3%" in careful.measured
    assert targets["unseen 5 kg: panos vs extero-only"].passed is True  # fewer falls
    assert targets["unseen 5 kg: panos vs pca-vision"].passed is False  # equal falls, only 6% shorter
    imp = rp.improvement_table(data)
    assert "panos vs constant:1.0" in imp


def test_flatten_and_csv(rows: list[dict[str, Any]]) -> None:
    flat = rp.flatten(rows[0])
    assert "jerk_FR" in flat and "per_patch_pebble_crossed" in flat
    text = rp.rows_to_csv(rows)
    parsed = list(csv.DictReader(io.StringIO(text)))
    assert len(parsed) == len(rows)
    assert float(parsed[0]["jerk_FR"]) == pytest.approx(rows[0]["jerk"]["FR"])


def test_constant_method_names() -> None:
    assert rp.constant_method(1) == "constant:1.0"
    assert rp.constant_method(0.45) == "constant:0.45"
    assert rp.constant_speed("constant:0.45") == 0.45 and rp.constant_speed("panos") is None


def test_metric_aliases() -> None:
    row = {"fell": True, "jerk_FR": 2.0, "jerk_FL": 4.0}
    assert rp.falls_of(row) == 1
    assert rp.metric(row, "jerk_FR") == 2.0
    assert rp.metric(row, "mean_jerk") == pytest.approx(3.0)
    assert math.isnan(rp.metric({}, "vibration_cost_cm"))


def test_write_report_files(tmp_path: Path, rows: list[dict[str, Any]]) -> None:
    data = rp.build_report_data(rows, unseen_payloads=[5.0])
    x = np.linspace(-2, 30, 100)
    profiles = {
        ("panos", "mixed", p): [{"x_m": x.tolist(), "command_mps": (0.8 + 0 * x).tolist()}]
        for p in data.payloads
    }
    patches = {"mixed": [(n, n.rstrip("2"), 6.0 * k, 6.0 * k + 6) for k, n in enumerate(PATCHES)]}
    paths = rp.write_report(tmp_path, data, profiles, patches)
    for name in (
        "results.json",
        "results.csv",
        "report.md",
        "targets.md",
        "pareto.png",
        "speed_profiles.png",
    ):
        assert paths[name].exists() and paths[name].stat().st_size > 0
    runs = json.loads((tmp_path / "results.json").read_text())["runs"]
    assert {r["method"] for r in runs} >= {"oracle", "panos", "constant:0.3"}
    md = (tmp_path / "report.md").read_text()
    assert "Table I" in md and "Targets" in md and "excess jerk" in md.lower()
    assert "PASS" in (tmp_path / "targets.md").read_text()
