"""Target speeds of the learned hazard: the decision rule (:mod:`panos.hazard.rule`) on ``λ``.

Per (context, payload) the target is the commanded speed on a grid inside the range driven in
training whose expected cost of a metre ``t(v) + C · λ(context, v, payload)`` is least (``t``: the
seconds a metre takes, :meth:`panos.hazard.model.HazardModel.seconds_per_metre`); ``λ`` is the
posterior mean hazard, or its upper credible bound ``exp(log λ + z·sd)`` when ``ucb_z > 0``.

The price ``C`` (``fall_cost_s``) is the user's setting; without one it is derived from the course
budget (:func:`derive_fall_cost`): the smallest ``C`` at which the model's own expected falls on a
course of ``course_length_m`` with the training bags' mix of (context, payload) — each pair weighted
by the metres walked in it — meet ``fall_budget``. The mix is the only course the training data
knows; a deployment that drives another mix can set ``C`` itself. Where even the slowest speeds
break the budget (``infeasible``) the price is the one that keeps the expected falls within
``floor_slack`` (10 %) of the budget above what the slowest speeds cost, never the top of the search
range, and the report says what budget would be needed
(:attr:`panos.hazard.rule.Price.floor_probability`).
"""

from __future__ import annotations

import math

import numpy as np

from panos.hazard.model import HazardConfig, HazardModel
from panos.hazard.rule import Price, metre_choice, price_for_budget, speed_grid


def _pairs(cluster: np.ndarray, payload: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distinct (cluster, payload to 10 g) pairs and each row's pair index."""
    k = np.asarray(cluster, np.int64)
    m = np.round(np.nan_to_num(np.asarray(payload, np.float64), nan=0.0), 2)
    pairs, inverse = np.unique(np.stack([k.astype(np.float64), m], axis=1), axis=0, return_inverse=True)
    return pairs[:, 0].astype(np.int64), pairs[:, 1], np.asarray(inverse).reshape(-1)


def hazard_curves(
    model: HazardModel, cluster: np.ndarray, payload: np.ndarray, grid: np.ndarray, z: float
) -> np.ndarray:
    """(P, G) falls per metre of each (cluster, payload) row at each grid speed (bound ``z``)."""
    k = np.repeat(np.asarray(cluster, np.int64), len(grid))
    m = np.repeat(np.asarray(payload, np.float64), len(grid))
    v = np.tile(np.asarray(grid, np.float64), len(np.asarray(cluster)))
    return model.hazard(k, v, m, z=z).reshape(len(np.asarray(cluster)), len(grid))


def pace_curves(model: HazardModel, cluster: np.ndarray, payload: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """(P, G) seconds a metre takes for each (cluster, payload) row at each grid command
    (:meth:`HazardModel.seconds_per_metre`: the ground speed it makes, else ``1/v``)."""
    k = np.asarray(cluster, np.int64)[:, None]
    m = np.asarray(payload, np.float64)[:, None]
    return model.seconds_per_metre(k, np.asarray(grid, np.float64)[None, :], m)


def rule_speeds(
    model: HazardModel,
    cluster: np.ndarray,
    payload: np.ndarray,
    v_lo: float,
    v_hi: float,
    config: HazardConfig,
    fall_cost_s: float,
) -> np.ndarray:
    """Per row, the grid speed in ``[v_lo, v_hi]`` of least ``t(v) + C·λ`` (``t``: seconds per metre
    at the ground speed the command makes; rows sharing a (cluster, payload) are solved once)."""
    if len(np.asarray(cluster)) == 0:
        return np.zeros(0)
    grid = speed_grid(v_lo, v_hi, config.speed_step)
    ks, ms, inverse = _pairs(cluster, payload)
    lam = hazard_curves(model, ks, ms, grid, config.ucb_z)
    seconds = pace_curves(model, ks, ms, grid)
    return np.asarray(grid[metre_choice(grid, lam, fall_cost_s, seconds)][inverse])


def mix_falls(
    model: HazardModel,
    cluster: np.ndarray,
    payload: np.ndarray,
    metres: np.ndarray,
    v_lo: float,
    v_hi: float,
    config: HazardConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What :func:`expected_course_falls` needs, computed once: the grid, the (P, G) hazard curves
    of the rows' (cluster, payload) pairs, the same curves at the posterior mean, each pair's
    share of the metres, and its (P, G) seconds per metre."""
    grid = speed_grid(v_lo, v_hi, config.speed_step)
    ks, ms, inverse = _pairs(cluster, payload)
    w = np.bincount(inverse, weights=np.maximum(np.asarray(metres, np.float64), 0.0), minlength=len(ks))
    share = w / w.sum() if w.sum() > 0 else np.full(len(ks), 1.0 / max(len(ks), 1))
    return (
        grid,
        hazard_curves(model, ks, ms, grid, config.ucb_z),
        hazard_curves(model, ks, ms, grid, 0.0),
        share,
        pace_curves(model, ks, ms, grid),
    )


def expected_course_falls(
    grid: np.ndarray,
    lam_rule: np.ndarray,
    lam_mean: np.ndarray,
    share: np.ndarray,
    seconds: np.ndarray,
    course_m: float,
    c: float,
) -> float:
    """Expected falls on ``course_m`` of the mix when each pair drives the rule's speed at price
    ``c`` (chosen on ``lam_rule``, the hazard the targets use, and ``seconds``; counted on the
    posterior mean)."""
    pick = metre_choice(grid, lam_rule, c, seconds)
    lam = lam_mean[np.arange(len(pick)), pick]
    return float(course_m * (share * lam).sum())


def derive_fall_cost(
    model: HazardModel,
    cluster: np.ndarray,
    payload: np.ndarray,
    metres: np.ndarray,
    v_lo: float,
    v_hi: float,
    config: HazardConfig,
) -> Price:
    """The price of a fall at which the training mix's course meets the budget (module docstring).

    Args:
        model: the fitted hazard.
        cluster: (N,) context of each training row.
        payload: (N,) its payload covariate.
        metres: (N,) metres walked in each row (the mix's weights).
        v_lo: slowest target speed.
        v_hi: fastest target speed.
        config: the budget (``fall_budget``, ``course_length_m``) and the rule's settings.
    """
    curves = mix_falls(model, cluster, payload, metres, v_lo, v_hi, config)
    budget = -math.log1p(-config.fall_budget)

    def falls_at(c: float) -> float:
        return expected_course_falls(*curves, config.course_length_m, c)

    price = price_for_budget(falls_at, budget)
    if price.status != "infeasible" or price.floor_falls is None:
        return price
    # Even the slowest speeds break the budget. The top of the price range would put every target at
    # the slowest speed, however little speed costs where the ground is easy (a numerically floored
    # slope times 10⁹ s decides). Instead: the smallest price whose expected falls stay within
    # floor_slack × the budget of what the slowest speeds cost, spent where speed is cheapest (the
    # same absolute slack at every floor: a relative one would let a higher floor buy a cheaper
    # price, i.e. a heavier load drive faster).
    above = price_for_budget(falls_at, price.floor_falls + config.floor_slack * budget)
    return Price(above.fall_cost_s, above.expected_falls, "infeasible", floor_falls=price.floor_falls)


def price_at(table: list[tuple[float, float]], payload_kg: float) -> float:
    """The price of a fall at ``payload_kg`` from a table of ``(payload kg, price s)``: linear in
    ``log C`` between the table's payloads, the end values beyond them (a price never extrapolates)."""
    if not table:
        raise ValueError("an empty price table")
    pts = sorted((float(m), float(c)) for m, c in table)
    ms = np.asarray([m for m, _ in pts])
    logc = np.log(np.asarray([c for _, c in pts]))
    m = float(np.nan_to_num(payload_kg, nan=float(ms.mean())))
    return float(np.exp(np.interp(m, ms, logc)))


def rule_speeds_priced(
    model: HazardModel,
    cluster: np.ndarray,
    payload: np.ndarray,
    v_lo: float,
    v_hi: float,
    config: HazardConfig,
    table: list[tuple[float, float]],
) -> np.ndarray:
    """:func:`rule_speeds` with each row's price read from ``table`` at its payload."""
    k = np.asarray(cluster, np.int64)
    m = np.round(np.nan_to_num(np.asarray(payload, np.float64), nan=0.0), 2)
    out = np.zeros(len(k))
    for value in np.unique(m):
        rows = m == value
        out[rows] = rule_speeds(model, k[rows], m[rows], v_lo, v_hi, config, price_at(table, float(value)))
    return out
