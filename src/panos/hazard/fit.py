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
4. per-row targets: the speed of least expected cost per metre ``1/v + C·λ`` in the row's context
   at its bag's payload (:mod:`panos.hazard.rule`). Every variant regresses the same targets, so a
   payload-blind head learns the payload-averaged target.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from panos.config import atomic_write_bytes
from panos.data.contexts import KMeans, fit_kmeans
from panos.data.signals import (
    NearMissThresholds,
    fell_within,
    fit_near_miss_thresholds,
    near_miss_events,
    roc_auc,
    steady_command,
)
from panos.hazard.model import (
    HazardConfig,
    HazardInputs,
    HazardModel,
    brier_score,
    fall_shares,
    fit_hazard,
    reliability_table,
    row_exposure,
)
from panos.hazard.rule import Price
from panos.hazard.speeds import derive_fall_cost, expected_course_falls, mix_falls, rule_speeds
from panos.model.payload import (
    PayloadEstimator,
    fit_payload_estimator,
    full_window,
    group_runs,
    mae_by_payload,
    window_features,
)


class PooledTokens(Protocol):
    def pooled(self, rows: np.ndarray) -> np.ndarray:
        """(len(rows), D) pooled tokens of ``rows`` (:func:`panos.data.contexts.pool_tokens`)."""
        ...


class RunRows(Protocol):
    """The rows a run is fitted on (:class:`panos.train.data.SequenceData` is one)."""

    arrays: dict[str, np.ndarray]
    valid: np.ndarray
    proprio_features: list[str]

    @property
    def tokens(self) -> PooledTokens: ...


@dataclass
class PayloadHazard:
    """What :func:`fit_payload_hazard` learned, with per-row results for every row of the data."""

    config: HazardConfig
    estimator: PayloadEstimator | None
    payload_est: np.ndarray
    """(N,) 1-s payload estimate per row, kg (NaN without an estimator)."""
    bag_payload: np.ndarray
    """(N,) the hazard's payload covariate: the bag's mean estimate (its tag without an estimator)."""
    kmeans: KMeans | None
    cluster: np.ndarray
    thresholds: NearMissThresholds | None
    models: dict[str, HazardModel] = field(default_factory=dict)
    """Fitted hazard per mode (``falls+near-miss`` when the data has falls, ``near-miss``)."""
    targets: dict[str, np.ndarray] = field(default_factory=dict)
    """(N,) target speed per mode."""
    prices: dict[str, Price] = field(default_factory=dict)
    """The price of a fall each mode's targets used (the setting, or derived from the budget)."""
    speed_range: tuple[float, float] = (0.0, 0.0)

    @property
    def fall_cost_s(self) -> float | None:
        """The price of a fall behind :attr:`target` (None before a hazard was fitted)."""
        price = self.prices.get(self.mode)
        return None if price is None else price.fall_cost_s

    def price_of(self, mode: str, model: HazardModel, rows: np.ndarray, metres: np.ndarray) -> Price:
        """The configured price, or the one derived from the budget on ``rows``' context mix."""
        if self.config.fall_cost_s is not None:
            c = self.config.fall_cost_s
            args = mix_falls(
                model, self.cluster[rows], self.bag_payload[rows], metres, *self.speed_range, self.config
            )
            return Price(c, expected_course_falls(*args, self.config.course_length_m, c), "set")
        return derive_fall_cost(
            model, self.cluster[rows], self.bag_payload[rows], metres, *self.speed_range, self.config
        )

    @property
    def mode(self) -> str:
        """The mode the targets come from (the configured one, else near-miss when no fall was seen)."""
        return self.config.labels if self.config.labels in self.models else "near-miss"

    @property
    def target(self) -> np.ndarray | None:
        return self.targets.get(self.mode)


def row_groups(data: RunRows) -> np.ndarray:
    a = data.arrays
    return np.asarray([f"{b}#{s}" for b, s in zip(a["bag"], a["segment"], strict=True)])


def command_speed(arrays: dict[str, np.ndarray]) -> np.ndarray:
    applied = np.asarray(arrays["v_applied"], np.float64)
    command = arrays.get("v_command")
    if command is None:
        return applied
    held = np.asarray(command, np.float64)
    return np.where(np.isfinite(held), held, applied)


def fit_payload_hazard(
    data: RunRows, train_rows: np.ndarray, config: HazardConfig, ridge: float = 1e-3, seed: int = 0
) -> PayloadHazard:
    """Fit the payload estimator and the hazard on ``train_rows``; targets for all rows."""
    a = data.arrays
    n = len(a["v_applied"])
    valid = np.flatnonzero(data.valid)
    group = row_groups(data)
    tags = np.asarray(a["payload_kg"], np.float64)
    mean_p = np.zeros((n, a["proprio"].shape[1]))
    mean_abs = np.zeros_like(mean_p)
    if len(valid):
        mp, ma = window_features(a["proprio"][valid], a["stamp_ns"][valid], group[valid])
        mean_p[valid], mean_abs[valid] = mp, ma
    full = np.zeros(n, bool)
    if len(valid):
        full[valid] = full_window(a["stamp_ns"][valid], group[valid])
    fit_rows = train_rows[full[train_rows]]
    if len(np.unique(tags[fit_rows][np.isfinite(tags[fit_rows])])) < 2:
        fit_rows = train_rows  # short bags: every row (their windows are what there is)
    estimator = fit_payload_estimator(
        data.proprio_features, mean_p[fit_rows], mean_abs[fit_rows], tags[fit_rows], ridge=ridge
    )
    payload_est = np.full(n, np.nan)
    if estimator is not None:
        payload_est[valid] = estimator.estimate(mean_p[valid], mean_abs[valid])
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
    thresholds = fit_near_miss_thresholds(
        {k: v[steady_train] for k, v in a.items()}, bag_payload[steady_train], config.near_miss_quantile
    )
    out.thresholds = thresholds
    speed = command_speed(a)
    exposure = row_exposure(a["stamp_ns"], group, a["v_applied"])
    falls = fall_shares(a["time_to_fall_s"], a["stamp_ns"], group, config.fall_window_s)
    near = near_miss_events(a, bag_payload, thresholds, steady)
    inputs = HazardInputs(
        cluster=cluster[train_rows],
        speed=speed[train_rows],
        payload=bag_payload[train_rows],
        exposure_m=exposure[train_rows],
        falls=falls[train_rows],
        near_miss=near[train_rows],
    )
    moving = speed[train_rows][exposure[train_rows] > 0]
    v_lo = float(np.percentile(moving, 2)) if len(moving) else 0.3
    v_hi = float(np.percentile(moving, 98)) if len(moving) else 1.0
    out.speed_range = (max(v_lo, 0.05), max(v_hi, v_lo + config.speed_step))
    modes = ["near-miss"] + (["falls+near-miss"] if falls[train_rows].sum() >= 1.0 else [])
    for mode in modes:
        model = fit_hazard(inputs, config.model_copy(update={"labels": mode}))
        out.models[mode] = model
        price = out.price_of(mode, model, train_rows, exposure[train_rows])
        out.prices[mode] = price
        target = np.full(n, np.nan)
        target[valid] = rule_speeds(
            model, cluster[valid], bag_payload[valid], *out.speed_range, config, price.fall_cost_s
        )
        out.targets[mode] = target
    return out


def hazard_report(
    fit: PayloadHazard, data: RunRows, val_rows: np.ndarray, horizon_s: float
) -> dict[str, Any]:
    """Calibration of each fitted mode on the held-out rows, the safe speeds it gives, its parameters."""
    a = data.arrays
    report: dict[str, Any] = {
        "labels": fit.mode,
        "fall_budget": fit.config.fall_budget,
        "course_length_m": fit.config.course_length_m,
        "budget_per_m": fit.config.budget_per_m,
        "ucb_z": fit.config.ucb_z,
        "fall_cost_s": fit.fall_cost_s,
        "fall_cost_source": "set" if fit.config.fall_cost_s is not None else "derived from fall_budget",
        "clusters": fit.config.clusters,
        "speed_range_mps": list(fit.speed_range),
    }
    if not fit.models:
        report["note"] = "too few training rows for a hazard model"
        return report
    ttf = np.asarray(a["time_to_fall_s"], np.float64)[val_rows]
    recorded = ~np.isnan(ttf)
    speed = command_speed(a)[val_rows]
    distance = np.maximum(np.nan_to_num(np.asarray(a["v_applied"], np.float64)[val_rows]), 0.0) * horizon_s
    label = fell_within(ttf, horizon_s)
    bags = np.asarray([str(b) for b in a["bag"]])[val_rows]
    payload_grid = sorted({round(float(p), 1) for p in fit.bag_payload[val_rows]} | {0.0, 2.0, 4.0, 4.5})
    modes: dict[str, Any] = {}
    for mode, model in fit.models.items():
        prob = model.fall_probability(fit.cluster[val_rows], speed, fit.bag_payload[val_rows], distance)
        rec = recorded & np.isfinite(prob)
        per_bag = []
        group = np.asarray([f"{b}#{s}" for b, s in zip(a["bag"], a["segment"], strict=True)])[val_rows]
        exposure = row_exposure(a["stamp_ns"][val_rows], group, a["v_applied"][val_rows])
        lam = model.hazard(fit.cluster[val_rows], speed, fit.bag_payload[val_rows])
        for b in np.unique(bags):
            rows = bags == b
            falls = fall_shares(
                ttf[rows], a["stamp_ns"][val_rows][rows], group[rows], fit.config.fall_window_s
            )
            per_bag.append(
                {
                    "bag": str(b),
                    "expected_falls": float((lam[rows] * exposure[rows]).sum()),
                    "recorded_falls": float(falls.sum()) if recorded[rows].any() else None,
                    "metres": float(exposure[rows].sum()),
                }
            )
        grid = {}
        price = fit.prices[mode]
        for k in range(model.clusters):
            grid[str(k)] = {
                f"{p:g}": float(
                    rule_speeds(
                        model,
                        np.asarray([k]),
                        np.asarray([p]),
                        *fit.speed_range,
                        fit.config,
                        price.fall_cost_s,
                    )[0]
                )
                for p in payload_grid
            }
        target = fit.targets[mode][val_rows]
        modes[mode] = {
            "brier": brier_score(prob[rec], label[rec]) if rec.any() else None,
            "brier_base_rate": brier_score(np.full(int(rec.sum()), label[rec].mean()), label[rec])
            if rec.any()
            else None,
            "auc": roc_auc(prob[rec], label[rec]) if rec.any() else None,
            "unit": f"P(fall within {horizon_s:g} s) per sequence",
            "held_out_sequences": int(rec.sum()),
            "held_out_sequences_before_fall": int(label[rec].sum()),
            "reliability": reliability_table(prob[rec], label[rec]),
            "per_bag": per_bag,
            "val_target_mean_mps": float(np.nanmean(target)) if len(target) else None,
            "fall_cost_s": price.fall_cost_s,
            "fall_cost_status": price.status,
            "predicted_course_fall_prob": price.fall_probability,
            "safe_speed_by_cluster_and_payload": grid,
            "params": {
                "gamma0": model.gamma0,
                "gamma1": model.gamma1,
                "slope_v": model.slope_v,
                "slope_m": model.slope_m,
                "slope_m_k": model.slope_m_k,
                "near_b": model.near_b,
                "near_c": model.near_c,
                "falls_fitted": model.falls_fitted,
                "near_misses_fitted": model.near_misses_fitted,
                "exposure_m": model.exposure_m,
                "log_falls_per_near_miss": model.gamma0 - model.ell_mean,
            },
        }
    report["modes"] = modes
    if "falls+near-miss" in fit.targets and "near-miss" in fit.targets:
        with_falls = fit.targets["falls+near-miss"][val_rows]
        without = fit.targets["near-miss"][val_rows]
        report["falls_withheld_cost"] = {
            "mean_target_change_mps": float(np.nanmean(without - with_falls)),
            "brier_change": _diff(modes["near-miss"]["brier"], modes["falls+near-miss"]["brier"]),
            "auc_change": _diff(modes["near-miss"]["auc"], modes["falls+near-miss"]["auc"]),
        }
    return report


def _diff(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None else float(a - b)


def payload_report(fit: PayloadHazard, data: RunRows, val_rows: np.ndarray) -> dict[str, Any]:
    """``payload_mae_kg`` per payload on the held-out rows (1-s estimates) and per-bag run means."""
    if fit.estimator is None:
        return {"payload_mae_kg": {}, "note": "fewer than two tagged payloads: no estimator"}
    tags = np.asarray(data.arrays["payload_kg"], np.float64)[val_rows]
    est = fit.payload_est[val_rows]
    bags = np.asarray([str(b) for b in data.arrays["bag"]])[val_rows]
    run_means: dict[str, list[float]] = {}
    for b in np.unique(bags):
        rows = bags == b
        if np.isfinite(tags[rows]).any():
            tag = float(np.nanmean(tags[rows]))
            run_means.setdefault(f"{tag:g}", []).append(abs(float(np.nanmean(est[rows])) - tag))
    return {
        "payload_mae_kg": mae_by_payload(est, tags),
        "payload_run_mean_error_kg": {k: float(np.mean(v)) for k, v in sorted(run_means.items())},
        "payload_train_mae_kg": fit.estimator.train_mae_kg,
    }


def write_reliability_plot(report: dict[str, Any], path: Path) -> None:
    """``hazard_reliability.png``: predicted vs observed fall frequency per mode (held-out bags)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    modes = report.get("modes", {})
    fig, ax = plt.subplots(figsize=(4.8, 4.2))
    top = 1e-3
    for mode, r in modes.items():
        table = r.get("reliability") or []
        if not table:
            continue
        x = [t["predicted"] for t in table]
        y = [t["observed"] for t in table]
        top = max(top, *x, *y)
        ax.plot(x, y, "o-", label=f"{mode} (Brier {r['brier']:.4f}, AUC {r['auc']:.2f})")
    ax.plot([0, top], [0, top], "k--", lw=0.8, label="perfect")
    ax.set_xlabel("predicted P(fall within horizon)")
    ax.set_ylabel("observed frequency")
    ax.set_title("hazard calibration, held-out bags")
    ax.legend(fontsize=7)
    fig.tight_layout()
    sink = io.BytesIO()
    fig.savefig(sink, format="png", dpi=90)
    plt.close(fig)
    atomic_write_bytes(path, sink.getvalue())
