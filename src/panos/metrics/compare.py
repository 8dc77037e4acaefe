"""``panos metrics compare``: a method's stability improvements over baselines, from a results table.

The table (CSV) has one row per method and payload with the per-IMU mean jerk (m/s³) and the
vibration cost (cm), the layout of the paper's Table I::

    method,payload_kg,FR,FL,HR,HL,HC,vibration_cost_cm

For every other method (the baseline) and payload both share, the output gives
``jerk_improvement`` = improvement of the mean jerk over the five IMUs (DESIGN §3:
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

import typer

from panos.metrics.stability import IMU_NAMES, improvement, mean_jerk

REQUIRED_COLUMNS: tuple[str, ...] = ("method", "payload_kg", *IMU_NAMES, "vibration_cost_cm")
OUTPUT_KEYS: tuple[str, ...] = ("baseline", "payload_kg", "jerk_improvement", "vibration_improvement")


class CompareError(ValueError):
    """A table that cannot be compared (missing columns, unknown method, bad numbers)."""


def _float(value: str, column: str, line: int) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise CompareError(f"line {line}: column {column!r} is not a number: {value!r}") from None


def read_table(text: str) -> list[dict[str, Any]]:
    """Parse the CSV text into rows with ``method`` (str) and float columns."""
    reader = csv.DictReader(io.StringIO(text))
    header = [h.strip() for h in (reader.fieldnames or [])]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    if missing:
        raise CompareError(
            f"missing column(s) {', '.join(missing)}; the table needs {', '.join(REQUIRED_COLUMNS)} "
            f"(has: {', '.join(header) or 'none'})"
        )
    rows = []
    for line, raw in enumerate(reader, start=2):
        row = {(k or "").strip(): (v or "").strip() for k, v in raw.items()}
        if not row.get("method"):
            continue
        parsed: dict[str, Any] = {"method": row["method"]}
        for col in REQUIRED_COLUMNS[1:]:
            parsed[col] = _float(row[col], col, line)
        rows.append(parsed)
    return rows


def compare(rows: Iterable[Mapping[str, Any]], method: str) -> list[dict[str, Any]]:
    """Improvements of ``method`` over every other method at each payload both have.

    Returns:
        One dict per (baseline, payload_kg) with exactly :data:`OUTPUT_KEYS`, baselines in table order.
    """
    rows = list(rows)
    methods = list(dict.fromkeys(r["method"] for r in rows))
    if method not in methods:
        raise CompareError(f"method {method!r} is not in the table; methods: {', '.join(methods) or 'none'}")

    def key(payload: float) -> float:
        return round(float(payload), 6)  # 6.8 written as 6.80 is the same payload

    mine = {key(r["payload_kg"]): r for r in rows if r["method"] == method}
    out: list[dict[str, Any]] = []
    for base in rows:
        if base["method"] == method or key(base["payload_kg"]) not in mine:
            continue
        ours = mine[key(base["payload_kg"])]
        out.append(
            {
                "baseline": base["method"],
                "payload_kg": float(base["payload_kg"]),
                "jerk_improvement": improvement(
                    mean_jerk({n: base[n] for n in IMU_NAMES}), mean_jerk({n: ours[n] for n in IMU_NAMES})
                ),
                "vibration_improvement": improvement(base["vibration_cost_cm"], ours["vibration_cost_cm"]),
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


def _pct(value: float) -> str:
    return "-" if not math.isfinite(value) else f"{100 * value:.1f}%"


def compare_command(
    table: Annotated[Path, typer.Argument(help="CSV: method,payload_kg,FR,FL,HR,HL,HC,vibration_cost_cm")],
    method: Annotated[str, typer.Option(help="The method whose improvements are reported.")],
    json_out: Annotated[bool, typer.Option("--json", help="Print a JSON list instead of a table.")] = False,
) -> None:
    """Improvement of METHOD's mean jerk (five IMUs) and vibration cost over every other method."""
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
    from rich.table import Table

    out = Table(title=f"{method}: improvement over each baseline (mean jerk of {len(IMU_NAMES)} IMUs)")
    for col in ("baseline", "payload kg", "jerk", "vibration"):
        out.add_column(col, justify="left" if col == "baseline" else "right")
    for r in results:
        out.add_row(
            r["baseline"],
            f"{r['payload_kg']:g}",
            _pct(r["jerk_improvement"]),
            _pct(r["vibration_improvement"]),
        )
    Console().print(out)
