"""Statistics of the benchmark: intervals on fall rates, paired tests, the per-crossing hazard table.

- Fall rates carry Wilson 95 % score intervals (right at 0/n and n/n, where the normal interval
  collapses).
- Two methods are compared on the runs they share (same course, payload and seed): falls with the
  exact McNemar test on the discordant pairs, completion times with a percentile bootstrap interval
  of the mean paired difference (fixed RNG seed: the same runs give the same interval).
- The hazard table (per terrain × commanded speed × payload, the patch crossings attempted and the
  falls) and the Wilson interval live in :mod:`panos.hazard` (:mod:`~panos.hazard.crossings`,
  :mod:`~panos.hazard.intervals`).
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from panos.eval.records import RunRecord, num
from panos.hazard.intervals import wilson
from panos.metrics.stability import IMU_NAMES, mean_of


def binom_cdf(k: int, n: int, p: float = 0.5) -> float:
    """P(X ≤ k) for X ~ Binomial(n, p), exactly."""
    if k < 0:
        return 0.0
    if k >= n:
        return 1.0
    return float(sum(math.comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(k + 1)))


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value for ``b`` and ``c`` discordant pairs (1.0 when none)."""
    n = b + c
    if n == 0:
        return 1.0
    return min(1.0, 2.0 * binom_cdf(min(b, c), n))


def mcnemar_one_sided(b: int, c: int) -> float:
    """Exact one-sided p-value that the first method falls *more* (``b``: pairs where only it fell)."""
    n = b + c
    return 1.0 if n == 0 else 1.0 - binom_cdf(b - 1, n)


def fisher_greater(k1: int, n1: int, k2: int, n2: int) -> float:
    """Exact one-sided Fisher p-value that group 1 (``k1`` of ``n1``) has the higher rate than group 2.

    The probability, with both margins fixed, of group 1 holding ``k1`` or more of the ``k1 + k2``
    events (hypergeometric upper tail).

    Raises:
        ValueError: a count outside ``[0, n]``.
    """
    if not (0 <= k1 <= n1 and 0 <= k2 <= n2):
        raise ValueError(f"counts must lie within [0, n], got {k1}/{n1} and {k2}/{n2}")
    k, n = k1 + k2, n1 + n2
    total = math.comb(n, k)
    tail = sum(math.comb(n1, i) * math.comb(n2, k - i) for i in range(k1, min(k, n1) + 1))
    return tail / total


def bootstrap_mean_ci(
    values: Sequence[float], samples: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float, float]:
    """Mean of ``values`` and a percentile bootstrap interval (deterministic for a given seed)."""
    x = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    if x.size == 0:
        return math.nan, math.nan, math.nan
    if x.size == 1:
        return float(x[0]), math.nan, math.nan
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(samples, x.size))].mean(axis=1)
    a = (1.0 - level) / 2
    return float(x.mean()), float(np.quantile(means, a)), float(np.quantile(means, 1 - a))


def bootstrap_ratio_ci(
    num: Sequence[float], den: Sequence[float], samples: int = 2000, seed: int = 0, level: float = 0.95
) -> tuple[float, float, float]:
    """``mean(num) / mean(den)`` over paired values with a paired percentile bootstrap interval."""
    pairs = [(a, b) for a, b in zip(num, den, strict=True) if math.isfinite(a) and math.isfinite(b)]
    if not pairs:
        return math.nan, math.nan, math.nan
    arr = np.asarray(pairs, dtype=float)
    point = float(arr[:, 0].mean() / arr[:, 1].mean())
    if len(arr) == 1:
        return point, math.nan, math.nan
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(arr), size=(samples, len(arr)))
    ratios = arr[idx, 0].mean(axis=1) / arr[idx, 1].mean(axis=1)
    a = (1.0 - level) / 2
    return point, float(np.quantile(ratios, a)), float(np.quantile(ratios, 1 - a))


# --------------------------------------------------------------------------------------------
# Aggregates
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Stats:
    """Aggregates of one method over a set of runs.

    Jerk, vibration and slip average every run as driven (a fall is instability too); completion time
    and speed only the runs that finished. Falls carry their Wilson interval.
    """

    n_runs: int
    falls: int
    n_completed: int
    completion_time_s: float
    mean_speed_mps: float
    jerk: dict[str, float]
    mean_jerk: float
    vibration_cost_cm: float
    slip_mps: float
    stall_recoveries: int = 0
    """Manoeuvres of the robot's own stall recovery over these runs (counted, never hidden)."""
    runs_recovered: int = 0
    """Runs in which the stall recovery acted at least once."""

    @property
    def fall_rate(self) -> float:
        """Falls per run."""
        return self.falls / self.n_runs if self.n_runs else math.nan

    @property
    def fall_ci(self) -> tuple[float, float]:
        """Wilson 95 % interval of the fall rate."""
        return wilson(self.falls, self.n_runs)


def aggregate(runs: Sequence[RunRecord]) -> Stats:
    """Aggregate runs of one method."""
    done = [r for r in runs if r.completed]
    return Stats(
        n_runs=len(runs),
        falls=sum(r.falls for r in runs),
        n_completed=len(done),
        completion_time_s=mean_of([r.completion_time_s for r in done]),
        mean_speed_mps=mean_of([r.mean_speed_mps for r in done]),
        jerk={imu: mean_of([r.jerk[imu] for r in runs]) for imu in IMU_NAMES},
        mean_jerk=mean_of([r.mean_jerk for r in runs]),
        vibration_cost_cm=mean_of([r.vibration_cost_cm for r in runs]),
        slip_mps=mean_of([r.slip_mps for r in runs]),
        stall_recoveries=sum(_recoveries(r) for r in runs),
        runs_recovered=sum(1 for r in runs if _recoveries(r) > 0),
    )


def _recoveries(run: RunRecord) -> int:
    value = num(run.raw.get("stall_recoveries"))
    return int(value) if math.isfinite(value) else 0  # rows from before the recovery: none


def group_by(runs: Iterable[RunRecord], key: Callable[[RunRecord], Any]) -> dict[Any, list[RunRecord]]:
    """Runs grouped by ``key`` (insertion order kept)."""
    out: dict[Any, list[RunRecord]] = defaultdict(list)
    for r in runs:
        out[key(r)].append(r)
    return dict(out)


def fmt_rate(k: int, n: int) -> str:
    """``k/n = p % [lo, hi]`` with the Wilson interval."""
    if n == 0:
        return "—"
    lo, hi = wilson(k, n)
    return f"{k}/{n} = {100 * k / n:.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]"


# --------------------------------------------------------------------------------------------
# Paired comparisons
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Comparison:
    """Method ``a`` against method ``b`` on their shared runs (``payload_kg`` None: pooled).

    Attributes:
        a: first method.
        b: second method.
        payload_kg: the payload, None when pooled over payloads.
        n_pairs: shared (course, payload, seed) runs.
        falls_a: falls of ``a`` on them.
        falls_b: falls of ``b`` on them.
        only_a: pairs where only ``a`` fell.
        only_b: pairs where only ``b`` fell.
        p_mcnemar: two-sided exact McNemar p-value.
        p_a_worse: exact one-sided p-value that ``a`` falls more.
        n_time_pairs: pairs where both finished.
        time_diff_s: mean completion time of ``a`` minus ``b`` on those.
        time_diff_lo_s: lower end of its 95 % bootstrap interval.
        time_diff_hi_s: upper end.
    """

    a: str
    b: str
    payload_kg: float | None
    n_pairs: int
    falls_a: int
    falls_b: int
    only_a: int
    only_b: int
    p_mcnemar: float
    p_a_worse: float
    n_time_pairs: int
    time_diff_s: float
    time_diff_lo_s: float
    time_diff_hi_s: float

    def to_json(self) -> dict[str, Any]:
        """As a plain dict."""
        return asdict(self)


def paired(a: Sequence[RunRecord], b: Sequence[RunRecord]) -> list[tuple[RunRecord, RunRecord]]:
    """Runs of two methods on the same course, payload and seed, in a fixed order."""
    by_key = {r.pair_key: r for r in b}
    return sorted(((r, by_key[r.pair_key]) for r in a if r.pair_key in by_key), key=lambda p: p[0].pair_key)


def compare(
    name_a: str,
    runs_a: Sequence[RunRecord],
    name_b: str,
    runs_b: Sequence[RunRecord],
    payload_kg: float | None = None,
    samples: int = 2000,
    seed: int = 0,
) -> Comparison:
    """Paired comparison of two methods' runs (restricted to ``payload_kg`` when given)."""
    if payload_kg is not None:
        runs_a = [r for r in runs_a if r.payload_kg == payload_kg]
        runs_b = [r for r in runs_b if r.payload_kg == payload_kg]
    pairs = paired(runs_a, runs_b)
    only_a = sum(1 for x, y in pairs if x.fell and not y.fell)
    only_b = sum(1 for x, y in pairs if y.fell and not x.fell)
    diffs = [x.completion_time_s - y.completion_time_s for x, y in pairs if x.completed and y.completed]
    mean, lo, hi = bootstrap_mean_ci(diffs, samples, seed)
    return Comparison(
        a=name_a,
        b=name_b,
        payload_kg=payload_kg,
        n_pairs=len(pairs),
        falls_a=sum(x.falls for x, _ in pairs),
        falls_b=sum(y.falls for _, y in pairs),
        only_a=only_a,
        only_b=only_b,
        p_mcnemar=mcnemar_exact(only_a, only_b),
        p_a_worse=mcnemar_one_sided(only_a, only_b),
        n_time_pairs=len(diffs),
        time_diff_s=mean,
        time_diff_lo_s=lo,
        time_diff_hi_s=hi,
    )
