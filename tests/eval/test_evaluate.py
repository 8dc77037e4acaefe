"""`panos evaluate` orchestration with a fake simulator that follows the run_course contract."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path
from typing import Any

import pytest

import panos.sim.runner
from panos.eval import evaluate as ev
from panos.eval import training
from panos.eval.config import EvaluateConfig, load_evaluate_config, shipped_config_path
from panos.eval.jobs import run_dir_for, train_config_for
from panos.eval.methods import Method
from panos.metrics.stability import IMU_NAMES
from panos.sim.controllers import ControlObservation, parse_controller
from panos.sim.courses import COURSES, get_course


class FakeSim:
    """Walks the course at the commanded speed; falls on the pebble patch above 0.7 m/s with a
    payload in odd seeds. Metrics keys as the simulator documents them."""

    def __init__(self) -> None:
        self.calls: list[str] = []

    def __call__(
        self, course: str, payload_kg: float, controller: Any, seed: int, out_dir: Any = None, **kw: Any
    ) -> dict[str, Any]:
        crs = get_course(course)
        ctrl = parse_controller(controller) if isinstance(controller, str) else controller
        ctrl.reset(crs)
        self.calls.append(repr(ctrl))
        x, t, dt = crs.start_x_m, 0.0, 0.02
        fell_on: int | None = None
        speeds = []
        while x < crs.length_m:
            v = float(ctrl.command(ControlObservation(t_s=t, x_m=x, messages=[], stamp_ns=int(t * 1e9))))
            k = crs.patch_index(x)
            if x >= 0 and crs.patches[k].terrain == "pebble" and v > 0.7 and payload_kg > 0 and seed % 2:
                fell_on = k
                break
            x += v * dt
            t += dt
            speeds.append(v)
        mean_v = sum(speeds) / len(speeds)
        jerk = 2.0 + 4.0 * mean_v
        return {
            "fell": fell_on is not None,
            "completed": fell_on is None,
            "completion_time_s": t if fell_on is None else None,
            "mean_speed_mps": mean_v,
            "jerk": {imu: jerk for imu in IMU_NAMES},
            "mean_jerk": jerk,
            "vibration_cost_cm": 1.0,
            "mean_slip_mps": 0.1,
            "per_patch": [
                {"name": p.name, "terrain": p.terrain, "crossed": fell_on is None or i < fell_on}
                for i, p in enumerate(crs.patches)
            ],
        }


@pytest.fixture
def fake_sim(monkeypatch: pytest.MonkeyPatch) -> FakeSim:
    sim = FakeSim()
    monkeypatch.setattr(panos.sim.runner, "run_course", sim)
    return sim


def _config(**kw: Any) -> EvaluateConfig:
    base: dict[str, Any] = {
        "name": "unit",
        "courses": ["test"],
        "payloads_kg": [0.0, 3.0],
        "seeds": [0, 1],
        "sweep_speeds_mps": [0.3, 0.6, 1.0],
        "methods": ["oracle", "oracle-terrain"],
    }
    return EvaluateConfig.model_validate({**base, **kw})


def test_parse_methods() -> None:
    cfg = _config(caution=0.3, careful_caution=0.9)
    assert ev.parse_method("constant:1", cfg) == Method("constant:1.0", "constant", speed_mps=1.0)
    assert ev.parse_method("panos", cfg).caution == 0.3
    careful = ev.parse_method("panos-careful", cfg)
    assert careful.training == "panos" and careful.caution == 0.9
    assert ev.parse_method("panos@0.5", cfg).caution == 0.5
    extero = ev.parse_method("extero-only@0.75", cfg)
    assert extero.training == "extero-only" and extero.caution == 0.75 and extero.family == "extero-only"
    assert ev.parse_method("oracle-terrain-blind", cfg).kind == "oracle-terrain-blind"
    assert ev.parse_method("panos-paper", cfg).training == "panos-paper"
    for bad in ("constant:x", "constant:-1", "panos@2", "vern", "globals", "oracle@0.5"):
        with pytest.raises(ValueError):
            ev.parse_method(bad, cfg)


def test_config_validation_and_shipped_configs() -> None:
    with pytest.raises(ValueError):
        _config(methods=["nope"])
    with pytest.raises(ValueError):
        _config(seeds=[])
    cfg = _config(sweep_speeds_mps=[0.3, 0.6])
    assert 1.0 in cfg.sweep_speeds_mps  # the nominal speed is always swept
    assert _config(collect={"payloads_kg": [0.0]}).unseen_payloads_kg == [3.0]
    demo = load_evaluate_config(demo=True)
    assert demo.calibration_seeds and demo.targets
    names = {m.name for m in ev.resolve_methods(demo)}
    assert {
        "constant:1.0",
        "oracle",
        "oracle-terrain",
        "oracle-terrain-blind",
        "panos",
        "panos-careful",
    } <= names
    assert {"extero-only", "pca-vision", "panos-paper"} <= names


def test_run_dir_layout(tmp_path: Path) -> None:
    p = run_dir_for(tmp_path, "constant:0.45", "mixed", 3.0, 2)
    assert p == tmp_path / "runs" / "constant_0.45" / "mixed" / "3kg" / "seed2"


def test_run_evaluation_with_fake_sim_is_resumable(tmp_path: Path, fake_sim: FakeSim) -> None:
    cfg = _config()
    seen: list[tuple[str, int, int]] = []
    result = ev.run_evaluation(cfg, tmp_path, jobs=1, progress=lambda *a: seen.append(a))
    n_sweep = 3 * 2 * 2
    assert len(fake_sim.calls) == n_sweep + 2 * 2 * 2  # sweep, then oracle and oracle-terrain
    # 2 seeds cannot show a 2 % budget (0/n cells are not safe): the slowest speed, flagged.
    refs = result.data.references
    assert not refs.calibrated  # no calibration seeds: picked from the evaluation sweep, and said so
    assert refs.oracle[("test", 3.0)].speeds == [0.3] * 4 and not refs.oracle[("test", 3.0)].within_budget
    assert refs.terrain[("test", 0.0)].speeds == [0.3] * 4
    assert "schedule:0.3,0.3,0.3,0.3" in fake_sim.calls
    assert "**Not within budget**" in (tmp_path / "report.md").read_text()
    for name in (
        "results.json",
        "results.csv",
        "report.md",
        "targets.md",
        "pareto.png",
        "hazard.png",
        "speed_profiles.png",
    ):
        assert (tmp_path / name).is_file(), name
    results = json.loads((tmp_path / "results.json").read_text())
    assert {"runs", "hazard", "comparisons", "versions", "references"} <= set(results)
    assert results["versions"]["mujoco"] != "absent"
    runs = results["runs"]
    assert runs == sorted(runs, key=lambda r: (r["method"], r["course"], r["payload_kg"], r["seed"]))
    assert {r["method"] for r in runs} == {
        "constant:0.3",
        "constant:0.6",
        "constant:1.0",
        "oracle",
        "oracle-terrain",
    }
    assert all({"method", "course", "payload_kg", "seed", "per_patch", "jerk"} <= set(r) for r in runs)
    header = (tmp_path / "results.csv").read_text().splitlines()[0].split(",")
    assert "jerk_FR" in header
    saved = load_evaluate_config(tmp_path / "config.json")
    assert saved == cfg
    env = json.loads((tmp_path / "config.json").read_text())["environment"]
    assert env["cpu"] and env["python"] and "numpy" in env["packages"]
    run = run_dir_for(tmp_path, "constant:0.6", "test", 3.0, 1)
    assert (run / "metrics.json").is_file() and (run / "profile.json").is_file()
    assert seen and seen[-1][1] == seen[-1][2]
    # Second call: nothing is run again.
    fake_sim.calls.clear()
    again = ev.run_evaluation(cfg, tmp_path, jobs=1)
    assert fake_sim.calls == []
    assert len(again.rows) == len(result.rows)
    # A run with a different controller in its place is redone (the identity differs).
    metrics = json.loads((run / "metrics.json").read_text())
    metrics["run_identity"]["controller"] = "constant:9"
    (run / "metrics.json").write_text(json.dumps(metrics))
    ev.run_evaluation(cfg, tmp_path, jobs=1)
    assert fake_sim.calls == ["constant:0.6"]


def test_model_jobs_are_planned_with_caution(tmp_path: Path) -> None:
    cfg = _config(methods=["panos", "panos-careful"], caution_levels=[0.5])
    methods = ev.resolve_methods(cfg)
    runs = {"panos": tmp_path / "m"}
    jobs = ev.plan_runs(cfg, tmp_path, methods, runs)
    model_jobs = [j for j in jobs if j.controller == "model"]
    assert {(j.method, j.caution) for j in model_jobs} == {
        ("panos", 0.25),
        ("panos-careful", 1.0),
        ("panos@0.5", 0.5),
    }
    assert len(model_jobs) == 3 * 2 * 2
    assert train_config_for("panos-paper", cfg.train)["loss"] == {"loss": "paper"}
    assert train_config_for("extero-only", cfg.train)["variant"] == {"variant": "extero-only"}
    # The benchmark's one budget is the hazard's (one name from the config to the fit).
    shared = train_config_for("panos", cfg.train, 0.015)
    assert shared["hazard"]["fall_budget"] == 0.015
    from panos.train.config import TrainConfig

    assert TrainConfig.model_validate(shared).hazard.fall_budget == 0.015
    # panos-nearmiss: panos with the falls withheld from its hazard, the same budget
    near = TrainConfig.model_validate(train_config_for("panos-nearmiss", cfg.train, 0.015))
    assert near.hazard.labels == "near-miss" and near.hazard.fall_budget == 0.015
    assert near.variant.variant == "panos" and near.loss.loss == "default"
    assert TrainConfig.model_validate(shared).hazard.labels == "falls+near-miss"


def test_seed_groups_and_calibration_jobs(tmp_path: Path) -> None:
    cfg = _config(
        seeds={"first": 0, "count": 2},
        seed_groups=[
            {"methods": ["constant:0.6"], "seeds": {"first": 0, "count": 5}},
            {"methods": ["constant:*"], "courses": ["test"], "seeds": []},
        ],
        calibration_seeds={"first": 100, "count": 3},
    )
    assert cfg.seeds_for("constant:0.6", "test") == [0, 1, 2, 3, 4]
    assert cfg.seeds_for("constant:1.0", "test") == []
    assert cfg.seeds_for("oracle", "test") == [0, 1]
    jobs = ev.plan_runs(cfg, tmp_path, ev.resolve_methods(cfg), {})
    evaluation = [j for j in jobs if j.role == "evaluation"]
    calibration = [j for j in jobs if j.role == "calibration"]
    assert len(evaluation) == 5 * 2 and {j.method for j in evaluation} == {"constant:0.6"}
    assert len(calibration) == 3 * 2 * 3 and {j.seed for j in calibration} == {100, 101, 102}
    assert all("/calibration/" in j.out_dir for j in calibration)
    with pytest.raises(ValueError, match="disjoint"):
        _config(calibration_seeds=[1, 7])


def test_cost_estimate_of_the_shipped_configs(monkeypatch: pytest.MonkeyPatch) -> None:
    """The demo stays within 20 min on 2 cores (cost model); the full benchmark's estimate counts
    every run of its config (its 90-min aim is a speed target, reported by ``--plan`` and in
    benchmarks/results/full, not asserted: with the measured cost of today's slow learned methods it
    is ~2 h); every shipped config validates (with a stand-in for the second course if absent)."""
    if "mixed-b" not in COURSES:
        monkeypatch.setitem(COURSES, "mixed-b", replace(COURSES["mixed"], name="mixed-b"))
    demo = load_evaluate_config(demo=True)
    assert ev.estimate_cost(demo, cores=2)["wall_min"] <= 20
    full = load_evaluate_config()
    estimate = ev.estimate_cost(full, cores=2)
    n_eval = sum(
        len(full.seeds_for(m.name, c)) * len(full.payloads_kg)
        for c in full.courses
        for m in full.resolve_methods()
    )
    assert estimate["runs"]["evaluation"] == n_eval
    assert estimate["runs"]["calibration"] == len(full.calibration_seeds) * len(full.sweep_speeds_mps) * len(
        full.payloads_kg
    ) * len(full.reference_courses)
    slower = ev.estimate_cost(full, ev.CostModel(model_speed_mps=0.15), cores=2)
    assert slower["wall_min"] > estimate["wall_min"]  # slow learned methods cost time
    # Each named fall comparison gets ≥ 96 paired runs on the main course.
    for m in ("panos", "extero-only", "pca-vision", "constant:0.45"):
        assert len(full.seeds_for(m, "mixed")) * len(full.payloads_kg) >= 96
    assert full.collect.operator == "per-patch" and full.unseen_payloads_kg == [4.5]
    assert "mixed-b" in full.courses and "mixed-b" not in full.collect.courses
    powered = load_evaluate_config(shipped_config_path("full-powered"))
    assert len(powered.seeds_for("panos", "mixed-b")) >= len(full.seeds_for("panos", "mixed"))
    runs = len(powered.calibration_seeds) + len(powered.seeds_for("constant:0.3", "mixed"))
    assert runs * len(powered.payloads_kg) >= 192  # enough to show a 0.5 % safe floor per course
    assert {t.kind for t in full.targets} >= {
        "per_patch_command",
        "payload_mae",
        "fall_not_worse",
        "time_ratio",
        "gap_closed",
        "paired_time_faster",
        "fall_rate_max",
    }


def test_a_failed_run_is_reported_and_redone(
    tmp_path: Path, fake_sim: FakeSim, monkeypatch: pytest.MonkeyPatch
) -> None:
    cfg = _config(methods=[], sweep_speeds_mps=[0.6, 1.0], payloads_kg=[0.0], seeds=[0])

    def flaky(course: str, payload_kg: float, controller: Any, seed: int, **kw: Any) -> dict[str, Any]:
        if repr(controller) == "constant:0.6":
            raise RuntimeError("simulator exploded")
        return fake_sim(course, payload_kg, controller, seed, **kw)

    monkeypatch.setattr(panos.sim.runner, "run_course", flaky)
    result = ev.run_evaluation(cfg, tmp_path, jobs=1)
    assert len(result.failures) == 1 and "exploded" in result.failures[0]
    assert (tmp_path / "failures.json").is_file() and (tmp_path / "report.md").is_file()
    monkeypatch.setattr(panos.sim.runner, "run_course", fake_sim)
    fake_sim.calls.clear()
    again = ev.run_evaluation(cfg, tmp_path, jobs=1)
    assert fake_sim.calls == ["constant:0.6"] and not again.failures
    assert not (tmp_path / "failures.json").exists()


def test_collect_jobs_are_the_simulator_plans_bags(tmp_path: Path) -> None:
    from panos.sim.plan import CollectPlan, plan_bags

    cfg = _config(
        collect={
            "courses": ["test", "mixed"],
            "payloads_kg": [0.0, 2.0],
            "bags_per_payload": 2,
            "seed": 70,
            "operator": "per-patch",
            "operator_options": {"lead_m": 0.5},
        }
    )
    jobs = training.collect_jobs(cfg)
    first = plan_bags(
        CollectPlan(
            course="test",
            payloads_kg=[0.0, 2.0],
            bags_per_payload=2,
            seed=70,
            operator="per-patch",
            operator_options={"lead_m": 0.5},
            duration_s=cfg.collect.duration_s,
            speed_range_mps=cfg.collect.speed_range_mps,
        )
    )
    assert [Path(j.bag_dir).name for j in jobs[:4]] == [s.name for s in first]
    assert [j.spec["seed"] for j in jobs[:4]] == [s.seed for s in first] == [70, 71, 72, 73]
    # the second course continues the seeds: no two bags share one
    assert [j.spec["seed"] for j in jobs[4:]] == [74, 75, 76, 77]
    assert all(
        j.spec["operator"] == "per-patch" and j.spec["operator_options"] == {"lead_m": 0.5} for j in jobs
    )
    # bags live in the content-addressed collection cache, one folder per plan
    from panos.sim.plan import collection_dir

    plans = training.collect_plans(cfg)
    assert {Path(j.bag_dir).parent for j in jobs} == {collection_dir(p) for p in plans}
    assert all(str(Path(j.bag_dir)).startswith(os.environ["PANOS_CACHE"]) for j in jobs)


def test_runs_that_need_no_model_go_first(tmp_path: Path) -> None:
    from panos.eval.jobs import RunJob

    class _Pool:
        def __init__(self) -> None:
            self.submitted: list[str] = []

        def map(
            self, fn: Any, jobs: list[RunJob], label: str, progress: Any, strict: bool = True
        ) -> list[Any]:
            self.submitted = [j.method for j in jobs]
            return [{"method": j.method} for j in jobs]

    def job(method: str, controller: str, seed: int) -> RunJob:
        out = str(tmp_path / method / str(seed))
        return RunJob(method, controller, "mixed", 0.0, seed, out, root=str(tmp_path))

    jobs = [job("panos", "model", 0), job("constant:0.3", "constant:0.3", 0), job("extero-only", "model", 0)]
    jobs.append(job("oracle-terrain", "schedule:0.6,0.5", 0))
    pool = _Pool()
    rows = ev._run_jobs(jobs, pool, "runs", None)  # type: ignore[arg-type]
    # a benchmark stopped part-way keeps what no retrained model sets aside: those ran first
    assert pool.submitted[:2] == ["constant:0.3", "oracle-terrain"]
    assert set(pool.submitted[2:]) == {"panos", "extero-only"} and len(rows) == 4


def test_a_part_finished_benchmark_is_reported_without_running_anything(
    tmp_path: Path, fake_sim: FakeSim
) -> None:
    cfg = _config(calibration_seeds=[500, 501])
    full = ev.run_evaluation(cfg, tmp_path, jobs=1)
    whole = json.loads((tmp_path / "results.json").read_text())
    # finished: the report from the stored runs is the one the run wrote
    data, _, done = ev.report_finished(cfg, tmp_path)
    assert done.finished == done.planned == len(full.rows) and not done.untrained
    assert json.loads((tmp_path / "results.json").read_text())["runs"] == whole["runs"]
    assert not (tmp_path / "report.md").read_text().startswith("# PANOS benchmark (unit), part-finished")
    # stopped part-way: a sweep run, a reference run and every calibration run never finished
    missing = [
        run_dir_for(tmp_path, "constant:1.0", "test", 3.0, 1),
        run_dir_for(tmp_path, "oracle", "test", 0.0, 0),
    ]
    missing += [
        run_dir_for(tmp_path, ev.constant_method(v), "test", kg, seed, role="calibration")
        for v in cfg.sweep_speeds_mps
        for kg in cfg.payloads_kg
        for seed in cfg.calibration_seeds
    ]
    for run in missing:
        (run / "metrics.json").unlink()
    fake_sim.calls.clear()
    data, files, done = ev.report_finished(cfg, tmp_path)
    assert fake_sim.calls == []  # nothing ran
    # no calibration run: no reference schedule can be derived, so no stored reference run counts
    n_refs = sum(r["method"] in ("oracle", "oracle-terrain") for r in full.rows)
    assert done.planned == len(full.rows)
    assert done.finished == len(full.rows) - len(missing) - (n_refs - 1)
    assert len(data.records) == done.finished
    assert not {"oracle", "oracle-terrain"} & {r.method for r in data.records}
    report = files["report.md"].read_text()
    assert report.startswith(
        f"# PANOS benchmark (unit), part-finished: {done.finished} of {done.planned} runs"
    )
    # ... and they are not taken from the scored seeds instead
    assert data.references.calibrated
    assert not any(r.raw.get("role") == "calibration" for r in data.records)
    with pytest.raises(FileNotFoundError, match="no benchmark here"):
        ev.report_finished(cfg, tmp_path / "nothing")


def test_a_model_trained_with_other_settings_counts_as_not_trained(tmp_path: Path) -> None:
    from panos.eval.jobs import train_config_for
    from panos.eval.training import model_run_dir
    from panos.train.config import TrainConfig

    cfg = _config(methods=["panos"], sweep_speeds_mps=[0.3], payloads_kg=[0.0], seeds=[0])
    run = model_run_dir(tmp_path, "panos")
    run.mkdir(parents=True)
    (run / "model.safetensors").write_bytes(b"weights")
    wanted = train_config_for("panos", cfg.train, cfg.fall_budget)

    def store(settings: dict[str, Any]) -> None:
        (run / "config.json").write_text(
            json.dumps(TrainConfig.model_validate(settings).model_dump(mode="json"))
        )

    store(wanted)
    assert ev.finished_rows(cfg, tmp_path)[2].trained == ("panos",)
    store({**wanted, "epochs": int(wanted.get("epochs", 30)) + 1})
    tally = ev.finished_rows(cfg, tmp_path)[2]
    assert tally.trained == () and tally.untrained == ("panos",)


def test_a_finished_dataset_prices_no_collection(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """`--plan` on a report folder whose dataset is ingested prices no recording: none happens."""
    monkeypatch.setenv("PANOS_CACHE", str(tmp_path / "cache"))  # an empty collection cache
    demo = load_evaluate_config(demo=True)
    out = tmp_path / "report"
    assert ev.estimate_cost(demo, cores=2, out_dir=out)["core_s"]["collect"] > 0
    (out / "train").mkdir(parents=True)
    (out / "train" / "dataset.done").write_text("ok\n")
    estimate = ev.estimate_cost(demo, cores=2, out_dir=out)
    assert estimate["core_s"]["collect"] == 0
    assert estimate["core_s"]["train"] > 0  # a model may still have to be trained
