"""Typed run records: one simulator run, from its ``metrics.json`` to the report.

The simulator's metrics and the evaluation's additions are parsed once here (the only place to adapt
if the simulator renames a key); everything downstream reads typed fields. The full row is kept in
:attr:`RunRecord.raw`, so ``results.json`` keeps every key the simulator and the runner wrote.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

from panos.eval.methods import constant_speed, schedule_speeds
from panos.metrics.stability import IMU_NAMES, mean_of

#: Simulator metric names, with the aliases accepted for each (first present wins).
METRIC_KEYS: dict[str, tuple[str, ...]] = {
    "fell": ("fell", "falls"),
    "completed": ("completed", "finished"),
    "completion_time_s": ("completion_time_s", "time_s"),
    "mean_speed_mps": ("mean_speed_mps", "mean_speed"),
    "mean_jerk": ("mean_jerk", "jerk_mean"),
    "vibration_cost_cm": ("vibration_cost_cm", "vibration_cm"),
    "slip_mps": ("mean_slip_mps", "slip_mps", "slip_mean", "mean_slip"),
}

#: Keys that depend on the machine and the wall clock, not on the run's physics.
WALL_CLOCK_KEYS: tuple[str, ...] = ("wall_s", "wall_time_s", "real_time_factor")


def num(value: Any) -> float:
    """A value as float; None/unparsable become NaN, booleans 0/1."""
    if value is None:
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _first(row: Mapping[str, Any], name: str) -> Any:
    for key in METRIC_KEYS.get(name, (name,)):
        if key in row:
            return row[key]
    return None


@dataclass(frozen=True)
class PatchRecord:
    """One patch of one run.

    Attributes:
        name: patch name.
        terrain: terrain name.
        length_m: patch length (NaN when unknown).
        crossed: the run left the patch at its far end.
        time_s: crossing time (NaN when not crossed).
        command_mps: the mean commanded speed on the patch (NaN when unknown).
    """

    name: str
    terrain: str
    length_m: float
    crossed: bool
    time_s: float
    command_mps: float


@dataclass(frozen=True)
class RunRecord:
    """One closed-loop run.

    Attributes:
        method: method name.
        course: course name.
        payload_kg: payload.
        seed: seed.
        fell: the run fell (a run ends at its first fall: 0 or 1 falls).
        completion_time_s: course time (NaN when it fell).
        mean_speed_mps: mean progress speed.
        jerk: mean jerk per IMU (m/s³).
        mean_jerk: mean over the IMUs.
        vibration_cost_cm: the paper's vibration cost.
        slip_mps: mean foot slip.
        patches: per-patch results in course order.
        payload_estimate_kg: the model's mean payload estimate (NaN when absent).
        predicted_fall_prob: a model run's probability of a fall over the run from its own hazard
            model, along the path and speeds it drove (NaN when absent).
        fall_cost_s: the price of a fall (s) behind the model's targets (NaN when absent).
        raw: the full row as stored (every key of ``metrics.json``).
    """

    method: str
    course: str
    payload_kg: float
    seed: int
    fell: bool
    completion_time_s: float
    mean_speed_mps: float
    jerk: dict[str, float]
    mean_jerk: float
    vibration_cost_cm: float
    slip_mps: float
    patches: tuple[PatchRecord, ...]
    payload_estimate_kg: float
    predicted_fall_prob: float
    fall_cost_s: float
    raw: dict[str, Any] = field(repr=False, compare=False)

    @property
    def completed(self) -> bool:
        """Finished the course without a fall."""
        return not self.fell and math.isfinite(self.completion_time_s)

    @property
    def falls(self) -> int:
        """0 or 1."""
        return int(self.fell)

    @property
    def cell(self) -> tuple[str, float]:
        """(course, payload)."""
        return self.course, self.payload_kg

    @property
    def pair_key(self) -> tuple[str, float, int]:
        """What pairs two methods' runs: the same course, payload and seed."""
        return self.course, self.payload_kg, self.seed

    def relabel(self, method: str, **extra: Any) -> RunRecord:
        """The same run under another method name (derived methods such as ``oracle``)."""
        return replace(self, method=method, raw={**self.raw, "method": method, **extra})

    def to_json(self) -> dict[str, Any]:
        """The row for ``results.json``."""
        return dict(self.raw)


def _patches(row: Mapping[str, Any]) -> tuple[PatchRecord, ...]:
    entries = row.get("per_patch")
    if not isinstance(entries, list):
        return ()
    const = constant_speed(str(row.get("method", "")))
    sched = schedule_speeds(str(row.get("controller", "")))
    out = []
    for k, p in enumerate(entries):
        if not isinstance(p, Mapping):
            continue
        cmd = num(p.get("mean_command_mps"))
        if not math.isfinite(cmd):
            # Older rows: a constant or a schedule says what was commanded.
            cmd = const if const is not None else (sched[k] if sched and k < len(sched) else math.nan)
        length = num(p.get("x_end")) - num(p.get("x_start"))
        out.append(
            PatchRecord(
                name=str(p.get("name", k)),
                terrain=str(p.get("terrain", p.get("name", k))),
                length_m=length,
                crossed=bool(p.get("crossed")),
                time_s=num(p.get("time_s")),
                command_mps=cmd,
            )
        )
    return tuple(out)


def record_from_row(row: Mapping[str, Any]) -> RunRecord:
    """Parse a stored row (``metrics.json`` of a run, or an entry of ``results.json``).

    Raises:
        ValueError: a row without ``method``, ``course``, ``payload_kg`` or ``seed``.
    """
    missing = [k for k in ("method", "course", "payload_kg", "seed") if k not in row]
    if missing:
        raise ValueError(f"run row without {', '.join(missing)}")
    fell_value = _first(row, "fell")
    completed = _first(row, "completed")
    fell = bool(num(fell_value) > 0) if fell_value is not None else (completed is not None and not completed)
    jerk_src = row.get("jerk")
    jerk = {
        imu: num(jerk_src.get(imu) if isinstance(jerk_src, Mapping) else row.get(f"jerk_{imu}"))
        for imu in IMU_NAMES
    }
    mean_jerk = num(_first(row, "mean_jerk"))
    if not math.isfinite(mean_jerk):
        mean_jerk = mean_of(list(jerk.values()))
    time_s = num(_first(row, "completion_time_s"))
    return RunRecord(
        method=str(row["method"]),
        course=str(row["course"]),
        payload_kg=float(row["payload_kg"]),
        seed=int(row["seed"]),
        fell=fell,
        completion_time_s=math.nan if fell else time_s,
        mean_speed_mps=num(_first(row, "mean_speed_mps")),
        jerk=jerk,
        mean_jerk=mean_jerk,
        vibration_cost_cm=num(_first(row, "vibration_cost_cm")),
        slip_mps=num(_first(row, "slip_mps")),
        patches=_patches(row),
        payload_estimate_kg=num(row.get("payload_estimate_kg")),
        predicted_fall_prob=num(row.get("predicted_fall_prob")),
        fall_cost_s=num(row.get("fall_cost_s")),
        raw=dict(row),
    )


def records_from_rows(rows: Sequence[Mapping[str, Any]]) -> list[RunRecord]:
    """Parse many rows."""
    return [record_from_row(r) for r in rows]


def sort_records(records: Sequence[RunRecord]) -> list[RunRecord]:
    """A fixed order independent of which run finished first (results.json is the same whichever
    executor ran it)."""
    return sorted(records, key=lambda r: (r.method, r.course, r.payload_kg, r.seed))
