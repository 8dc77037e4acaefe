"""Monotone reference derivation from a synthetic hazard table."""

from __future__ import annotations

import numpy as np
import pytest

from panos.eval import references as rf
from panos.eval.statistics import HazardCell


def test_pava_pools_violators_and_skips_unknowns() -> None:
    assert rf.pava([0.0, 0.3, 0.1, 0.5], [1, 1, 1, 1]) == pytest.approx([0.0, 0.2, 0.2, 0.5])
    assert rf.pava([0.2, 0.0], [3, 1]) == pytest.approx([0.15, 0.15])
    out = rf.pava([0.1, 9.0, 0.0], [1, 0, 1])
    assert out[0] == pytest.approx(0.05) and np.isnan(out[1]) and out[2] == pytest.approx(0.05)


def test_monotone_surface_is_monotone_in_both_axes() -> None:
    rng = np.random.default_rng(0)
    rates = rng.uniform(0, 1, (6, 4))
    weights = rng.integers(1, 30, (6, 4)).astype(float)
    fit = rf.monotone_surface(rates, weights)
    assert np.all(np.diff(fit, axis=0) >= -1e-12) and np.all(np.diff(fit, axis=1) >= -1e-12)


def _table() -> dict[tuple[str, float, float], HazardCell]:
    """Concrete never falls; pebble falls above 0.45 with payload and above 0.75 without, with a
    noisy non-monotone dip (0.9 at 0 kg: 0 falls, 0.75: 2 falls)."""
    falls = {
        (0.3, 0.0): 0, (0.45, 0.0): 0, (0.6, 0.0): 0, (0.75, 0.0): 2, (0.9, 0.0): 0, (1.2, 0.0): 10,
        (0.3, 4.0): 0, (0.45, 4.0): 0, (0.6, 4.0): 6, (0.75, 4.0): 12, (0.9, 4.0): 20, (1.2, 4.0): 30,
    }  # fmt: skip
    table: dict[tuple[str, float, float], HazardCell] = {}
    for (v, p), k in falls.items():
        table[("pebble", v, p)] = HazardCell(
            crossings=40, falls=k, metres=240.0, time_s=6.0 / v * 40, timed=40
        )
        table[("concrete", v, p)] = HazardCell(
            crossings=40, falls=0, metres=240.0, time_s=6.0 / v * 40, timed=40
        )
    return table


def test_references_keep_the_budget_and_the_blind_one_is_slower() -> None:
    layout = [("concrete", "concrete", 6.0), ("pebble", "pebble", 6.0), ("concrete2", "concrete", 6.0)]
    refs = rf.derive_references(_table(), {"c": layout}, [0.0, 4.0], budget=0.02)
    # The 0 kg pebble dip at 0.9 is pooled with 0.75 (monotone): neither keeps a 2 % budget.
    assert refs.terrain[("c", 0.0)].speeds == [1.2, 0.6, 1.2]
    assert refs.terrain[("c", 4.0)].speeds == [1.2, 0.45, 1.2]
    assert refs.blind[("c", 0.0)].speeds == [1.2, 0.45, 1.2] == refs.blind[("c", 4.0)].speeds
    assert refs.oracle[("c", 0.0)].speeds == [0.6] * 3 and refs.oracle[("c", 4.0)].speeds == [0.45] * 3
    for plans in (refs.oracle, refs.terrain, refs.blind):
        assert all(p.within_budget and p.fall_prob <= 0.02 for p in plans.values())
    gap = refs.blind[("c", 0.0)].time_s - refs.terrain[("c", 0.0)].time_s
    assert gap == pytest.approx(6.0 / 0.45 - 6.0 / 0.6)  # the ceiling of payload awareness here
    assert refs.blind[("c", 4.0)].time_s == pytest.approx(refs.terrain[("c", 4.0)].time_s)
    # A looser budget allows faster pebble where the evidence says so.
    loose = rf.derive_references(_table(), {"c": layout}, [0.0, 4.0], budget=0.2)
    assert loose.terrain[("c", 4.0)].speeds[1] == 0.6


def test_longer_patches_are_riskier() -> None:
    model = rf.fit_hazard(_table())
    i, j = model.speeds.index(0.6), model.payloads.index(4.0)
    p6, _ = model.patch("pebble", 6.0, i, j)
    p12, _ = model.patch("pebble", 12.0, i, j)
    assert p6 == pytest.approx(6 / 40) and p12 == pytest.approx(1 - (1 - 6 / 40) ** 2)
