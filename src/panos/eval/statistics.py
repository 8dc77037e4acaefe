"""Statistics of the benchmark: intervals on fall rates, paired tests, the per-crossing hazard table.

- Fall rates carry Wilson 95 % score intervals (right at 0/n and n/n, where the normal interval
  collapses).
- Two methods are compared on the runs they share (same course, payload and seed): falls with the
  exact McNemar test on the discordant pairs, completion times with a percentile bootstrap interval
  of the mean paired difference (fixed RNG seed: the same runs give the same interval).
- The hazard table counts, per terrain × commanded speed × payload, the patch crossings that were
  attempted (crossed, or fallen on) and the falls, from every run's ``per_patch`` entries.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from panos.eval.records import RunRecord
from panos.eval.records import num as as_number
from panos.metrics.stability import IMU_NAMES, mean_of

Z95 = 1.959963984540054


def wilson(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``k / n`` (``(nan, nan)`` for ``n = 0``)."""
    if n <= 0:
        return math.nan, math.nan
    if not 0 <= k <= n:
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return lo, hi


def beta_cdf(x: float, a: float, b: float) -> float:
    """Regularised incomplete beta ``I_x(a, b)``: P(X ≤ x) for X ~ Beta(a, b) (no SciPy needed).

    Lentz's continued fraction, evaluated on the side where it converges fast.
    """
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    if x > (a + 1.0) / (a + b + 2.0):
        return 1.0 - beta_cdf(1.0 - x, b, a)
    log_front = a * math.log(x) + b * math.log1p(-x) - math.log(a)
    log_front -= math.lgamma(a) + math.lgamma(b) - math.lgamma(a + b)
    tiny, c, d = 1e-300, 1.0, 1.0 - (a + b) * x / (a + 1.0)
    d = 1.0 / (d if abs(d) > tiny else tiny)
    f = d
    for m in range(1, 500):
        for num in (
            m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
            -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1)),
        ):
            d = 1.0 + num * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + num / c
            c = c if abs(c) > tiny else tiny
            f *= c * d
        if abs(c * d - 1.0) < 1e-14:
            break
    return math.exp(log_front) * f


def beta_quantile(q: float, a: float, b: float) -> float:
    """The ``q`` quantile of Beta(a, b) (bisection on :func:`beta_cdf`, to 1e-12)."""
    if not 0.0 < q < 1.0:
        raise ValueError(f"quantile level must be in (0, 1), got {q}")
    lo, hi = 0.0, 1.0
    while hi - lo > 1e-12:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if beta_cdf(mid, a, b) < q else (lo, mid)
    return 0.5 * (lo + hi)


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
    value = as_number(run.raw.get("stall_recoveries"))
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


# --------------------------------------------------------------------------------------------
# Per-crossing hazard table
# --------------------------------------------------------------------------------------------

HazardKey = tuple[str, float, float]  # terrain, commanded speed, payload


@dataclass
class HazardCell:
    """Crossings of one terrain at one commanded speed and payload.

    Attributes:
        crossings: patches attempted (crossed, or fallen on).
        falls: falls on them.
        metres: patch length attempted (for per-metre rates).
        time_s: summed crossing time of the crossings that finished.
        timed: how many crossings ``time_s`` sums.
    """

    crossings: int = 0
    falls: int = 0
    metres: float = 0.0
    time_s: float = 0.0
    timed: int = 0

    @property
    def rate(self) -> float:
        """Falls per crossing."""
        return self.falls / self.crossings if self.crossings else math.nan

    @property
    def seconds_per_metre(self) -> float:
        """Mean crossing time per metre of the finished crossings (NaN when none)."""
        metres = self.metres * self.timed / self.crossings if self.crossings else 0.0
        return self.time_s / metres if self.timed and metres > 0 else math.nan


def snap(value: float, grid: Sequence[float]) -> float:
    """The grid value nearest to ``value`` (the value itself when the grid is empty)."""
    return min(grid, key=lambda g: abs(g - value)) if grid else round(value, 3)


def crossings(run: RunRecord) -> list[tuple[int, bool]]:
    """(patch index, fell on it) of every patch the run attempted: each crossed patch and the patch
    it fell on (the first one it did not cross)."""
    out = []
    for k, p in enumerate(run.patches):
        if p.crossed:
            out.append((k, False))
        else:
            if run.fell:
                out.append((k, True))
            break
    return out


def hazard_table(runs: Iterable[RunRecord], speed_grid: Sequence[float] = ()) -> dict[HazardKey, HazardCell]:
    """Crossings and falls per (terrain, commanded speed, payload); speeds snapped to ``speed_grid``.

    Crossings without a known command (older model runs) are left out.
    """
    table: dict[HazardKey, HazardCell] = defaultdict(HazardCell)
    for r in runs:
        for k, fell in crossings(r):
            p = r.patches[k]
            if not math.isfinite(p.command_mps):
                continue
            cell = table[(p.terrain, snap(p.command_mps, speed_grid), r.payload_kg)]
            cell.crossings += 1
            cell.falls += int(fell)
            cell.metres += p.length_m if math.isfinite(p.length_m) else 0.0
            if not fell and math.isfinite(p.time_s):
                cell.time_s += p.time_s
                cell.timed += 1
    return dict(sorted(table.items()))


def hazard_json(table: Mapping[HazardKey, HazardCell]) -> list[dict[str, Any]]:
    """The table as rows for ``results.json`` (``hazard``)."""
    out = []
    for (terrain, speed, payload), c in table.items():
        lo, hi = wilson(c.falls, c.crossings)
        out.append(
            {
                "terrain": terrain,
                "command_mps": speed,
                "payload_kg": payload,
                "crossings": c.crossings,
                "falls": c.falls,
                "rate": c.rate,
                "ci_lo": lo,
                "ci_hi": hi,
            }
        )
    return out
