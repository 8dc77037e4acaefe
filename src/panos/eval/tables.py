"""Markdown of the report: Table I, falls with intervals, hazard, references, comparisons, targets."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import TYPE_CHECKING

from panos.eval.methods import NOMINAL, ORACLE, ORACLE_BLIND, ORACLE_TERRAIN, PANOS, PANOS_CAREFUL
from panos.eval.statistics import fmt_rate
from panos.hazard.intervals import wilson
from panos.metrics.stability import IMU_NAMES, improvement

if TYPE_CHECKING:
    from panos.eval.report import ReportData

BASELINES_FOR_IMPROVEMENT: tuple[str, ...] = (
    NOMINAL,
    ORACLE,
    "extero-only",
    "pca-vision",
    "panos-paper",
    ORACLE_BLIND,
    ORACLE_TERRAIN,
)


def fmt(x: float, digits: int = 2) -> str:
    """A number, ``—`` when not finite."""
    return "—" if not math.isfinite(x) else f"{x:.{digits}f}"


def pct(x: float) -> str:
    """A signed percentage, ``—`` when not finite."""
    return "—" if not math.isfinite(x) else f"{100 * x:+.1f}%"


def table(header: Sequence[str], body: Iterable[Sequence[str]]) -> str:
    """A markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in body]
    return "\n".join(lines)


def table_one(data: ReportData) -> str:
    """The paper's Table I: per-IMU mean jerk and vibration cost per method, without/with payload."""
    header = ["method"]
    for label in ("no payload", "with payload"):
        header += [f"{imu} ({label})" for imu in IMU_NAMES] + [f"mean ({label})", f"vib. cm ({label})"]
    body = []
    for m in data.methods:
        row = [m]
        for stats in (data.stats_without.get(m), data.stats_with.get(m)):
            if stats is None:
                row += ["—"] * (len(IMU_NAMES) + 2)
            else:
                row += [fmt(stats.jerk[imu]) for imu in IMU_NAMES]
                row += [fmt(stats.mean_jerk), fmt(stats.vibration_cost_cm, 3)]
        body.append(row)
    return table(header, body)


def headline_table(data: ReportData) -> str:
    """Falls (with interval), completion time, speed, jerk, slip and excess jerk per method."""
    header = ["method", "falls / runs [95 % CI]", "time s (no pl.)", "time s (pl.)", "speed m/s"]
    header += ["mean jerk", "excess jerk", "vib. cm", "slip m/s", "stall recoveries (runs)"]
    body = []
    for m in data.methods:
        s = data.stats_all[m]
        w, p = data.stats_without.get(m), data.stats_with.get(m)
        body.append(
            [
                m,
                fmt_rate(s.falls, s.n_runs),
                fmt(w.completion_time_s, 1) if w else "—",
                fmt(p.completion_time_s, 1) if p else "—",
                fmt(s.mean_speed_mps, 3),
                fmt(s.mean_jerk),
                fmt(data.excess.get(m, math.nan)),
                fmt(s.vibration_cost_cm, 3),
                fmt(s.slip_mps, 3),
                f"{s.stall_recoveries} ({s.runs_recovered})",
            ]
        )
    return table(header, body)


def per_payload_table(data: ReportData) -> str:
    """Per payload: falls/runs with interval, completion time and mean jerk of each method."""
    header = ["method"] + [
        f"{p:g} kg{' (unseen)' if p in data.unseen_payloads else ''}: falls [95 % CI] / time s / jerk"
        for p in data.payloads
    ]
    body = []
    for m in data.methods:
        row = [m]
        for p in data.payloads:
            s = data.stats_by_payload.get((m, p))
            row.append(
                "—"
                if s is None
                else f"{fmt_rate(s.falls, s.n_runs)} / {fmt(s.completion_time_s, 1)} / {fmt(s.mean_jerk)}"
            )
        body.append(row)
    return table(header, body)


def improvement_table(data: ReportData, methods: Sequence[str] = (PANOS, PANOS_CAREFUL)) -> str:
    """The paper's improvement rows: PANOS variants over each baseline, jerk and vibration."""
    header = ["method vs baseline", "jerk (no payload)", "jerk (with payload)"]
    header += ["vib. (no payload)", "vib. (with payload)", "time (with payload)"]
    body = []
    for m in methods:
        for b in BASELINES_FOR_IMPROVEMENT:
            if m not in data.stats_all or b not in data.stats_all or b == m:
                continue
            cells = []
            for key in ("mean_jerk", "vibration_cost_cm"):
                for stats in (data.stats_without, data.stats_with):
                    s_m, s_b = stats.get(m), stats.get(b)
                    cells.append(
                        pct(improvement(getattr(s_b, key), getattr(s_m, key))) if s_m and s_b else "—"
                    )
            s_m, s_b = data.stats_with.get(m), data.stats_with.get(b)
            t = improvement(s_b.completion_time_s, s_m.completion_time_s) if s_m and s_b else math.nan
            body.append([f"{m} vs {b}", *cells, pct(t)])
    return table(header, body)


def hazard_markdown(data: ReportData) -> str:
    """Per terrain × commanded speed: falls / crossings [interval] per payload (every run)."""
    terrains = sorted({k[0] for k in data.hazard})
    payloads = sorted({k[2] for k in data.hazard})
    body = []
    for terrain in terrains:
        for v in sorted({k[1] for k in data.hazard if k[0] == terrain}):
            row = [terrain, f"{v:g}"]
            for p in payloads:
                c = data.hazard.get((terrain, v, p))
                row.append(fmt_rate(c.falls, c.crossings) if c else "—")
            body.append(row)
    return table(["terrain", "command m/s", *[f"{p:g} kg" for p in payloads]], body)


def _budget_note(within: bool, fall_prob: float, budget: float) -> str:
    """Why a reference is the slowest: over budget here, or (a blind schedule, one for every
    payload) over budget at another payload although within it at this one."""
    if within:
        return ""
    return " (over budget)" if fall_prob > budget else " (slowest: over budget at another payload)"


def fall_prediction_markdown(data: ReportData) -> str:
    """Per model method × payload: its own predicted fall probability (mean over its runs of
    ``predicted_fall_prob``) against its measured falls with their Wilson interval."""
    body = []
    for method in data.methods:
        runs = data.runs_of(method)
        if not any(math.isfinite(r.predicted_fall_prob) for r in runs):
            continue
        for payload in sorted({r.payload_kg for r in runs}):
            sel = [r for r in runs if r.payload_kg == payload]
            pred = [r.predicted_fall_prob for r in sel if math.isfinite(r.predicted_fall_prob)]
            costs = [r.fall_cost_s for r in sel if math.isfinite(r.fall_cost_s)]
            k, n = sum(r.falls for r in sel), len(sel)
            lo, hi = wilson(k, n)
            mean_p = sum(pred) / len(pred) if pred else math.nan
            inside = "—" if not pred else ("yes" if lo <= mean_p <= hi else "no")
            body.append(
                [
                    method,
                    f"{payload:g}",
                    f"{100 * mean_p:.2f}%" if pred else "—",
                    fmt_rate(k, n),
                    inside,
                    fmt(sum(costs) / len(costs), 0) if costs else "—",
                ]
            )
    if not body:
        return "No run recorded `predicted_fall_prob`.\n"
    return (
        "Each model run's `predicted_fall_prob`: 1 − exp(−Σ λ·Δx) of its own hazard model along the "
        "path and speeds it drove; `fall_cost_s`: the price of a fall its targets used.\n\n"
        + table(
            [
                "method",
                "payload kg",
                "predicted falls (mean)",
                "measured falls [95 % CI]",
                "inside",
                "price s/fall",
            ],
            body,
        )
        + "\n"
    )


def references_markdown(data: ReportData) -> str:
    """The references' speeds, predicted fall probability and measured time per course × payload."""
    refs = data.references
    body = []
    over: list[str] = []
    for name, plans in ((ORACLE, refs.oracle), (ORACLE_TERRAIN, refs.terrain), (ORACLE_BLIND, refs.blind)):
        for (course, payload), plan in sorted(plans.items()):
            runs = [r for r in data.runs_of(name) if r.cell == (course, payload)]
            k = sum(r.falls for r in runs)
            done = [r.completion_time_s for r in runs if r.completed]
            measured = sum(done) / len(done) if done else math.nan
            body.append(
                [
                    name,
                    course,
                    f"{payload:g}",
                    ", ".join(f"{v:g}" for v in plan.speeds),
                    f"{100 * plan.fall_prob:.2f}%"
                    + _budget_note(plan.within_budget, plan.fall_prob, refs.budget),
                    fmt_rate(k, len(runs)),
                    fmt(plan.time_s, 1),
                    fmt(measured, 1),
                    "—" if plan.fall_cost_s is None else f"{plan.fall_cost_s:.0f} ({plan.price_status})",
                ]
            )
            if not plan.within_budget:
                over.append(f"{name} on {course} at {payload:g} kg")
    header = ["reference", "course", "payload kg", "per-patch speeds m/s", "predicted falls"]
    header += ["measured falls [95 % CI]", "predicted s", "measured s", "price of a fall s"]
    gap_rows = []
    for (course, payload), plan in sorted(refs.terrain.items()):
        blind = refs.blind.get((course, payload))
        if blind is not None:
            aware_s = data.stats_by_payload.get((ORACLE_TERRAIN, payload))
            blind_s = data.stats_by_payload.get((ORACLE_BLIND, payload))
            measured = (
                blind_s.completion_time_s - aware_s.completion_time_s if aware_s and blind_s else math.nan
            )
            gap_rows.append([course, f"{payload:g}", fmt(blind.time_s - plan.time_s, 2), fmt(measured, 2)])
    source = (
        "calibration seeds disjoint from the evaluation seeds"
        if refs.calibrated
        else "the evaluation sweep itself (no calibration seeds: scored on the seeds they were picked from)"
    )
    estimate = (
        "0/n cells taken as hazard 0"
        if refs.rule == "isotonic-mle"
        else "Jeffreys posterior "
        + ("mean" if refs.quantile is None else f"{100 * refs.quantile:g} % quantile")
        + " of each cell's hazard, pooled over the cells at least as hazardous"
    )
    warning = (
        "\n\n**Not within budget** (no schedule keeps it under the model; the slowest speed is "
        "taken): " + "; ".join(over) + "."
        if over
        else ""
    )
    return (
        f"Derived from the monotone hazard model ({refs.rule}: {estimate}) of {source}; course fall "
        f"budget {100 * refs.budget:.1f}%. Predicted falls are the model's course fall probability, "
        "measured falls those of the reference's own evaluation runs. Price of a fall: the price at "
        "which the decision rule (least time + price × expected falls, patch by patch) keeps the budget "
        "(the learned targets make the same trade per metre)."
        + warning
        + "\n\n"
        + table(header, body)
        + "\n\nCeiling of payload awareness (oracle-terrain-blind − oracle-terrain time, s):\n\n"
        + table(["course", "payload kg", "predicted", "measured (all eval runs)"], gap_rows)
    )


def comparisons_markdown(data: ReportData) -> str:
    """Paired comparisons: falls (exact McNemar) and time difference (bootstrap interval)."""
    body = []
    for c in data.comparisons:
        scope = "pooled" if c.payload_kg is None else f"{c.payload_kg:g}"
        ci = (
            f" [{c.time_diff_lo_s:+.2f}, {c.time_diff_hi_s:+.2f}]"
            if math.isfinite(c.time_diff_lo_s) and math.isfinite(c.time_diff_hi_s)
            else ""
        )
        body.append(
            [
                f"{c.a} vs {c.b}",
                scope,
                str(c.n_pairs),
                f"{fmt_rate(c.falls_a, c.n_pairs)} vs {fmt_rate(c.falls_b, c.n_pairs)}",
                f"{c.p_mcnemar:.3f}",
                (f"{c.time_diff_s:+.2f}" if math.isfinite(c.time_diff_s) else "—") + ci,
            ]
        )
    header = [
        "a vs b",
        "payload kg",
        "paired runs",
        "falls a vs b [95 % CI]",
        "McNemar p",
        "time a − b s [95 % CI]",
    ]
    return table(header, body)


def at_budget_markdown(data: ReportData) -> str:
    """Per family and payload, the fastest setting within the fall budget (matched fall rate)."""
    from panos.eval.analysis import at_budget

    best = at_budget(data.pareto, data.config.fall_budget)
    body = []
    for (family, payload), p in sorted(
        best.items(), key=lambda kv: (kv[0][0], kv[0][1] is None, kv[0][1] or 0)
    ):
        body.append(
            [
                family,
                "pooled" if payload is None else f"{payload:g}",
                p.method,
                fmt_rate(p.falls, p.n_runs),
                fmt(p.time_s, 1),
            ]
        )
    return table(["family", "payload kg", "fastest setting within budget", "falls [95 % CI]", "time s"], body)


def targets_markdown(data: ReportData) -> str:
    """Each target check, its requirement, the measurement with its interval and the verdict."""
    body = [[t.target, t.scope, t.requirement, t.measured, t.verdict] for t in data.targets]
    n_pass = sum(1 for t in data.targets if t.passed)
    n_fail = sum(1 for t in data.targets if t.passed is False)
    return (
        "## Targets\n\n"
        f"{n_pass} of {len(data.targets)} checks met, {n_fail} missed, "
        f"{len(data.targets) - n_pass - n_fail} not measurable on this benchmark.\n\n"
        + table(["target", "payloads", "requirement", "measured [95 % CI]", "result"], body)
        + "\n"
    )


def render_markdown(data: ReportData, title: str = "PANOS closed-loop benchmark") -> str:
    """The whole ``report.md``."""
    courses = sorted({r.course for r in data.records})
    n_cal = sum(1 for r in data.records if r.raw.get("role") == "calibration")
    unseen = ", ".join(f"{p:g}" for p in data.unseen_payloads)
    parts = [
        f"# {title}\n",
        f"Courses: {', '.join(courses)}; payloads (kg): {', '.join(f'{p:g}' for p in data.payloads)}"
        + (f" (never seen in training: {unseen})" if unseen else "")
        + f"; {len(data.records)} runs ({n_cal} of them the calibration sweep); fall budget "
        f"{100 * data.config.fall_budget:.1f}% per course. Fall figures: falls/runs with "
        "their Wilson 95 % interval.\n",
        "## Table I: mean jerk per IMU (m/s³) and vibration cost\n",
        "Jerk and vibration averaged over every run as driven (falls included); 'with payload' pools "
        "every payload > 0.\n",
        table_one(data),
        "\n## Falls, time, speed, slip and excess jerk\n",
        "Completion time and speed over finished runs. Excess jerk: J̄ − (a + b·v̄) against the "
        "constant-speed fit J ≈ a + b·v of the same course × payload.\n",
        headline_table(data),
        "\n## Per payload\n",
        per_payload_table(data),
        "\n## Predicted vs measured falls (each model's own hazard)\n",
        fall_prediction_markdown(data),
        "\n## Improvement of PANOS over each baseline\n",
        "(baseline − method) / baseline: positive = PANOS lower (better).\n",
        improvement_table(data),
        "\n## Hazard per crossing (every run; `hazard.png`)\n",
        hazard_markdown(data),
        "\n## Privileged references\n",
        references_markdown(data),
        "\n## At matched fall rate (`pareto.png`)\n",
        at_budget_markdown(data),
        "\n## Paired comparisons (same course, payload and seed)\n",
        comparisons_markdown(data),
        "\n" + targets_markdown(data),
        "\nPlots: `hazard.png` (falls per crossing), `pareto.png` (time against fall rate), "
        "`speed_profiles.png` (command along the course).\n",
    ]
    if data.config.scenarios:  # apart from everything above: their runs change the load on the way
        from panos.eval.scenario_report import scenarios_markdown

        parts.append("\n" + scenarios_markdown(data))
    return "\n".join(parts)
