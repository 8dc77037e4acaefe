"""The fall hazard per metre: monotone, fitted on near misses and falls, bounded above, budgeted."""

from __future__ import annotations

import math

import numpy as np
import pytest

from panos.data.contexts import trailing_contexts
from panos.hazard.fit import choose_context_lag, fall_shares, row_exposure
from panos.hazard.model import (
    CONTEXT_LAG_CANDIDATES_M,
    HazardConfig,
    HazardInputs,
    HazardModel,
    fit_hazard,
    rate_knots,
)
from panos.hazard.prior import load_robot_prior
from panos.hazard.scoring import brier_score, reliability_table
from panos.hazard.speeds import derive_fall_cost, rule_speeds

#: Per-context truth: log λ (falls per metre) = a + b·v + c·m; contexts 0 (easy) … 2 (rough).
TRUTH = {0: (-11.0, 2.0, 0.0), 1: (-9.5, 3.0, 0.2), 2: (-10.0, 5.0, 0.6)}
#: Near misses are this many times more frequent than falls, with the same shape.
NEAR_PER_FALL = math.exp(4.0)


def _world(n: int, seed: int = 0) -> tuple[HazardInputs, np.ndarray]:
    rng = np.random.default_rng(seed)
    k = rng.integers(0, 3, n)
    v = rng.uniform(0.3, 1.2, n)
    m = rng.choice([0.0, 1.0, 2.0, 3.0, 4.0], n)
    d = v * 0.1
    a, b, c = (np.asarray([TRUTH[int(j)][i] for j in k]) for i in range(3))
    lam = np.exp(a + b * v + c * m)
    falls = (rng.random(n) < -np.expm1(-lam * d)).astype(float)
    near = (rng.random(n) < -np.expm1(-lam * NEAR_PER_FALL * d)).astype(float)
    return HazardInputs(cluster=k, speed=v, payload=m, exposure_m=d, falls=falls, near_miss=near), lam


@pytest.fixture(scope="module")
def world() -> tuple[HazardInputs, np.ndarray]:
    return _world(300_000)


@pytest.fixture(scope="module")
def fitted(world: tuple[HazardInputs, np.ndarray]) -> HazardModel:
    return fit_hazard(world[0], HazardConfig(clusters=3))


def test_fit_is_monotone_and_ranks_contexts(
    world: tuple[HazardInputs, np.ndarray], fitted: HazardModel
) -> None:
    data, _ = world
    assert data.falls.sum() > 30
    model = fitted
    assert model.labels == "falls+near-miss"
    assert min(model.near_b) >= 0 and min(model.near_c) >= 0
    assert model.gamma1 >= 0 and model.slope_v >= 0 and model.slope_m >= 0
    v = np.linspace(0.3, 1.2, 10)
    for k in range(3):
        for m in (0.0, 4.0):
            lam = model.hazard(np.full(10, k), v, np.full(10, m))
            assert np.all(np.diff(lam) >= 0)
        assert model.hazard(k, 0.8, 4.0) >= model.hazard(k, 0.8, 0.0)
    # rough context riskier than easy at every speed; payload matters most where it should
    assert model.hazard(2, 0.8, 2.0) > 10 * model.hazard(0, 0.8, 2.0)
    assert model.near_c[2] > model.near_c[0]
    # calibrated: expected falls on the fitting data match the recorded ones
    lam = model.hazard(data.cluster, data.speed, data.payload)
    assert (lam * data.exposure_m).sum() == pytest.approx(data.falls.sum(), rel=0.25)


def _speed(model: HazardModel, k: int, m: float, config: HazardConfig, c: float) -> float:
    return float(rule_speeds(model, np.asarray([k]), np.asarray([m]), 0.3, 1.2, config, c)[0])


def test_rule_speeds_follow_context_payload_and_price(fitted: HazardModel) -> None:
    config = HazardConfig(clusters=3)
    model = fitted
    c = 600.0  # seconds per fall: every context's optimum inside the range driven but the easiest's
    grid = {(k, m): _speed(model, k, m, config, c) for k in range(3) for m in (0.0, 4.0)}
    assert grid[(0, 0.0)] > grid[(1, 0.0)] > grid[(2, 0.0)]
    assert grid[(2, 0.0)] > grid[(2, 4.0)]  # the heavier load is slower on rough ground
    # the rule's optimum on the truth in context 1 at 0 kg: d/dv (1/v + C·exp(a + b v)) = 0
    a, b, _ = TRUTH[1]
    v = np.linspace(0.3, 1.2, 9001)
    truth_v = float(v[np.argmin(1 / v + c * np.exp(a + b * v))])
    assert abs(grid[(1, 0.0)] - truth_v) <= 2 * config.speed_step
    # a dearer fall is never faster; a cheap one drives the fastest speed driven
    assert _speed(model, 1, 0.0, config, 10 * c) <= grid[(1, 0.0)]
    assert _speed(model, 0, 0.0, config, 1e-3) == pytest.approx(1.2)
    # the upper bound is a caution on top of the price: never faster than the posterior mean
    bound = config.model_copy(update={"ucb_z": 1.645})
    assert _speed(model, 2, 4.0, bound, c) <= grid[(2, 4.0)]


def test_derived_price_meets_the_budget_on_the_mix(
    world: tuple[HazardInputs, np.ndarray], fitted: HazardModel
) -> None:
    data, _ = world
    config = HazardConfig(clusters=3)
    price = derive_fall_cost(fitted, data.cluster, data.payload, data.exposure_m, 0.3, 1.2, config)
    assert price.status == "met"
    # the model's own expected falls on a 30 m course of the fitting data's mix are at the budget
    # (from below: the smallest price that keeps it, up to one grid step of speed)
    assert price.fall_probability <= config.fall_budget
    speeds = rule_speeds(fitted, data.cluster, data.payload, 0.3, 1.2, config, price.fall_cost_s)
    lam = fitted.hazard(data.cluster, speeds, data.payload)
    share = data.exposure_m / data.exposure_m.sum()
    assert 30.0 * float((share * lam).sum()) == pytest.approx(price.expected_falls, rel=1e-6)
    cheaper = rule_speeds(fitted, data.cluster, data.payload, 0.3, 1.2, config, 0.5 * price.fall_cost_s)
    lam_cheaper = fitted.hazard(data.cluster, cheaper, data.payload)
    assert -math.expm1(-30.0 * float((share * lam_cheaper).sum())) > config.fall_budget
    # a tighter budget costs more per fall
    tight = config.model_copy(update={"fall_budget": 0.005})
    assert derive_fall_cost(
        fitted, data.cluster, data.payload, data.exposure_m, 0.3, 1.2, tight
    ).fall_cost_s > (price.fall_cost_s)


def test_falls_withheld_uses_the_prior_and_widens_the_bound(
    world: tuple[HazardInputs, np.ndarray], fitted: HazardModel
) -> None:
    data, lam_true = world
    with_falls = fitted
    config = HazardConfig(clusters=3, labels="near-miss", near_miss_log_ratio=-4.0)
    near_only = fit_hazard(data, config)
    assert near_only.labels == "near-miss" and near_only.gamma1 == 1.0
    _, sd_falls = with_falls.log_hazard(np.asarray([2]), np.asarray([0.8]), np.asarray([2.0]))
    _, sd_near = near_only.log_hazard(np.asarray([2]), np.asarray([0.8]), np.asarray([2.0]))
    assert sd_near[0] == pytest.approx(1.0) and sd_near[0] > sd_falls[0]
    # with the right prior ratio the near misses alone recover the hazard's shape
    lam = near_only.hazard(data.cluster, data.speed, data.payload)
    assert np.corrcoef(np.log(lam), np.log(lam_true))[0, 1] > 0.95
    # with the upper bound, not knowing the fall rate is slower, never faster, in the hardest context
    bound = HazardConfig(clusters=3, ucb_z=1.645)
    slow = _speed(near_only, 2, 4.0, bound.model_copy(update={"labels": "near-miss"}), 600.0)
    fast = _speed(with_falls, 2, 4.0, bound, 600.0)
    assert slow <= fast


def test_exposure_and_fall_shares() -> None:
    stamps = np.array([0, 100, 200, 300, 0, 100]) * 1_000_000
    group = np.array(["a"] * 4 + ["b"] * 2)
    d = row_exposure(stamps, group, np.array([1.0, 1.0, 2.0, 2.0, 0.5, -1.0]))
    assert d.tolist() == pytest.approx([0.1, 0.1, 0.2, 0.2, 0.05, 0.0])
    ttf = np.array([0.35, 0.25, 0.15, 0.05, np.inf, np.inf])
    shares = fall_shares(ttf, stamps, group, window_s=0.2)
    assert shares.tolist() == pytest.approx([0.0, 0.0, 0.5, 0.5, 0.0, 0.0])


def test_brier_and_reliability() -> None:
    p = np.array([0.1, 0.1, 0.9, 0.9])
    y = np.array([0, 0, 1, 1])
    assert brier_score(p, y) == pytest.approx(0.01)
    table = reliability_table(p, y, bins=2)
    assert [t["observed"] for t in table] == [0.0, 1.0] and [t["n"] for t in table] == [2, 2]


def test_a_config_of_a_run_trained_with_the_retired_slow_factor_still_loads() -> None:
    old = HazardConfig.model_validate({"clusters": 4, "slow_factor": 0.8})
    assert old == HazardConfig(clusters=4) and "slow_factor" not in old.model_dump()


def _dip_world(n: int, seed: int = 0) -> HazardInputs:
    """Context 0 flat, 1 rough. Falls are few and blind to the load (as in ten teaching bags); trunk
    dips are many, only on rough ground, and rise 0.4 per kg there."""
    rng = np.random.default_rng(seed)
    k = rng.integers(0, 2, n)
    v = rng.uniform(0.3, 1.2, n)
    m = rng.choice([0.0, 1.0, 2.0, 3.0, 4.0], n)
    d = v * 0.1
    lam = np.exp(np.where(k == 1, -7.5, -12.0) + 3.0 * v)
    falls = (rng.random(n) < -np.expm1(-lam * d)).astype(float)
    near = (rng.random(n) < -np.expm1(-lam * NEAR_PER_FALL * d)).astype(float)
    dip_rate = np.where(k == 1, np.exp(-2.5 + 1.0 * v + 0.4 * m), 1e-6)
    dips = (rng.random(n) < -np.expm1(-dip_rate * d)).astype(float)
    return HazardInputs(
        cluster=k, speed=v, payload=m, exposure_m=d, falls=falls, near_miss=near, trunk_dip=dips
    )


def test_trunk_dips_carry_the_load_the_falls_are_too_few_to_show() -> None:
    data = _dip_world(200_000)
    assert (
        10 < data.falls.sum() < 200
        and data.trunk_dip is not None
        and data.trunk_dip.sum() > 20 * data.falls.sum()
    )
    config = HazardConfig(clusters=2, dip_payload_weight=1.0)  # falls per dip independent of the load
    from_dips = fit_hazard(data, config)
    half = fit_hazard(data, HazardConfig(clusters=2))  # the default takes half the dips' slope
    assert half.slope_m_k[1] == pytest.approx(0.5 * from_dips.slope_m_k[1])
    from_falls = fit_hazard(data, config.model_copy(update={"payload_from": "falls"}))
    assert from_dips.payload_from == "trunk-dips" and from_falls.payload_from == "falls"
    # the dip stage finds the load's slope where the trunk dips, and the hazard takes it there only
    assert from_dips.dip_c[1] == pytest.approx(0.4, abs=0.1)
    assert from_dips.dip_prevalence[1] == pytest.approx(1.0) and from_dips.dip_prevalence[0] < 0.05
    # per kg at 1 m/s: at the rows' mean speed the load's term is the dips' own slope
    v_mean = float((data.exposure_m * data.speed).sum() / data.exposure_m.sum())
    assert from_dips.payload_speed_scaled
    assert from_dips.slope_m_k[1] * v_mean == pytest.approx(from_dips.dip_c[1])
    assert from_dips.slope_m_k[0] < 0.05
    # monotone in speed and load
    v = np.linspace(0.3, 1.2, 10)
    for m in (0.0, 4.0):
        assert np.all(np.diff(from_dips.hazard(np.ones(10, int), v, np.full(10, m))) >= 0)
    assert from_dips.hazard(1, 0.8, 4.0) > 3 * from_dips.hazard(1, 0.8, 0.0)
    # the targets follow: rough ground slower under load, flat ground as before
    c = 600.0
    heavy, light = _speed(from_dips, 1, 4.0, config, c), _speed(from_dips, 1, 0.0, config, c)
    assert light - heavy >= 0.1
    assert (
        abs(_speed(from_dips, 0, 4.0, config, c) - _speed(from_dips, 0, 0.0, config, c)) <= config.speed_step
    )
    # falls withheld: the payload shape still comes from the dips
    near_only = fit_hazard(data, config.model_copy(update={"labels": "near-miss"}))
    assert near_only.slope_m_k[1] == pytest.approx(from_dips.slope_m_k[1])


def test_an_infeasible_budget_never_lets_the_edge_of_the_range_decide() -> None:
    from panos.hazard.rule import FALL_COST_RANGE_S

    data = _dip_world(100_000, seed=1)
    model = fit_hazard(data, HazardConfig(clusters=2, labels="near-miss", near_miss_log_ratio=-1.0))
    config = HazardConfig(clusters=2, fall_budget=0.02)
    price = derive_fall_cost(model, data.cluster, data.payload, data.exposure_m, 0.3, 1.2, config)
    assert price.status == "infeasible"
    floor = price.floor_probability
    assert floor is not None and floor > config.fall_budget
    assert price.fall_cost_s < FALL_COST_RANGE_S[1] / 10
    # as safe as the data allows, to within floor_slack × the budget above what the slowest speeds cost
    budget = -math.log1p(-config.fall_budget)
    assert price.floor_falls is not None
    assert price.floor_falls < price.expected_falls <= price.floor_falls + config.floor_slack * budget + 1e-12
    # a higher floor (a heavier load) does not make the fall cheaper (up to the speed grid's steps)
    heavier = derive_fall_cost(model, data.cluster, data.payload + 1.0, data.exposure_m, 0.3, 1.2, config)
    assert heavier.floor_falls is not None and heavier.floor_falls > price.floor_falls
    assert heavier.fall_cost_s >= 0.95 * price.fall_cost_s
    speeds = rule_speeds(
        model, np.asarray([0, 1]), np.asarray([0.0, 0.0]), 0.3, 1.2, config, price.fall_cost_s
    )
    assert speeds[0] > 0.3  # flat ground is not crawled over
    # with the price at the top of the range every target would be the slowest speed
    edge = rule_speeds(
        model, np.asarray([0, 1]), np.asarray([0.0, 0.0]), 0.3, 1.2, config, FALL_COST_RANGE_S[1]
    )
    assert np.all(edge == pytest.approx(0.3))


def test_the_loads_effect_grows_with_speed_and_a_hazard_fitted_before_keeps_its_form() -> None:
    data = _dip_world(200_000)
    scaled = fit_hazard(data, HazardConfig(clusters=2))
    flat = fit_hazard(data, HazardConfig(clusters=2, payload_speed_scaled=False))

    def ratio(model: HazardModel, v: float) -> float:
        return float((model.hazard(1, v, 4.0) / model.hazard(1, v, 0.0))[0])

    # the same dips: equal at the rows' mean speed (to the refit of γ1, which carries the near-miss
    # stage's own small load slope), smaller at a crawl and larger at a trot
    v_mean = float((data.exposure_m * data.speed).sum() / data.exposure_m.sum())
    assert np.asarray(scaled.slope_m_k) * v_mean == pytest.approx(flat.slope_m_k)
    assert ratio(scaled, v_mean) == pytest.approx(ratio(flat, v_mean), rel=0.02)
    assert ratio(scaled, 0.3) < ratio(flat, 0.3) and ratio(scaled, 1.2) > ratio(flat, 1.2)
    assert ratio(flat, 0.3) == pytest.approx(ratio(flat, 1.2))
    # monotone in the load at every speed, in speed at every load
    v = np.linspace(0.3, 1.2, 10)
    for m in (0.0, 2.0, 4.0):
        assert np.all(np.diff(scaled.hazard(np.ones(10, int), v, np.full(10, m))) >= 0)
    assert np.all(scaled.hazard(1, v, 4.0) >= scaled.hazard(1, v, 2.0))
    # a hazard.json written before the form existed reads as the load's term m, as it was fitted
    old = scaled.model_dump()
    del old["payload_speed_scaled"]
    assert not HazardModel.model_validate(old).payload_speed_scaled


def _kinked_world(n: int, seed: int) -> HazardInputs:
    """Near misses whose log rate per metre is 2·v above 0.7 m/s and falls 6 per m/s below it."""
    rng = np.random.default_rng(seed)
    k = rng.integers(0, 2, n)
    v = rng.uniform(0.3, 1.2, n)
    m = rng.choice([0.0, 2.0, 4.0], n)
    d = v * 0.1
    log_mu = -1.0 + 0.5 * k + 2.0 * v - 4.0 * np.maximum(0.7 - v, 0.0)
    near = (rng.random(n) < -np.expm1(-np.exp(log_mu) * d)).astype(float)
    falls = (rng.random(n) < -np.expm1(-np.exp(log_mu - 4.0) * d)).astype(float)
    return HazardInputs(cluster=k, speed=v, payload=m, exposure_m=d, falls=falls, near_miss=near)


def _near_deviance(model: HazardModel, data: HazardInputs) -> float:
    mu = np.exp(model.log_near(data.cluster, data.speed, data.payload)) * data.exposure_m
    return float((mu - data.near_miss * np.log(mu)).sum())


def test_the_piecewise_speed_shape_follows_a_slow_end_that_a_line_over_predicts() -> None:
    train, held_out = _kinked_world(60_000, 1), _kinked_world(60_000, 2)
    piecewise = fit_hazard(train, HazardConfig(clusters=2))
    linear = fit_hazard(train, HazardConfig(clusters=2, rate_speed_shape="linear"))
    assert len(piecewise.speed_knots) == 3 and linear.speed_knots == [] and linear.near_u == []
    # metres-weighted (d ∝ v): v² = 0.09 + q·1.35 at the quartiles q
    assert piecewise.speed_knots == pytest.approx([0.654, 0.875, 1.05], abs=0.02)
    assert min(piecewise.near_u) >= 0.0
    slow = held_out.speed < 0.5

    def slow_ratio(model: HazardModel) -> float:
        mu = np.exp(model.log_near(held_out.cluster, held_out.speed, held_out.payload))
        return float((mu * held_out.exposure_m)[slow].sum() / held_out.near_miss[slow].sum())

    # the knots (quartiles of the metres) do not sit on the truth's kink: closer, not exact
    assert slow_ratio(linear) > 1.3
    assert abs(slow_ratio(piecewise) - 1.0) < 0.25 * (slow_ratio(linear) - 1.0)
    assert _near_deviance(piecewise, held_out) < _near_deviance(linear, held_out) - 20.0
    v = np.linspace(0.2, 1.3, 45)
    for k in (0, 1):
        assert np.all(np.diff(piecewise.hazard(np.full(45, k), v, np.full(45, 2.0))) > 0)
    # a hazard.json written before the shape existed reads as log-linear, as it was fitted
    old = linear.model_dump()
    for key in ("speed_knots", "near_u", "dip_u"):
        del old[key]
    again = HazardModel.model_validate(old)
    assert np.array_equal(
        again.hazard(train.cluster[:50], train.speed[:50], train.payload[:50]),
        linear.hazard(train.cluster[:50], train.speed[:50], train.payload[:50]),
    )


def test_rate_knots_sit_at_the_metres_quartiles_and_only_where_the_logs_drove_both_sides() -> None:
    v = np.repeat([0.4, 0.6, 0.8, 1.0], 100)
    # the first quartile is the slowest speed driven: no metres below it to shape, no knot
    assert rate_knots(v, np.ones(400)) == pytest.approx([0.6, 0.8])
    # weighted by metres (slow rows cover fewer): 14 / 36 / 64 % below 0.6 / 0.8 / 1.0
    assert rate_knots(v, v) == pytest.approx([0.6, 0.8, 1.0])
    assert rate_knots(np.full(50, 0.7), np.ones(50)) == []
    assert rate_knots(np.asarray([np.nan, 0.5]), np.asarray([1.0, 0.0])) == []


def test_auto_lag_finds_how_far_ahead_the_camera_looks() -> None:
    # 40 walks of 400 rows of 0.1 m; the frames' contexts alternate every 2 m, and the near misses
    # follow the ground under the feet: the context of the frame 1 m (10 rows) back
    rng = np.random.default_rng(3)
    n_walk, per = 40, 400
    cluster = np.tile((np.arange(per) // 20) % 2, n_walk)
    walks = [np.arange(w * per, (w + 1) * per) for w in range(n_walk)]
    metres = np.full(n_walk * per, 0.1)
    ground = trailing_contexts(cluster, walks, metres, 1.0)
    speed = rng.uniform(0.4, 1.0, n_walk * per)
    rate = np.where(ground == 1, 1.5, 0.05) * np.exp(speed - 0.7)
    near = rng.poisson(rate * metres).astype(np.float64)
    train = np.arange(n_walk * per)
    bags = np.repeat(np.arange(n_walk) // 2, per)  # two walks per bag: a bag is held out whole
    config = HazardConfig(clusters=2)
    zeros = np.zeros_like(speed)
    lag, deviance, note = choose_context_lag(config, cluster, walks, train, speed, zeros, metres, near, bags)
    assert lag == 1.0
    assert set(deviance) == set(CONTEXT_LAG_CANDIDATES_M)
    assert deviance[1.0] < deviance[0.0] - 50.0 and "auto: 1 m" in note and "4 of 20 training bags" in note
    # the same data with the near misses on the frames' own contexts: no lag
    own = rng.poisson(np.where(cluster == 1, 1.5, 0.05) * np.exp(speed - 0.7) * metres).astype(np.float64)
    assert choose_context_lag(config, cluster, walks, train, speed, zeros, metres, own, bags)[0] == 0.0
    # a lag that is set is taken as it is
    set_half = config.model_copy(update={"context_lag_m": 0.5})
    assert choose_context_lag(set_half, cluster, walks, train, speed, zeros, metres, near, bags)[0] == 0.5
    # too few held-out near misses, or too few bags, to choose: the frame's own context
    few = np.zeros_like(near)
    few[:5] = 1.0
    lag0, dev0, note0 = choose_context_lag(config, cluster, walks, train, speed, zeros, metres, few, bags)
    assert lag0 == 0.0 and dev0 == {} and "fewer than" in note0
    four = np.zeros(n_walk * per, np.int64)
    lag1, _, note1 = choose_context_lag(config, cluster, walks, train, speed, zeros, metres, near, four)
    assert lag1 == 0.0 and "too few" in note1
    # where the data cannot choose, the robot prior's lag (its camera) is taken; where it can, its own
    prior = load_robot_prior("sim", "go2")
    assert prior is not None
    with_lag = prior.model_copy(update={"context_lag_m": 1.5})
    lag2, _, note2 = choose_context_lag(
        config, cluster, walks, train, speed, zeros, metres, few, bags, with_lag
    )
    assert lag2 == 1.5 and "robot prior" in note2
    assert (
        choose_context_lag(config, cluster, walks, train, speed, zeros, metres, near, bags, with_lag)[0]
        == 1.0
    )
    old_prior = prior.model_copy(update={"context_lag_m": None})  # fitted before the lag: 0 m
    assert (
        choose_context_lag(config, cluster, walks, train, speed, zeros, metres, few, bags, old_prior)[0]
        == 0.0
    )
    with pytest.raises(ValueError, match="context_lag_m"):
        HazardConfig(context_lag_m=-1.0)
