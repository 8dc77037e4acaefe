"""Derived figures of the report: the jerk–speed fit, Pareto points, and the paired comparisons.

- Excess jerk: per course × payload, ``J ≈ a + b·v`` is fitted by least squares on the constant runs
  that did not fall (the curve of stable walking), ``v`` the run's measured mean speed; a method's
  excess is ``J̄_method − (a + b·v̄_method)`` over the same cell, averaged over cells.
- Pareto points: per method and payload (and pooled), the fall rate with its Wilson interval and the
  mean completion time of the finished runs with its bootstrap interval; a method's *family* (the
  constant sweep, a trained model at its caution settings, a reference) makes one curve.
- Comparisons: every pair a target names, and ``panos`` against the other methods, paired on shared
  seeds, per payload and pooled.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from panos.eval.methods import NOMINAL, PANOS, REFERENCES, parse_method
from panos.eval.records import RunRecord
from panos.eval.statistics import Comparison, bootstrap_mean_ci, compare, group_by
from panos.eval.targets import TargetSpec
from panos.hazard.intervals import wilson
from panos.metrics.stability import mean_of


def fit_jerk_speed(runs: Iterable[RunRecord]) -> dict[tuple[str, float], tuple[float, float]]:
    """Per (course, payload): least-squares ``(a, b)`` of ``J ≈ a + b·v`` on non-falling constant runs.

    Uses every constant run when fewer than two distinct speeds did not fall; cells with fewer than
    two distinct speeds at all are left out.
    """
    sweep = [r for r in runs if r.method.startswith("constant:")]
    out: dict[tuple[str, float], tuple[float, float]] = {}
    for cell, rs in group_by(sweep, lambda r: r.cell).items():
        for candidate in ([r for r in rs if not r.fell], rs):
            pts = [(r.mean_speed_mps, r.mean_jerk) for r in candidate]
            pts = [(v, j) for v, j in pts if math.isfinite(v) and math.isfinite(j)]
            if len({round(v, 6) for v, _ in pts}) >= 2:
                v_arr, j_arr = np.array(pts).T
                b, a = np.polyfit(v_arr, j_arr, 1)
                out[cell] = (float(a), float(b))
                break
    return out


def excess_jerk(
    runs: Sequence[RunRecord], fits: Mapping[tuple[str, float], tuple[float, float]]
) -> dict[str, float]:
    """Per method: mean over cells of ``J̄_method − (a + b·v̄_method)``."""
    per_method: dict[str, list[float]] = {}
    for (method, course, payload), rs in group_by(runs, lambda r: (r.method, r.course, r.payload_kg)).items():
        fit = fits.get((course, payload))
        if fit is None:
            continue
        jerk = mean_of([r.mean_jerk for r in rs])
        speed = mean_of([r.mean_speed_mps for r in rs])
        if math.isfinite(jerk) and math.isfinite(speed):
            per_method.setdefault(method, []).append(jerk - (fit[0] + fit[1] * speed))
    return {m: mean_of(v) for m, v in per_method.items()}


@dataclass(frozen=True)
class ParetoPoint:
    """One method at one payload (None: pooled) on the time–fall-rate plane.

    Attributes:
        method: method name.
        family: its curve (``constant``, a training, a reference).
        payload_kg: payload, None when pooled.
        n_runs: runs.
        falls: falls.
        fall_lo: Wilson lower bound of the fall rate.
        fall_hi: upper bound.
        time_s: mean completion time of the finished runs.
        time_lo_s: bootstrap lower bound of it.
        time_hi_s: upper bound.
        order: position along the family's curve (speed, or caution).
    """

    method: str
    family: str
    payload_kg: float | None
    n_runs: int
    falls: int
    fall_lo: float
    fall_hi: float
    time_s: float
    time_lo_s: float
    time_hi_s: float
    order: float

    @property
    def fall_rate(self) -> float:
        """Falls per run."""
        return self.falls / self.n_runs if self.n_runs else math.nan


def pareto_points(
    runs: Sequence[RunRecord], caution: float, careful: float, samples: int = 2000, seed: int = 0
) -> list[ParetoPoint]:
    """Pareto points of every method, per payload and pooled."""
    out = []
    for method, rs in group_by(runs, lambda r: r.method).items():
        try:
            m = parse_method(method, caution, careful)
        except ValueError:
            continue
        order = m.speed_mps if m.speed_mps is not None else (m.caution if m.caution is not None else 0.0)
        for payload in [*sorted({r.payload_kg for r in rs}), None]:
            sel = [r for r in rs if payload is None or r.payload_kg == payload]
            k, n = sum(r.falls for r in sel), len(sel)
            lo, hi = wilson(k, n)
            t, t_lo, t_hi = bootstrap_mean_ci(
                [r.completion_time_s for r in sel if r.completed], samples, seed
            )
            out.append(ParetoPoint(method, m.family, payload, n, k, lo, hi, t, t_lo, t_hi, float(order)))
    return out


def comparison_pairs(methods: Sequence[str], targets: Sequence[TargetSpec]) -> list[tuple[str, str]]:
    """The method pairs compared in the report: every pair a target names, then ``panos`` against
    each other non-constant method, ``constant:0.45`` and the nominal speed."""
    present = set(methods)
    pairs: list[tuple[str, str]] = []
    for t in targets:
        for other in (t.reference, t.baseline):
            if other is not None and t.method in present and other in present:
                pairs.append((t.method, other))
    if PANOS in present:
        others = [
            m
            for m in methods
            if m != PANOS and (not m.startswith("constant:") or m in (NOMINAL, "constant:0.45"))
        ]
        pairs += [(PANOS, m) for m in others]
    seen: set[tuple[str, str]] = set()
    out = []
    for p in pairs:
        if p not in seen and p[0] != p[1]:
            seen.add(p)
            out.append(p)
    return out


def comparisons(
    runs: Sequence[RunRecord],
    pairs: Sequence[tuple[str, str]],
    payloads: Sequence[float],
    samples: int = 2000,
    seed: int = 0,
) -> list[Comparison]:
    """Paired comparisons of ``pairs``, per payload and pooled (pairs without shared runs left out)."""
    by_method = group_by(runs, lambda r: r.method)
    out = []
    for a, b in pairs:
        ra, rb = by_method.get(a, []), by_method.get(b, [])
        for payload in [*payloads, None]:
            c = compare(a, ra, b, rb, payload, samples, seed)
            if c.n_pairs:
                out.append(c)
    return out


def at_budget(points: Sequence[ParetoPoint], budget: float) -> dict[tuple[str, float | None], ParetoPoint]:
    """Per family and payload: the fastest point whose fall rate keeps the budget (matched fall rate).

    References are left out (they are the yardstick, not a choice of setting).
    """
    best: dict[tuple[str, float | None], ParetoPoint] = {}
    for p in points:
        if p.family in REFERENCES or not math.isfinite(p.time_s) or p.fall_rate > budget:
            continue
        key = (p.family, p.payload_kg)
        if key not in best or p.time_s < best[key].time_s:
            best[key] = p
    return best
