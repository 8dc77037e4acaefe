"""What training reports of a run's hazard: ``report.json: hazard`` (modes, prices, calibration on
the validation bags, the payload estimate) and ``hazard_reliability.png``."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from panos.config import atomic_write_bytes
from panos.data.signals import (
    fell_within,
    roc_auc,
)
from panos.hazard.fit import PayloadHazard, RunRows, command_speed, fall_shares, row_exposure, row_groups
from panos.hazard.pace import Pace
from panos.hazard.prior import prior_path
from panos.hazard.scoring import brier_score, reliability_table
from panos.hazard.speeds import (
    rule_speeds,
)
from panos.model.payload import (
    mae_by_payload,
)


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
        "fall_cost_status": None if fit.mode not in fit.prices else fit.prices[fit.mode].status,
        "fall_cost_source": fit.price_source()
        or ("set" if fit.config.fall_cost_s is not None else "derived from fall_budget"),
        "fall_cost_note": fit.price_note(),
        "fall_budget_needed": None if fit.mode not in fit.prices else fit.prices[fit.mode].floor_probability,
        "clusters": fit.config.clusters,
        "context_lag_m": fit.context_lag_m,
        "context_lag_note": fit.lag_note,
        "context_lag_deviance": {f"{lag:g}": dev for lag, dev in fit.lag_deviance.items()},
        "speed_range_mps": list(fit.speed_range),
    }
    if not fit.models:
        report["note"] = "too few training rows for a hazard model"
        return report
    report["pace"] = pace_summary(next(iter(fit.models.values())).pace, fit.bag_payload[val_rows])
    if fit.prior is not None:
        p = fit.prior
        report["falls_per_near_miss_from"] = (
            f"robot prior {prior_path(p.preset, p.robot).name} (refit: {p.command}), fitted on "
            f"{len(p.fitted_on.get('bags', []))} bags with {p.fitted_on.get('falls', 0):.0f} falls"
        )
        report["robot_prior"] = p.model_dump(mode="json", exclude={"thresholds"})
    else:
        report["falls_per_near_miss_from"] = (
            f"config near_miss_log_ratio {fit.config.near_miss_log_ratio:g} ± "
            f"{fit.config.near_miss_log_ratio_sd:g} (no robot prior for this preset and robot)"
            if fit.config.robot_prior == "auto"
            else f"config near_miss_log_ratio {fit.config.near_miss_log_ratio:g} (robot prior off)"
        )
    ttf = np.asarray(a["time_to_fall_s"], np.float64)[val_rows]
    recorded = ~np.isnan(ttf)
    speed = command_speed(a)[val_rows]
    distance = np.maximum(np.nan_to_num(np.asarray(a["v_applied"], np.float64)[val_rows]), 0.0) * horizon_s
    label = fell_within(ttf, horizon_s)
    bags = np.asarray([str(b) for b in a["bag"]])[val_rows]
    payload_grid = sorted({round(float(p), 1) for p in fit.bag_payload[val_rows]} | {0.0, 2.0, 4.0, 4.5})
    modes: dict[str, Any] = {}
    for mode, model in fit.models.items():
        prob = model.fall_probability(
            fit.hazard_cluster[val_rows], speed, fit.bag_payload[val_rows], distance
        )
        rec = recorded & np.isfinite(prob)
        per_bag = []
        group = row_groups(a)[val_rows]
        exposure = row_exposure(a["stamp_ns"][val_rows], group, a["v_applied"][val_rows])
        lam = model.hazard(fit.hazard_cluster[val_rows], speed, fit.bag_payload[val_rows])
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
                        fit.price_for(mode, p),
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
            "fall_cost_by_payload": [
                {
                    "payload_kg": m,
                    "fall_cost_s": p.fall_cost_s,
                    "status": p.status,
                    "predicted_course_fall_prob": p.fall_probability,
                    "fall_budget_needed": p.floor_probability,
                }
                for m, p in fit.price_tables.get(mode, [])
            ],
            "fall_cost_source": fit.price_source(mode),
            "fall_cost_note": fit.price_note(mode),
            "fall_budget_needed": price.floor_probability,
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
                "speed_knots": model.speed_knots,
                "near_u": model.near_u,
                "dip_u": model.dip_u,
                "payload_from": model.payload_from,
                "dip_b": model.dip_b,
                "dip_c": model.dip_c,
                "dip_prevalence": model.dip_prevalence,
                "trunk_dips_fitted": model.trunk_dips_fitted,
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


def pace_summary(pace: Pace | None, payload: np.ndarray) -> dict[str, Any] | None:
    """What the rule priced as the ground speed: the fit, and the mean over contexts of the ground
    speed at a few commands at the lightest and heaviest payload (None: it priced ``1/v``)."""
    if pace is None:
        return None
    payloads = sorted({0.0, round(float(np.nanmax(payload, initial=0.0)), 1)})
    commands = (0.3, 0.45, 0.6, 0.9)
    k = np.arange(len(pace.offset))
    return {
        **pace.model_dump(mode="json"),
        "mean_ground_speed_mps": {
            f"{m:g} kg": {
                f"{v:g}": float(pace.ground_speed(k, np.full(len(k), v), np.full(len(k), m)).mean())
                for v in commands
            }
            for m in payloads
        },
    }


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
