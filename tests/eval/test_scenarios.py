"""Load-change scenarios in the benchmark: config, panos-frozen, the references' schedules, jobs, cost,
and a whole (fake-simulator) evaluation whose constant-payload results they leave untouched."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest
from tests.eval.test_evaluate import FakeSim, _config

import panos.sim.runner
from panos.eval import evaluate as ev
from panos.eval import scenarios as scn
from panos.eval.config import ScenarioSpec, load_evaluate_config
from panos.eval.jobs import ProfileRecorder
from panos.eval.methods import PANOS_FROZEN, parse_method
from panos.eval.references import Plan, References
from panos.sim.courses import COURSES

MIXED_SPANS = [(0.0, 6.0), (6.0, 12.0), (12.0, 18.0), (18.0, 24.0), (24.0, 30.0)]


def _plan(speeds: list[float], within: bool = True) -> Plan:
    return Plan(speeds, 0.01, 40.0, within)


def test_presets_and_validation() -> None:
    pickup = ScenarioSpec(name="pickup", seeds={"first": 0, "count": 3}, methods=["panos"])  # type: ignore[arg-type]
    assert (pickup.start_kg, pickup.changes, pickup.course, pickup.seeds) == (
        0.0,
        [(8.0, 3.0)],
        "mixed",
        [0, 1, 2],
    )
    drop = ScenarioSpec(name="drop", seeds=[0], methods=["panos"])
    assert (drop.start_kg, drop.new_kg, drop.change_x_m) == (4.5, 0.0, 8.0)
    assert [drop.mass_at(x) for x in (0.0, 7.99, 8.0, 20.0)] == [4.5, 4.5, 0.0, 0.0]
    custom = ScenarioSpec(
        name="swap", payload_kg=1.0, payload_schedule=[(9.0, 0.0), (5.0, 2.0)], seeds=[0], methods=["panos"]
    )
    assert custom.changes == [(5.0, 2.0), (9.0, 0.0)] and custom.new_kg == 2.0  # sorted by x
    for bad in (
        {"name": "swap", "seeds": [0], "methods": ["panos"]},  # not a preset, no schedule
        {"name": "pickup", "payload_schedule": [], "seeds": [0], "methods": ["panos"]},
        {"name": "pickup", "payload_schedule": [(8.0, 6.0)], "seeds": [0], "methods": ["panos"]},
        {"name": "pickup", "payload_schedule": [(8.0, 0.0)], "seeds": [0], "methods": ["panos"]},  # no change
        {"name": "pickup", "seeds": [], "methods": ["panos"]},
        {"name": "pickup", "seeds": [0], "methods": []},
    ):
        with pytest.raises(ValueError):
            ScenarioSpec.model_validate(bad)
    cfg = _config(scenarios=[{"name": "pickup", "course": "test", "seeds": [0], "methods": ["panos-frozen"]}])
    assert cfg.scenarios[0].name == "pickup"
    with pytest.raises(ValueError, match="unknown method"):
        _config(scenarios=[{"name": "pickup", "seeds": [0], "methods": ["vern"]}])
    with pytest.raises(ValueError, match="unknown course"):
        _config(scenarios=[{"name": "pickup", "course": "moon", "seeds": [0], "methods": ["panos"]}])
    with pytest.raises(ValueError, match="duplicate"):
        _config(scenarios=[{"name": "drop", "seeds": [0], "methods": ["panos"]}] * 2)
    with pytest.raises(ValueError, match="disjoint"):
        _config(calibration_seeds=[7], scenarios=[{"name": "drop", "seeds": [7], "methods": ["panos"]}])
    # saved into config.json and read back: the same config
    assert ev.EvaluateConfig.model_validate(cfg.model_dump(mode="json")) == cfg


def test_panos_frozen_is_panos_with_a_frozen_estimate() -> None:
    m = parse_method(PANOS_FROZEN, caution=0.3)
    assert (m.kind, m.training, m.caution, m.freeze_payload_after_s) == ("model", "panos", 0.3, 1.0)
    assert m.family == PANOS_FROZEN  # an ablation, not a point of panos's caution curve
    assert parse_method("panos").freeze_payload_after_s is None


def test_reference_schedule_takes_each_patchs_mass() -> None:
    light = _plan([1.0, 0.9, 0.6, 0.75, 1.0])
    heavy = _plan([1.0, 0.8, 0.45, 0.45, 0.9])
    pickup = ScenarioSpec(name="pickup", seeds=[0], methods=["oracle-terrain"])
    # before x = 8 m the 0 kg plan, after it the 3 kg plan; grass (6–12 m) carries both: the slower
    assert scn.reference_speeds(pickup, {0.0: light, 3.0: heavy}, MIXED_SPANS) == [1.0, 0.8, 0.45, 0.45, 0.9]
    drop = ScenarioSpec(name="drop", seeds=[0], methods=["oracle-terrain"])
    assert scn.reference_speeds(drop, {4.5: heavy, 0.0: light}, MIXED_SPANS) == [1.0, 0.8, 0.6, 0.75, 1.0]
    assert scn.reference_speeds(pickup, {0.0: light}, MIXED_SPANS) is None  # no 3 kg plan
    at_edge = ScenarioSpec(name="pickup", payload_schedule=[(12.0, 3.0)], seeds=[0], methods=["oracle"])
    assert scn.patch_masses(at_edge, 6.0, 12.0) == [0.0] and scn.patch_masses(at_edge, 12.0, 18.0) == [3.0]
    assert scn.reference_controller("oracle", [0.6] * 5) == "constant:0.6"
    assert scn.reference_controller("oracle", [0.6, 0.45]) == "schedule:0.6,0.45"
    assert scn.reference_controller("oracle-terrain", [0.6] * 2) == "schedule:0.6,0.6"


def test_scenario_jobs_are_apart_from_the_constant_runs(tmp_path: Path) -> None:
    methods = ["panos", PANOS_FROZEN, "constant:0.45", "oracle-terrain"]
    cfg = _config(
        methods=["panos", "oracle-terrain"],
        scenarios=[
            {
                "name": "pickup",
                "course": "test",
                "payload_schedule": [[2.0, 3.0]],
                "seeds": [0, 1],
                "methods": methods,
            }
        ],
    )
    runs = {"panos": tmp_path / "model"}
    jobs = scn.scenario_jobs(cfg, tmp_path, runs)
    assert {j.method for j in jobs} == {"panos", PANOS_FROZEN, "constant:0.45"}  # references wait for plans
    assert len(jobs) == 3 * 2 and {j.scenario for j in jobs} == {"pickup"}
    assert all(j.payload_kg == 0.0 and j.sim["payload_schedule"] == [[2.0, 3.0]] for j in jobs)
    assert all("/scenarios/pickup/" in j.out_dir for j in jobs)
    frozen = next(j for j in jobs if j.method == PANOS_FROZEN and j.seed == 0)
    mine = next(j for j in jobs if j.method == "panos" and j.seed == 0)
    assert frozen.freeze_payload_after_s == 1.0 and mine.freeze_payload_after_s is None
    assert frozen.identity["freeze_payload_after_s"] == 1.0 and "freeze_payload_after_s" not in mine.identity
    # the same method, course, start mass and seed at a constant load: another folder, another identity
    constant = next(
        j
        for j in ev.plan_runs(cfg, tmp_path, ev.resolve_methods(cfg), runs)
        if j.method == "panos" and j.seed == 0 and j.payload_kg == 0.0
    )
    assert constant.out_dir != mine.out_dir and constant.identity != mine.identity
    assert {k: v for k, v in mine.identity.items() if k != "sim"} == {
        k: v for k, v in constant.identity.items() if k != "sim"
    }
    assert "freeze_payload_after_s" not in constant.identity and constant.scenario is None
    # the references: a schedule from their plans at both masses, none where a mass has no plan
    refs = References(
        terrain={("test", 0.0): _plan([0.9, 0.8, 0.6, 0.6]), ("test", 3.0): _plan([0.9, 0.7, 0.45, 0.3])}
    )
    ref_jobs = scn.scenario_jobs(cfg, tmp_path, runs, refs)
    assert {j.controller for j in ref_jobs} == {"schedule:0.9,0.7,0.45,0.3"} and len(ref_jobs) == 2
    del refs.terrain[("test", 3.0)]
    assert scn.scenario_jobs(cfg, tmp_path, runs, refs) == []


def test_the_profile_recorder_passes_the_payload_estimate_on() -> None:
    class Estimating:
        needs_camera = False
        payload_estimate_kg: float | None = 2.5

    rec = ProfileRecorder(Estimating())
    assert rec.payload_estimate_kg == 2.5
    assert ProfileRecorder(object()).payload_estimate_kg is None


def test_plan_counts_the_scenario_runs(monkeypatch: pytest.MonkeyPatch) -> None:
    if "mixed-b" not in COURSES:
        monkeypatch.setitem(COURSES, "mixed-b", replace(COURSES["mixed"], name="mixed-b"))
    full = load_evaluate_config()
    assert {sc.name for sc in full.scenarios} == {"pickup", "drop"}
    for sc in full.scenarios:
        assert len(sc.seeds) >= 32 and sc.course == "mixed"
        assert {"panos", PANOS_FROZEN, "extero-only", "pca-vision", "constant:0.45"} <= set(sc.methods)
    with_scenarios = ev.estimate_cost(full, cores=2)
    without = ev.estimate_cost(full.model_copy(update={"scenarios": []}), cores=2)
    # every method of both scenarios (the references have plans at 0, 3 and 4.5 kg)
    assert with_scenarios["runs"]["scenario"] == sum(len(sc.seeds) * len(sc.methods) for sc in full.scenarios)
    assert with_scenarios["core_s"]["scenarios"] > 0 and "scenario" not in without["runs"]
    assert with_scenarios["wall_min"] > without["wall_min"]
    assert {k: v for k, v in with_scenarios["runs"].items() if k != "scenario"} == without["runs"]
    demo = load_evaluate_config(demo=True)
    est = ev.estimate_cost(demo, cores=2)
    assert est["wall_min"] <= 20 and est["runs"]["scenario"] > 0
    # the demo has no 3 kg payload: pickup's references have no plan and are not counted
    pickup = next(sc for sc in demo.scenarios if sc.name == "pickup")
    assert not scn.references_runnable(demo, pickup)
    n_refs = sum(1 for m in pickup.methods if m.startswith("oracle"))
    assert (
        est["runs"]["scenario"] == sum(len(sc.seeds) * len(sc.methods) for sc in demo.scenarios) - n_refs * 2
    )


def _strip(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    drop = {"wall_s", "wall_time_s", "real_time_factor", "run_dir"}
    return [{k: v for k, v in r.items() if k not in drop} for r in rows]


def test_an_evaluation_with_scenarios_leaves_the_constant_payload_report_as_it_was(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    sim = FakeSim()
    seen_kw: list[dict[str, Any]] = []

    def recording(*args: Any, **kw: Any) -> dict[str, Any]:
        seen_kw.append(kw)
        return sim(*args, **kw)

    monkeypatch.setattr(panos.sim.runner, "run_course", recording)
    scenario = {
        "name": "pickup",
        "course": "test",
        "payload_schedule": [[2.0, 3.0]],
        "seeds": [0, 1],
        "methods": ["constant:0.6", "oracle-terrain"],
    }
    plain = _config()
    with_sc = _config(scenarios=[scenario])
    a = ev.run_evaluation(plain, tmp_path / "plain", jobs=1)
    n_plain = len(sim.calls)
    b = ev.run_evaluation(with_sc, tmp_path / "scen", jobs=1)
    assert len(sim.calls) - n_plain == n_plain + 2 * 2  # the same runs again, and 2 methods × 2 seeds
    assert sum(1 for kw in seen_kw if kw.get("payload_schedule") == [[2.0, 3.0]]) == 4
    assert [r for r in b.rows if r.get("scenario")] and len(b.rows) == len(a.rows) + 4
    res_a = json.loads((tmp_path / "plain" / "results.json").read_text())
    res_b = json.loads((tmp_path / "scen" / "results.json").read_text())
    constant_b = [r for r in res_b["runs"] if r.get("scenario") is None]
    assert _strip(constant_b) == _strip(res_a["runs"])  # same rows, same keys, same numbers
    assert all("scenario" not in r for r in constant_b)
    for key in ("hazard", "comparisons", "references"):
        assert res_b[key] == res_a[key], key
    scen_rows = [r for r in res_b["runs"] if r.get("scenario")]
    assert {(r["method"], r["seed"]) for r in scen_rows} == {
        (m, s) for m in ("constant:0.6", "oracle-terrain") for s in (0, 1)
    }
    for r in scen_rows:
        assert r["scenario"] == "pickup" and r["payload_kg"] == 0.0 and r["payload_schedule"] == [[2.0, 3.0]]
        assert "payload_follow_s" in r and isinstance(r["per_patch"], list)
    ref = next(r for r in scen_rows if r["method"] == "oracle-terrain")
    plans = b.data.references.terrain
    expected = scn.reference_speeds(
        with_sc.scenarios[0],
        {0.0: plans[("test", 0.0)], 3.0: plans[("test", 3.0)]},
        [(0.0, 1.5), (1.5, 3.0), (3.0, 4.5), (4.5, 6.0)],
    )
    assert ref["controller"] == "schedule:" + ",".join(f"{v:g}" for v in expected or [])
    # report.md: every section as before, the scenarios after them; targets.md likewise
    report_a = (tmp_path / "plain" / "report.md").read_text()
    report_b = (tmp_path / "scen" / "report.md").read_text()
    assert report_b.startswith(report_a.rstrip("\n")) and "## Load changes on the way" in report_b
    assert "## Load changes on the way" not in report_a
    targets_b = (tmp_path / "scen" / "targets.md").read_text()
    assert (
        targets_b.startswith((tmp_path / "plain" / "targets.md").read_text())
        and "## Scenario checks" in targets_b
    )
    csv_a, csv_b = ((tmp_path / d / "results.csv").read_text().splitlines() for d in ("plain", "scen"))
    assert csv_b[0] == csv_a[0] and len(csv_b) == len(csv_a)  # the constant-payload rows' columns only
    assert "scenario" in (tmp_path / "scen" / "scenarios.csv").read_text().splitlines()[0].split(",")
    for name in ("scenario_payload.png", "scenario_command.png"):
        assert (tmp_path / "scen" / name).is_file() and not (tmp_path / "plain" / name).exists()
    # resumable: nothing is run again
    sim.calls.clear()
    ev.run_evaluation(with_sc, tmp_path / "scen", jobs=1)
    assert sim.calls == []


class _Estimating:
    """A constant 0.5 m/s with a payload estimate that turns 2.5 kg at x = 2 m (a stand-in for a model)."""

    needs_camera = False
    needs_messages = False

    def __init__(self) -> None:
        self.payload_estimate_kg: float | None = None

    def reset(self, course: Any) -> None:
        self.payload_estimate_kg = None

    def command(self, obs: Any) -> float:
        self.payload_estimate_kg = 2.5 if obs.x_m >= 2.0 else 0.1
        return 0.5

    def __repr__(self) -> str:
        return "estimating"


def test_a_scenario_run_in_the_simulator_follows_through_the_recorder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A tiny real run on the test course: the row carries the scenario keys, and the estimate reaches
    the simulator through the benchmark's profile recorder (so ``payload_follow_s`` is measured)."""
    from panos.eval import jobs

    monkeypatch.setattr(jobs, "_build_controller", lambda job: _Estimating())
    job = jobs.RunJob(
        "panos",
        "constant:0.5",
        "test",
        0.0,
        3,
        str(tmp_path / "run"),
        sim={"payload_schedule": [[1.0, 2.5]], "plot": False},
        scenario="pickup",
    )
    row = jobs.execute_run(job)
    assert row["scenario"] == "pickup" and row["payload_kg"] == 0.0
    assert row["payload_schedule"] == [[1.0, 2.5]] and row["payload_changes"][0]["to_kg"] == 2.5
    # the change at x = 1 m, the estimate right from x = 2 m on: about 2 s later at 0.5 m/s
    assert row["payload_follow_s"] == pytest.approx(2.0, abs=0.6)
    header = (tmp_path / "run" / "sim" / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert "payload_estimate_kg" in header
    assert jobs.finished_row(job) is not None  # resumable under its identity
    assert jobs.finished_row(replace(job, sim={"plot": False})) is None  # the constant run is another run


def test_profile_recorder_passes_the_model_figures_through() -> None:
    class Model:
        topics = frozenset({"/sim/joint_states"})
        predicted_fall_prob = 0.012
        fall_cost_s = 900.0
        payload_estimate_run_mean_kg = 2.9

    rec = ProfileRecorder(Model())
    assert rec.topics == Model.topics and rec.predicted_fall_prob == 0.012 and rec.fall_cost_s == 900.0
    assert rec.payload_estimate_run_mean_kg == 2.9
    bare = ProfileRecorder(object())
    assert not hasattr(bare, "predicted_fall_prob") and not hasattr(bare, "topics")
