"""Targets declared in the config, evaluated with their intervals (``targets.md``).

A target is a small declarative record (``kind`` + methods + payloads + threshold), e.g.::

    - {kind: time_ratio, method: panos, reference: oracle-terrain, threshold: 1.1}
    - {kind: fall_not_worse, method: panos, reference: "constant:0.45", pooled: true}
    - {kind: per_patch_command, method: panos, terrain: pebble, payloads: [0.0], op: ge, threshold: 0.6}

Kinds (``a`` = ``method``, ``b`` = ``reference``, runs paired on course × payload × seed):

- ``fall_rate_max``: falls per run of ``a`` ≤ threshold (Wilson interval; ``bound: upper`` demands it
  of the interval's upper end).
- ``fall_not_worse``: ``a`` does not fall more than ``b`` beyond noise: the exact one-sided McNemar
  p-value on the discordant pairs is ≥ ``alpha``.
- ``time_ratio``: mean completion time of ``a`` / ``b`` ≤ threshold (paired bootstrap interval).
- ``paired_time_faster``: the 95 % bootstrap interval of the mean paired time difference ``a − b``
  lies below ``−threshold`` (default 0).
- ``gap_closed``: ``(T_baseline − T_a) / (T_baseline − T_b)`` ≥ threshold, and ``a`` does not fall more
  than ``baseline`` beyond noise (the gap is closed at equal or lower fall rate).
- ``per_patch_command``: mean commanded speed (``per_patch`` ``mean_command_mps``) of ``a`` on ``terrain``
  ``op`` (``ge``/``le``) threshold.
- ``command_drop``: ``a``'s mean command on ``terrain`` at the first of two ``payloads`` exceeds
  that at the second by ≥ threshold (runs paired on course × seed; bootstrap interval of the mean
  difference): the command follows the load.
- ``command_ratio``: ``a``'s mean command on ``terrain`` / ``b``'s ≥ threshold (runs paired on
  course × payload × seed; paired bootstrap interval).
- ``payload_mae``: mean |``payload_estimate_kg`` − payload| of ``a`` ≤ threshold.
- ``jerk_reduction``: ``1 − J̄_a / J̄_b`` ≥ threshold (paired bootstrap interval).
- ``fall_calibrated`` ("calibrated in closed loop"): the mean ``predicted_fall_prob`` of ``a``'s runs
  (its own hazard model along what it drove) lies inside the Wilson 95 % interval of its measured
  fall rate.

``payloads``: a list, or ``all`` / ``seen`` / ``unseen`` (relative to the training payloads);
each payload is checked on its own unless ``pooled``. A target whose input key is missing from the
runs reports ``n/a (missing key)``; a method that was not run, ``n/a (not run)``.

No check passes hollow: a threshold check whose 95 % interval straddles its threshold reads
``n/a (underpowered)`` — PASS needs the whole interval on the right side, FAIL the whole interval
on the wrong side (0/5 falls, interval 0–43 %, does not show a 0.5 % rate) — and a check measured
against a reference whose plan was flagged not within budget (at a payload in scope) reads
``n/a (reference not within budget)``: a slowest-speed fallback is not the reference it names.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from panos.eval.records import RunRecord
from panos.eval.statistics import bootstrap_mean_ci, bootstrap_ratio_ci, compare, fmt_rate, paired
from panos.hazard.intervals import wilson

TargetKind = Literal[
    "fall_rate_max",
    "fall_not_worse",
    "time_ratio",
    "paired_time_faster",
    "gap_closed",
    "per_patch_command",
    "command_drop",
    "command_ratio",
    "payload_mae",
    "jerk_reduction",
    "fall_calibrated",
]

_NEEDS_REFERENCE = {
    "fall_not_worse",
    "time_ratio",
    "paired_time_faster",
    "gap_closed",
    "jerk_reduction",
    "command_ratio",
}
_NEEDS_TERRAIN = {"per_patch_command", "command_drop", "command_ratio"}


class TargetSpec(BaseModel):
    """One target of the config (see the module docstring for the kinds).

    Attributes:
        kind: what is measured.
        name: label in ``targets.md`` (default: built from the fields).
        method: the method under test.
        reference: the method it is measured against.
        baseline: for ``gap_closed``: the other end of the gap (``oracle-terrain-blind``).
        payloads: ``all``, ``seen``, ``unseen`` or a list of payloads.
        pooled: one check over the payloads instead of one per payload.
        threshold: the number the measurement is held to.
        terrain: for ``per_patch_command``, ``command_drop`` and ``command_ratio``.
        op: for ``per_patch_command``: ``ge`` (at least) or ``le`` (at most).
        bound: for ``fall_rate_max``: ``point`` estimate or ``upper`` end of the interval.
        alpha: significance level of the exact tests.
        min_pairs: fewer paired runs than this make the check ``n/a (underpowered)``.
    """

    model_config = ConfigDict(extra="forbid")

    kind: TargetKind
    name: str | None = None
    method: str
    reference: str | None = None
    baseline: str | None = None
    payloads: Literal["all", "seen", "unseen"] | list[float] = "all"
    pooled: bool = False
    threshold: float = 0.0
    terrain: str | None = None
    op: Literal["ge", "le"] = "ge"
    bound: Literal["point", "upper"] = "point"
    alpha: float = Field(default=0.05, gt=0.0, lt=1.0)
    min_pairs: int = Field(default=0, ge=0)

    @model_validator(mode="after")
    def _check(self) -> TargetSpec:
        if self.kind in _NEEDS_REFERENCE and self.reference is None:
            raise ValueError(f"a {self.kind} target needs a reference")
        if self.kind == "gap_closed" and self.baseline is None:
            raise ValueError("a gap_closed target needs a baseline")
        if self.kind in _NEEDS_TERRAIN and self.terrain is None:
            raise ValueError(f"a {self.kind} target needs a terrain")
        if self.kind == "command_drop" and not (
            isinstance(self.payloads, list) and len(self.payloads) == 2 and self.pooled
        ):
            raise ValueError("a command_drop target needs two payloads (from, to) and pooled: true")
        return self

    @property
    def label(self) -> str:
        """The target's name in ``targets.md``."""
        if self.name:
            return self.name
        parts = [self.kind, self.method] + [x for x in (self.reference, self.baseline, self.terrain) if x]
        return " ".join(parts)


@dataclass(frozen=True)
class TargetResult:
    """One check of a target (one payload, or pooled).

    Attributes:
        target: the target's label.
        kind: its kind.
        scope: ``3 kg``, ``pooled 0, 3 kg`` …
        requirement: what is demanded.
        measured: the measurement with its interval.
        passed: True/False, None when it could not be measured (``note`` says why).
        note: why it is n/a.
    """

    target: str
    kind: str
    scope: str
    requirement: str
    measured: str
    passed: bool | None
    note: str = ""

    @property
    def verdict(self) -> str:
        """``PASS``, ``FAIL`` or ``n/a (…)``."""
        if self.passed is None:
            return f"n/a ({self.note})" if self.note else "n/a"
        return "PASS" if self.passed else "FAIL"


def _f(x: float, d: int = 3) -> str:
    return "—" if not math.isfinite(x) else f"{x:.{d}f}"


def _ci(lo: float, hi: float, d: int = 3, scale: float = 1.0) -> str:
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return ""
    return f" [{lo * scale:.{d}f}, {hi * scale:.{d}f}]"


def _side(lo: float, hi: float, threshold: float, op: Literal["ge", "le"]) -> bool | None:
    """PASS/FAIL of ``value op threshold`` from its interval: True when the whole interval keeps
    the requirement, False when the whole interval breaks it, None (underpowered) when it straddles
    it or is unknown."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return None
    if op == "le":
        return True if hi <= threshold else (False if lo > threshold else None)
    return True if lo >= threshold else (False if hi < threshold else None)


def _held(
    spec: TargetSpec, scope: str, req: str, measured: str, lo: float, hi: float, op: Literal["ge", "le"]
) -> TargetResult:
    """A threshold check decided by its interval (:func:`_side`)."""
    verdict = _side(lo, hi, spec.threshold, op)
    note = "" if verdict is not None else "underpowered: the 95 % interval straddles the threshold"
    return TargetResult(spec.label, spec.kind, scope, req, measured, verdict, note)


def _payload_sets(spec: TargetSpec, payloads: Sequence[float], seen: Sequence[float]) -> list[list[float]]:
    if isinstance(spec.payloads, list):
        chosen = [p for p in payloads if p in spec.payloads]
    elif spec.payloads == "seen":
        chosen = [p for p in payloads if p in seen]
    elif spec.payloads == "unseen":
        chosen = [p for p in payloads if p not in seen]
    else:
        chosen = list(payloads)
    if not chosen:
        return []
    return [chosen] if spec.pooled else [[p] for p in chosen]


def _scope(pls: Sequence[float], spec: TargetSpec, unseen: Sequence[float]) -> str:
    text = ", ".join(f"{p:g}" for p in pls) + " kg"
    if any(p in unseen for p in pls) and len(pls) == 1:
        text += " (unseen)"
    return ("pooled " + text) if spec.pooled else text


def evaluate_target(
    spec: TargetSpec,
    runs: Mapping[str, Sequence[RunRecord]],
    payloads: Sequence[float],
    seen_payloads: Sequence[float],
    samples: int = 2000,
    seed: int = 0,
    over_budget: Mapping[str, Collection[float]] | None = None,
) -> list[TargetResult]:
    """The checks of one target (one per payload, or one pooled).

    Args:
        spec: the target.
        runs: method → its runs.
        payloads: the evaluation payloads.
        seen_payloads: the training payloads.
        samples: bootstrap resamples.
        seed: bootstrap seed.
        over_budget: reference method → payloads where its plan was flagged not within budget (a
            check against it at such a payload reads n/a).
    """
    unseen = [p for p in payloads if p not in seen_payloads]
    sets = _payload_sets(spec, payloads, seen_payloads)
    if not sets:
        return [TargetResult(spec.label, spec.kind, "—", "", "—", None, "no such payload")]
    out = []
    for pls in sets:
        scope = _scope(pls, spec, unseen)
        flagged = [
            f"{m} at {p:g} kg"
            for m in (spec.reference, spec.baseline)
            if m and over_budget and m in over_budget
            for p in pls
            if p in over_budget[m]
        ]
        if flagged:
            out.append(
                TargetResult(
                    spec.label,
                    spec.kind,
                    scope,
                    "",
                    "—",
                    None,
                    f"reference not within budget: {', '.join(flagged)}",
                )
            )
            continue
        out.append(_check(spec, runs, pls, scope, samples, seed))
    return out


def _check(
    spec: TargetSpec,
    runs: Mapping[str, Sequence[RunRecord]],
    pls: Sequence[float],
    scope: str,
    samples: int,
    seed: int,
) -> TargetResult:
    def sel(method: str | None) -> list[RunRecord]:
        return [r for r in runs.get(method or "", ()) if r.payload_kg in pls]

    def na(req: str, note: str, measured: str = "—") -> TargetResult:
        return TargetResult(spec.label, spec.kind, scope, req, measured, None, note)

    a, b, base = sel(spec.method), sel(spec.reference), sel(spec.baseline)
    t = spec.threshold
    kind = spec.kind
    if not a or (kind in _NEEDS_REFERENCE and not b) or (kind == "gap_closed" and not base):
        missing = [
            m for m, rs in ((spec.method, a), (spec.reference, b), (spec.baseline, base)) if m and not rs
        ]
        return na("", f"not run: {', '.join(missing)}")
    n_pairs = len(paired(a, b)) if b else len(a)
    if spec.min_pairs and n_pairs < spec.min_pairs:
        return na("", f"underpowered: {n_pairs} runs, needs {spec.min_pairs}")
    if kind == "fall_rate_max":
        k, n = sum(r.falls for r in a), len(a)
        lo, hi = wilson(k, n)
        req = f"fall rate{' (upper 95 % bound)' if spec.bound == 'upper' else ''} ≤ {100 * t:.2f}%"
        measured = f"{k}/{n} = {100 * k / n:.2f}%{_ci(lo, hi, 2, 100)}"
        if spec.bound == "upper":  # the interval's upper end is the measurement: no straddle to judge
            return TargetResult(spec.label, kind, scope, req, measured, hi <= t)
        return _held(spec, scope, req, measured, lo, hi, "le")
    if kind == "fall_not_worse":
        c = compare(spec.method, a, spec.reference or "", b, samples=samples, seed=seed)
        req = f"not more falls than {spec.reference} (exact one-sided McNemar p ≥ {spec.alpha:g})"
        measured = (
            f"falls {fmt_rate(c.falls_a, c.n_pairs)} vs {fmt_rate(c.falls_b, c.n_pairs)} on paired runs "
            f"(only {spec.method}: {c.only_a}, only {spec.reference}: {c.only_b}); p = {c.p_a_worse:.3f}"
        )
        return TargetResult(spec.label, kind, scope, req, measured, c.p_a_worse >= spec.alpha)
    if kind == "time_ratio":
        pairs = [(x, y) for x, y in paired(a, b) if x.completed and y.completed]
        r, lo, hi = bootstrap_ratio_ci(
            [x.completion_time_s for x, _ in pairs], [y.completion_time_s for _, y in pairs], samples, seed
        )
        req = f"mean time ≤ {t:g} × {spec.reference}'s"
        if not math.isfinite(r):
            return na(req, "no run finished by both")
        return _held(spec, scope, req, f"{_f(r)}×{_ci(lo, hi)} on {len(pairs)} pairs", lo, hi, "le")
    if kind == "paired_time_faster":
        c = compare(spec.method, a, spec.reference or "", b, samples=samples, seed=seed)
        req = f"paired time difference vs {spec.reference}: 95 % interval below {-t if t else 0:g} s"
        if not math.isfinite(c.time_diff_hi_s):
            return na(req, "too few runs finished by both")
        measured = (
            f"{c.time_diff_s:+.2f} s{_ci(c.time_diff_lo_s, c.time_diff_hi_s, 2)} on {c.n_time_pairs} pairs"
        )
        verdict = True if c.time_diff_hi_s < -t else (False if c.time_diff_lo_s >= -t else None)
        note = "" if verdict is not None else "underpowered: the 95 % interval straddles the threshold"
        return TargetResult(spec.label, kind, scope, req, measured, verdict, note)
    if kind == "gap_closed":
        by_b = {r.pair_key: r for r in b}
        by_base = {r.pair_key: r for r in base}
        triples = [
            (x, by_b[x.pair_key], by_base[x.pair_key])
            for x in a
            if x.pair_key in by_b and x.pair_key in by_base
        ]
        triples = [tr for tr in triples if all(r.completed for r in tr)]
        gains = [z.completion_time_s - x.completion_time_s for x, _, z in triples]
        gaps = [z.completion_time_s - y.completion_time_s for _, y, z in triples]
        req = (
            f"closes ≥ {100 * t:.0f}% of the {spec.baseline} → {spec.reference} time gap, "
            f"falls not above {spec.baseline}'s"
        )
        if not triples or sum(gaps) <= 0:
            return na(req, "no gap to close" if triples else "no run finished by all three")
        frac, lo, hi = bootstrap_ratio_ci(gains, gaps, samples, seed)
        c = compare(spec.method, a, spec.baseline or "", base, samples=samples, seed=seed)
        gap_side = _side(lo, hi, t, "ge")
        ok: bool | None = False if (gap_side is False or c.p_a_worse < spec.alpha) else gap_side
        measured = (
            f"{100 * frac:.0f}%{_ci(lo, hi, 0, 100)} of a {sum(gaps) / len(gaps):.2f} s gap on "
            f"{len(triples)} runs; falls {fmt_rate(c.falls_a, c.n_pairs)} vs "
            f"{fmt_rate(c.falls_b, c.n_pairs)} (p = {c.p_a_worse:.3f})"
        )
        note = "" if ok is not None else "underpowered: the 95 % interval straddles the threshold"
        return TargetResult(spec.label, kind, scope, req, measured, ok, note)
    if kind == "per_patch_command":
        req = f"mean command on {spec.terrain} {'≥' if spec.op == 'ge' else '≤'} {t:g} m/s"
        if not any(
            isinstance(p, Mapping) and "mean_command_mps" in p
            for r in a
            for p in (r.raw.get("per_patch") or [])
        ):
            return na(req, "missing key: per_patch mean_command_mps")
        values = [
            p.command_mps
            for r in a
            for p in r.patches
            if p.terrain == spec.terrain and math.isfinite(p.command_mps)
        ]
        m, lo, hi = bootstrap_mean_ci(values, samples, seed)
        if not math.isfinite(m):
            return na(req, f"no {spec.terrain} patch driven")
        return _held(
            spec, scope, req, f"{m:.3f} m/s{_ci(lo, hi)} over {len(values)} patches", lo, hi, spec.op
        )
    if kind in ("command_drop", "command_ratio"):
        return _command_check(spec, a, b, scope, samples, seed)
    if kind == "payload_mae":
        req = f"payload estimate MAE ≤ {t:g} kg"
        errors = [
            abs(r.payload_estimate_kg - r.payload_kg) for r in a if math.isfinite(r.payload_estimate_kg)
        ]
        if not errors:
            return na(req, "missing key: payload_estimate_kg")
        m, lo, hi = bootstrap_mean_ci(errors, samples, seed)
        return _held(spec, scope, req, f"{m:.3f} kg{_ci(lo, hi)} over {len(errors)} runs", lo, hi, "le")
    if kind == "fall_calibrated":
        req = "mean predicted_fall_prob inside the Wilson 95 % interval of the measured fall rate"
        predicted = [r.predicted_fall_prob for r in a if math.isfinite(r.predicted_fall_prob)]
        if not predicted:
            return na(req, "missing key: predicted_fall_prob")
        k, n = sum(r.falls for r in a), len(a)
        lo, hi = wilson(k, n)
        mean_p = sum(predicted) / len(predicted)
        measured = (
            f"predicted {100 * mean_p:.2f}% (mean of {len(predicted)} runs) vs measured "
            f"{k}/{n} = {100 * k / n:.2f}%{_ci(lo, hi, 2, 100)}"
        )
        return TargetResult(spec.label, kind, scope, req, measured, lo <= mean_p <= hi)
    # jerk_reduction
    pairs = paired(a, b)
    r, lo, hi = bootstrap_ratio_ci(
        [x.mean_jerk for x, _ in pairs], [y.mean_jerk for _, y in pairs], samples, seed
    )
    req = f"mean jerk ≥ {100 * t:.0f}% below {spec.reference}'s"
    if not math.isfinite(r):
        return na(req, "no paired runs with jerk")
    return _held(
        spec, scope, req, f"{100 * (1 - r):.1f}%{_ci(1 - hi, 1 - lo, 1, 100)} lower", 1 - hi, 1 - lo, "ge"
    )


def _terrain_command(record: RunRecord, terrain: str) -> float:
    """Mean commanded speed of one run on the ``terrain`` patches it drove (NaN: none)."""
    values = [p.command_mps for p in record.patches if p.terrain == terrain and math.isfinite(p.command_mps)]
    return sum(values) / len(values) if values else math.nan


def _command_check(
    spec: TargetSpec, a: Sequence[RunRecord], b: Sequence[RunRecord], scope: str, samples: int, seed: int
) -> TargetResult:
    """``command_drop`` (between two payloads of ``a``) and ``command_ratio`` (``a`` against ``b``)."""
    terrain, t = spec.terrain or "", spec.threshold
    if spec.kind == "command_drop":
        assert isinstance(spec.payloads, list)
        hi_kg, lo_kg = spec.payloads
        req = f"mean {terrain} command at {hi_kg:g} kg − at {lo_kg:g} kg ≥ {t:g} m/s"
        at = {
            kg: {(r.course, r.seed): _terrain_command(r, terrain) for r in a if r.payload_kg == kg}
            for kg in (hi_kg, lo_kg)
        }
        keys = sorted(k for k in at[hi_kg] if k in at[lo_kg])
        diffs = [at[hi_kg][k] - at[lo_kg][k] for k in keys]
        diffs = [d for d in diffs if math.isfinite(d)]
        if not diffs:
            return TargetResult(
                spec.label, spec.kind, scope, req, "—", None, f"no seed drove {terrain} at both"
            )
        m, lo, hi = bootstrap_mean_ci(diffs, samples, seed)
        return _held(
            spec, scope, req, f"{m:+.3f} m/s{_ci(lo, hi)} on {len(diffs)} paired seeds", lo, hi, "ge"
        )
    req = f"mean {terrain} command ≥ {t:g} × {spec.reference}'s"
    pairs = [(_terrain_command(x, terrain), _terrain_command(y, terrain)) for x, y in paired(a, b)]
    pairs = [(x, y) for x, y in pairs if math.isfinite(x) and math.isfinite(y)]
    if not pairs:
        return TargetResult(spec.label, spec.kind, scope, req, "—", None, f"no pair drove {terrain}")
    r, lo, hi = bootstrap_ratio_ci([x for x, _ in pairs], [y for _, y in pairs], samples, seed)
    return _held(spec, scope, req, f"{_f(r)}×{_ci(lo, hi)} on {len(pairs)} pairs", lo, hi, "ge")


def evaluate_targets(
    specs: Sequence[TargetSpec],
    runs: Mapping[str, Sequence[RunRecord]],
    payloads: Sequence[float],
    seen_payloads: Sequence[float],
    samples: int = 2000,
    seed: int = 0,
    over_budget: Mapping[str, Collection[float]] | None = None,
) -> list[TargetResult]:
    """Every check of every target, in config order (``over_budget``: see :func:`evaluate_target`)."""
    out: list[TargetResult] = []
    for spec in specs:
        out += evaluate_target(spec, runs, payloads, seen_payloads, samples, seed, over_budget)
    return out
