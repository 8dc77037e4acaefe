"""``panos evaluate``: the closed-loop benchmark, from nothing to the report, in one resumable command.

Stages (each skips what a previous, interrupted call already finished):

1. **Train** the model methods whose run is missing (:mod:`panos.eval.training`).
2. **Runs**: the constant sweep on the calibration seeds (it carries the hazard table behind the
   references) and every method on its evaluation seeds (:meth:`EvaluateConfig.seeds_for`).
3. **References**: ``oracle``, ``oracle-terrain`` and ``oracle-terrain-blind`` are derived from the
   calibration hazard table (:mod:`panos.eval.references`) and run on their evaluation seeds.
4. **Report** (:mod:`panos.eval.report`): ``results.json`` (runs, hazard, comparisons, versions),
   ``results.csv``, ``report.md``, ``targets.md`` and the plots.

The load-change scenarios (``scenarios:``, :mod:`panos.eval.scenarios`) run beside stages 2 and 3
(their references once the plans exist) and are reported apart (:mod:`panos.eval.scenario_report`).

Jobs run on an executor (:mod:`panos.eval.executors`): a local process pool or Ray.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from panos.config import atomic_write_json, json_safe
from panos.eval import report as rp
from panos.eval.config import EvaluateConfig
from panos.eval.environment import environment
from panos.eval.executors import Executor, Progress, make_executor
from panos.eval.jobs import RunJob, execute_run, finished_row, model_job, run_dir_for
from panos.eval.methods import REFERENCES, Method, constant_method, schedule_spec
from panos.eval.methods import parse_method as _parse
from panos.eval.records import RunRecord, record_from_row, sort_records
from panos.eval.references import References, derive_references
from panos.eval.scenario_checks import sort_scenario_records
from panos.eval.scenarios import is_scenario_row, planned_runs, scenario_jobs, scenario_methods
from panos.eval.statistics import group_by
from panos.eval.training import ensure_models
from panos.hazard.crossings import hazard_table
from panos.metrics.stability import mean_of

__all__ = [
    "CostModel",
    "EvaluateResult",
    "estimate_cost",
    "parse_method",
    "plan_runs",
    "resolve_methods",
    "run_evaluation",
]


def parse_method(name: str, config: EvaluateConfig | None = None) -> Method:
    """Parse a method name with ``config``'s caution settings (defaults without a config)."""
    return config.method(name) if config is not None else _parse(name)


def resolve_methods(config: EvaluateConfig) -> list[Method]:
    """Every method of the benchmark (see :meth:`EvaluateConfig.resolve_methods`)."""
    return config.resolve_methods()


def course_layouts(courses: Sequence[str]) -> dict[str, list[tuple[str, str, float]]]:
    """(patch name, terrain, length) per patch of each course."""
    from panos.sim.courses import get_course

    return {c: [(p.name, p.terrain, p.length_m) for p in get_course(c).patches] for c in courses}


def plan_runs(
    config: EvaluateConfig,
    root: Path,
    methods: Sequence[Method],
    model_runs: dict[str, Path],
    references: References | None = None,
) -> list[RunJob]:
    """The jobs of the sweep (calibration seeds included) and the model methods, or (``references``
    given) of the three references."""
    jobs = []
    for m in methods:
        if (m.name in REFERENCES) != (references is not None):
            continue
        for course in config.courses:
            for payload in config.payloads_kg:
                for seed in config.seeds_for(m.name, course):
                    out = str(run_dir_for(root, m.name, course, payload, seed))
                    base: dict[str, Any] = {
                        "course": course,
                        "payload_kg": payload,
                        "seed": seed,
                        "out_dir": out,
                    }
                    if m.kind == "constant":
                        jobs.append(RunJob(m.name, m.name, root=str(root), sim=config.sim, **base))
                    elif references is not None:
                        plans = {
                            "oracle": references.oracle,
                            "oracle-terrain": references.terrain,
                            "oracle-terrain-blind": references.blind,
                        }[m.name]
                        plan = plans.get((course, payload))
                        if plan is None:
                            continue
                        spec = (
                            constant_method(plan.speeds[0])
                            if m.name == "oracle"
                            else schedule_spec(plan.speeds)
                        )
                        jobs.append(RunJob(m.name, spec, root=str(root), sim=config.sim, **base))
                    else:
                        jobs.append(
                            model_job(m, model_runs, config.regulator, root=str(root), sim=config.sim, **base)
                        )
    if references is None:
        jobs += calibration_jobs(config, root)
    return jobs


def calibration_jobs(config: EvaluateConfig, root: Path) -> list[RunJob]:
    """The constant sweep on the calibration seeds (every reference course × payload)."""
    jobs = []
    for v in config.sweep_speeds_mps:
        name = constant_method(v)
        for course in config.reference_courses:
            for payload in config.payloads_kg:
                for seed in config.calibration_seeds:
                    out = str(run_dir_for(root, name, course, payload, seed, role="calibration"))
                    jobs.append(
                        RunJob(
                            name, name, course, payload, seed, out, str(root), "calibration", sim=config.sim
                        )
                    )
    return jobs


def trainings_of(config: EvaluateConfig) -> list[str]:
    """The training keys of every model method the config runs (benchmark and scenarios)."""
    methods = [*config.resolve_methods(), *scenario_methods(config)]
    return sorted({m.training for m in methods if m.kind == "model" and m.training})


def stage_jobs(
    config: EvaluateConfig, root: Path, model_runs: dict[str, Path], references: References | None = None
) -> list[RunJob]:
    """The jobs of one stage: the sweep, model and scenario runs, or (``references`` given) the
    references' runs, benchmark and scenarios alike."""
    methods = config.resolve_methods()
    return plan_runs(config, root, methods, model_runs, references) + scenario_jobs(
        config, root, model_runs, references
    )


def _run_jobs(
    jobs: Sequence[RunJob], pool: Executor, label: str, progress: Progress | None
) -> list[dict[str, Any]]:
    """Rows of every job: stored ones reused, the others run (those needing no trained model first)."""
    rows: list[dict[str, Any]] = []
    todo: list[RunJob] = []
    for job in jobs:
        row = finished_row(job)
        if row is None:
            todo.append(job)
        else:
            rows.append(row)
    # Runs that need no trained model first (the calibration sweep, constants, the references'
    # schedules): a benchmark stopped part-way keeps work that a retrained model does not set aside.
    # Then the model runs, the longest (camera frames, the slow walks) ahead of the rest.
    todo.sort(key=lambda j: (j.controller == "model", j.method))
    if progress and not todo:
        progress(label, len(jobs), len(jobs))
    # A failed run must not throw away the others: it is reported and redone by the next call.
    rows += pool.map(execute_run, todo, label, progress, strict=False) if todo else []
    return rows


def reference_evidence(config: EvaluateConfig, records: Sequence[RunRecord]) -> tuple[list[RunRecord], bool]:
    """The runs the references are derived from: the calibration sweep, else (no calibration seeds)
    the evaluation sweep, and whether they are disjoint from the scored seeds.

    A config with calibration seeds takes its calibration runs only, however few have finished (a
    part-finished benchmark's report), never the scored seeds in their place.
    """
    calibration = [r for r in records if r.raw.get("role") == "calibration"]
    if calibration or config.calibration_seeds:
        return calibration, True
    return [r for r in records if r.method.startswith("constant:")], False


def derive(config: EvaluateConfig, records: Sequence[RunRecord]) -> References:
    """The references of this benchmark from its runs."""
    evidence, calibrated = reference_evidence(config, records)
    table = hazard_table(evidence, config.sweep_speeds_mps)
    return derive_references(
        table,
        course_layouts(config.courses),
        config.payloads_kg,
        config.fall_budget,
        calibrated,
        quantile=config.reference_quantile,
    )


@dataclass(frozen=True)
class CostModel:
    """Per-run costs behind :func:`estimate_cost` (measured on one core, MuJoCo 4.0.1).

    Attributes:
        constant_rtf: real-time factor of a run without camera (constants, schedules): 13–18×.
        model_rtf: real-time factor of a model run (camera, tokens, head, ONNX): 4.7–5.2× per
            process with two on two cores in the session benchmark of 2026-12-16 (2.0–2.8× before
            the ONNX head and the cheaper camera).
        model_speed_mps: assumed mean speed of a model run: 0.33–0.49 m/s in the demo of 2026-12-22
            (`benchmarks/results/demo`: panos 0.44, extero-only 0.46, pca-vision 0.46, panos-careful
            0.33), since the decision rule left the 0.3 m/s floor (0.28–0.30 before).
        collect_rtf: real-time factor of teleop collection with camera (6–8× per core measured with
            the cap-mesh camera, ``benchmarks/results/sim.md``).
        train_s_per_variant: training wall time of one variant (30 epochs, patchstats).
        overhead_s: per-run set-up (world build, process start).
    """

    constant_rtf: float = 13.0
    model_rtf: float = 4.5
    model_speed_mps: float = 0.42
    collect_rtf: float = 6.0
    train_s_per_variant: float = 120.0
    overhead_s: float = 1.5


def estimate_cost(
    config: EvaluateConfig, cost: CostModel | None = None, cores: int = 2, out_dir: Path | None = None
) -> dict[str, Any]:
    """Core-seconds per stage and the wall time on ``cores`` cores, from per-run costs.

    Falls end runs early; they are not counted (the estimate errs long). With ``out_dir``, a
    finished ingested dataset there (``train/dataset.done``) prices no collection: the models train
    on it and the bags are not recorded again (:func:`panos.eval.training.ensure_models`).
    """
    from panos.sim.courses import get_course

    c = cost or CostModel()
    methods = config.resolve_methods()
    stages: dict[str, float] = {"collect": 0.0, "train": 0.0, "calibration": 0.0, "evaluation": 0.0}
    runs: dict[str, int] = {"calibration": 0, "evaluation": 0, "model": 0}

    def per_run(m: Method, course: str) -> float:
        crs = get_course(course)
        dist = crs.length_m - crs.start_x_m
        if m.kind == "model":
            return dist / c.model_speed_mps / c.model_rtf + c.overhead_s
        v = m.speed_mps or (0.45 if m.name == "oracle" else 0.7)
        return dist / v / c.constant_rtf + c.overhead_s

    for course in config.courses:
        for m in methods:
            n = len(config.seeds_for(m.name, course)) * len(config.payloads_kg)
            if m.kind == "model":
                runs["model"] += n
            stages["evaluation"] += n * per_run(m, course)
            runs["evaluation"] += n
    if config.scenarios:
        # a scenario run costs what a run of the same method on the same course costs
        stages["scenarios"], runs["scenario"] = 0.0, 0
        for sc, m, n in planned_runs(config):
            stages["scenarios"] += n * per_run(m, sc.course)
            runs["scenario"] += n
    for course in config.reference_courses:
        crs = get_course(course)
        dist = crs.length_m - crs.start_x_m
        for v in config.sweep_speeds_mps:
            n = len(config.calibration_seeds) * len(config.payloads_kg)
            stages["calibration"] += n * (dist / v / c.constant_rtf + c.overhead_s)
            runs["calibration"] += n
    trainings = trainings_of(config)
    if trainings:
        from panos.eval.training import collect_jobs, dataset_done_marker
        from panos.sim.plan import done_marker

        # bags already in the content-addressed collection cache cost nothing, nor any once ingested
        ingested = out_dir is not None and dataset_done_marker(out_dir).exists()
        missing = (
            [] if ingested else [j for j in collect_jobs(config) if not done_marker(Path(j.bag_dir)).exists()]
        )
        stages["collect"] = len(missing) * config.collect.duration_s / c.collect_rtf
        stages["train"] = len(trainings) * c.train_s_per_variant
    total = sum(stages.values())
    return {
        "core_s": stages,
        "runs": runs,
        "cores": cores,
        "wall_min": total / cores / 60.0,
        "cost_model": asdict(c),
    }


@dataclass
class EvaluateResult:
    """What :func:`run_evaluation` produced."""

    out_dir: Path
    rows: list[dict[str, Any]]
    data: rp.ReportData
    files: dict[str, Path]
    seconds: float
    stage_seconds: dict[str, float]
    failures: list[str] = field(default_factory=list)


def check_out_dir(out_dir: str | Path) -> Path:
    """The report directory, refused before any work when it is an existing file.

    Raises:
        NotADirectoryError: ``out_dir`` exists and is not a directory.
    """
    root = Path(out_dir)
    if root.exists() and not root.is_dir():
        raise NotADirectoryError(
            f"--out {root}: exists and is a file; give a directory (new or a report to resume)"
        )
    return root.resolve()


def run_evaluation(
    config: EvaluateConfig,
    out_dir: str | Path,
    jobs: int | None = None,
    progress: Progress | None = None,
    executor: str = "local",
    address: str | None = None,
) -> EvaluateResult:
    """Run the whole benchmark into ``out_dir`` (resumable) and write the report.

    Args:
        config: the benchmark.
        out_dir: the report directory.
        jobs: worker processes (overrides ``config.jobs``; default every core).
        progress: ``(stage label, done, total)`` callback.
        executor: ``local`` (process pool) or ``ray``.
        address: the Ray cluster (``--executor ray`` only; None: a local instance).

    Returns:
        The rows, the report data, the files written and the timings.
    """
    t_start = time.perf_counter()
    root = check_out_dir(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    n_jobs = jobs or config.jobs or os.cpu_count() or 1
    env = environment()
    atomic_write_json(root / "config.json", {**config.model_dump(mode="json"), "environment": env})
    methods = config.resolve_methods()
    in_scenarios = scenario_methods(config)
    more = " + scenario runs" if config.scenarios else ""
    stages: dict[str, float] = {}
    with make_executor(executor, n_jobs, address) as pool:
        t = time.perf_counter()
        trainings = trainings_of(config)
        model_runs = ensure_models(config, root, trainings, pool, progress) if trainings else {}
        stages["train"] = time.perf_counter() - t
        t = time.perf_counter()
        jobs_1 = stage_jobs(config, root, model_runs)
        rows = _run_jobs(jobs_1, pool, "sweep + model runs" + more, progress)
        stages["runs"] = time.perf_counter() - t
        # a scenario run changes its load on the way: never evidence for the references
        refs = derive(config, [record_from_row(r) for r in rows if not is_scenario_row(r)])
        if any(m.name in REFERENCES for m in [*methods, *in_scenarios]):
            t = time.perf_counter()
            rows += _run_jobs(stage_jobs(config, root, model_runs, refs), pool, "reference runs", progress)
            stages["references"] = time.perf_counter() - t
        failures = list(pool.failures)
        n_workers = pool.jobs
    if failures:
        atomic_write_json(root / "failures.json", {"failures": failures})
    else:
        (root / "failures.json").unlink(missing_ok=True)
    t = time.perf_counter()
    data, files = _write_report(config, root, rows, refs, env)
    stages["report"] = time.perf_counter() - t
    total = time.perf_counter() - t_start
    atomic_write_json(
        root / "timing.json",
        {
            "seconds": total,
            "stages": stages,
            "jobs": n_workers,
            "executor": executor,
            "runs": len(rows),
            "estimate": estimate_cost(config, cores=n_workers),
            "run_wall_s": {
                m: mean_of([float(r.raw.get("wall_s") or math.nan) for r in rs])
                for m, rs in group_by(data.records, lambda r: r.method).items()
            },
        },
    )
    every = [*data.records, *data.scenario_records]
    return EvaluateResult(root, [json_safe(r.to_json()) for r in every], data, files, total, stages, failures)


def _write_report(
    config: EvaluateConfig,
    root: Path,
    rows: list[dict[str, Any]],
    refs: References,
    env: dict[str, Any],
    title_note: str = "",
) -> tuple[rp.ReportData, dict[str, Path]]:
    """Build the report data from the rows (scenario runs apart) and write the report's files (the
    rows lose their ``run_identity``, which no report shows)."""
    for r in rows:
        r.pop("run_identity", None)
    records = sort_records([record_from_row(r) for r in rows if not is_scenario_row(r)])
    in_scenario = sort_scenario_records([record_from_row(r) for r in rows if is_scenario_row(r)])
    data = rp.build_report_data(records, config, refs, versions=env["packages"], scenario_records=in_scenario)
    files = rp.write_report(root, data, title=f"PANOS benchmark ({config.name}){title_note}")
    return data, files


@dataclass(frozen=True)
class RunTally:
    """How far a benchmark in a report directory has come (nothing is run to find out)."""

    finished: int
    """Runs with a stored result (the references' runs counted against the schedules the finished
    calibration sweep gives today)."""
    planned: int
    """Every run of the config."""
    trained: tuple[str, ...]
    """Trainings whose model exists and was trained with the config's settings."""
    untrained: tuple[str, ...]
    """Trainings still to do, or to redo (their runs count as planned, not finished)."""


def finished_rows(
    config: EvaluateConfig, out_dir: str | Path
) -> tuple[list[dict[str, Any]], References, RunTally]:
    """The stored rows of every finished run in ``out_dir``, the references derived from them, and the
    tally; trains and runs nothing.

    A model trained with other settings than the config's counts as not trained and its runs as not
    finished (the next ``panos evaluate`` sets it aside and retrains it). The references' finished
    runs are those of the schedules the finished calibration runs give today; ``planned`` counts them
    as the config plans them.
    """
    from panos.eval.jobs import train_config_for
    from panos.eval.training import is_trained, model_run_dir, stored_settings_differ

    root = Path(out_dir)
    trainings = trainings_of(config)
    model_runs = {t: model_run_dir(root, t) for t in trainings}
    trained = tuple(
        t
        for t in trainings
        if is_trained(model_runs[t])
        and not stored_settings_differ(model_runs[t], train_config_for(t, config.train, config.fall_budget))
    )
    current = {t: run for t, run in model_runs.items() if t in trained}
    jobs_1 = stage_jobs(config, root, model_runs)

    def counted(job: RunJob) -> dict[str, Any] | None:
        stale = job.model_run is not None and Path(job.model_run) not in current.values()
        return None if stale else finished_row(job)

    rows = [r for r in map(counted, jobs_1) if r is not None]
    refs = derive(config, [record_from_row(r) for r in rows if not is_scenario_row(r)])
    ref_jobs = stage_jobs(config, root, model_runs, refs)
    rows += [r for r in map(finished_row, ref_jobs) if r is not None]
    # the references' runs as the config plans them, whatever the sweep gives so far
    n_refs = sum(
        len(config.seeds_for(m.name, course)) * len(config.payloads_kg)
        for m in config.resolve_methods()
        if m.name in REFERENCES
        for course in config.courses
    ) + sum(n for _, m, n in planned_runs(config) if m.name in REFERENCES)
    done = RunTally(
        finished=len(rows),
        planned=len(jobs_1) + n_refs,
        trained=trained,
        untrained=tuple(t for t in trainings if t not in trained),
    )
    return rows, refs, done


def report_finished(
    config: EvaluateConfig, out_dir: str | Path
) -> tuple[rp.ReportData, dict[str, Path], RunTally]:
    """Write the report of a part-finished benchmark from its finished runs (``--report-only``):
    the same files as :func:`run_evaluation`, titled with how many runs it holds; runs nothing."""
    root = check_out_dir(out_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no benchmark here to report on")
    rows, refs, done = finished_rows(config, root)
    note = "" if done.finished == done.planned else f", part-finished: {done.finished} of {done.planned} runs"
    data, files = _write_report(config, root, rows, refs, environment(), note)
    return data, files, done


def job_summary(job: RunJob) -> dict[str, Any]:
    """A job as plain data (for logs)."""
    return asdict(job)
