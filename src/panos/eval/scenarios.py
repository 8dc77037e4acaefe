"""Load changes on the way (issue 25): the ``pickup`` and ``drop`` runs of the benchmark.

A scenario (``EvaluateConfig.scenarios``, :class:`panos.eval.config.ScenarioSpec`) runs its methods
on one course with a payload schedule (``run_course(payload_schedule=…)``: the load ramps over
0.5 s once the trunk passes x). Its runs are ordinary jobs — ``RunJob.sim`` carries
``payload_schedule``, so their identity differs from every constant-payload run's — stored apart
under ``scenarios/<scenario>/<method>/<course>/seed<seed>/``; each row carries ``scenario``,
``payload_kg`` (the start mass), ``payload_schedule``, ``payload_follow_s`` and ``per_patch``. They
never enter the per-payload tables, the hazard table, the references' evidence or the targets (a
``pickup`` run starts at 0 kg but carries 3 kg on pebble): :mod:`panos.eval.scenario_report`
reports them.

References (``oracle``, ``oracle-terrain``, ``oracle-terrain-blind``): on each patch the speed of
the reference's plan for the mass carried there — the start mass's plan on the patches before the
change, the new mass's after it; a patch on which the mass changes (``mixed``'s grass, 6–12 m, for
a change at 8 m) takes the slower of its masses' speeds, safe for both (a schedule sets one speed
per patch). A reference runs only where every mass of the scenario has a plan (an evaluation
payload with calibration evidence on that course).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from panos.eval.jobs import RunJob, model_job
from panos.eval.methods import (
    ORACLE,
    ORACLE_BLIND,
    ORACLE_TERRAIN,
    REFERENCES,
    Method,
    constant_method,
    schedule_spec,
)

if TYPE_CHECKING:
    from panos.eval.config import EvaluateConfig, ScenarioSpec
    from panos.eval.references import Plan, References

#: Folder of the scenario runs inside the report directory.
SCENARIO_DIR = "scenarios"


def scenario_run_dir(root: Path, scenario: str, method: str, course: str, seed: int) -> Path:
    """``scenarios/<scenario>/<method>/<course>/seed<seed>`` (``:`` and ``@`` made path-safe)."""
    safe = method.replace(":", "_").replace("@", "_c")
    return Path(root) / SCENARIO_DIR / scenario / safe / course / f"seed{seed}"


def is_scenario_row(row: Mapping[str, Any]) -> bool:
    """A row of a load-change scenario run (``scenario`` set)."""
    return row.get("scenario") is not None


def scenario_methods(config: EvaluateConfig) -> list[Method]:
    """Every method some scenario runs (parsed with the config's caution settings), once."""
    seen: dict[str, Method] = {}
    for sc in config.scenarios:
        for name in sc.methods:
            m = config.method(name)
            seen.setdefault(m.name, m)
    return list(seen.values())


def patch_masses(spec: ScenarioSpec, x_start: float, x_end: float) -> list[float]:
    """The masses carried on the patch ``[x_start, x_end)``: the one at its start and each one a
    change inside it brings."""
    masses = [spec.mass_at(x_start)]
    masses += [spec.mass_at(x) for x, _ in spec.changes if x_start < x < x_end]
    return sorted(set(masses))


def reference_speeds(
    spec: ScenarioSpec, plans: Mapping[float, Plan], patches: Sequence[tuple[float, float]]
) -> list[float] | None:
    """Per-patch speeds of a reference in ``spec``: per patch the slowest of its plans' speeds over
    the masses carried there (:func:`patch_masses`). None when a mass has no plan.

    Args:
        spec: the scenario.
        plans: mass → the reference's plan on the scenario's course at that mass.
        patches: ``(x_start, x_end)`` per patch of the course, in course order (the plans' order).
    """
    speeds = []
    for k, (x0, x1) in enumerate(patches):
        options = []
        for kg in patch_masses(spec, x0, x1):
            plan = plans.get(kg)
            if plan is None or k >= len(plan.speeds):
                return None
            options.append(plan.speeds[k])
        speeds.append(min(options))
    return speeds


def reference_plans(references: References, name: str, course: str) -> dict[float, Plan]:
    """Mass → the plan of reference ``name`` on ``course``."""
    plans = {ORACLE: references.oracle, ORACLE_TERRAIN: references.terrain, ORACLE_BLIND: references.blind}
    return {kg: plan for (c, kg), plan in plans[name].items() if c == course}


def course_spans(course: str) -> list[tuple[float, float]]:
    """``(x_start, x_end)`` per patch of a course."""
    from panos.sim.courses import get_course

    return [(p.x_start, p.x_end) for p in get_course(course).patches]


def reference_controller(name: str, speeds: Sequence[float]) -> str:
    """The simulator controller of a reference's scenario schedule (``oracle`` stays a constant
    when its masses share a speed)."""
    if name == ORACLE and len(set(speeds)) == 1:
        return constant_method(speeds[0])
    return schedule_spec(speeds)


def reference_schedules(
    config: EvaluateConfig, references: References
) -> dict[tuple[str, str], list[float] | None]:
    """(scenario, reference) → its per-patch speeds (None: a mass without a plan), for every
    reference a scenario runs."""
    out: dict[tuple[str, str], list[float] | None] = {}
    for sc in config.scenarios:
        spans = course_spans(sc.course)
        for name in sc.methods:
            if name in REFERENCES:
                out[(sc.name, name)] = reference_speeds(
                    sc, reference_plans(references, name, sc.course), spans
                )
    return out


def references_runnable(config: EvaluateConfig, spec: ScenarioSpec) -> bool:
    """Whether the references can have a plan for every mass of ``spec`` (the masses are evaluation
    payloads and the course is an evaluation course): what the cost estimate counts."""
    masses = {spec.start_kg, *(kg for _, kg in spec.changes)}
    return spec.course in config.courses and masses <= set(config.payloads_kg)


def scenario_jobs(
    config: EvaluateConfig,
    root: Path,
    model_runs: Mapping[str, Path],
    references: References | None = None,
) -> list[RunJob]:
    """The scenario runs of every method but the references, or (``references`` given) of the
    references (those with a plan for every mass)."""

    jobs = []
    for sc in config.scenarios:
        sim = {**config.sim, "payload_schedule": [[x, kg] for x, kg in sc.changes]}
        spans = course_spans(sc.course)
        for name in sc.methods:
            m = config.method(name)
            if (m.name in REFERENCES) != (references is not None):
                continue
            controller = m.name
            if references is not None:
                speeds = reference_speeds(sc, reference_plans(references, m.name, sc.course), spans)
                if speeds is None:
                    continue
                controller = reference_controller(m.name, speeds)
            for seed in sc.seeds:
                out = str(scenario_run_dir(root, sc.name, m.name, sc.course, seed))
                base: dict[str, Any] = {
                    "course": sc.course,
                    "payload_kg": sc.start_kg,
                    "seed": seed,
                    "out_dir": out,
                    "root": str(root),
                    "sim": sim,
                    "scenario": sc.name,
                }
                if m.kind != "model":
                    jobs.append(RunJob(m.name, controller, **base))
                    continue
                jobs.append(model_job(m, model_runs, config.regulator, **base))
    return jobs


def planned_runs(config: EvaluateConfig) -> list[tuple[ScenarioSpec, Method, int]]:
    """(scenario, method, number of runs) that :func:`scenario_jobs` plans, the references counted
    where :func:`references_runnable` (for the cost estimate, before any run exists)."""
    out = []
    for sc in config.scenarios:
        for name in sc.methods:
            m = config.method(name)
            if m.name in REFERENCES and not references_runnable(config, sc):
                continue
            out.append((sc, m, len(sc.seeds)))
    return out
