"""Report of the closed-loop benchmark: Table I, improvements, oracles, excess jerk, targets, plots.

Input: one row per simulator run (``results.json`` ``runs``): ``method``, ``course``,
``payload_kg``, ``seed`` and the simulator's ``metrics.json`` keys. The keys read here are
resolved by :func:`metric` (one place to adapt if the simulator renames a key).

Choices the issue leaves open, fixed here:

- "Without payload" is ``payload_kg == 0``; "with payload" pools every ``payload_kg > 0`` cell,
  seen in training or not; per-payload tables are given beside the pooled one.
- Jerk, vibration and slip are averaged over all runs of a method as driven, falls included (a
  fall is instability too); completion time and mean speed over the runs that finished. Falls are
  counted separately and always shown beside them.
- ``oracle`` (no runs of its own): per course × payload the fastest sweep speed that fell in none of
  the seeds; its rows are those sweep runs relabelled. If every speed fell somewhere, the slowest.
- ``oracle-terrain`` schedule: per patch, the fastest sweep speed at which every seed that *reached*
  the patch crossed it, with at least one seed reaching it (a seed that fell on an earlier patch
  says nothing about this one); the slowest sweep speed where none qualifies.
- Excess jerk: per course × payload, ``J ≈ a + b·v`` is fitted by least squares on the sweep runs
  that did not fall (the curve of stable walking), ``v`` the run's measured mean speed; a method's
  excess is ``J̄_method − (a + b·v̄_method)`` over the same cell, then averaged over cells.
"""

from __future__ import annotations

import csv
import io
import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from panos.config import atomic_write_bytes, atomic_write_text
from panos.metrics.stability import IMU_NAMES, improvement, mean_of

Row = dict[str, Any]

#: Method names with a fixed meaning in the report.
ORACLE = "oracle"
ORACLE_TERRAIN = "oracle-terrain"
NOMINAL = "constant:1.0"
PANOS = "panos"
PANOS_CAREFUL = "panos-careful"
BASELINES_FOR_IMPROVEMENT: tuple[str, ...] = (
    NOMINAL,
    ORACLE,
    "extero-only",
    "pca-vision",
    "panos-paper",
    ORACLE_TERRAIN,
)

#: Simulator metric names, with the aliases accepted for each (first present wins).
METRIC_KEYS: dict[str, tuple[str, ...]] = {
    "falls": ("falls", "fell"),
    "completed": ("completed", "finished"),
    "completion_time_s": ("completion_time_s", "time_s"),
    "mean_speed_mps": ("mean_speed_mps", "mean_speed"),
    "mean_jerk": ("mean_jerk", "jerk_mean"),
    "vibration_cost_cm": ("vibration_cost_cm", "vibration_cm"),
    "slip_mps": ("mean_slip_mps", "slip_mps", "slip_mean", "mean_slip"),
}


def _num(value: Any) -> float:
    """A metric value as float; None/unparsable become NaN, booleans 0/1."""
    if value is None:
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def metric(row: Mapping[str, Any], name: str) -> float:
    """One scalar metric of a run (NaN when absent), see :data:`METRIC_KEYS`.

    ``jerk_<IMU>`` names read ``row["jerk"][IMU]`` or a flattened ``jerk_<IMU>`` key; ``mean_jerk``
    falls back to the mean over the five IMUs.
    """
    if name.startswith("jerk_"):
        imu = name[len("jerk_") :]
        jerk = row.get("jerk")
        if isinstance(jerk, Mapping) and imu in jerk:
            return _num(jerk[imu])
        return _num(row.get(name))
    for key in METRIC_KEYS.get(name, (name,)):
        if key in row:
            return _num(row[key])
    if name == "mean_jerk":
        return mean_of([metric(row, f"jerk_{imu}") for imu in IMU_NAMES])
    if name == "completed":
        return 1.0 - min(1.0, metric(row, "falls")) if "fell" in row or "falls" in row else math.nan
    return math.nan


def falls_of(row: Mapping[str, Any]) -> int:
    """Number of falls of one run (a run ends at its first fall in this simulator: 0 or 1)."""
    value = metric(row, "falls")
    return int(value) if math.isfinite(value) else 0


def per_patch(row: Mapping[str, Any]) -> list[Mapping[str, Any]]:
    """The run's ``per_patch`` list (empty when absent)."""
    value = row.get("per_patch")
    return list(value) if isinstance(value, list) else []


# --------------------------------------------------------------------------------------------
# Grouping and aggregates
# --------------------------------------------------------------------------------------------


def cell_key(row: Mapping[str, Any]) -> tuple[str, float]:
    """(course, payload) of a run."""
    return str(row["course"]), float(row["payload_kg"])


def constant_method(speed: float) -> str:
    """Canonical name of a constant-speed method: ``constant:1.0``, ``constant:0.45``."""
    text = f"{float(speed):.3f}".rstrip("0")
    return f"constant:{text}0" if text.endswith(".") else f"constant:{text}"


def constant_speed(method: str) -> float | None:
    """The speed of a ``constant:V`` method name, None for any other method."""
    if not method.startswith("constant:"):
        return None
    try:
        return float(method.split(":", 1)[1])
    except ValueError:
        return None


@dataclass(frozen=True)
class Stats:
    """Aggregates of one method over a set of runs (see the module docstring for what is averaged)."""

    n_runs: int
    falls: int
    n_completed: int
    completion_time_s: float
    mean_speed_mps: float
    jerk: dict[str, float]
    mean_jerk: float
    vibration_cost_cm: float
    slip_mps: float


def aggregate(rows: Sequence[Mapping[str, Any]]) -> Stats:
    """Aggregate runs of one method."""
    done = [r for r in rows if falls_of(r) == 0 and metric(r, "completed") != 0.0]
    return Stats(
        n_runs=len(rows),
        falls=sum(falls_of(r) for r in rows),
        n_completed=len(done),
        completion_time_s=mean_of([metric(r, "completion_time_s") for r in done]),
        mean_speed_mps=mean_of([metric(r, "mean_speed_mps") for r in done]),
        jerk={imu: mean_of([metric(r, f"jerk_{imu}") for r in rows]) for imu in IMU_NAMES},
        mean_jerk=mean_of([metric(r, "mean_jerk") for r in rows]),
        vibration_cost_cm=mean_of([metric(r, "vibration_cost_cm") for r in rows]),
        slip_mps=mean_of([metric(r, "slip_mps") for r in rows]),
    )


def group_by(rows: Iterable[Row], key: Callable[[Row], Any]) -> dict[Any, list[Row]]:
    """Rows grouped by ``key`` (insertion order kept)."""
    out: dict[Any, list[Row]] = defaultdict(list)
    for r in rows:
        out[key(r)].append(r)
    return dict(out)


# --------------------------------------------------------------------------------------------
# Oracles (derived from the constant sweep)
# --------------------------------------------------------------------------------------------


def sweep_rows(rows: Iterable[Row]) -> list[Row]:
    """The constant-speed runs."""
    return [r for r in rows if constant_speed(str(r["method"])) is not None]


def derive_oracle_speeds(rows: Iterable[Row]) -> dict[tuple[str, float], float]:
    """Per (course, payload): the fastest constant speed that fell in none of its seeds.

    Falls back to the slowest swept speed when every speed fell at least once.
    """
    by_cell: dict[tuple[str, float], dict[float, list[Row]]] = defaultdict(lambda: defaultdict(list))
    for r in sweep_rows(rows):
        speed = constant_speed(str(r["method"]))
        assert speed is not None
        by_cell[cell_key(r)][speed].append(r)
    out: dict[tuple[str, float], float] = {}
    for cell, speeds in by_cell.items():
        safe = [v for v, runs in speeds.items() if all(falls_of(r) == 0 for r in runs)]
        out[cell] = max(safe) if safe else min(speeds)
    return out


def oracle_rows(rows: Sequence[Row]) -> list[Row]:
    """Rows of the ``oracle`` method: the sweep runs at each cell's oracle speed, relabelled."""
    speeds = derive_oracle_speeds(rows)
    out = []
    for r in sweep_rows(rows):
        v = constant_speed(str(r["method"]))
        if v is not None and speeds.get(cell_key(r)) == v:
            out.append({**r, "method": ORACLE, "source_method": r["method"], "oracle_speed_mps": v})
    return out


def derive_terrain_schedules(rows: Iterable[Row]) -> dict[tuple[str, float], list[float]]:
    """Per (course, payload): per patch, the fastest swept speed that crossed it safely.

    A seed *reached* patch k when it crossed it or fell on it (the first patch it did not cross);
    speed v qualifies for patch k when at least one seed reached k at v and every seed that
    reached it crossed it. A patch no speed qualifies for gets the slowest swept speed.
    """
    by_cell: dict[tuple[str, float], dict[float, list[Row]]] = defaultdict(lambda: defaultdict(list))
    for r in sweep_rows(rows):
        speed = constant_speed(str(r["method"]))
        assert speed is not None
        by_cell[cell_key(r)][speed].append(r)
    out: dict[tuple[str, float], list[float]] = {}
    for cell, speeds in by_cell.items():
        n_patches = max((len(per_patch(r)) for runs in speeds.values() for r in runs), default=0)
        schedule = []
        for k in range(n_patches):
            ok = []
            for v, runs in speeds.items():
                reached = crossed = 0
                for r in runs:
                    patches = per_patch(r)
                    flags = [bool(p.get("crossed")) for p in patches]
                    first_miss = next((i for i, f in enumerate(flags) if not f), len(flags))
                    if k < len(flags) and (flags[k] or k == first_miss):
                        reached += 1
                        crossed += int(flags[k])
                if reached and crossed == reached:
                    ok.append(v)
            schedule.append(max(ok) if ok else min(speeds))
        out[cell] = schedule
    return out


def schedule_spec(speeds: Sequence[float]) -> str:
    """The simulator's ``schedule:V1,V2,…`` controller string for per-patch speeds."""
    return "schedule:" + ",".join(f"{v:g}" for v in speeds)


# --------------------------------------------------------------------------------------------
# Excess jerk over the constant-speed curve
# --------------------------------------------------------------------------------------------


def fit_jerk_speed(rows: Iterable[Row]) -> dict[tuple[str, float], tuple[float, float]]:
    """Per (course, payload): least-squares ``(a, b)`` of ``J ≈ a + b·v`` on non-falling sweep runs.

    Uses every sweep run when fewer than two distinct speeds did not fall; cells with fewer than
    two distinct speeds at all are left out.
    """
    by_cell = group_by(sweep_rows(rows), cell_key)
    out: dict[tuple[str, float], tuple[float, float]] = {}
    for cell, runs in by_cell.items():
        stable = [r for r in runs if falls_of(r) == 0]
        for candidate in (stable, runs):
            pts = [(metric(r, "mean_speed_mps"), metric(r, "mean_jerk")) for r in candidate]
            pts = [(v, j) for v, j in pts if math.isfinite(v) and math.isfinite(j)]
            if len({round(v, 6) for v, _ in pts}) >= 2:
                v_arr, j_arr = np.array(pts).T
                b, a = np.polyfit(v_arr, j_arr, 1)
                out[cell] = (float(a), float(b))
                break
    return out


def excess_jerk(
    rows: Sequence[Row], fits: Mapping[tuple[str, float], tuple[float, float]]
) -> dict[str, float]:
    """Per method: mean over cells of ``J̄_method − (a + b·v̄_method)``."""
    per_method: dict[str, list[float]] = defaultdict(list)
    for (method, course, payload), runs in group_by(
        rows, lambda r: (str(r["method"]), str(r["course"]), float(r["payload_kg"]))
    ).items():
        fit = fits.get((course, payload))
        if fit is None:
            continue
        jerk = mean_of([metric(r, "mean_jerk") for r in runs])
        speed = mean_of([metric(r, "mean_speed_mps") for r in runs])
        if math.isfinite(jerk) and math.isfinite(speed):
            per_method[method].append(jerk - (fit[0] + fit[1] * speed))
    return {m: mean_of(v) for m, v in per_method.items()}


# --------------------------------------------------------------------------------------------
# Targets (issue #5)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class TargetCheck:
    """One target with its measured value."""

    name: str
    requirement: str
    measured: str
    passed: bool | None  # None: could not be measured (a method or cell missing)


@dataclass
class ReportData:
    """Everything the report renders, computed once from the rows."""

    rows: list[Row]
    methods: list[str]
    payloads: list[float]
    unseen_payloads: list[float]
    stats_by_payload: dict[tuple[str, float], Stats]
    stats_without: dict[str, Stats]
    stats_with: dict[str, Stats]
    stats_all: dict[str, Stats]
    oracle_speeds: dict[tuple[str, float], float]
    schedules: dict[tuple[str, float], list[float]]
    fits: dict[tuple[str, float], tuple[float, float]]
    excess: dict[str, float]
    targets: list[TargetCheck] = field(default_factory=list)


def _ratio(a: float, b: float) -> float:
    return a / b if math.isfinite(a) and math.isfinite(b) and b > 0 else math.nan


def _fmt(x: float, digits: int = 2) -> str:
    return "—" if not math.isfinite(x) else f"{x:.{digits}f}"


def _pct(x: float) -> str:
    return "—" if not math.isfinite(x) else f"{100 * x:+.1f}%"


def check_targets(data: ReportData) -> list[TargetCheck]:
    """The issue's targets, each PASS/FAIL with the measured figures (None when not measurable)."""
    checks: list[TargetCheck] = []
    by_pl = data.stats_by_payload
    for method in (PANOS, PANOS_CAREFUL):
        runs = [r for r in data.rows if r["method"] == method]
        falls = sum(falls_of(r) for r in runs)
        checks.append(
            TargetCheck(
                f"{method}: no falls",
                "0 falls in every run",
                f"{falls} falls in {len(runs)} runs",
                (falls == 0) if runs else None,
            )
        )
    for payload in (p for p in data.payloads if p > 0):
        tag = f"{payload:g} kg" + (" (unseen)" if payload in data.unseen_payloads else "")
        p, o, ot = (by_pl.get((m, payload)) for m in (PANOS, ORACLE, ORACLE_TERRAIN))
        r_o = _ratio(p.completion_time_s, o.completion_time_s) if p and o else math.nan
        r_ot = _ratio(p.completion_time_s, ot.completion_time_s) if p and ot else math.nan
        checks.append(
            TargetCheck(
                f"panos time vs oracle, {tag}",
                "≤ 0.85 × oracle's mean completion time",
                f"{_fmt(r_o, 3)} × ({_fmt(p.completion_time_s if p else math.nan, 1)} s vs "
                f"{_fmt(o.completion_time_s if o else math.nan, 1)} s)",
                (r_o <= 0.85) if math.isfinite(r_o) else None,
            )
        )
        checks.append(
            TargetCheck(
                f"panos time vs oracle-terrain, {tag}",
                "≤ 1.1 × oracle-terrain's mean completion time",
                f"{_fmt(r_ot, 3)} × ({_fmt(ot.completion_time_s if ot else math.nan, 1)} s)",
                (r_ot <= 1.1) if math.isfinite(r_ot) else None,
            )
        )
    for label, stats, need in (
        ("without payload", data.stats_without, 0.45),
        ("with payload", data.stats_with, 0.55),
    ):
        c, n, o = stats.get(PANOS_CAREFUL), stats.get(NOMINAL), stats.get(ORACLE)
        imp = improvement(n.mean_jerk, c.mean_jerk) if c and n else math.nan
        r_time = _ratio(c.completion_time_s, o.completion_time_s) if c and o else math.nan
        passed = (imp >= need and r_time <= 1.3) if math.isfinite(imp) and math.isfinite(r_time) else None
        checks.append(
            TargetCheck(
                f"panos-careful jerk vs constant:1.0, {label}",
                f"mean five-IMU jerk ≥ {100 * need:.0f}% lower, in ≤ 1.3 × oracle's time",
                f"{_pct(imp)} lower jerk, {_fmt(r_time, 3)} × oracle's time",
                passed,
            )
        )
    for payload in data.unseen_payloads:
        p = by_pl.get((PANOS, payload))
        for base in ("extero-only", "pca-vision"):
            b = by_pl.get((base, payload))
            if not p or not b:
                checks.append(TargetCheck(f"unseen {payload:g} kg: panos vs {base}", "", "not run", None))
                continue
            shorter = 1.0 - _ratio(p.completion_time_s, b.completion_time_s)
            ok = p.falls < b.falls or (p.falls == b.falls and math.isfinite(shorter) and shorter >= 0.10)
            checks.append(
                TargetCheck(
                    f"unseen {payload:g} kg: panos vs {base}",
                    "fewer falls, or equal falls and ≥ 10% shorter completion time",
                    f"falls {p.falls} vs {b.falls}; completion time {_pct(-shorter)} vs {base} "
                    "(negative = shorter)",
                    ok,
                )
            )
    return checks


# --------------------------------------------------------------------------------------------
# Assembly and rendering
# --------------------------------------------------------------------------------------------


def _method_order(methods: Iterable[str]) -> list[str]:
    """Constants by speed first, then the paper's baselines, the oracles and PANOS variants."""
    fixed = [ORACLE, ORACLE_TERRAIN, "extero-only", "pca-vision", "panos-paper", PANOS, PANOS_CAREFUL]
    ms = set(methods)
    consts = sorted((m for m in ms if constant_speed(m) is not None), key=lambda m: constant_speed(m) or 0.0)
    rest = sorted(m for m in ms if m not in fixed and m not in consts)
    return consts + [m for m in fixed if m in ms] + rest


def build_report_data(
    rows: Sequence[Row], unseen_payloads: Sequence[float] = (), add_oracle: bool = True
) -> ReportData:
    """Derive oracles, aggregates, fits and targets from the run rows.

    Args:
        rows: one per simulator run (without the derived ``oracle`` rows).
        unseen_payloads: evaluation payloads never seen in training.
        add_oracle: append the derived ``oracle`` rows (from the sweep) to the rows.
    """
    all_rows = [dict(r) for r in rows if r.get("method") != ORACLE]
    if add_oracle:
        all_rows += oracle_rows(all_rows)
    methods = _method_order({str(r["method"]) for r in all_rows})
    payloads = sorted({float(r["payload_kg"]) for r in all_rows})
    by_method = group_by(all_rows, lambda r: str(r["method"]))
    stats_by_payload = {
        (m, p): aggregate(runs)
        for (m, p), runs in group_by(all_rows, lambda r: (str(r["method"]), float(r["payload_kg"]))).items()
    }
    stats_without = {
        m: aggregate([r for r in runs if float(r["payload_kg"]) == 0])
        for m, runs in by_method.items()
        if any(float(r["payload_kg"]) == 0 for r in runs)
    }
    stats_with = {
        m: aggregate([r for r in runs if float(r["payload_kg"]) > 0])
        for m, runs in by_method.items()
        if any(float(r["payload_kg"]) > 0 for r in runs)
    }
    fits = fit_jerk_speed(all_rows)
    data = ReportData(
        rows=all_rows,
        methods=methods,
        payloads=payloads,
        unseen_payloads=sorted(float(p) for p in unseen_payloads),
        stats_by_payload=stats_by_payload,
        stats_without=stats_without,
        stats_with=stats_with,
        stats_all={m: aggregate(runs) for m, runs in by_method.items()},
        oracle_speeds=derive_oracle_speeds(all_rows),
        schedules=derive_terrain_schedules(all_rows),
        fits=fits,
        excess=excess_jerk(all_rows, fits),
    )
    data.targets = check_targets(data)
    return data


def _table(header: Sequence[str], body: Iterable[Sequence[str]]) -> str:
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
                row += [_fmt(stats.jerk[imu]) for imu in IMU_NAMES]
                row += [_fmt(stats.mean_jerk), _fmt(stats.vibration_cost_cm, 3)]
        body.append(row)
    return _table(header, body)


def headline_table(data: ReportData) -> str:
    """Falls, completion time, mean speed, jerk, slip and excess jerk per method (all cells)."""
    header = [
        "method",
        "runs",
        "falls",
        "time s (no pl.)",
        "time s (pl.)",
        "speed m/s",
        "mean jerk",
        "excess jerk",
        "vib. cm",
        "slip m/s",
    ]
    body = []
    for m in data.methods:
        s = data.stats_all[m]
        w, p = data.stats_without.get(m), data.stats_with.get(m)
        body.append(
            [
                m,
                str(s.n_runs),
                str(s.falls),
                _fmt(w.completion_time_s, 1) if w else "—",
                _fmt(p.completion_time_s, 1) if p else "—",
                _fmt(s.mean_speed_mps, 3),
                _fmt(s.mean_jerk),
                _fmt(data.excess.get(m, math.nan)),
                _fmt(s.vibration_cost_cm, 3),
                _fmt(s.slip_mps, 3),
            ]
        )
    return _table(header, body)


def per_payload_table(data: ReportData) -> str:
    """Per payload: falls/runs, completion time, speed and mean jerk of each method."""
    header = ["method"] + [
        f"{p:g} kg{' (unseen)' if p in data.unseen_payloads else ''}: falls / time s / jerk"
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
                else f"{s.falls}/{s.n_runs} / {_fmt(s.completion_time_s, 1)} / {_fmt(s.mean_jerk)}"
            )
        body.append(row)
    return _table(header, body)


def improvement_table(data: ReportData, methods: Sequence[str] = (PANOS, PANOS_CAREFUL)) -> str:
    """Improvement of PANOS variants over each baseline: mean jerk and vibration, without/with."""
    header = [
        "method vs baseline",
        "jerk (no payload)",
        "jerk (with payload)",
        "vib. (no payload)",
        "vib. (with payload)",
        "time (with payload)",
    ]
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
                        _pct(improvement(getattr(s_b, key), getattr(s_m, key))) if s_m and s_b else "—"
                    )
            s_m, s_b = data.stats_with.get(m), data.stats_with.get(b)
            t = improvement(s_b.completion_time_s, s_m.completion_time_s) if s_m and s_b else math.nan
            body.append([f"{m} vs {b}", cells[0], cells[1], cells[2], cells[3], _pct(t)])
    return _table(header, body)


def oracle_table(data: ReportData) -> str:
    """The derived oracle speed and terrain schedule per course × payload."""
    body = []
    for cell in sorted(set(data.oracle_speeds) | set(data.schedules)):
        v = data.oracle_speeds.get(cell, math.nan)
        sched = data.schedules.get(cell, [])
        body.append([cell[0], f"{cell[1]:g}", _fmt(v), ", ".join(f"{x:g}" for x in sched) or "—"])
    return _table(["course", "payload kg", "oracle speed m/s", "oracle-terrain per-patch speeds m/s"], body)


def targets_markdown(data: ReportData) -> str:
    """The targets section: each target, its requirement, the measurement and PASS/FAIL."""
    body = [
        [t.name, t.requirement, t.measured, "PASS" if t.passed else ("n/a" if t.passed is None else "FAIL")]
        for t in data.targets
    ]
    n_pass = sum(1 for t in data.targets if t.passed)
    return (
        "## Targets (issue #5)\n\n"
        f"{n_pass} of {len(data.targets)} targets met on this benchmark.\n\n"
        + _table(["target", "requirement", "measured", "result"], body)
        + "\n"
    )


def render_markdown(data: ReportData, title: str = "PANOS closed-loop benchmark") -> str:
    """The whole ``report.md``."""
    n_seeds = len({r["seed"] for r in data.rows})
    courses = sorted({str(r["course"]) for r in data.rows})
    parts = [
        f"# {title}\n",
        f"Courses: {', '.join(courses)}; payloads (kg): {', '.join(f'{p:g}' for p in data.payloads)}"
        + (
            f" (never seen in training: {', '.join(f'{p:g}' for p in data.unseen_payloads)})"
            if data.unseen_payloads
            else ""
        )
        + f"; {n_seeds} seeds; {len(data.rows)} runs.\n",
        "## Table I: mean jerk per IMU (m/s³) and vibration cost\n",
        "Jerk and vibration averaged over every run as driven (falls included); 'with payload' pools "
        "every payload > 0.\n",
        table_one(data),
        "\n## Falls, time, speed, slip and excess jerk\n",
        "Completion time and speed over finished runs. Excess jerk: J̄ − (a + b·v̄) against the "
        "constant-speed fit J ≈ a + b·v of the same course × payload (lower = smoother than merely "
        "walking slower).\n",
        headline_table(data),
        "\n## Per payload\n",
        per_payload_table(data),
        "\n## Improvement of PANOS over each baseline\n",
        "(baseline − method) / baseline: positive = PANOS lower (better).\n",
        improvement_table(data),
        "\n## Oracles derived from the constant sweep\n",
        oracle_table(data),
        "\n" + targets_markdown(data),
        "\nPlots: `pareto.png` (speed–stability), `speed_profiles.png` (command along the course).\n",
    ]
    return "\n".join(parts)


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
# Plots
# --------------------------------------------------------------------------------------------

#: Shading per terrain in the speed-profile plot.
TERRAIN_COLOURS: dict[str, str] = {
    "concrete": "#d9d9d9",
    "grass": "#b7e1a1",
    "gravel": "#e6d3a3",
    "pebble": "#c9b79c",
}


def _figure_bytes(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def plot_pareto(data: ReportData, path: Path) -> None:
    """Mean jerk against completion time, one point per method, the constant sweep as a curve.

    One panel per payload; methods that fell carry their fall count.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = max(1, len(data.payloads))
    fig, axes = plt.subplots(1, n, figsize=(5.2 * n, 4.4), squeeze=False)
    for ax, payload in zip(axes[0], data.payloads, strict=False):
        sweep = sorted(
            (constant_speed(m) or 0.0, s)
            for (m, p), s in data.stats_by_payload.items()
            if p == payload and constant_speed(m) is not None
        )
        if sweep:
            ax.plot(
                [s.completion_time_s for _, s in sweep],
                [s.mean_jerk for _, s in sweep],
                "-o",
                color="0.5",
                label="constant sweep",
                zorder=1,
            )
            for v, s in sweep:
                label = f"{v:g}" + (f" ({s.falls}F)" if s.falls else "")
                ax.annotate(label, (s.completion_time_s, s.mean_jerk), fontsize=7, color="0.35")
        for m in data.methods:
            if constant_speed(m) is not None:
                continue
            point = data.stats_by_payload.get((m, payload))
            if point is None:
                continue
            ax.scatter([point.completion_time_s], [point.mean_jerk], s=40, zorder=2, label=m)
            if point.falls:
                ax.annotate(f"{point.falls}F", (point.completion_time_s, point.mean_jerk), fontsize=7)
        unseen = " (unseen)" if payload in data.unseen_payloads else ""
        ax.set_title(f"payload {payload:g} kg{unseen}")
        ax.set_xlabel("mean completion time (s)")
        ax.set_ylabel("mean five-IMU jerk (m/s³)")
        ax.grid(alpha=0.3)
    axes[0][-1].legend(fontsize=7, loc="best")
    fig.suptitle("Speed–stability trade-off (lower-left is better)")
    atomic_write_bytes(path, _figure_bytes(fig))
    plt.close(fig)


def _binned_profile(profiles: Sequence[Mapping[str, Sequence[float]]], edges: np.ndarray) -> np.ndarray:
    """Mean command per x bin over several runs' profiles (NaN where no run has samples)."""
    sums = np.zeros(len(edges) - 1)
    counts = np.zeros(len(edges) - 1)
    for prof in profiles:
        x = np.asarray(prof.get("x_m", []), dtype=float)
        v = np.asarray(prof.get("command_mps", []), dtype=float)
        if x.size == 0 or x.size != v.size:
            continue
        idx = np.digitize(x, edges) - 1
        ok = (idx >= 0) & (idx < len(sums)) & np.isfinite(v)
        np.add.at(sums, idx[ok], v[ok])
        np.add.at(counts, idx[ok], 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def plot_speed_profiles(
    data: ReportData,
    profiles: Mapping[tuple[str, str, float], Sequence[Mapping[str, Sequence[float]]]],
    patches: Mapping[str, Sequence[tuple[str, str, float, float]]],
    path: Path,
    skip_sweep: bool = True,
) -> None:
    """Command against x per method, one panel per payload (and course), patches shaded.

    Args:
        data: the report data (methods and payloads).
        profiles: (method, course, payload) -> list of ``{"x_m": [...], "command_mps": [...]}``.
        patches: course -> (name, terrain, x_start, x_end) per patch.
        path: the PNG to write.
        skip_sweep: draw only ``constant:1.0`` of the sweep (the others are flat lines).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    courses = sorted({c for _, c, _ in profiles}) or sorted(patches)
    n_rows, n_cols = max(1, len(data.payloads)), max(1, len(courses))
    fig, axes = plt.subplots(n_rows, n_cols, figsize=(8 * n_cols, 3.2 * n_rows), squeeze=False)
    for i, payload in enumerate(data.payloads):
        for j, course in enumerate(courses):
            ax = axes[i][j]
            segs = list(patches.get(course, ()))
            x_hi = max((s[3] for s in segs), default=30.0)
            for name, terrain, x0, x1 in segs:
                ax.axvspan(x0, x1, color=TERRAIN_COLOURS.get(terrain, "#eeeeee"), alpha=0.6, lw=0)
                ax.text(
                    (x0 + x1) / 2,
                    1.0,
                    name,
                    transform=ax.get_xaxis_transform(),
                    ha="center",
                    va="bottom",
                    fontsize=7,
                )
            edges = np.linspace(min(0.0, -2.0), x_hi, int((x_hi + 2.0) / 0.25) + 1)
            centres = (edges[1:] + edges[:-1]) / 2
            for m in data.methods:
                if skip_sweep and constant_speed(m) is not None and m != NOMINAL:
                    continue
                runs = profiles.get((m, course, payload))
                if not runs:
                    continue
                ax.plot(centres, _binned_profile(runs, edges), label=m, lw=1.3)
            unseen = " (unseen)" if payload in data.unseen_payloads else ""
            ax.set_title(f"{course}, payload {payload:g} kg{unseen}", pad=12)
            ax.set_xlabel("x along the course (m)")
            ax.set_ylabel("command (m/s)")
            ax.set_xlim(edges[0], x_hi)
            ax.grid(alpha=0.3)
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    atomic_write_bytes(path, _figure_bytes(fig))
    plt.close(fig)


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
    from panos.config import atomic_write_json

    out_dir = Path(out_dir)
    paths = {
        "results.json": atomic_write_json(out_dir / "results.json", {"runs": data.rows}),
        "results.csv": atomic_write_text(out_dir / "results.csv", rows_to_csv(data.rows)),
        "report.md": atomic_write_text(out_dir / "report.md", render_markdown(data, title)),
        "targets.md": atomic_write_text(
            out_dir / "targets.md", "# PANOS targets\n\n" + targets_markdown(data)
        ),
    }
    plot_pareto(data, out_dir / "pareto.png")
    paths["pareto.png"] = out_dir / "pareto.png"
    plot_speed_profiles(data, profiles or {}, patches or {}, out_dir / "speed_profiles.png")
    paths["speed_profiles.png"] = out_dir / "speed_profiles.png"
    return paths
