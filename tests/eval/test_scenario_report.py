"""The report of the load-change scenarios on synthetic runs: time to follow, the issue's checks
(PASS, FAIL, n/a), the section of report.md and targets.md, the plots from the runs' files."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from panos.eval import report as rp
from panos.eval import scenario_checks as sr
from panos.eval import scenario_plots as plots
from panos.eval.config import EvaluateConfig
from panos.eval.records import RunRecord, record_from_row
from panos.eval.references import References
from panos.metrics.stability import IMU_NAMES
from panos.sim.report import TIMESERIES_COLUMNS

PATCHES = (("concrete", 0.0, 6.0), ("grass", 6.0, 12.0), ("gravel", 12.0, 18.0), ("pebble", 18.0, 24.0))
PATCHES += (("concrete2", 24.0, 30.0),)
SEEDS = range(32)
METHODS = ["panos", "panos-frozen", "extero-only", "pca-vision", "constant:0.45"]


def _row(
    method: str,
    seed: int,
    payload: float,
    pebble: float,
    *,
    scenario: str | None = None,
    schedule: tuple[float, float] | None = None,
    follow: float | None = 1.5,
    fell: bool = False,
    time_s: float = 60.0,
    estimate: float | None = 1.0,
    reached: bool = True,
) -> dict[str, Any]:
    per_patch = [
        {
            "name": name,
            "terrain": name.rstrip("2"),
            "x_start": x0,
            "x_end": x1,
            "crossed": not (fell and name == "pebble") and not (fell and x0 > 18.0),
            "mean_command_mps": pebble if name == "pebble" else 0.6,
        }
        for name, x0, x1 in PATCHES
    ]
    row: dict[str, Any] = {
        "method": method,
        "course": "mixed",
        "payload_kg": payload,
        "seed": seed,
        "role": "evaluation",
        "fell": fell,
        "completed": not fell,
        "completion_time_s": None if fell else time_s,
        "mean_speed_mps": 0.5,
        "jerk": dict.fromkeys(IMU_NAMES, 3.0),
        "mean_jerk": 3.0,
        "per_patch": per_patch,
        "payload_estimate_kg": estimate,
    }
    if scenario is not None:
        assert schedule is not None
        x_c, new = schedule
        row |= {
            "scenario": scenario,
            "payload_schedule": [[x_c, new]],
            "payload_changes": (
                [{"x_m": x_c, "from_kg": payload, "to_kg": new, "t_s": 20.0, "follow_s": follow}]
                if reached
                else []
            ),
            "payload_follow_s": follow if reached else None,
        }
    return row


def _records(rows: list[dict[str, Any]]) -> list[RunRecord]:
    return [record_from_row(r) for r in rows]


def _cfg(**scenario: Any) -> EvaluateConfig:
    spec = {"name": "pickup", "seeds": list(SEEDS), "methods": METHODS, **scenario}
    return EvaluateConfig.model_validate(
        {
            "name": "unit",
            "courses": ["mixed"],
            "seeds": list(SEEDS),
            "methods": ["panos"],
            "scenarios": [spec],
        }
    )


def _pickup(
    panos_pebble: float = 0.45,
    follow: float | None = 1.5,
    panos_falls: int = 0,
    blind_after: float = 0.5,
    frozen: bool = True,
) -> tuple[list[RunRecord], list[RunRecord]]:
    """(constant-payload runs, pickup runs): panos drives pebble at 0.7 at 0 kg and 0.45 at 3 kg."""
    const, scen = [], []
    sched = (8.0, 3.0)
    for s in SEEDS:
        noise = 0.002 * ((s % 5) - 2)
        const.append(_row("panos", s, 0.0, 0.70 + noise))
        const.append(_row("panos", s, 3.0, 0.45 + noise))
        for head in ("extero-only", "pca-vision"):
            const.append(_row(head, s, 0.0, 0.5, estimate=None))
            const.append(_row(head, s, 3.0, 0.5, estimate=None))
            scen.append(
                _row(head, s, 0.0, blind_after, scenario="pickup", schedule=sched, follow=None, estimate=None)
            )
        fell = s < panos_falls
        scen.append(
            _row(
                "panos",
                s,
                0.0,
                panos_pebble + noise,
                scenario="pickup",
                schedule=sched,
                follow=follow,
                fell=fell,
            )
        )
        if frozen:
            scen.append(
                _row(
                    "panos-frozen", s, 0.0, 0.70, scenario="pickup", schedule=sched, follow=None, estimate=0.3
                )
            )
    return _records(const), _records(scen)


def _verdicts(cfg: EvaluateConfig, const: list[RunRecord], scen: list[RunRecord]) -> dict[str, str]:
    return {c.target: c.verdict for c in sr.scenario_checks(cfg, scen, const, samples=500)}


def test_median_interval_and_time_to_follow() -> None:
    med, lo, hi = sr.median_ci([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    assert (med, lo, hi) == (3.5, 1.0, 6.0)  # n = 6: the extremes (coverage 1 − 2/64)
    assert math.isnan(sr.median_ci([1.0, 2.0, 3.0, 4.0, 5.0])[1])  # no 95 % interval below 6 values
    med, lo, hi = sr.median_ci([*range(1, 31), math.inf, math.inf])
    assert med == 16.5 and lo == 10 and hi == 23  # sign-test ranks 10 and 23 of 32
    assert sr.median_ci([math.inf] * 8)[1] == math.inf
    row = _row("panos", 0, 0.0, 0.4, scenario="pickup", schedule=(8.0, 3.0), follow=2.0)
    assert sr.follow_time(record_from_row(row)) == 2.0
    assert sr.follow_time(record_from_row({**row, "payload_follow_s": None})) == math.inf  # never followed
    assert sr.follow_time(record_from_row({**row, "payload_changes": []})) is None  # fell before the change
    assert sr.follow_time(record_from_row({**row, "payload_estimate_kg": None})) is None  # no estimate
    assert sr.terrain_command(record_from_row(row), 8.0) == 0.4
    assert math.isnan(sr.terrain_command(record_from_row(row), 19.0))  # pebble starts before 19 m


def test_the_pickup_checks_pass_when_the_speed_follows_the_load() -> None:
    const, scen = _pickup()
    got = _verdicts(_cfg(), const, scen)
    assert got == {
        "pickup: time to follow": "PASS",
        "pickup: pebble command as at 3 kg": "PASS",
        "pickup: pebble command below panos-frozen's": "PASS",
        "pickup: falls not above constant 3 kg": "PASS",
        "pickup: extero-only's command does not change with the load": "PASS",
        "pickup: pca-vision's command does not change with the load": "PASS",
    }


def test_the_pickup_checks_fail_when_the_speed_ignores_the_load() -> None:
    const, scen = _pickup(panos_pebble=0.72, follow=None, panos_falls=10, blind_after=0.3)
    got = _verdicts(_cfg(), const, scen)
    assert got["pickup: time to follow"] == "FAIL"  # never followed: ∞
    assert got["pickup: pebble command as at 3 kg"] == "FAIL"  # 0.25 m/s above its 3 kg command
    assert got["pickup: pebble command below panos-frozen's"] == "FAIL"  # faster than the ablation
    assert got["pickup: falls not above constant 3 kg"] == "FAIL"  # 10 falls vs none, paired
    assert got["pickup: extero-only's command does not change with the load"] == "FAIL"
    # a follow median near the threshold is underpowered, not a pass
    const, scen = _pickup(follow=3.0)
    scen = [
        record_from_row({**r.raw, "payload_follow_s": 2.0 + (r.seed % 3)}) if r.method == "panos" else r
        for r in scen
    ]
    assert _verdicts(_cfg(), const, scen)["pickup: time to follow"].startswith("n/a (underpowered")


def test_checks_without_their_data_say_n_a() -> None:
    const, scen = _pickup(frozen=False)
    const = [r for r in const if r.payload_kg == 0.0]  # like the demo: no constant 3 kg runs
    got = _verdicts(_cfg(), const, scen)
    assert got["pickup: pebble command as at 3 kg"] == "n/a (not run: panos at 3 kg on mixed)"
    assert got["pickup: pebble command below panos-frozen's"] == "n/a (not run: panos-frozen in pickup)"
    assert got["pickup: falls not above constant 3 kg"] == "n/a (not run: panos at 3 kg on mixed)"
    few = [r for r in scen if r.seed < 2]
    const2, _ = _pickup()
    got = _verdicts(_cfg(seeds=[0, 1]), const2, few)
    assert got["pickup: time to follow"] == "n/a (underpowered: 2 runs, needs 6)"
    assert (
        got["pickup: falls not above constant 3 kg"] == "n/a (underpowered: 2 pairs, needs 32)"
    )  # 0/2 shows nothing
    # more falls show on few pairs: a FAIL needs no minimum
    falling = [
        record_from_row({**r.raw, "fell": True, "completed": False}) if r.method == "panos" else r
        for r in scen
    ]
    assert (
        _verdicts(_cfg(seeds=list(range(8))), const2, [r for r in falling if r.seed < 8])[
            "pickup: falls not above constant 3 kg"
        ]
        == "FAIL"
    )
    blind_only = [r for r in scen if r.method != "panos"]
    assert _verdicts(_cfg(), const, blind_only)["pickup: time to follow"] == "n/a (not run: panos in pickup)"
    no_estimate = [record_from_row({**r.raw, "payload_estimate_kg": None}) for r in scen]
    assert _verdicts(_cfg(), const, no_estimate)["pickup: time to follow"].startswith(
        "n/a (missing key: payload_est"
    )


def test_the_drop_checks_compare_with_the_frozen_ablation() -> None:
    const, scen = [], []
    for s in SEEDS:
        const.append(_row("panos", s, 0.0, 0.70))
        scen.append(
            _row("panos", s, 4.5, 0.70, scenario="drop", schedule=(8.0, 0.0), time_s=60.0 + 0.1 * (s % 3))
        )
        scen.append(
            _row("panos-frozen", s, 4.5, 0.40, scenario="drop", schedule=(8.0, 0.0), time_s=66.0, follow=None)
        )
    cfg = _cfg(name="drop")
    got = _verdicts(cfg, _records(const), _records(scen))
    assert got["drop: faster than panos-frozen"] == "PASS"
    assert got["drop: falls not above panos-frozen"] == "PASS"
    assert got["drop: pebble command as at 0 kg"] == "PASS"
    assert "drop: pebble command below panos-frozen's" not in got  # a pick-up's check only
    slow = [
        record_from_row({**r.raw, "completion_time_s": 70.0}) if r.method == "panos" else r
        for r in _records(scen)
    ]
    assert _verdicts(cfg, _records(const), slow)["drop: faster than panos-frozen"] == "FAIL"


def _write_run(root: Path, record: RunRecord, estimate_lag_m: float | None) -> dict[str, Any]:
    """The run's folder: metrics.json, profile.json and sim/timeseries.csv (a pick-up at 8 m)."""
    run = (
        root
        / "runs"
        / record.method.replace(":", "_")
        / str(record.raw.get("scenario") or f"{record.payload_kg:g}kg")
        / f"seed{record.seed}"
    )
    (run / "sim").mkdir(parents=True)
    x = np.linspace(-2.0, 30.0, 321)
    true_kg = (
        np.where(x >= 8.0, 3.0, 0.0) if record.raw.get("scenario") else np.full_like(x, record.payload_kg)
    )
    est = None if estimate_lag_m is None else np.where(x >= 8.0 + estimate_lag_m, 3.0, 0.2)
    lines = [",".join(TIMESERIES_COLUMNS)]
    for k, xi in enumerate(x):
        cells = {c: "0" for c in TIMESERIES_COLUMNS} | {"x_m": f"{xi:.3f}", "payload_kg": f"{true_kg[k]:g}"}
        cells["payload_estimate_kg"] = "" if est is None else f"{est[k]:g}"
        lines.append(",".join(cells[c] for c in TIMESERIES_COLUMNS))
    (run / "sim" / "timeseries.csv").write_text("\n".join(lines) + "\n")
    cmd = np.where(x >= 18.0, 0.45, 0.6)
    (run / "profile.json").write_text(json.dumps({"t_s": list(x), "x_m": list(x), "command_mps": list(cmd)}))
    row = {**record.raw, "run_dir": str(run)}
    (run / "metrics.json").write_text(json.dumps(row))
    return row


def test_the_report_files_show_the_scenarios(tmp_path: Path) -> None:
    const, scen = _pickup()
    const = [r for r in const if r.seed < 6]
    scen = [r for r in scen if r.seed < 6]
    const = [record_from_row(_write_run(tmp_path, r, None)) for r in const]
    scen = [
        record_from_row(
            _write_run(
                tmp_path, r, 1.0 if r.method == "panos" else (0.0 if r.method == "panos-frozen" else None)
            )
        )
        for r in scen
    ]
    cfg = _cfg(seeds=list(range(6)))
    data = rp.build_report_data(const, cfg, References(), scenario_records=scen)
    assert data.records == const and len(data.scenario_records) == len(scen)
    assert {r.method for r in data.records} == {"panos", "extero-only", "pca-vision"}  # no scenario run leaks
    files = rp.write_report(tmp_path, data)
    for name in ("scenario_payload.png", "scenario_command.png", "scenarios.csv"):
        assert files[name].is_file() and files[name].stat().st_size > 0
    runs = json.loads((tmp_path / "results.json").read_text())["runs"]
    assert sum(1 for r in runs if r.get("scenario") == "pickup") == len(scen)
    report = (tmp_path / "report.md").read_text()
    section = report[report.index("## Load changes on the way") :]
    assert "`pickup`: 0 kg, then 3 kg at x = 8 m, on `mixed`" in section
    assert "1.50 s [1.50 s, 1.50 s] (6/6 followed)" in section  # panos: median [interval] (followed/reached)
    assert "- `panos`: 0: 1.50, 1: 1.50" in section and "- `panos-frozen`: 0: never" in section
    assert "### Scenario checks" in section and "n/a (underpowered: 6 pairs, needs 32)" in section
    targets = (tmp_path / "targets.md").read_text()
    assert "## Scenario checks" in targets and "pickup: time to follow" in targets
    series = plots.load_series(tmp_path, scen)
    assert len(series[("pickup", "panos")]) == 6
    s0 = series[("pickup", "panos")][0]
    assert np.isfinite(s0["payload_estimate_kg"]).all() and s0["payload_kg"].max() == 3.0
    assert not np.isfinite(series[("pickup", "extero-only")][0]["payload_estimate_kg"]).any()
    mean, lo, hi = plots.band(
        [(s["x_m"], s["payload_estimate_kg"]) for s in series[("pickup", "panos")]], np.linspace(-2, 30, 129)
    )
    assert mean[0] == pytest.approx(0.2) and mean[-1] == pytest.approx(3.0) and (lo <= hi).all()
    assert plots.read_series(tmp_path / "absent.csv") is None
