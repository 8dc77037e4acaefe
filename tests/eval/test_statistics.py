"""Statistics against known values: Wilson, exact McNemar, bootstrap determinism, hazard table."""

from __future__ import annotations

import numpy as np
import pytest

from panos.eval import statistics as st
from panos.eval.records import record_from_row
from panos.hazard.crossings import hazard_json, hazard_table
from panos.hazard.intervals import wilson


def test_wilson_known_values() -> None:
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.27753, abs=1e-4)
    lo, hi = wilson(5, 10)
    assert (lo, hi) == pytest.approx((0.23659, 0.76341), abs=1e-4)
    lo, hi = wilson(10, 10)
    assert hi == 1.0 and lo == pytest.approx(0.72247, abs=1e-4)
    assert wilson(0, 0) == (0.0, 1.0)  # no evidence: every rate possible (one interval, panos.hazard)
    with pytest.raises(ValueError):
        wilson(3, 2)


def test_mcnemar_exact_known_values() -> None:
    assert st.mcnemar_exact(0, 0) == 1.0
    assert st.mcnemar_exact(0, 5) == pytest.approx(2 / 32)
    assert st.mcnemar_exact(1, 9) == pytest.approx(2 * 11 / 1024)
    assert st.mcnemar_exact(3, 3) == 1.0
    # One-sided: only a fell, 4 times: P(X ≥ 4 | n = 4) = 1/16.
    assert st.mcnemar_one_sided(4, 0) == pytest.approx(1 / 16)
    assert st.mcnemar_one_sided(0, 4) == 1.0


def test_bootstrap_is_deterministic_and_covers_the_mean() -> None:
    rng = np.random.default_rng(3)
    x = list(rng.normal(2.0, 1.0, 50))
    a = st.bootstrap_mean_ci(x, 1000, seed=7)
    assert a == st.bootstrap_mean_ci(x, 1000, seed=7)
    assert a != st.bootstrap_mean_ci(x, 1000, seed=8)
    assert a[1] < a[0] < a[2] and a[0] == pytest.approx(float(np.mean(x)))
    r, lo, hi = st.bootstrap_ratio_ci([2.0, 4.0, 6.0], [1.0, 2.0, 3.0], 500)
    assert r == pytest.approx(2.0) and lo == pytest.approx(2.0) and hi == pytest.approx(2.0)


def _row(method: str, seed: int, fell_on: int | None, time_s: float = 10.0) -> dict[str, object]:
    patches = [
        {
            "name": n,
            "terrain": n,
            "x_start": 2.0 * k,
            "x_end": 2.0 * k + 2,
            "crossed": fell_on is None or k < fell_on,
        }
        for k, n in enumerate(("concrete", "pebble", "gravel"))
    ]
    return {
        "method": method,
        "course": "c",
        "payload_kg": 3.0,
        "seed": seed,
        "fell": fell_on is not None,
        "completion_time_s": None if fell_on is not None else time_s,
        "per_patch": patches,
        "controller": method,
    }


def test_hazard_table_and_paired_comparison() -> None:
    rows = [_row("constant:0.8", s, 1 if s < 2 else None, 12.0) for s in range(5)]
    rows += [_row("constant:0.4", s, None, 20.0) for s in range(5)]
    records = [record_from_row(r) for r in rows]
    table = hazard_table(records, [0.4, 0.8])
    assert table[("pebble", 0.8, 3.0)].crossings == 5 and table[("pebble", 0.8, 3.0)].falls == 2
    assert table[("gravel", 0.8, 3.0)].crossings == 3  # the two that fell never reached it
    assert table[("concrete", 0.4, 3.0)].falls == 0
    fast = [r for r in records if r.method == "constant:0.8"]
    slow = [r for r in records if r.method == "constant:0.4"]
    c = st.compare("fast", fast, "slow", slow)
    assert (c.n_pairs, c.only_a, c.only_b, c.n_time_pairs) == (5, 2, 0, 3)
    assert c.time_diff_s == pytest.approx(-8.0) and c.p_mcnemar == pytest.approx(0.5)
    assert hazard_json(table)[0]["ci_hi"] > 0


def test_stall_recoveries_are_counted_per_method_and_old_rows_count_none() -> None:
    rows = [{**_row("constant:0.3", s, None), "stall_recoveries": n} for s, n in enumerate((0, 2, 1, 0))]
    rows.append(_row("constant:0.3", 9, None))  # a row stored before the recovery existed
    stats = st.aggregate([record_from_row(r) for r in rows])
    assert stats.stall_recoveries == 3 and stats.runs_recovered == 2


def test_fisher_one_sided_matches_the_hypergeometric_tail() -> None:
    # 3 of 3 against 0 of 3: the most extreme of C(6, 3) = 20 equally likely splits
    assert st.fisher_greater(3, 3, 0, 3) == pytest.approx(1 / 20)
    assert st.fisher_greater(0, 3, 3, 3) == pytest.approx(1.0)
    # the payload check, before the recovery: 28/67 at 4.5 kg against 9/71 at 0 kg
    assert st.fisher_greater(28, 67, 9, 71) < 1e-3
    assert st.fisher_greater(9, 71, 28, 67) > 0.99
    with pytest.raises(ValueError, match="counts"):
        st.fisher_greater(5, 3, 0, 3)
