"""What the report shows of the load-change scenarios (``pickup``, ``drop``; issue 25).

Per scenario: the payload estimate against the true mass over x (``scenario_payload.png``: mean and
10–90 % band over seeds, from each run's ``timeseries.csv``), the command over x against the
constant-payload runs of the same method at the two masses (``scenario_command.png``, from the
runs' ``profile.json``; ``panos-frozen`` has no constant runs of its own, so it is drawn against
``panos``'s, the same trained run), the time to follow (median with its distribution-free 95 %
interval, and per seed), falls with Wilson intervals and the completion time, beside the same
method's constant runs at both masses.

The time to follow is the simulator's ``payload_follow_s`` (the first time after the change from
which the estimate stays within 0.5 kg of the new mass to the end of the run). A run that reached
the change and never followed — or fell first — counts as never (∞: it can only raise the median);
a run that fell before the change is left out.

The issue's targets are checks that can fail (``targets.md``, "Scenario checks"; the method under
test is ``panos``, the ablation ``panos-frozen``, the payload-blind heads ``extero-only`` and
``pca-vision``; "pebble" is every pebble patch wholly after the change):

- time to follow: median ≤ :data:`FOLLOW_TARGET_S` (PASS: the interval's upper end below it; FAIL:
  its lower end above it; fewer than 6 runs give no 95 % interval: n/a);
- ``panos``'s pebble command within :data:`COMMAND_TOLERANCE_MPS` of its constant runs at the new
  mass (paired seeds; PASS: the 95 % bootstrap interval of the mean difference inside ± the
  tolerance, FAIL: wholly outside);
- a pick-up (the mass rises): ``panos``'s pebble command below ``panos-frozen``'s (paired interval
  below 0) and its falls not above its constant runs at the new mass (exact one-sided McNemar
  p ≥ :data:`ALPHA`);
- a drop (the mass falls): ``panos`` faster than ``panos-frozen`` (paired completion-time interval
  below 0 s) at falls not above ``panos-frozen``'s (McNemar);
- each payload-blind head's pebble command does not change with the load: within the tolerance of
  its constant runs at the start mass (paired).

The McNemar checks need ``min_pairs`` pairs (the scenario's setting; 32 by default), else they read
``n/a (underpowered)``: 0 falls in 2 pairs shows nothing. A check without its data says ``n/a (…)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING

from panos.eval.methods import PANOS, PANOS_FROZEN
from panos.eval.records import RunRecord, num
from panos.eval.scenarios import course_spans
from panos.eval.statistics import binom_cdf, bootstrap_mean_ci, fmt_rate, mcnemar_one_sided
from panos.eval.targets import TargetResult

if TYPE_CHECKING:
    from panos.eval.config import EvaluateConfig, ScenarioSpec

#: The issue's target for the median time to follow (s).
FOLLOW_TARGET_S = 3.0
#: How close a pebble command must be to another's to count as the same (m/s).
COMMAND_TOLERANCE_MPS = 0.05
#: Significance level of the exact McNemar checks.
ALPHA = 0.05
#: The payload-blind heads whose command must not change with the load.
BLIND_HEADS: tuple[str, ...] = ("extero-only", "pca-vision")
#: The terrain of the command checks (where the load matters: docs §6–§7).
CHECK_TERRAIN = "pebble"


def sort_scenario_records(records: Sequence[RunRecord]) -> list[RunRecord]:
    """A fixed order: scenario, method, course, seed."""
    return sorted(records, key=lambda r: (scenario_of(r), r.method, r.course, r.seed))


def scenario_of(record: RunRecord) -> str:
    """The scenario of a run (``""`` for a constant-payload run)."""
    return str(record.raw.get("scenario") or "")


def runs_in(records: Sequence[RunRecord], scenario: str, method: str) -> list[RunRecord]:
    """The runs of ``method`` in ``scenario``."""
    return [r for r in records if scenario_of(r) == scenario and r.method == method]


def constant_runs(
    records: Sequence[RunRecord], method: str, course: str, payload_kg: float
) -> list[RunRecord]:
    """``method``'s constant-payload evaluation runs on ``course`` at ``payload_kg``."""
    return [
        r
        for r in records
        if r.method == method
        and r.course == course
        and r.payload_kg == payload_kg
        and r.raw.get("role", "evaluation") == "evaluation"
    ]


def constant_stand_in(method: str, records: Sequence[RunRecord]) -> str:
    """Whose constant runs a scenario method is compared with: its own, else (``panos-frozen``
    without constant runs) ``panos``'s — the same trained run, whose estimate at a constant load
    stays where the frozen one would be."""
    if method == PANOS_FROZEN and not any(r.method == method for r in records):
        return PANOS
    return method


# --------------------------------------------------------------------------------------------
# Measurements
# --------------------------------------------------------------------------------------------


def follow_time(record: RunRecord) -> float | None:
    """The run's time to follow: seconds, ``inf`` when it reached the change and never followed,
    None when it tells nothing (fell before the change, no ``payload_changes``, no estimate)."""
    raw = record.raw
    changes = raw.get("payload_changes")
    if not isinstance(changes, list) or not changes or raw.get("payload_estimate_kg") is None:
        return None
    value = num(raw.get("payload_follow_s"))
    return value if math.isfinite(value) else math.inf


def median_ci(values: Sequence[float], level: float = 0.95) -> tuple[float, float, float]:
    """Median and its distribution-free interval from order statistics (the sign-test interval:
    ``[x_(k), x_(n+1−k)]`` with ``P(Bin(n, ½) < k) ≤ (1 − level)/2``); values may be ``inf``.
    The interval is NaN below 6 values (no pair of order statistics reaches 95 %)."""
    x = sorted(float(v) for v in values if not math.isnan(float(v)))
    n = len(x)
    if n == 0:
        return math.nan, math.nan, math.nan
    mid = x[n // 2] if n % 2 else (x[n // 2 - 1] + x[n // 2]) / 2
    alpha = (1.0 - level) / 2
    k = 0
    while k + 1 <= n // 2 and binom_cdf(k, n) <= alpha:
        k += 1
    if k == 0:
        return mid, math.nan, math.nan
    return mid, x[k - 1], x[n - k]


def terrain_command(record: RunRecord, after_x_m: float, terrain: str = CHECK_TERRAIN) -> float:
    """Mean commanded speed on the ``terrain`` patches that lie wholly after ``after_x_m`` (NaN when
    none was driven)."""
    spans = course_spans(record.course)
    values = [
        p.command_mps
        for p, (x0, _) in zip(record.patches, spans, strict=False)
        if p.terrain == terrain and x0 >= after_x_m and math.isfinite(p.command_mps)
    ]
    return sum(values) / len(values) if values else math.nan


def has_patch_commands(runs: Sequence[RunRecord]) -> bool:
    """Whether the runs' ``per_patch`` entries carry ``mean_command_mps``."""
    return any(
        isinstance(p, Mapping) and p.get("mean_command_mps") is not None
        for r in runs
        for p in (r.raw.get("per_patch") or [])
    )


def by_seed(runs: Sequence[RunRecord]) -> dict[int, RunRecord]:
    """Seed → run (one course per scenario)."""
    return {r.seed: r for r in runs}


def paired_values(
    a: Sequence[RunRecord], b: Sequence[RunRecord], value: Callable[[RunRecord], float]
) -> list[tuple[int, float, float]]:
    """(seed, value of a, value of b) on the seeds both ran, where both values are finite."""
    bb = by_seed(b)
    out = []
    for r in sorted(a, key=lambda r: r.seed):
        other = bb.get(r.seed)
        if other is None:
            continue
        va, vb = value(r), value(other)
        if math.isfinite(va) and math.isfinite(vb):
            out.append((r.seed, va, vb))
    return out


# --------------------------------------------------------------------------------------------
# Checks
# --------------------------------------------------------------------------------------------

_UNDERPOWERED = "underpowered: the 95 % interval straddles the threshold"


def _ci(lo: float, hi: float, digits: int = 3) -> str:
    return f" [{lo:+.{digits}f}, {hi:+.{digits}f}]" if math.isfinite(lo) and math.isfinite(hi) else ""


def _result(
    label: str, kind: str, method: str, req: str, measured: str, ok: bool | None, note: str = ""
) -> TargetResult:
    return TargetResult(label, kind, method, req, measured, ok, note if ok is None else "")


def _paired_mean(
    label: str,
    kind: str,
    method: str,
    req: str,
    diffs: Sequence[float],
    samples: int,
    seed: int,
    verdict: Callable[[float, float], bool | None],
    says: Callable[[float, float, float], str],
) -> TargetResult:
    """The mean of paired differences, judged by ``verdict(lo, hi)`` on its 95 % bootstrap interval
    and told by ``says(mean, lo, hi)``.

    The one home of what every paired-difference check shares: at least two pairs, the bootstrap,
    the count of paired seeds and the note of an undecided (underpowered) interval.
    """
    if len(diffs) < 2:
        return _na(label, kind, method, req, f"too few paired runs ({len(diffs)})")
    m, lo, hi = bootstrap_mean_ci(diffs, samples, seed)
    measured = f"{says(m, lo, hi)} on {len(diffs)} paired seeds"
    return _result(label, kind, method, req, measured, verdict(lo, hi), _UNDERPOWERED)


def _within(
    label: str, kind: str, method: str, req: str, diffs: Sequence[float], samples: int, seed: int, what: str
) -> TargetResult:
    """``|mean difference| ≤ tolerance`` judged by its bootstrap interval."""
    tol = COMMAND_TOLERANCE_MPS

    def inside(lo: float, hi: float) -> bool | None:
        return True if (-tol <= lo and hi <= tol) else (False if (lo > tol or hi < -tol) else None)

    def says(m: float, lo: float, hi: float) -> str:
        return f"{what} {m:+.3f} m/s{_ci(lo, hi)}"

    return _paired_mean(label, kind, method, req, diffs, samples, seed, inside, says)


def _below_zero(
    label: str, kind: str, method: str, req: str, diffs: Sequence[float], samples: int, seed: int, unit: str
) -> TargetResult:
    """The mean paired difference's 95 % interval below 0 (PASS), wholly at or above 0 (FAIL)."""
    digits = 3 if unit == "m/s" else 2

    def below(lo: float, hi: float) -> bool | None:
        return True if hi < 0 else (False if lo >= 0 else None)

    def says(m: float, lo: float, hi: float) -> str:
        return f"{m:+.{digits}f} {unit}{_ci(lo, hi, digits)}"

    return _paired_mean(label, kind, method, req, diffs, samples, seed, below, says)


def _falls_not_above(
    label: str, method: str, a: Sequence[RunRecord], b: Sequence[RunRecord], other: str, min_pairs: int
) -> TargetResult:
    """``a`` does not fall more than ``b`` on paired seeds (exact one-sided McNemar p ≥ α)."""
    req = f"falls not above {other} (paired seeds, exact one-sided McNemar p ≥ {ALPHA:g})"
    bb = by_seed(b)
    pairs = [(r, bb[r.seed]) for r in a if r.seed in bb]
    if not pairs:
        return _result(label, "scenario_falls", method, req, "—", None, "no paired seeds")
    only_a = sum(1 for x, y in pairs if x.fell and not y.fell)
    only_b = sum(1 for x, y in pairs if y.fell and not x.fell)
    p = mcnemar_one_sided(only_a, only_b)
    n = len(pairs)
    k_a, k_b = sum(x.falls for x, _ in pairs), sum(y.falls for _, y in pairs)
    measured = (
        f"falls {fmt_rate(k_a, n)} vs {fmt_rate(k_b, n)} "
        f"(only {method}: {only_a}, only {other}: {only_b}); p = {p:.3f}"
    )
    if n < min_pairs and p >= ALPHA:  # more falls show on few pairs; "not more" does not
        return _result(
            label,
            "scenario_falls",
            method,
            req,
            measured,
            None,
            f"underpowered: {n} pairs, needs {min_pairs}",
        )
    return _result(label, "scenario_falls", method, req, measured, p >= ALPHA)


def scenario_checks(
    config: EvaluateConfig,
    scenario_records: Sequence[RunRecord],
    records: Sequence[RunRecord],
    samples: int = 2000,
    seed: int = 0,
) -> list[TargetResult]:
    """The issue's targets for every scenario of ``config`` (see the module docstring)."""
    out: list[TargetResult] = []
    for sc in config.scenarios:
        out += _checks_of(sc, scenario_records, records, samples, seed)
    return out


def _checks_of(
    sc: ScenarioSpec,
    scenario_records: Sequence[RunRecord],
    records: Sequence[RunRecord],
    samples: int,
    seed: int,
) -> list[TargetResult]:
    a = runs_in(scenario_records, sc.name, PANOS)
    frozen = runs_in(scenario_records, sc.name, PANOS_FROZEN)

    def command(method: str, kg: float, label: str, what: str) -> TargetResult:
        mine = runs_in(scenario_records, sc.name, method)
        const = constant_runs(records, method, sc.course, kg)
        return _command_check(sc, method, mine, const, kg, label, what, samples, seed)

    out = [_follow_check(sc, a)]
    out.append(command(PANOS, sc.new_kg, f"{sc.name}: {CHECK_TERRAIN} command as at {sc.new_kg:g} kg", ""))
    if sc.new_kg > sc.start_kg:  # a pick-up: slower where the load matters, falls not above the loaded runs
        const = constant_runs(records, PANOS, sc.course, sc.new_kg)
        out += _pickup_checks(sc, a, frozen, const, samples, seed)
    else:  # a drop: faster than the ablation, falls not above its
        out += _drop_checks(sc, a, frozen, samples, seed)
    for head in BLIND_HEADS:
        label = f"{sc.name}: {head}'s command does not change with the load"
        out.append(command(head, sc.start_kg, label, " (the load before the change)"))
    return out


def _na(label: str, kind: str, method: str, req: str, note: str) -> TargetResult:
    return _result(label, kind, method, req, "—", None, note)


def _missing(sc: ScenarioSpec, named: Sequence[tuple[str, Sequence[RunRecord]]]) -> str:
    return "not run: " + ", ".join(f"{m} in {sc.name}" for m, rs in named if not rs)


def _pebble_after(sc: ScenarioSpec) -> bool:
    return any(t == CHECK_TERRAIN and x0 >= sc.change_x_m for x0, t, _ in course_layout(sc.course))


def _follow_check(sc: ScenarioSpec, a: Sequence[RunRecord]) -> TargetResult:
    label, kind = f"{sc.name}: time to follow", "scenario_follow"
    req = f"median time to follow ≤ {FOLLOW_TARGET_S:g} s"
    if not a:
        return _na(label, kind, PANOS, req, _missing(sc, [(PANOS, a)]))
    if not any("payload_changes" in r.raw for r in a):
        return _na(label, kind, PANOS, req, "missing key: payload_changes")
    if all(r.raw.get("payload_estimate_kg") is None for r in a):
        return _na(label, kind, PANOS, req, "missing key: payload_estimate_kg (no estimator)")
    values = [v for v in (follow_time(r) for r in a) if v is not None]
    med, lo, hi = median_ci(values)
    never = sum(1 for v in values if math.isinf(v))
    ci = "" if math.isnan(lo) else f" [{seconds_text(lo)}, {seconds_text(hi)}]"
    measured = f"{seconds_text(med)}{ci} over {len(values)} runs ({never} never followed)"
    if math.isnan(lo):
        return _result(label, kind, PANOS, req, measured, None, f"underpowered: {len(values)} runs, needs 6")
    ok = True if hi <= FOLLOW_TARGET_S else (False if lo > FOLLOW_TARGET_S else None)
    return _result(label, kind, PANOS, req, measured, ok, _UNDERPOWERED)


def _command_check(
    sc: ScenarioSpec,
    method: str,
    mine: Sequence[RunRecord],
    const: Sequence[RunRecord],
    kg: float,
    label: str,
    what: str,
    samples: int,
    seed: int,
) -> TargetResult:
    """``method``'s command after the change as in its constant runs at ``kg`` (paired seeds)."""
    kind = "scenario_command"
    req = (
        f"mean {CHECK_TERRAIN} command after the change within ±{COMMAND_TOLERANCE_MPS:g} m/s of its "
        f"constant {kg:g} kg runs{what}"
    )
    if not mine:
        return _na(label, kind, method, req, _missing(sc, [(method, mine)]))
    if not const:
        return _na(label, kind, method, req, f"not run: {method} at {kg:g} kg on {sc.course}")
    if not _pebble_after(sc):
        return _na(label, kind, method, req, f"no {CHECK_TERRAIN} patch after the change")
    if not has_patch_commands(mine):
        return _na(label, kind, method, req, "missing key: per_patch mean_command_mps")
    diffs = [va - vb for _, va, vb in paired_values(mine, const, lambda r: terrain_command(r, sc.change_x_m))]
    return _within(label, kind, method, req, diffs, samples, seed, f"{sc.name} − constant {kg:g} kg:")


def _pickup_checks(
    sc: ScenarioSpec,
    a: Sequence[RunRecord],
    frozen: Sequence[RunRecord],
    const: Sequence[RunRecord],
    samples: int,
    seed: int,
) -> list[TargetResult]:
    """A rising load: the command below the frozen ablation's, falls not above the loaded runs'."""
    out = []
    label, kind = f"{sc.name}: {CHECK_TERRAIN} command below {PANOS_FROZEN}'s", "scenario_vs_frozen"
    req = f"paired {CHECK_TERRAIN} command {PANOS} − {PANOS_FROZEN}: 95 % interval below 0 m/s"
    if not a or not frozen:
        out.append(_na(label, kind, PANOS, req, _missing(sc, [(PANOS, a), (PANOS_FROZEN, frozen)])))
    elif not _pebble_after(sc):
        out.append(_na(label, kind, PANOS, req, f"no {CHECK_TERRAIN} patch after the change"))
    else:
        diffs = [
            va - vb for _, va, vb in paired_values(a, frozen, lambda r: terrain_command(r, sc.change_x_m))
        ]
        out.append(_below_zero(label, kind, PANOS, req, diffs, samples, seed, "m/s"))
    label, other = f"{sc.name}: falls not above constant {sc.new_kg:g} kg", f"{PANOS} at {sc.new_kg:g} kg"
    if not a or not const:
        note = _missing(sc, [(PANOS, a)]) if not a else f"not run: {other} on {sc.course}"
        out.append(_na(label, "scenario_falls", PANOS, f"falls not above {other}", note))
    else:
        out.append(_falls_not_above(label, PANOS, a, const, other, sc.min_pairs))
    return out


def _drop_checks(
    sc: ScenarioSpec, a: Sequence[RunRecord], frozen: Sequence[RunRecord], samples: int, seed: int
) -> list[TargetResult]:
    """A falling load: faster than the frozen ablation, at falls not above its."""
    label, kind = f"{sc.name}: faster than {PANOS_FROZEN}", "scenario_vs_frozen"
    req = f"paired completion time {PANOS} − {PANOS_FROZEN}: 95 % interval below 0 s"
    falls_label = f"{sc.name}: falls not above {PANOS_FROZEN}"
    if not a or not frozen:
        note = _missing(sc, [(PANOS, a), (PANOS_FROZEN, frozen)])
        return [
            _na(label, kind, PANOS, req, note),
            _na(falls_label, "scenario_falls", PANOS, f"falls not above {PANOS_FROZEN}", note),
        ]
    diffs = [va - vb for _, va, vb in paired_values(a, frozen, lambda r: r.completion_time_s)]
    return [
        _below_zero(label, kind, PANOS, req, diffs, samples, seed, "s"),
        _falls_not_above(falls_label, PANOS, a, frozen, PANOS_FROZEN, sc.min_pairs),
    ]


def course_layout(course: str) -> list[tuple[float, str, float]]:
    """(x_start, terrain, x_end) per patch of a course."""
    from panos.sim.courses import get_course

    return [(p.x_start, p.terrain, p.x_end) for p in get_course(course).patches]


def seconds_text(x: float) -> str:
    return "never" if math.isinf(x) else ("—" if not math.isfinite(x) else f"{x:.2f} s")


# --------------------------------------------------------------------------------------------
# Markdown
# --------------------------------------------------------------------------------------------
