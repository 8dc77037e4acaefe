"""``panos metrics compare``: a method's stability improvements over baselines, from a results table.

The table (CSV) has one row per trial (or per method and payload) with the per-IMU mean jerk (m/s³)
and the vibration cost (cm), the layout of the paper's Table I::

    method,payload_kg,FR,FL,HR,HL,HC,vibration_cost_cm

or the layout ``panos metrics trial --out`` writes (any IMU names, then ``vibration_cost_cm``,
``jerk_mean``, ``duration_s``, ``distance_m``, ``mean_speed_m_s``, ``bag``). The mean jerk of a row is
the mean of the five paper IMU columns when all five are there, else its ``jerk_mean`` column.

Rules for the cells (stated in ``--help`` and the README):

- rows of the same method and payload are trials: they are **averaged** (per-IMU means, then the mean
  over IMUs; the vibration cost likewise), and the output gives their count and spread (sample std of
  the trials' mean jerk);
- a row repeating another's ``bag`` for the same method and payload is a duplicate: **refused**, naming
  both lines (a table without a ``bag`` column cannot tell a duplicate from a trial);
- an empty, NaN, infinite or negative number in any figure (payload, jerk, vibration) is **refused**,
  naming the line and the column: a missing IMU would silently change the five-IMU mean.

For every other method (the baseline) and payload both share, the output gives
``jerk_improvement`` = improvement of the mean jerk over the five IMUs (README.md, "Metrics":
``(J̄_baseline − J̄_method) / J̄_baseline`` with ``J̄`` the mean of the five per-IMU figures) and
``vibration_improvement`` = the same for the vibration cost.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from panos.metrics.stability import IMU_NAMES, improvement, mean_jerk

REQUIRED_COLUMNS: tuple[str, ...] = ("method", "payload_kg", *IMU_NAMES, "vibration_cost_cm")
#: Columns every table needs; the jerk comes from the five IMU columns or from ``jerk_mean``.
BASE_COLUMNS: tuple[str, ...] = ("method", "payload_kg", "vibration_cost_cm")
OUTPUT_KEYS: tuple[str, ...] = (
    "baseline",
    "payload_kg",
    "jerk_improvement",
    "vibration_improvement",
    "method_trials",
    "baseline_trials",
    "method_jerk_mean",
    "method_jerk_std",
    "baseline_jerk_mean",
    "baseline_jerk_std",
    "method_vibration_cost_cm",
    "baseline_vibration_cost_cm",
)
#: Rule text shown by ``--help`` and in the README.
CELL_RULES = (
    "Rows of one method and payload are trials and are averaged (count and spread reported); "
    "a row repeating another's bag for the same method and payload is refused as a duplicate; "
    "empty, NaN, infinite or negative figures are refused with their line and column."
)


class CompareError(ValueError):
    """A table that cannot be compared (missing columns, unknown method, bad numbers)."""


def _float(value: str, column: str, line: int) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        what = "empty" if not str(value).strip() else "not a number"
        raise CompareError(f"line {line}: column {column!r} is {what}: {value!r}") from None
    if not math.isfinite(number):
        raise CompareError(f"line {line}: column {column!r} is {value!r}; figures must be finite (refused)")
    if number < 0:
        raise CompareError(
            f"line {line}: column {column!r} is negative ({value}); jerk, vibration and payload are >= 0"
        )
    return number


def read_table(text: str) -> list[dict[str, Any]]:
    """Parse the CSV text into rows with ``method`` (str), float figures, ``jerk`` and ``line``.

    Raises:
        CompareError: a missing column, a bad number or a duplicate row (module doc).
    """
    reader = csv.DictReader(io.StringIO(text))
    header = [h.strip() for h in (reader.fieldnames or [])]
    has_imus = all(c in header for c in IMU_NAMES)
    missing = [c for c in BASE_COLUMNS if c not in header]
    if not has_imus and "jerk_mean" not in header:
        missing += [c for c in IMU_NAMES if c not in header]
    if missing:
        raise CompareError(
            f"missing column(s) {', '.join(missing)}; the table needs {', '.join(REQUIRED_COLUMNS)} "
            f"(or jerk_mean instead of the five IMU columns) (has: {', '.join(header) or 'none'})"
        )
    jerk_cols = list(IMU_NAMES) if has_imus else ["jerk_mean"]
    rows = []
    seen: dict[tuple[str, float, str], int] = {}
    for line, raw in enumerate(reader, start=2):
        row = {(k or "").strip(): (v or "").strip() for k, v in raw.items() if k is not None}
        if not row.get("method"):
            continue
        parsed: dict[str, Any] = {"method": row["method"], "line": line}
        for col in ("payload_kg", *jerk_cols, "vibration_cost_cm"):
            parsed[col] = _float(row.get(col, ""), col, line)
        parsed["jerk"] = mean_jerk({n: parsed[n] for n in IMU_NAMES}) if has_imus else parsed["jerk_mean"]
        bag = row.get("bag", "")
        if bag:
            key = (parsed["method"], round(parsed["payload_kg"], 6), bag)
            if key in seen:
                raise CompareError(
                    f"line {line} repeats line {seen[key]} (method {parsed['method']!r}, payload "
                    f"{parsed['payload_kg']:g} kg, bag {bag!r}): duplicate trial refused; delete one of them"
                )
            seen[key] = line
        parsed["bag"] = bag
        rows.append(parsed)
    return rows


def _key(payload: float) -> float:
    return round(float(payload), 6)  # 6.8 written as 6.80 is the same payload


def _group(rows: list[dict[str, Any]]) -> dict[tuple[str, float], dict[str, Any]]:
    """Trials averaged per (method, payload): mean jerk and vibration, count, spread."""
    groups: dict[tuple[str, float], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["method"], _key(r["payload_kg"])), []).append(r)
    out = {}
    for key, trials in groups.items():
        jerks = np.array([t["jerk"] for t in trials], np.float64)
        vib = np.array([t["vibration_cost_cm"] for t in trials], np.float64)
        out[key] = {
            "payload_kg": float(trials[0]["payload_kg"]),
            "n": len(trials),
            "jerk": float(jerks.mean()),
            "jerk_std": float(jerks.std(ddof=1)) if len(trials) > 1 else math.nan,
            "vibration": float(vib.mean()),
        }
    return out


def compare(rows: Iterable[Mapping[str, Any]], method: str) -> list[dict[str, Any]]:
    """Improvements of ``method`` over every other method at each payload both have.

    Trials of the same method and payload are averaged first (module doc).

    Returns:
        One dict per (baseline, payload_kg) with exactly :data:`OUTPUT_KEYS`, baselines in table order.
    """
    table: list[dict[str, Any]] = [dict(r) for r in rows]
    for r in table:  # rows built by hand (tests, callers) may lack the derived mean
        if "jerk" not in r:
            r["jerk"] = (
                mean_jerk({n: r[n] for n in IMU_NAMES}) if all(n in r for n in IMU_NAMES) else r["jerk_mean"]
            )
    methods = list(dict.fromkeys(r["method"] for r in table))
    if method not in methods:
        raise CompareError(f"method {method!r} is not in the table; methods: {', '.join(methods) or 'none'}")
    groups = _group(list(table))
    out: list[dict[str, Any]] = []
    for (name, payload), base in groups.items():
        ours = groups.get((method, payload))
        if name == method or ours is None:
            continue
        out.append(
            {
                "baseline": name,
                "payload_kg": base["payload_kg"],
                "jerk_improvement": improvement(base["jerk"], ours["jerk"]),
                "vibration_improvement": improvement(base["vibration"], ours["vibration"]),
                "method_trials": ours["n"],
                "baseline_trials": base["n"],
                "method_jerk_mean": ours["jerk"],
                "method_jerk_std": ours["jerk_std"],
                "baseline_jerk_mean": base["jerk"],
                "baseline_jerk_std": base["jerk_std"],
                "method_vibration_cost_cm": ours["vibration"],
                "baseline_vibration_cost_cm": base["vibration"],
            }
        )
    return out


def compare_file(path: str | Path, method: str) -> list[dict[str, Any]]:
    """:func:`compare` on a CSV file."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise CompareError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        return compare(read_table(text), method)
    except CompareError as exc:
        raise CompareError(f"{path}: {exc}") from None


def _spread(mean: float, std: float) -> str:
    return f"{mean:.1f}" + (f" ± {std:.1f}" if math.isfinite(std) else "")


def _pct(value: float) -> str:
    return "-" if not math.isfinite(value) else f"{100 * value:.1f}%"


def compare_command(
    table: Annotated[
        Path,
        typer.Argument(
            help="CSV: method,payload_kg,FR,FL,HR,HL,HC,vibration_cost_cm (or `metrics trial --out`'s). "
            + CELL_RULES
        ),
    ],
    method: Annotated[str, typer.Option(help="The method whose improvements are reported.")],
    json_out: Annotated[bool, typer.Option("--json", help="Print a JSON list instead of a table.")] = False,
) -> None:
    """Improvement of METHOD's mean jerk (five IMUs) and vibration cost over every other method.

    Rows of one method and payload are trials: averaged, with their count and spread reported. A row
    repeating another's bag (same method and payload) is refused as a duplicate; empty, NaN, infinite
    or negative figures are refused, naming the line and the column.
    """
    try:
        results = compare_file(table, method)
    except CompareError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    if json_out:
        safe = [
            {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in r.items()}
            for r in results
        ]
        typer.echo(json.dumps(safe))
        return
    from rich.console import Console
    from rich.markup import escape
    from rich.table import Table

    out = Table(title=f"{method}: improvement over each baseline (mean jerk of {len(IMU_NAMES)} IMUs)")
    for col in (
        "baseline",
        "payload kg",
        "jerk",
        "vibration",
        "trials",
        "jerk mean ± sd (method / baseline)",
    ):
        out.add_column(col, justify="left" if col == "baseline" else "right")
    for r in results:
        out.add_row(
            escape(r["baseline"]),
            f"{r['payload_kg']:g}",
            _pct(r["jerk_improvement"]),
            _pct(r["vibration_improvement"]),
            f"{r['method_trials']} / {r['baseline_trials']}",
            f"{_spread(r['method_jerk_mean'], r['method_jerk_std'])} / "
            f"{_spread(r['baseline_jerk_mean'], r['baseline_jerk_std'])}",
        )
    Console(emoji=False).print(out)
