"""Report of the closed-loop benchmark: the data behind it and the files it writes.

Choices the issue leaves open, fixed here:

- "Without payload" is ``payload_kg == 0``; "with payload" pools every ``payload_kg > 0`` cell,
  seen in training or not; per-payload tables are given beside the pooled one.
- Jerk, vibration and slip are averaged over all runs of a method as driven, falls included (a fall
  is instability too); completion time and mean speed over the runs that finished. Falls are counted
  separately, always with their Wilson 95 % interval.
- Constant-speed runs on the calibration seeds count in their method's figures (more runs, more
  power); paired comparisons use only the seeds both methods ran.

Files: ``results.json`` (``runs``, ``hazard``, ``comparisons``, ``references``, ``versions``),
``results.csv``, ``report.md``, ``targets.md``, ``hazard.png``, ``pareto.png``,
``speed_profiles.png``. With load-change scenarios (:mod:`panos.eval.scenario_report`) their rows
follow the others in ``results.json``'s ``runs`` (each with ``scenario``), go to ``scenarios.csv``
(``results.csv`` keeps the constant-payload rows), and add a section to ``report.md`` and
``targets.md`` and the plots ``scenario_payload.png`` and ``scenario_command.png``; every other
table, figure and target is computed from the constant-payload runs alone.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from panos.config import atomic_write_json, atomic_write_text
from panos.eval import analysis as an
from panos.eval import plots, tables
from panos.eval.config import EvaluateConfig
from panos.eval.methods import (
    ORACLE,
    ORACLE_BLIND,
    ORACLE_TERRAIN,
    PANOS,
    PANOS_CAREFUL,
    PANOS_NEARMISS,
    constant_speed,
)
from panos.eval.records import RunRecord
from panos.eval.references import References
from panos.eval.scenario_checks import scenario_checks, sort_scenario_records
from panos.eval.scenario_plots import (
    load_scenario_profiles,
    load_series,
    plot_scenario_commands,
    plot_scenario_payload,
)
from panos.eval.scenario_report import scenario_checks_markdown
from panos.eval.statistics import Comparison, Stats, aggregate, group_by
from panos.eval.sweep_calibration import (
    plot_sweep_calibration,
    sweep_calibration,
    sweep_calibration_json,
    sweep_calibration_markdown,
    sweep_calibration_summary,
)
from panos.eval.targets import TargetResult, evaluate_targets
from panos.hazard.crossings import HazardTable, hazard_json, hazard_table


def method_order(methods: Sequence[str]) -> list[str]:
    """Constants by speed first, then the references, the paper's baselines and the PANOS variants."""
    fixed = [
        ORACLE,
        ORACLE_BLIND,
        ORACLE_TERRAIN,
        "extero-only",
        "pca-vision",
        "panos-paper",
        PANOS,
        PANOS_NEARMISS,
        PANOS_CAREFUL,
    ]
    ms = set(methods)
    consts = sorted((m for m in ms if constant_speed(m) is not None), key=lambda m: constant_speed(m) or 0.0)
    rest = sorted(m for m in ms if m not in fixed and m not in consts)
    return consts + [m for m in fixed if m in ms] + rest


@dataclass
class ReportData:
    """Everything the report renders, computed once from the runs."""

    records: list[RunRecord]
    config: EvaluateConfig
    references: References
    methods: list[str]
    payloads: list[float]
    unseen_payloads: list[float]
    stats_by_payload: dict[tuple[str, float], Stats]
    stats_without: dict[str, Stats]
    stats_with: dict[str, Stats]
    stats_all: dict[str, Stats]
    hazard: HazardTable
    fits: dict[tuple[str, float], tuple[float, float]]
    excess: dict[str, float]
    pareto: list[an.ParetoPoint]
    comparisons: list[Comparison]
    targets: list[TargetResult] = field(default_factory=list)
    versions: dict[str, str] = field(default_factory=dict)
    scenario_records: list[RunRecord] = field(default_factory=list)
    """The load-change scenario runs (never part of :attr:`records`)."""
    scenario_checks: list[TargetResult] = field(default_factory=list)

    def runs_of(self, method: str) -> list[RunRecord]:
        """The runs of one method."""
        return [r for r in self.records if r.method == method]


def build_report_data(
    records: Sequence[RunRecord],
    config: EvaluateConfig,
    references: References,
    versions: Mapping[str, str] | None = None,
    scenario_records: Sequence[RunRecord] = (),
) -> ReportData:
    """Aggregates, hazard table, fits, Pareto points, comparisons and targets from the runs
    (``records``: the constant-payload runs), the scenario checks from ``scenario_records``."""
    records = list(records)
    methods = method_order([r.method for r in records])
    payloads = sorted({r.payload_kg for r in records})
    by_method = group_by(records, lambda r: r.method)
    samples, seed = config.bootstrap_samples, config.bootstrap_seed
    fits = an.fit_jerk_speed(records)
    pareto = an.pareto_points(records, config.caution, config.careful_caution, samples, seed)
    pairs = an.comparison_pairs(methods, config.targets)
    data = ReportData(
        records=records,
        config=config,
        references=references,
        methods=methods,
        payloads=payloads,
        unseen_payloads=[p for p in payloads if p in config.unseen_payloads_kg],
        stats_by_payload={
            k: aggregate(rs) for k, rs in group_by(records, lambda r: (r.method, r.payload_kg)).items()
        },
        stats_without={
            m: aggregate([r for r in rs if r.payload_kg == 0])
            for m, rs in by_method.items()
            if any(r.payload_kg == 0 for r in rs)
        },
        stats_with={
            m: aggregate([r for r in rs if r.payload_kg > 0])
            for m, rs in by_method.items()
            if any(r.payload_kg > 0 for r in rs)
        },
        stats_all={m: aggregate(rs) for m, rs in by_method.items()},
        hazard=hazard_table(records, config.sweep_speeds_mps),
        fits=fits,
        excess=an.excess_jerk(records, fits),
        pareto=pareto,
        comparisons=an.comparisons(records, pairs, payloads, samples, seed),
        versions=dict(versions or {}),
    )
    seen = [p for p in payloads if p not in config.unseen_payloads_kg]
    data.targets = evaluate_targets(
        config.targets, by_method, payloads, seen, samples, seed, over_budget_references(references)
    )
    if config.scenarios:
        data.scenario_records = sort_scenario_records(scenario_records)
        data.scenario_checks = scenario_checks(config, data.scenario_records, records, samples, seed)
    return data


def over_budget_references(refs: References) -> dict[str, set[float]]:
    """Reference method → the payloads where its plan (on any course) was flagged not within budget."""
    out: dict[str, set[float]] = {}
    for name, plans in ((ORACLE, refs.oracle), (ORACLE_TERRAIN, refs.terrain), (ORACLE_BLIND, refs.blind)):
        for (_, payload), plan in plans.items():
            if not plan.within_budget:
                out.setdefault(name, set()).add(payload)
    return out


def references_json(refs: References) -> dict[str, Any]:
    """The references' plans for ``results.json``."""
    out: dict[str, Any] = {
        "budget": refs.budget,
        "calibrated": refs.calibrated,
        "rule": refs.rule,
        "quantile": refs.quantile,
    }
    for name, plans in ((ORACLE, refs.oracle), (ORACLE_TERRAIN, refs.terrain), (ORACLE_BLIND, refs.blind)):
        out[name] = [{"course": c, "payload_kg": p, **asdict(plan)} for (c, p), plan in sorted(plans.items())]
    return out


# --------------------------------------------------------------------------------------------
# Flat rows (results.csv)
# --------------------------------------------------------------------------------------------


def flatten(row: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts → ``a_b`` keys; lists of dicts → ``name_<item name or index>_key``; other
    lists → ``;``-joined text."""
    out: dict[str, Any] = {}
    for key, value in row.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten(value, name + "_"))
        elif isinstance(value, list) and value and all(isinstance(v, Mapping) for v in value):
            for i, item in enumerate(value):
                tag = str(item.get("name", i))
                out.update(flatten({k: v for k, v in item.items() if k != "name"}, f"{name}_{tag}_"))
        elif isinstance(value, list):
            out[name] = ";".join(str(v) for v in value)
        else:
            out[name] = value
    return out


def rows_to_csv(rows: Sequence[Mapping[str, Any]]) -> str:
    """CSV text of the flattened rows (columns: union in first-seen order)."""
    flat = [flatten(r) for r in rows]
    columns: dict[str, None] = {}
    for f in flat:
        for k in f:
            columns.setdefault(k, None)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for f in flat:
        writer.writerow({k: ("" if v is None else v) for k, v in f.items()})
    return buf.getvalue()


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------


def load_profiles(
    root: Path, records: Sequence[RunRecord]
) -> dict[tuple[str, str, float], list[dict[str, Any]]]:
    """Speed profiles per (method, course, payload) from the runs' ``profile.json``."""
    out: dict[tuple[str, str, float], list[dict[str, Any]]] = {}
    for r in records:
        if r.raw.get("role") == "calibration":
            continue
        path = root / str(r.raw.get("run_dir", "")) / "profile.json"  # absolute run_dir: root is ignored
        if not path.is_file():
            continue
        try:
            prof = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        out.setdefault((r.method, r.course, r.payload_kg), []).append(prof)
    return out


def course_patches(courses: Sequence[str]) -> dict[str, list[tuple[str, str, float, float]]]:
    """(name, terrain, x_start, x_end) per patch of each course, from the simulator's layout."""
    from panos.sim.courses import get_course

    out = {}
    for name in courses:
        try:
            course = get_course(name)
        except KeyError:
            continue
        out[name] = [(p.name, p.terrain, p.x_start, p.x_end) for p in course.patches]
    return out


def write_report(
    out_dir: Path,
    data: ReportData,
    profiles: Mapping[tuple[str, str, float], Sequence[Mapping[str, Sequence[float]]]] | None = None,
    patches: Mapping[str, Sequence[tuple[str, str, float, float]]] | None = None,
    title: str = "PANOS closed-loop benchmark",
) -> dict[str, Path]:
    """Write ``results.json``, ``results.csv``, ``report.md``, ``targets.md`` and the plots.

    Returns:
        name -> path of every file written.
    """
    out_dir = Path(out_dir)
    # each trained hazard against the constant sweep, where the trained runs lie under out_dir
    cells = sweep_calibration(out_dir, data.records)
    rows = [r.to_json() for r in data.records]
    scenario_rows = [r.to_json() for r in data.scenario_records]
    results = {
        "runs": rows + scenario_rows,
        "hazard": hazard_json(data.hazard),
        "comparisons": [c.to_json() for c in data.comparisons],
        "references": references_json(data.references),
        "versions": data.versions,
        "sweep_calibration": sweep_calibration_json(cells),
    }
    paths = {
        "results.json": atomic_write_json(out_dir / "results.json", results),
        "results.csv": atomic_write_text(out_dir / "results.csv", rows_to_csv(rows)),
        "report.md": atomic_write_text(
            out_dir / "report.md", tables.render_markdown(data, title) + sweep_calibration_markdown(cells)
        ),
        "targets.md": atomic_write_text(
            out_dir / "targets.md",
            "# PANOS targets\n\n"
            + tables.targets_markdown(data)
            + ("\n## Scenario checks\n\n" + scenario_checks_markdown(data) if data.config.scenarios else "")
            + (
                "\n## Each model's hazard against the constant sweep\n\n" + sweep_calibration_summary(cells)
                if cells
                else ""
            ),
        ),
    }
    if profiles is None:
        profiles = load_profiles(out_dir, data.records)
    if patches is None:
        patches = course_patches(sorted({r.course for r in data.records}))
    drawings: list[tuple[str, Callable[[Path], None]]] = [
        ("hazard.png", lambda p: plots.plot_hazard(data, p)),
        ("pareto.png", lambda p: plots.plot_pareto(data, p)),
        ("speed_profiles.png", lambda p: plots.plot_speed_profiles(data, profiles, patches, p)),
    ]
    if cells:
        drawings.append(("sweep_calibration.png", lambda p: plot_sweep_calibration(cells, p)))
    if data.config.scenarios:
        if scenario_rows:
            paths["scenarios.csv"] = atomic_write_text(out_dir / "scenarios.csv", rows_to_csv(scenario_rows))
        series = load_series(out_dir, data.scenario_records)
        commands = load_scenario_profiles(out_dir, data.scenario_records)
        drawings += [
            ("scenario_payload.png", lambda p: plot_scenario_payload(data, series, p)),
            ("scenario_command.png", lambda p: plot_scenario_commands(data, commands, profiles, p)),
        ]
    for name, draw in drawings:
        draw(out_dir / name)
        paths[name] = out_dir / name
    return paths
