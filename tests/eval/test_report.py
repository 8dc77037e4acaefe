"""Report building on synthetic results: Table I, references, excess-jerk fit, targets, files."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from panos.eval import analysis as an
from panos.eval import report as rp
from panos.eval import tables
from panos.eval.config import EvaluateConfig
from panos.eval.evaluate import derive
from panos.eval.methods import constant_method, constant_speed
from panos.eval.records import RunRecord, record_from_row, records_from_rows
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
            rows.append(_run(constant_method(v), payload, seed, v, jerk=2.0 + 4.0 * v, fell_on=fell))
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
            out.append(_run(constant_method(1.0), payload, seed, 1.0, jerk=6.0, fell_on=fell))
    return out


def _cfg(**kw: Any) -> EvaluateConfig:
    base: dict[str, Any] = {
        "name": "unit",
        "courses": ["mixed"],
        "payloads_kg": [0.0, 3.0, 5.0],
        "seeds": [0, 1, 2],
        "sweep_speeds_mps": [*SPEEDS, 1.0],
        "methods": ["oracle", "oracle-terrain", "extero-only", "pca-vision", "panos", "panos-careful"],
        "collect": {"payloads_kg": [0.0, 3.0]},
        "targets": [
            {
                "name": "t-ratio",
                "kind": "time_ratio",
                "method": "panos",
                "reference": "oracle-terrain",
                "threshold": 1.1,
            },
            {
                "name": "faster",
                "kind": "paired_time_faster",
                "method": "panos",
                "reference": "pca-vision",
                "pooled": True,
            },
            {
                "name": "falls",
                "kind": "fall_not_worse",
                "method": "panos",
                "reference": "constant:1.0",
                "pooled": True,
            },
            {
                "name": "careful jerk",
                "kind": "jerk_reduction",
                "method": "panos-careful",
                "reference": "constant:1.0",
                "payloads": [3.0, 5.0],
                "pooled": True,
                "threshold": 0.55,
            },
            {"name": "mae", "kind": "payload_mae", "method": "panos", "threshold": 0.4},
        ],
    }
    return EvaluateConfig.model_validate({**base, **kw})


def _data(rows: list[dict[str, Any]]) -> rp.ReportData:
    cfg = _cfg()
    records = records_from_rows(rows)
    return rp.build_report_data(records, cfg, derive(cfg, records), versions={"mujoco": "x"})


def test_references_from_the_sweep(rows: list[dict[str, Any]]) -> None:
    # 3 seeds cannot show a 2 % course budget (a 0/3 cell is not safe): every reference is the
    # slowest constant, flagged, and the report says so.
    data = _data(rows)
    for plans in (data.references.oracle, data.references.terrain, data.references.blind):
        assert all(p.speeds == [0.3] * 5 and not p.within_budget for p in plans.values())
    text = tables.references_markdown(data)
    assert "**Not within budget**" in text and "oracle-terrain on mixed at 3 kg" in text
    # With a budget this little evidence can show, the schedules slow exactly where runs fell.
    cfg = _cfg(fall_budget=0.5)
    records = records_from_rows(rows)
    refs = derive(cfg, records)
    assert refs.oracle[("mixed", 0.0)].speeds == [1.2] * 5
    assert refs.oracle[("mixed", 3.0)].speeds == [1.0] * 5
    # With payload, gravel fell at 1.2 and pebble at 0.9+: the schedule slows exactly there (the
    # exact optimum spends the budget on pebble at 1.0 and gravel at 0.9: 27.7 s; 1.0 / 0.6 is 31 s).
    assert refs.terrain[("mixed", 3.0)].speeds == [1.2, 1.2, 0.9, 1.0, 1.2]
    assert refs.terrain[("mixed", 3.0)].time_s == pytest.approx(27.67, abs=0.01)
    assert refs.terrain[("mixed", 0.0)].speeds == [1.2] * 5
    # Blind: within budget at every payload (5 kg the worst), so slower than either at 0 kg.
    assert refs.blind[("mixed", 0.0)].speeds == [1.2, 1.2, 1.0, 0.6, 1.2]
    assert refs.blind[("mixed", 0.0)].time_s > refs.terrain[("mixed", 0.0)].time_s
    for key, aware in refs.terrain.items():  # awareness never costs time: the blind plan is feasible
        assert aware.time_s <= refs.blind[key].time_s + 1e-9
    assert all(p.within_budget and p.fall_prob <= 0.5 for p in refs.terrain.values())
    assert rp.references_json(refs)["rule"] == "jeffreys"


def test_excess_jerk_fit(rows: list[dict[str, Any]]) -> None:
    records = records_from_rows(rows)
    fits = an.fit_jerk_speed(records)
    a, b = fits[("mixed", 3.0)]
    assert a == pytest.approx(2.0) and b == pytest.approx(4.0)
    excess = an.excess_jerk(records, fits)
    scale = float(np.mean(list(IMU_SCALE.values())))
    assert excess["panos"] == pytest.approx(1.0 * scale)
    assert excess["constant:0.6"] == pytest.approx(0.0, abs=1e-9)


def test_table_one_numbers(rows: list[dict[str, Any]]) -> None:
    data = _data(rows)
    s = data.stats_with["panos"]
    expected = 2.0 + 4.0 * 0.8 + 1.0
    for imu in IMU_NAMES:
        assert s.jerk[imu] == pytest.approx(expected * IMU_SCALE[imu])
    table = tables.table_one(data)
    assert f"{expected * IMU_SCALE['FR']:.2f}" in table.split("| panos |")[1].split("\n")[0]
    assert (
        data.methods.index("constant:0.3")
        < data.methods.index("oracle-terrain")
        < data.methods.index("panos")
    )
    assert "0/9 = 0.0% [0.0, 29.9]" in tables.headline_table(data)  # panos, with its Wilson interval


def test_targets_and_comparisons(rows: list[dict[str, Any]]) -> None:
    # 3 seeds leave every reference not within budget: a check against one is n/a, never PASS
    flagged = {(t.target, t.scope): t for t in _data(rows).targets}
    assert flagged[("t-ratio", "3 kg")].verdict == "n/a (reference not within budget: oracle-terrain at 3 kg)"
    # the same runs against references that kept their budget
    cfg = _cfg()
    records = records_from_rows(rows)
    refs = derive(cfg, records)
    for plans in (refs.oracle, refs.terrain, refs.blind):
        for key, plan in plans.items():
            plans[key] = dataclasses.replace(plan, within_budget=True)
    data = rp.build_report_data(records, cfg, refs, versions={"mujoco": "x"})
    checks = {(t.target, t.scope): t for t in data.targets}
    # panos 30/0.8 = 37.5 s vs oracle-terrain 30/0.85 = 35.3 s → 1.0625 ≤ 1.1 at every payload.
    assert checks[("t-ratio", "3 kg")].passed is True and "1.062" in checks[("t-ratio", "3 kg")].measured
    assert checks[("t-ratio", "5 kg (unseen)")].passed is True
    assert checks[("faster", "pooled 0, 3, 5 kg")].passed is True  # 37.5 s vs 40 s on every seed
    assert checks[("falls", "pooled 0, 3, 5 kg")].passed is True  # panos never fell
    assert checks[("careful jerk", "pooled 3, 5 kg")].passed is True  # 1.0 vs 6.0 → 83 % lower
    assert checks[("mae", "0 kg")].verdict == "n/a (missing key: payload_estimate_kg)"
    pair = next(c for c in data.comparisons if (c.a, c.b, c.payload_kg) == ("panos", "constant:1.0", None))
    assert pair.n_pairs == 9 and pair.falls_b == 2 and pair.only_b == 2
    assert "panos vs constant:1.0" in tables.improvement_table(data)


def test_flatten_and_csv(rows: list[dict[str, Any]]) -> None:
    flat = rp.flatten(rows[0])
    assert "jerk_FR" in flat and "per_patch_pebble_crossed" in flat
    text = rp.rows_to_csv(rows)
    parsed = list(csv.DictReader(io.StringIO(text)))
    assert len(parsed) == len(rows)
    assert float(parsed[0]["jerk_FR"]) == pytest.approx(rows[0]["jerk"]["FR"])


def test_constant_method_names() -> None:
    assert constant_method(1) == "constant:1.0"
    assert constant_method(0.45) == "constant:0.45"
    assert constant_speed("constant:0.45") == 0.45 and constant_speed("panos") is None


def test_records_parse_aliases() -> None:
    r = record_from_row(
        {
            "method": "m",
            "course": "c",
            "payload_kg": 1,
            "seed": 0,
            "fell": True,
            "jerk_FR": 2.0,
            "jerk_FL": 4.0,
        }
    )
    assert isinstance(r, RunRecord) and r.falls == 1 and not r.completed
    assert r.jerk["FR"] == 2.0 and r.mean_jerk == pytest.approx(3.0)
    assert math.isnan(r.vibration_cost_cm)
    with pytest.raises(ValueError, match="seed"):
        record_from_row({"method": "m", "course": "c", "payload_kg": 1})


def test_write_report_files(tmp_path: Path, rows: list[dict[str, Any]]) -> None:
    data = _data(rows)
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
        "hazard.png",
        "speed_profiles.png",
    ):
        assert paths[name].exists() and paths[name].stat().st_size > 0
    results = json.loads((tmp_path / "results.json").read_text())
    assert {r["method"] for r in results["runs"]} >= {"panos", "constant:0.3"}
    pebble = [
        h
        for h in results["hazard"]
        if h["terrain"] == "pebble" and h["payload_kg"] == 3.0 and h["command_mps"] == 0.9
    ]
    assert pebble and pebble[0]["falls"] == 1 and pebble[0]["crossings"] == 3
    assert results["comparisons"] and results["versions"] == {"mujoco": "x"}
    md = (tmp_path / "report.md").read_text()
    assert "Table I" in md and "Targets" in md and "Hazard per crossing" in md and "Wilson" in md
    assert "PASS" in (tmp_path / "targets.md").read_text()


def test_a_blind_reference_within_budget_at_this_payload_says_why_it_is_slowest() -> None:
    from panos.eval.tables import _budget_note

    assert _budget_note(True, 0.01, 0.02) == ""
    assert _budget_note(False, 0.05, 0.02) == " (over budget)"
    assert "another payload" in _budget_note(False, 0.009, 0.02)


def test_predicted_vs_measured_falls_table(rows: list[dict[str, Any]]) -> None:
    # panos predicts 1 % per run at every payload; its 0/3 runs (interval 0–56 %) contain it
    marked = [
        {**r, "predicted_fall_prob": 0.01, "fall_cost_s": 2500.0} if r["method"] == "panos" else r
        for r in rows
    ]
    text = tables.fall_prediction_markdown(_data(marked))
    lines = [line for line in text.splitlines() if line.startswith("| panos |")]
    assert len(lines) == 3 and all("1.00%" in line and "0/3" in line and "| yes |" in line for line in lines)
    assert "2500" in lines[0]
    assert "panos-careful" not in text  # no prediction recorded: not in the table
    assert "No run recorded" in tables.fall_prediction_markdown(_data(rows))


def test_panos_nearmiss_is_reported_beside_panos() -> None:
    order = rp.method_order(["panos-careful", "extero-only", "panos-nearmiss", "panos", "constant:0.45"])
    assert order.index("panos-nearmiss") == order.index("panos") + 1
