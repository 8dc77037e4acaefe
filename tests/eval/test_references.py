"""Monotone reference derivation from synthetic hazard tables: the old isotonic MLE and the
Jeffreys posterior pooled upwards (0/n cells are not safe)."""

from __future__ import annotations

import numpy as np
import pytest

from panos.eval import references as rf
from panos.hazard.crossings import HazardCell
from panos.hazard.evidence import fit_crossing_hazard, monotone_surface, pava
from panos.hazard.intervals import beta_cdf, beta_quantile


def test_pava_pools_violators_and_skips_unknowns() -> None:
    assert pava([0.0, 0.3, 0.1, 0.5], [1, 1, 1, 1]) == pytest.approx([0.0, 0.2, 0.2, 0.5])
    assert pava([0.2, 0.0], [3, 1]) == pytest.approx([0.15, 0.15])
    out = pava([0.1, 9.0, 0.0], [1, 0, 1])
    assert out[0] == pytest.approx(0.05) and np.isnan(out[1]) and out[2] == pytest.approx(0.05)


def test_monotone_surface_is_monotone_in_both_axes() -> None:
    rng = np.random.default_rng(0)
    rates = rng.uniform(0, 1, (6, 4))
    weights = rng.integers(1, 30, (6, 4)).astype(float)
    fit = monotone_surface(rates, weights)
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


LAYOUT = [("concrete", "concrete", 6.0), ("pebble", "pebble", 6.0), ("concrete2", "concrete", 6.0)]


def test_old_rule_references_keep_the_budget_and_the_blind_one_is_slower() -> None:
    layout = LAYOUT
    refs = rf.derive_references(_table(), {"c": layout}, [0.0, 4.0], budget=0.02, rule="isotonic-mle")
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
    loose = rf.derive_references(_table(), {"c": layout}, [0.0, 4.0], budget=0.2, rule="isotonic-mle")
    assert loose.terrain[("c", 4.0)].speeds[1] == 0.6


def test_longer_patches_are_riskier() -> None:
    model = fit_crossing_hazard(_table(), rule="isotonic-mle")
    i, j = model.speeds.index(0.6), model.payloads.index(4.0)
    p6, _ = model.patch("pebble", 6.0, i, j)
    p12, _ = model.patch("pebble", 12.0, i, j)
    assert p6 == pytest.approx(6 / 40) and p12 == pytest.approx(1 - (1 - 6 / 40) ** 2)


def _cell(v: float, k: int, n: int) -> HazardCell:
    """``k`` falls in ``n`` 6-m crossings at ``v`` m/s."""
    return HazardCell(crossings=n, falls=k, metres=6.0 * n, time_s=6.0 / v * (n - k), timed=n - k)


def _grid(
    falls: dict[tuple[float, float], tuple[int, int]], terrain: str = "pebble"
) -> dict[tuple[str, float, float], HazardCell]:
    """A one-terrain table from ``(speed, payload) → (falls, crossings)``."""
    return {(terrain, v, p): _cell(v, k, n) for (v, p), (k, n) in falls.items()}


def test_beta_cdf_and_quantile() -> None:
    assert beta_cdf(0.3, 1.0, 1.0) == pytest.approx(0.3)  # uniform
    assert beta_cdf(0.2, 1.0, 3.0) == pytest.approx(1 - 0.8**3)
    assert beta_cdf(0.5, 0.5, 0.5) == pytest.approx(0.5)
    # Jeffreys posterior after 0 falls in 8 crossings: Beta(0.5, 8.5).
    x = beta_quantile(0.9, 0.5, 8.5)
    assert beta_cdf(x, 0.5, 8.5) == pytest.approx(0.9, abs=1e-9)
    assert 0.5 / 9 < x < 1.0
    with pytest.raises(ValueError):
        beta_quantile(1.0, 1.0, 1.0)


def test_zero_fall_cells_are_not_safe() -> None:
    model = fit_crossing_hazard(_grid({(0.3, 0.0): (0, 8), (0.6, 0.0): (0, 8)}))
    h = model.hazard["pebble"]
    # The faster cell stands on its own 0/8 (Jeffreys mean 0.5/9); the slower one may pool the
    # faster, at-least-as-hazardous cell: 0/16 → 0.5/17. Neither is zero.
    assert h[1, 0] == pytest.approx(0.5 / 9) and h[0, 0] == pytest.approx(0.5 / 17)
    old = fit_crossing_hazard(_grid({(0.3, 0.0): (0, 8), (0.6, 0.0): (0, 8)}), rule="isotonic-mle")
    assert np.all(old.hazard["pebble"] == 0.0)
    upper = fit_crossing_hazard(_grid({(0.3, 0.0): (0, 8), (0.6, 0.0): (0, 8)}), quantile=0.9)
    assert np.all(upper.hazard["pebble"] > h)  # an upper credible level is more cautious
    with pytest.raises(ValueError, match="unknown hazard rule"):
        fit_crossing_hazard(_table(), rule="nope")


def test_pooling_only_upwards_never_flatters_the_fastest_safe_looking_cell() -> None:
    # Ten slow cells without a fall and one fast cell 0/8 below a dangerous one: an isotonic
    # block would pool the fast 0/8 with the slow zeros; upward pooling keeps its own evidence.
    cells = {(0.1 * i, 0.0): (0, 40) for i in range(1, 11)} | {(1.1, 0.0): (0, 8), (1.2, 0.0): (6, 8)}
    h = fit_crossing_hazard(_grid(cells)).hazard["pebble"]
    assert h[10, 0] == pytest.approx(0.5 / 9)
    assert h[0, 0] == pytest.approx(0.5 / (400 + 8 + 1))  # slow cells pool everything above them


def test_estimates_are_monotone_in_speed_and_payload() -> None:
    rng = np.random.default_rng(1)
    speeds, payloads = [0.3, 0.45, 0.6, 0.75, 0.9, 1.2], [0.0, 3.0, 4.5]
    cells = {}
    for i, v in enumerate(speeds):
        for j, p in enumerate(payloads):
            n = int(rng.integers(3, 20))
            cells[(v, p)] = (int(rng.binomial(n, min(0.9, 0.02 * (i + 1) * (j + 1)))), n)
    for q in (None, 0.75):
        h = fit_crossing_hazard(_grid(cells), quantile=q).hazard["pebble"]
        assert np.all(np.diff(h, axis=0) >= -1e-12) and np.all(np.diff(h, axis=1) >= -1e-12)
        assert np.all(h > 0)


def test_more_evidence_gives_tighter_estimates() -> None:
    def est(n: int, q: float | None) -> float:
        return float(fit_crossing_hazard(_grid({(0.3, 0.0): (0, n)}), quantile=q).hazard["pebble"][0, 0])

    for q in (None, 0.5, 0.9):
        values = [est(n, q) for n in (8, 32, 128, 512)]
        assert values == sorted(values, reverse=True) and values[-1] < 0.01
    # The same rate on four times the crossings: a tighter upper level, a closer mean.
    a = fit_crossing_hazard(_grid({(0.3, 0.0): (1, 20)}), quantile=0.9).hazard["pebble"][0, 0]
    b = fit_crossing_hazard(_grid({(0.3, 0.0): (4, 80)}), quantile=0.9).hazard["pebble"][0, 0]
    assert b < a


def test_the_chosen_plans_keep_the_budget_under_the_model() -> None:
    # Plenty of evidence: slow pebble and all of concrete never fell in thousands of crossings.
    cells = {}
    for v in (0.3, 0.6, 0.9, 1.2):
        for p in (0.0, 4.0):
            cells[("concrete", v, p)] = (0, 4000)
            k = 0 if v <= 0.6 else (40 if p == 0.0 and v == 0.9 else 400)
            cells[("pebble", v, p)] = (k, 2000)
    table = {key: _cell(key[1], k, n) for key, (k, n) in cells.items()}
    for q in (None, 0.9):
        refs = rf.derive_references(table, {"c": LAYOUT}, [0.0, 4.0], budget=0.02, quantile=q)
        assert refs.rule == "jeffreys" and refs.quantile == q
        assert refs.model is not None
        for plans in (refs.oracle, refs.terrain, refs.blind):
            for (_course, payload), plan in plans.items():
                assert plan.within_budget and plan.fall_prob <= 0.02
                j = refs.model.payloads.index(payload)
                choice = [refs.model.speeds.index(v) for v in plan.speeds]
                prob, _ = rf._evaluate(refs.model, LAYOUT, choice, j)
                assert prob == pytest.approx(plan.fall_prob)
        # Faster than the slowest constant where the evidence allows it.
        assert refs.terrain[("c", 0.0)].speeds == [1.2, 0.6, 1.2]
        assert refs.terrain[("c", 0.0)].time_s < refs.oracle[("c", 0.0)].time_s


def test_no_plan_within_budget_takes_the_slowest_and_says_so() -> None:
    # 8 crossings per cell: even 0/8 everywhere cannot show a 2 % course budget on three patches.
    table = {
        (t, v, p): HazardCell(crossings=8, falls=0, metres=48.0, time_s=48.0 / v, timed=8)
        for t in ("concrete", "pebble")
        for v in (0.3, 0.6, 1.2)
        for p in (0.0, 4.0)
    }
    refs = rf.derive_references(table, {"c": LAYOUT}, [0.0, 4.0], budget=0.02)
    for plans in (refs.oracle, refs.terrain, refs.blind):
        for plan in plans.values():
            assert not plan.within_budget and plan.speeds == [0.3] * 3 and plan.fall_prob > 0.02
    old = rf.derive_references(table, {"c": LAYOUT}, [0.0, 4.0], budget=0.02, rule="isotonic-mle")
    assert old.terrain[("c", 0.0)].speeds == [1.2] * 3 and old.terrain[("c", 0.0)].fall_prob == 0.0


def test_schedules_are_the_exact_optimum_and_awareness_never_costs_time() -> None:
    rng = np.random.default_rng(3)
    for _ in range(30):
        # random per-patch (risk cost, time) options, faster = riskier, as the hazard makes them
        options = []
        for _patch in range(4):
            costs = np.sort(rng.exponential(0.004, size=5)) * rng.uniform(0.2, 3.0)
            times = np.sort(rng.uniform(4.0, 20.0, size=5))[::-1]
            options.append(list(zip(costs.tolist(), times.tolist(), strict=True)))
        cap = float(rng.uniform(0.005, 0.03))
        best = None
        for choice in np.ndindex(*(len(r) for r in options)):
            cost = sum(options[k][i][0] for k, i in enumerate(choice))
            t = sum(options[k][i][1] for k, i in enumerate(choice))
            if cost <= cap and (best is None or t < best[0]):
                best = (t, list(choice))
        got = rf._least_time_within(options, cap)
        if best is None:
            assert got is None
        else:
            assert got is not None
            assert sum(options[k][i][1] for k, i in enumerate(got)) == pytest.approx(best[0])
    # the aware schedule at each payload is never slower than the blind one (which is feasible there)
    refs = rf.derive_references(_table(), {"c": LAYOUT * 2}, [0.0, 4.0], budget=0.05)
    for payload in (0.0, 4.0):
        assert refs.terrain[("c", payload)].time_s <= refs.blind[("c", payload)].time_s + 1e-9


def test_a_schedule_reports_the_price_at_which_the_rule_keeps_its_budget() -> None:
    """The references' per-patch options are the decision rule's (expected falls, seconds): at the
    reported price the rule alone, patch by patch, keeps the budget, and a lower price breaks it."""
    from panos.hazard.rule import cheapest

    model = fit_crossing_hazard(_table(), rule="isotonic-mle")
    for budget in (0.02, 0.2):
        plan = rf.schedule_plan(model, LAYOUT, [model.payloads.index(4.0)], budget)
        assert plan.fall_cost_s is not None and plan.price_status == "met"
        options = [
            [
                rf.patch_option(model, t, length, i, [model.payloads.index(4.0)])
                for i in range(len(model.speeds))
            ]
            for _, t, length in LAYOUT
        ]

        def falls(c: float, rows: list[list[tuple[float, float]]] = options) -> float:
            out = 0.0
            for row in rows:
                f = np.asarray([x for x, _ in row])
                out += float(f[int(cheapest(np.asarray([t for _, t in row]), f, c))])
            return out

        cap = -np.log1p(-budget)
        assert falls(plan.fall_cost_s) <= cap + 1e-12
        assert falls(0.5 * plan.fall_cost_s) > cap
        # the exact programme is never slower than the rule's choices at that price
        rule_time = sum(
            row[
                int(
                    cheapest(
                        np.asarray([t for _, t in row]), np.asarray([f for f, _ in row]), plan.fall_cost_s
                    )
                )
            ][1]
            for row in options
        )
        assert plan.time_s <= rule_time + 1e-9
    dear = rf.schedule_plan(model, LAYOUT, [model.payloads.index(4.0)], 0.02).fall_cost_s
    cheap = rf.schedule_plan(model, LAYOUT, [model.payloads.index(4.0)], 0.2).fall_cost_s
    assert dear is not None and cheap is not None and dear > cheap
