"""Payload estimator and hazard model of a training run, and the target speeds they give.

Everything here is fitted on the training bags only and applied to every row (the validation bags
are scored with what training learned):

1. the payload estimator (:mod:`panos.model.payload`) on the 1-s window means of the training rows
   and their bags' payload tags; its 1-s estimate of each row is what the payload-aware head reads,
   and the per-bag mean of it is the payload covariate of the hazard (the payload as the robot
   reads it, so that the hazard can be evaluated at payloads never tagged);
2. the context clusters (k-means of the pooled visual tokens, :mod:`panos.data.contexts`), the
   near-miss thresholds and the hazard model (:mod:`panos.hazard.model`) in the configured mode,
   plus the other mode for the report (what withholding the falls costs);
3. the price of a fall ``C`` (``fall_cost_s``: the setting, else derived per mode from the course
   budget on the training rows' context mix, :func:`panos.hazard.speeds.derive_fall_cost`);
4. per-row targets: the speed of least expected cost per metre ``t(v) + C·λ`` in the row's context
   at its bag's payload (:mod:`panos.hazard.rule`), ``t`` the seconds per metre: ``1/v``, or with
   ``price_ground_speed`` those of the ground speed the command makes there (:mod:`panos.hazard.pace`,
   fitted on the steady rows' odometry). Every
   variant regresses the same targets, so a payload-blind head learns the payload-averaged target.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np

from panos.data.contexts import KMeans, fit_kmeans, trailing_contexts
from panos.data.signals import (
    NearMissThresholds,
    fit_near_miss_thresholds,
    near_miss_events,
    steady_command,
    trunk_dip_events,
    trunk_height,
)
from panos.hazard.model import (
    CONTEXT_LAG_CANDIDATES_M,
    HazardConfig,
    HazardInputs,
    HazardModel,
    fit_hazard,
    rate_deviance,
)
from panos.hazard.pace import PaceConfig, fit_pace
from panos.hazard.prior import RobotPrior, load_robot_prior
from panos.hazard.rule import Price
from panos.hazard.speeds import (
    derive_fall_cost,
    expected_course_falls,
    mix_falls,
    price_at,
    rule_speeds,
    rule_speeds_priced,
)
from panos.model.payload import (
    PayloadEstimator,
    causal_level,
    fit_payload_estimator,
    full_window,
    group_runs,
    window_features,
)

_NS = 1_000_000_000


class PooledTokens(Protocol):
    def pooled(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows), D) pooled tokens of ``rows`` (:func:`panos.data.contexts.pool_tokens`)."""
        ...


class RunRows(Protocol):
    """The rows a run is fitted on (:class:`panos.train.data.SequenceData` is one)."""

    arrays: dict[str, np.ndarray]
    valid: np.ndarray
    proprio_features: list[str]
    preset: str
    robot: str

    @property
    def tokens(self) -> PooledTokens: ...


@dataclass
class PayloadHazard:
    """What :func:`fit_payload_hazard` learned, with per-row results for every row of the data."""

    config: HazardConfig
    estimator: PayloadEstimator | None
    payload_est: np.ndarray
    """(N,) 1-s payload estimate per row, kg (NaN without an estimator)."""
    payload_level: np.ndarray
    """(N,) the level the robot would have believed at the row (:func:`causal_level` along its
    sequence): the head's payload input, as at run time (NaN without an estimator)."""
    bag_payload: np.ndarray
    """(N,) the hazard's payload covariate: the bag's mean estimate (its tag without an estimator)."""
    kmeans: KMeans | None
    cluster: np.ndarray
    """(N,) context of each row's own frame: what the camera shows, the ground the robot reaches next
    (the targets' context)."""
    thresholds: NearMissThresholds | None
    models: dict[str, HazardModel] = field(default_factory=dict)
    """Fitted hazard per mode (``falls+near-miss`` when the data has falls, ``near-miss``)."""
    targets: dict[str, np.ndarray] = field(default_factory=dict)
    """(N,) target speed per mode."""
    prices: dict[str, Price] = field(default_factory=dict)
    """The price of a fall each mode's targets used (the setting, or derived from the budget)."""
    speed_range: tuple[float, float] = (0.0, 0.0)
    inputs: HazardInputs | None = None
    """The hazard fit's training rows (the configured mode's near-miss definitions)."""
    prior: RobotPrior | None = None
    """The robot prior behind the ``near-miss`` mode (None: the config's ratio)."""

    price_tables: dict[str, list[tuple[float, Price]]] = field(default_factory=dict)
    """Per mode, the price derived at each training payload (``price_by_payload``; empty: one price)."""
    ground_cluster: np.ndarray | None = None
    """(N,) context of the ground under the feet: the frame's ``context_lag_m`` back along the walk
    (None: :attr:`cluster`). The hazard is fitted, priced and reported on it."""
    context_lag_m: float = 0.0
    """The lag in force (metres)."""
    lag_deviance: dict[float, float] = field(default_factory=dict)
    """``context_lag_m: auto``: held-out near-miss Poisson deviance per candidate lag (nats)."""
    lag_note: str | None = None
    """How the lag was set, in words."""

    @property
    def hazard_cluster(self) -> np.ndarray:
        """The contexts the hazard was fitted on (:attr:`ground_cluster`, else :attr:`cluster`)."""
        return self.cluster if self.ground_cluster is None else self.ground_cluster

    @property
    def fall_cost_s(self) -> float | None:
        """The price of a fall behind :attr:`target` (with a price per payload, the one at the
        training rows' mean payload; None before a hazard was fitted)."""
        price = self.prices.get(self.mode)
        return None if price is None else price.fall_cost_s

    def table(self, mode: str | None = None) -> list[tuple[float, float]]:
        """``(payload kg, price s)`` of ``mode`` (default: the targets'); empty with one price."""
        return [(m, p.fall_cost_s) for m, p in self.price_tables.get(mode or self.mode, [])]

    def price_for(self, mode: str, payload_kg: float) -> float:
        """The price of ``mode`` at ``payload_kg`` (the table's, else the one price)."""
        table = self.table(mode)
        return price_at(table, payload_kg) if table else self.prices[mode].fall_cost_s

    def derive_prices(self, mode: str, model: HazardModel, rows: np.ndarray, metres: np.ndarray) -> None:
        """Fill ``prices[mode]`` (and ``price_tables[mode]`` with ``price_by_payload``)."""
        cfg = self.config
        if cfg.fall_cost_s is not None or not cfg.price_by_payload:
            self.prices[mode] = self.price_of(mode, model, rows, metres)
            return
        payloads = sorted({round(float(m), 2) for m in self.bag_payload[rows]})
        k = self.hazard_cluster[rows]
        table = [
            (m, derive_fall_cost(model, k, np.full(len(rows), m), metres, *self.speed_range, cfg))
            for m in payloads
        ]
        self.price_tables[mode] = table
        # the summary: the price at the rows' mean payload, the mix's expected falls at each row's own
        # payload's price, the worst status and floor
        w = np.maximum(np.asarray(metres, np.float64), 0.0)
        mean_m = float(np.average(self.bag_payload[rows], weights=w)) if w.sum() > 0 else 0.0
        falls = 0.0
        own = np.round(self.bag_payload[rows], 2)
        for m, price in table:
            share = float(w[own == m].sum() / max(w.sum(), 1e-12))
            falls += share * price.expected_falls
        statuses = {p.status for _, p in table}
        status = next(s for s in ("infeasible", "met", "not-binding") if s in statuses)
        floors = [p.floor_falls for _, p in table if p.floor_falls is not None]
        self.prices[mode] = Price(
            price_at([(m, p.fall_cost_s) for m, p in table], mean_m),
            falls,
            status,
            floor_falls=max(floors) if floors else None,
        )

    def price_of(self, mode: str, model: HazardModel, rows: np.ndarray, metres: np.ndarray) -> Price:
        """The configured price, or the one derived from the budget on ``rows``' context mix."""
        if self.config.fall_cost_s is not None:
            c = self.config.fall_cost_s
            args = mix_falls(
                model,
                self.hazard_cluster[rows],
                self.bag_payload[rows],
                metres,
                *self.speed_range,
                self.config,
            )
            return Price(c, expected_course_falls(*args, self.config.course_length_m, c), "set")
        return derive_fall_cost(
            model, self.hazard_cluster[rows], self.bag_payload[rows], metres, *self.speed_range, self.config
        )

    def price_source(self, mode: str | None = None) -> str | None:
        """``set`` or ``derived from fall_budget`` (None: no hazard fitted)."""
        price = self.prices.get(mode or self.mode)
        if price is None:
            return None
        return "set" if price.status == "set" else "derived from fall_budget"

    def price_note(self, mode: str | None = None) -> str | None:
        """How the price of ``mode`` (default: the targets' mode) was set, in words."""
        price = self.prices.get(mode or self.mode)
        if price is None:
            return None
        table = self.price_tables.get(mode or self.mode, [])
        if table:
            budget = f"fall_budget {self.config.fall_budget:g} per {self.config.course_length_m:g} m course"
            parts = []
            for m, p in table:
                part = f"{m:g} kg {p.fall_cost_s:.0f} s ({p.status}"
                if p.status == "infeasible" and p.floor_probability is not None:
                    part += f": the slowest speeds predict {p.floor_probability:.2%}"
                parts.append(part + ")")
            return f"derived from {budget} at each training payload: " + ", ".join(parts)
        if price.status == "set":
            return (
                f"set: hazard.fall_cost_s = {price.fall_cost_s:g} s ({price.fall_probability:.2%} per course)"
            )
        budget = f"fall_budget {self.config.fall_budget:g} per {self.config.course_length_m:g} m course"
        if price.status == "infeasible" and price.floor_probability is not None:
            return (
                f"derived from {budget}: infeasible, the slowest speeds driven predict "
                f"{price.floor_probability:.2%} per course; the price keeps within "
                f"{self.config.floor_slack:.0%} of the budget above that floor "
                f"({price.fall_probability:.2%} per course)"
            )
        if price.status == "not-binding":
            return f"derived from {budget}: not binding, even the fastest speeds driven keep it"
        return (
            f"derived from {budget}: met at {price.fall_cost_s:.0f} s "
            f"({price.fall_probability:.2%} per course)"
        )

    def infeasible_line(self) -> str | None:
        """One line for stderr when the targets' price could not meet the budget (else None)."""
        price = self.prices.get(self.mode)
        if price is None or price.status != "infeasible" or price.floor_probability is None:
            return None
        budget, course = self.config.fall_budget, self.config.course_length_m
        table = [(m, p) for m, p in self.price_tables.get(self.mode, []) if p.status == "infeasible"]
        if table:
            where = ", ".join(f"{m:g} kg ({p.floor_probability or 0.0:.2%})" for m, p in table)
            return (
                f"panos: warning: fall budget {budget:.2%} per {course:g} m course is infeasible for the "
                f"{self.mode} hazard at {len(table)} training payload(s), where even the slowest speeds "
                f"driven predict more: {where}; targets there keep within {self.config.floor_slack:.0%} of "
                f"the budget above that floor; a budget of at least {price.floor_probability:.2%} "
                f"(hazard.fall_budget) would be met at every payload, or set --fall-cost-s"
            )
        return (
            f"panos: warning: fall budget {budget:.2%} per {course:g} m "
            f"course is infeasible for the {self.mode} hazard on the training mix: even the slowest speeds "
            f"driven predict {price.floor_probability:.2%}; targets keep within "
            f"{self.config.floor_slack:.0%} of the budget above that floor "
            f"(price {price.fall_cost_s:.0f} s, {price.fall_probability:.2%} per course); a budget of at "
            f"least {price.floor_probability:.2%} (hazard.fall_budget) would be met, or set --fall-cost-s"
        )

    @property
    def mode(self) -> str:
        """The mode the targets come from (the configured one, else near-miss when no fall was seen)."""
        return self.config.labels if self.config.labels in self.models else "near-miss"

    @property
    def target(self) -> np.ndarray | None:
        return self.targets.get(self.mode)


def row_groups(arrays: Mapping[str, np.ndarray]) -> np.ndarray:
    """Each row's walk, ``bag#segment`` (rows of one walk are contiguous in time)."""
    return np.asarray([f"{b}#{s}" for b, s in zip(arrays["bag"], arrays["segment"], strict=True)])


def command_speed(arrays: dict[str, np.ndarray]) -> np.ndarray:
    applied = np.asarray(arrays["v_applied"], np.float64)
    command = arrays.get("v_command")
    if command is None:
        return applied
    held = np.asarray(command, np.float64)
    return np.where(np.isfinite(held), held, applied)


def segment_gap_s(preset: str) -> float:
    """The frame gap at which ingest starts a new segment for ``preset`` (0.5 s when unknown)."""
    from panos.data.presets import get_preset

    try:
        return float(get_preset(preset).gap_s)
    except (KeyError, ValueError):
        return 0.5


def fit_payload_hazard(
    data: RunRows, train_rows: np.ndarray, config: HazardConfig, ridge: float = 1e-3, seed: int = 0
) -> PayloadHazard:
    """Fit the payload estimator and the hazard on ``train_rows``; targets for all rows."""
    a = data.arrays
    n = len(a["v_applied"])
    valid = np.flatnonzero(data.valid)
    group = row_groups(data.arrays)
    tags = np.asarray(a["payload_kg"], np.float64)
    mean_p = np.zeros((n, a["proprio"].shape[1]))
    mean_abs = np.zeros_like(mean_p)
    # Windows and levels run over every frame with a finite proprio vector, as the run-time
    # tracker is fed (a row invalid for other reasons, e.g. no odometry, still moved the robot's
    # window); the estimator is fitted and evaluated on valid rows.
    seen = np.flatnonzero(np.isfinite(np.asarray(a["proprio"], np.float64)).all(axis=1))
    full = np.zeros(n, bool)
    if len(seen):
        mp, ma = window_features(a["proprio"][seen], a["stamp_ns"][seen], group[seen])
        mean_p[seen], mean_abs[seen] = mp, ma
        full[seen] = full_window(a["stamp_ns"][seen], group[seen])
    fit_rows = train_rows[full[train_rows]]
    if len(np.unique(tags[fit_rows][np.isfinite(tags[fit_rows])])) < 2:
        fit_rows = train_rows  # short bags: every row (their windows are what there is)
    estimator = fit_payload_estimator(
        data.proprio_features, mean_p[fit_rows], mean_abs[fit_rows], tags[fit_rows], ridge=ridge
    )
    payload_est = np.full(n, np.nan)
    payload_level = np.full(n, np.nan)
    if estimator is not None:
        estimator.gap_s = segment_gap_s(data.preset)
        payload_est[seen] = estimator.estimate(mean_p[seen], mean_abs[seen])
        payload_level[seen] = causal_level(payload_est[seen], a["stamp_ns"][seen], group[seen], estimator)
        payload_est[~data.valid] = np.nan  # reported and used on valid rows only, as before
    bags = np.asarray([str(b) for b in a["bag"]])
    source = payload_est if estimator is not None else tags
    bag_payload = np.full(n, np.nan)
    for rows in group_runs(bags[valid], a["stamp_ns"][valid]):
        rows = valid[rows]
        vals = source[rows]
        bag_payload[rows] = float(np.nanmean(vals)) if np.isfinite(vals).any() else 0.0
    bag_payload = np.nan_to_num(bag_payload, nan=0.0)

    out = PayloadHazard(
        config=config,
        estimator=estimator,
        payload_est=payload_est,
        payload_level=payload_level,
        bag_payload=bag_payload,
        kmeans=None,
        cluster=np.zeros(n, np.int64),
        thresholds=None,
    )
    if len(train_rows) < 2 * config.clusters:
        return out
    pooled = data.tokens.pooled(valid)
    train_local = np.searchsorted(valid, train_rows)
    kmeans = fit_kmeans(pooled[train_local], config.clusters, config.context_dims, seed=seed)
    cluster = np.zeros(n, np.int64)
    cluster[valid] = kmeans.assign(pooled)
    out.kmeans, out.cluster = kmeans, cluster

    runs = group_runs(group[valid], a["stamp_ns"][valid])
    steady = np.zeros(n, bool)
    if runs:
        steady[valid] = steady_command(command_speed(a)[valid], a["stamp_ns"][valid], runs)
    # thresholds from steady walking only: start-up transients are not the ground's doing
    steady_train = train_rows[steady[train_rows]] if steady[train_rows].any() else train_rows
    height = trunk_height(a["proprio"], data.proprio_features)
    thresholds = fit_near_miss_thresholds(
        {k: v[steady_train] for k, v in a.items()},
        bag_payload[steady_train],
        config.near_miss_quantile,
        height=height[train_rows],
        trunk_quantile=config.trunk_dip_quantile,
    )
    out.thresholds = thresholds
    speed = command_speed(a)
    exposure = row_exposure(a["stamp_ns"], group, a["v_applied"])
    falls = fall_shares(a["time_to_fall_s"], a["stamp_ns"], group, config.fall_window_s)
    near = near_miss_events(a, bag_payload, thresholds, steady)
    dips = trunk_dip_events(height, thresholds)
    walks = [valid[r] for r in runs]
    prior = load_robot_prior(data.preset, data.robot) if config.robot_prior == "auto" else None
    lag, out.lag_deviance, out.lag_note = choose_context_lag(
        config, cluster, walks, train_rows, speed, bag_payload, exposure, near, bags, prior
    )
    out.context_lag_m = lag
    ground = trailing_contexts(cluster, walks, exposure, lag)
    out.ground_cluster = ground
    inputs = HazardInputs(
        cluster=ground[train_rows],
        speed=speed[train_rows],
        payload=bag_payload[train_rows],
        exposure_m=exposure[train_rows],
        falls=falls[train_rows],
        near_miss=near[train_rows],
        trunk_dip=dips[train_rows] if np.isfinite(thresholds.trunk) else None,
    )
    out.inputs = inputs
    moving = speed[train_rows][exposure[train_rows] > 0]
    v_lo = float(np.percentile(moving, 2)) if len(moving) else 0.3
    v_hi = float(np.percentile(moving, 98)) if len(moving) else 1.0
    out.speed_range = (max(v_lo, 0.05), max(v_hi, v_lo + config.speed_step))
    moving_rows = train_rows[exposure[train_rows] > 0]
    # held commands, where the gait has caught up with them; logs that never hold one give all rows
    held = moving_rows[steady[moving_rows]]
    steady_moving = held if len(held) >= PaceConfig().min_rows else moving_rows
    pace = (
        fit_pace(
            ground[steady_moving],
            speed[steady_moving],
            np.asarray(a["v_applied"], np.float64)[steady_moving],
            bag_payload[steady_moving],
            config.clusters,
        )
        if config.price_ground_speed
        else None
    )
    modes = ["near-miss"] + (["falls+near-miss"] if falls[train_rows].sum() >= 1.0 else [])
    for mode in modes:
        mode_config = config.model_copy(update={"labels": mode})
        mode_inputs = inputs
        if mode == "near-miss" and prior is not None:
            # falls withheld: this robot's falls per near miss, near misses counted as it counts them
            out.prior = prior
            mode_config = mode_config.model_copy(
                update={
                    "near_miss_log_ratio": prior.log_falls_per_near_miss,
                    "near_miss_log_ratio_sd": prior.log_falls_per_near_miss_sd,
                    "near_miss_speed_slope": prior.speed_slope,
                    # its falls per near miss were fitted beside the dips' load term and the
                    # near-miss speed shape in these forms
                    "payload_speed_scaled": prior.payload_speed_scaled,
                    "rate_speed_shape": prior.rate_speed_shape,
                }
            )
            th = prior.thresholds
            mode_inputs = replace(
                inputs,
                near_miss=near_miss_events(a, bag_payload, th, steady)[train_rows],
                trunk_dip=trunk_dip_events(height, th)[train_rows] if np.isfinite(th.trunk) else None,
            )
            if config.labels == "near-miss" or "falls+near-miss" not in modes:
                out.thresholds, out.inputs = th, mode_inputs
        # the pace is the robot's, not the labels': both modes price the same seconds
        model = fit_hazard(mode_inputs, mode_config).model_copy(update={"pace": pace, "context_lag_m": lag})
        out.models[mode] = model
        out.derive_prices(mode, model, train_rows, exposure[train_rows])
        target = np.full(n, np.nan)
        if out.table(mode):
            target[valid] = rule_speeds_priced(
                model, cluster[valid], bag_payload[valid], *out.speed_range, config, out.table(mode)
            )
        else:
            target[valid] = rule_speeds(
                model,
                cluster[valid],
                bag_payload[valid],
                *out.speed_range,
                config,
                out.prices[mode].fall_cost_s,
            )
        out.targets[mode] = target
    return out


#: ``context_lag_m: auto`` holds out every this-many-th training bag to choose the lag, wants at least
#: :data:`LAG_MIN_HELD_NEAR_MISSES` near misses in them, and takes a lag only where it predicts them
#: :data:`LAG_MIN_GAIN_NATS` better than the frame's own context (else 0 m: a choice noise could flip).
LAG_HOLDOUT_EVERY = 5
LAG_MIN_HELD_NEAR_MISSES = 30
LAG_MIN_GAIN_NATS = 10.0


def choose_context_lag(
    config: HazardConfig,
    cluster: np.ndarray,
    walks: list[np.ndarray],
    train_rows: np.ndarray,
    speed: np.ndarray,
    payload: np.ndarray,
    exposure: np.ndarray,
    near: np.ndarray,
    bags: np.ndarray | None = None,
    prior: RobotPrior | None = None,
) -> tuple[float, dict[float, float], str]:
    """The contexts' lag (``HazardConfig.context_lag_m``): the setting, or with ``auto`` the candidate
    of :data:`CONTEXT_LAG_CANDIDATES_M` whose near-miss rate, fitted on the other training bags,
    predicts every :data:`LAG_HOLDOUT_EVERY`-th one best (Poisson deviance).

    Args:
        bags: (N,) each row's bag (None: each walk is its own), so that no bag is on both sides.
        prior: the robot's prior: where the data cannot choose (too few bags or near misses), its
            lag (the camera's geometry on this robot, chosen on its teaching collection) is taken;
            without one, 0 m.

    Returns:
        ``(lag_m, deviance per candidate, how it was set in words)``.
    """
    if config.context_lag_m != "auto":
        lag = float(config.context_lag_m)
        return lag, {}, f"set: {lag:g} m"
    is_train = np.zeros(len(cluster), bool)
    is_train[train_rows] = True
    train_walks = [w[is_train[w]] for w in walks]
    train_walks = [w for w in train_walks if len(w)]
    owner = [str(bags[w[0]]) if bags is not None else str(i) for i, w in enumerate(train_walks)]
    names = sorted(set(owner))
    held_names = set(names[LAG_HOLDOUT_EVERY - 1 :: LAG_HOLDOUT_EVERY])
    held_walks = [w for w, o in zip(train_walks, owner, strict=True) if o in held_names]
    held = np.concatenate(held_walks) if held_walks else np.zeros(0, np.int64)
    fit_rows = np.setdiff1d(train_rows, held)
    if prior is not None and prior.context_lag_m is not None:
        fallback = prior.context_lag_m
        own = f"{fallback:g} m, the robot prior's ({prior.preset}-{prior.robot})"
    else:
        fallback, own = 0.0, "0 m (the frame's own context)"
    if not held_walks or not len(fit_rows):
        return (
            fallback,
            {},
            f"auto: {own}: {len(names)} training bags, too few to hold one in {LAG_HOLDOUT_EVERY} out",
        )
    held_near = float(near[held].sum())
    if held_near < LAG_MIN_HELD_NEAR_MISSES:
        return (
            fallback,
            {},
            f"auto: {own}: the {len(held_names)} held-out training bags have {held_near:.0f} near misses, "
            f"fewer than the {LAG_MIN_HELD_NEAR_MISSES} a choice needs",
        )

    def rows_of(rows: np.ndarray, contexts: np.ndarray) -> HazardInputs:
        return HazardInputs(
            cluster=contexts[rows],
            speed=speed[rows],
            payload=payload[rows],
            exposure_m=exposure[rows],
            falls=np.zeros(len(rows)),
            near_miss=near[rows],
        )

    deviance: dict[float, float] = {}
    for lag in sorted({0.0, *CONTEXT_LAG_CANDIDATES_M}):
        contexts = trailing_contexts(cluster, walks, exposure, lag)
        deviance[lag] = rate_deviance(rows_of(fit_rows, contexts), rows_of(held, contexts), config)
    best = min(deviance, key=lambda lag: deviance[lag])
    gain = deviance[0.0] - deviance[best]
    held_note = f"{len(held_names)} of {len(names)} training bags held out"
    if gain < LAG_MIN_GAIN_NATS:  # the data says the frame's own context is as good: no lag
        return (
            0.0,
            deviance,
            f"auto: 0 m (the frame's own context): no lag predicts the held-out near misses "
            f"{LAG_MIN_GAIN_NATS:g} nats better ({held_note})",
        )
    return (
        best,
        deviance,
        f"auto: {best:g} m, held-out near-miss deviance {gain:.0f} nats below the frame's own context "
        f"({held_note})",
    )


def row_exposure(
    stamp_ns: np.ndarray, group: np.ndarray, v_applied: np.ndarray, max_dt_s: float = 0.5
) -> np.ndarray:
    """Metres walked in each row's interval (to the next row of its group; the median dt for the last)."""
    stamps = np.asarray(stamp_ns, np.int64)
    dt = np.zeros(len(stamps))
    for rows in group_runs(group, stamps):
        gaps = np.diff(stamps[rows]) / _NS
        fill = float(np.median(gaps)) if len(gaps) else 0.1
        dt[rows] = np.minimum(np.append(gaps, fill), max_dt_s)
    return np.maximum(np.nan_to_num(np.asarray(v_applied, np.float64), nan=0.0), 0.0) * dt


def fall_shares(
    time_to_fall_s: np.ndarray, stamp_ns: np.ndarray, group: np.ndarray, window_s: float
) -> np.ndarray:
    """Each recorded fall spread evenly over its group's rows in the ``window_s`` before it."""
    ttf = np.asarray(time_to_fall_s, np.float64)
    stamps = np.asarray(stamp_ns, np.int64)
    out = np.zeros(len(ttf))
    near = np.flatnonzero(np.isfinite(ttf) & (ttf >= 0.0) & (ttf < window_s))
    if not len(near):
        return out
    fall_at = stamps[near] + ttf[near] * _NS
    # one event per group and fall time (to 0.1 s: the rows of one fall agree on it to the ns)
    event = np.asarray([f"{group[i]}@{round(f / 1e8)}" for i, f in zip(near, fall_at, strict=True)])
    _, inverse, counts = np.unique(event, return_inverse=True, return_counts=True)
    out[near] = 1.0 / counts[inverse]
    return out
