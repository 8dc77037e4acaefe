"""The scenario section of ``report.md`` (tables) and its checks in ``targets.md``; the checks
themselves are :mod:`panos.eval.scenario_checks`, the plots :mod:`panos.eval.scenario_plots`."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from panos.eval.methods import REFERENCES
from panos.eval.records import RunRecord
from panos.eval.scenario_checks import (
    CHECK_TERRAIN,
    constant_runs,
    constant_stand_in,
    follow_time,
    median_ci,
    runs_in,
    seconds_text,
    terrain_command,
)
from panos.eval.scenarios import reference_plans, reference_schedules
from panos.eval.statistics import fmt_rate
from panos.metrics.stability import mean_of

if TYPE_CHECKING:
    from panos.eval.config import ScenarioSpec
    from panos.eval.report import ReportData


def _table(header: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    from panos.eval.tables import table

    return table(header, body)


def _f(x: float, digits: int = 2) -> str:
    return "—" if not math.isfinite(x) else f"{x:.{digits}f}"


def _summary(runs: Sequence[RunRecord], x_c: float) -> str:
    """``falls [CI] / time s / pebble command`` of a set of runs (``—`` when there are none)."""
    if not runs:
        return "—"
    time_s = mean_of([r.completion_time_s for r in runs if r.completed])
    pebble = mean_of([terrain_command(r, x_c) for r in runs])
    return f"{fmt_rate(sum(r.falls for r in runs), len(runs))} / {_f(time_s, 1)} / {_f(pebble, 3)}"


def _follow_cell(runs: Sequence[RunRecord]) -> str:
    if all(r.raw.get("payload_estimate_kg") is None for r in runs):
        return "— (no estimate)"
    values = [v for v in (follow_time(r) for r in runs) if v is not None]
    if not values:
        return "— (change not reached)"
    med, lo, hi = median_ci(values)
    ci = f" [{seconds_text(lo)}, {seconds_text(hi)}]" if not math.isnan(lo) else ""
    followed = sum(1 for v in values if math.isfinite(v))
    return f"{seconds_text(med)}{ci} ({followed}/{len(values)} followed)"


def _per_seed(runs: Sequence[RunRecord]) -> str:
    cells = []
    for r in sorted(runs, key=lambda r: r.seed):
        v = follow_time(r)
        cells.append(
            f"{r.seed}: " + ("fell before the change" if v is None else seconds_text(v).removesuffix(" s"))
        )
    return ", ".join(cells)


def scenario_label(sc: ScenarioSpec) -> str:
    """``pickup: 0 → 3 kg at x = 8 m on mixed``."""
    changes = ", ".join(f"{kg:g} kg at x = {x:g} m" for x, kg in sc.changes)
    return f"`{sc.name}`: {sc.start_kg:g} kg, then {changes}, on `{sc.course}`"


def scenarios_markdown(data: ReportData) -> str:
    """The report's section on the load-change scenarios (tables and checks)."""
    config = data.config
    parts = [
        "## Load changes on the way (scenarios; `scenario_payload.png`, `scenario_command.png`)\n",
        "Each scenario's runs change their load on the way (ramped over 0.5 s); they are apart from "
        "every table above. Time to follow: the first time after the change from which the payload "
        "estimate stays within 0.5 kg of the new mass to the end of the run (`payload_follow_s`); a run "
        "that never follows (or falls first) counts as never, one that fell before the change is left "
        "out; median with its distribution-free 95 % interval (order statistics; none below 6 runs). "
        f"Command: the mean commanded speed on the {CHECK_TERRAIN} patches after the change. Beside "
        "each method its own constant-payload runs at both masses (`panos-frozen` beside `panos`'s when "
        "it has none: the same trained run). Falls: falls/runs with the Wilson 95 % interval; time: mean "
        "over finished runs.\n",
    ]
    schedules = reference_schedules(config, data.references)
    for sc in config.scenarios:
        x_c, s_kg, n_kg = sc.change_x_m, sc.start_kg, sc.new_kg
        parts.append(f"### {scenario_label(sc)}\n")
        body = []
        for m in sc.methods:
            runs = runs_in(data.scenario_records, sc.name, m)
            stand_in = constant_stand_in(m, data.records)
            tag = "" if stand_in == m else f" ({stand_in})"
            body.append(
                [
                    m,
                    str(len(runs)),
                    fmt_rate(sum(r.falls for r in runs), len(runs)),
                    _f(mean_of([r.completion_time_s for r in runs if r.completed]), 1),
                    _follow_cell(runs) if runs else "—",
                    _f(mean_of([terrain_command(r, x_c) for r in runs]), 3),
                    _summary(constant_runs(data.records, stand_in, sc.course, s_kg), x_c) + tag,
                    _summary(constant_runs(data.records, stand_in, sc.course, n_kg), x_c) + tag,
                ]
            )
        header = ["method", "runs", "falls [95 % CI]", "time s", "time to follow: median [95 % CI]"]
        header += [f"{CHECK_TERRAIN} command m/s", f"constant {s_kg:g} kg: falls / time s / {CHECK_TERRAIN}"]
        header += [f"constant {n_kg:g} kg: falls / time s / {CHECK_TERRAIN}"]
        parts.append(_table(header, body) + "\n")
        seeds = [
            f"- `{m}`: {_per_seed(runs)}"
            for m in sc.methods
            if (runs := runs_in(data.scenario_records, sc.name, m))
            and any(r.raw.get("payload_estimate_kg") is not None for r in runs)
        ]
        if seeds:
            parts.append("Time to follow per seed (s):\n\n" + "\n".join(seeds) + "\n")
        refs = [m for m in sc.methods if m in REFERENCES]
        if refs:
            rows = []
            for m in refs:
                plans = reference_plans(data.references, m, sc.course)
                speeds = schedules.get((sc.name, m))
                within = [kg for kg in (s_kg, n_kg) if kg in plans and not plans[kg].within_budget]
                rows.append(
                    [
                        m,
                        "no plan for every mass: not run"
                        if speeds is None
                        else ", ".join(f"{v:g}" for v in speeds),
                        *(
                            ", ".join(f"{v:g}" for v in plans[kg].speeds) if kg in plans else "—"
                            for kg in (s_kg, n_kg)
                        ),
                        "yes" if not within else "no (" + ", ".join(f"{kg:g} kg" for kg in within) + ")",
                    ]
                )
            parts.append(
                "The references' scenario schedules: per patch the plan's speed for the mass carried there "
                "(the slower of both on the patch where it changes):\n\n"
                + _table(
                    [
                        "reference",
                        "per-patch speeds m/s",
                        f"plan at {s_kg:g} kg",
                        f"plan at {n_kg:g} kg",
                        "within budget",
                    ],
                    rows,
                )
                + "\n"
            )
    parts.append("### Scenario checks\n")
    parts.append(scenario_checks_markdown(data))
    return "\n".join(parts)


def scenario_checks_markdown(data: ReportData) -> str:
    """The scenario checks with their verdicts (PASS / FAIL / n/a)."""
    checks = data.scenario_checks
    n_pass = sum(1 for t in checks if t.passed)
    n_fail = sum(1 for t in checks if t.passed is False)
    body = [[t.target, t.scope, t.requirement, t.measured, t.verdict] for t in checks]
    return (
        f"{n_pass} of {len(checks)} checks met, {n_fail} missed, {len(checks) - n_pass - n_fail} not "
        "measurable on this benchmark.\n\n"
        + _table(["check", "method", "requirement", "measured [95 % CI]", "result"], body)
        + "\n"
    )


# --------------------------------------------------------------------------------------------
# Files and plots
# --------------------------------------------------------------------------------------------
