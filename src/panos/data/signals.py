"""Stability signals per sequence: the paper's slip confidence and a payload-aware risk.

The paper's confidence is ``1 − slip`` with slip normalised to [0, 1] (docs/model.md). Measured in
the simulator (docs/model.md, "The stability signal"), mean foot slip ranks terrain × speed cells by
fall risk well (AUC 0.93) but *drops* as payload grows (×0.89 at 4 kg) while falls double: trained
on slip alone, a loaded robot would learn to walk faster. Tracking error (``v_command − v_applied``:
the legs cannot deliver the commanded speed) and joint-torque variance (``effort_std``) are the
signals that rise with payload. :func:`stability_risk` combines the three, plus the recorded falls
where the data has them.

Normalisation is robust and shift-aware (5th → 0, 95th percentile → 1, clipped), because the signals'
units differ between robots (a Spot's torques are not a Go2's). Scales are fitted on a training
split with :func:`fit_risk_scales` and saved with the model so that the same sequence always gets
the same risk.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

#: Weight of each sensed signal in the risk. Slip leads (it ranks terrain × speed best); tracking
#: error and effort_std carry the payload, which slip gets backwards.
RISK_WEIGHTS: dict[str, float] = {"slip": 0.5, "tracking": 0.3, "effort": 0.2}


class SignalScale(BaseModel):
    """Robust range of one signal: ``lo`` maps to 0, ``hi`` to 1."""

    model_config = ConfigDict(extra="forbid")

    lo: float = 0.0
    hi: float = 1.0

    def apply(self, values: np.ndarray) -> np.ndarray:
        """Normalise to [0, 1] (NaN stays NaN)."""
        span = max(self.hi - self.lo, 1e-9)
        with np.errstate(invalid="ignore"):
            return np.clip((np.asarray(values, np.float64) - self.lo) / span, 0.0, 1.0)


class RiskCalibration(BaseModel):
    """Logistic map from the normalised signals to the probability of a fall within the horizon."""

    model_config = ConfigDict(extra="forbid")

    weights: dict[str, float]
    """Non-negative weight per signal (more slip, tracking error or effort is never safer)."""
    bias: float
    horizon_s: float
    auc: float
    """AUC against falls of the calibrated risk on the data it was fitted on."""


class RiskScales(BaseModel):
    """Normalisation of the risk's signals, fitted on the training split and saved with the model."""

    model_config = ConfigDict(extra="forbid")

    slip: SignalScale = SignalScale()
    """Mean foot slip speed, m/s."""
    tracking: SignalScale = SignalScale()
    """Positive tracking error ``max(v_command − v_applied, 0)``, m/s."""
    effort: SignalScale = SignalScale()
    """``effort_std``, the robot's torque unit."""
    calibration: RiskCalibration | None = None
    """Set when the fitting data recorded falls: the risk is then a fall probability."""


def _robust_scale(values: np.ndarray, zero_floor: bool) -> SignalScale:
    finite = np.asarray(values, np.float64)
    finite = finite[np.isfinite(finite)]
    if finite.size == 0:
        return SignalScale()
    lo, hi = (float(v) for v in np.percentile(finite, [5.0, 95.0]))
    if zero_floor:  # slip and tracking error are zero when walking is perfect: keep 0 as "no risk"
        lo = 0.0
    return SignalScale(lo=lo, hi=max(hi, lo + 1e-6))


def tracking_error(arrays: Mapping[str, np.ndarray]) -> np.ndarray:
    """``max(v_command − v_applied, 0)`` per sequence (NaN where no command was recorded)."""
    n = len(arrays["v_applied"])
    command = np.asarray(arrays.get("v_command", np.full(n, np.nan)), np.float64)
    applied = np.asarray(arrays["v_applied"], np.float64)
    with np.errstate(invalid="ignore"):
        return np.maximum(command - applied, 0.0)


def fell_within(time_to_fall_s: np.ndarray, horizon_s: float) -> np.ndarray:
    """Bool (N,): a recorded fall follows within ``horizon_s`` (False where none is recorded)."""
    ttf = np.asarray(time_to_fall_s, np.float64)
    with np.errstate(invalid="ignore"):
        return np.isfinite(ttf) & (ttf >= 0.0) & (ttf <= horizon_s)


def fit_risk_scales(arrays: Mapping[str, np.ndarray], horizon_s: float = 2.0) -> RiskScales:
    """Fit :class:`RiskScales` on the given sequences (the training split).

    When the data records falls (finite ``time_to_fall_s`` within ``horizon_s`` on some rows and
    not on others), a :class:`RiskCalibration` is fitted as well, so that the risk becomes the
    probability of falling soon and its weights reflect how each signal predicts falls on this
    robot instead of the fixed :data:`RISK_WEIGHTS`.
    """
    n = len(arrays["slip"])
    scales = RiskScales(
        slip=_robust_scale(arrays["slip"], zero_floor=True),
        tracking=_robust_scale(tracking_error(arrays), zero_floor=True),
        effort=_robust_scale(arrays.get("effort_std", np.full(n, np.nan)), zero_floor=False),
    )
    if "time_to_fall_s" in arrays:
        scales.calibration = _fit_calibration(arrays, scales, horizon_s)
    return scales


def _normalised_signals(arrays: Mapping[str, np.ndarray], scales: RiskScales) -> dict[str, np.ndarray]:
    n = len(arrays["slip"])
    return {
        "slip": scales.slip.apply(arrays["slip"]),
        "tracking": scales.tracking.apply(tracking_error(arrays)),
        "effort": scales.effort.apply(arrays.get("effort_std", np.full(n, np.nan))),
    }


def fit_non_negative_logistic(
    x: np.ndarray, label: np.ndarray, steps: int = 500, lr: float = 2.0
) -> tuple[np.ndarray, float]:
    """Logistic regression with every weight kept ≥ 0 (more of a signal is never safer).

    Projected gradient descent: a handful of features, convex objective.

    Args:
        x: (N, F) features, roughly unit scale.
        label: (N,) 0/1.
        steps: gradient steps.
        lr: step size.

    Returns:
        ``(weights, bias)``.
    """
    y = np.asarray(label, np.float64)
    w = np.zeros(x.shape[1])
    rate = float(np.clip(y.mean(), 1e-6, 1 - 1e-6))
    b = float(np.log(rate / (1 - rate)))
    for _ in range(steps):
        g = 1.0 / (1.0 + np.exp(-(x @ w + b))) - y
        w = np.maximum(w - lr * (x.T @ g) / len(g), 0.0)
        b -= lr * float(g.mean())
    return w, b


def _fit_calibration(
    arrays: Mapping[str, np.ndarray], scales: RiskScales, horizon_s: float
) -> RiskCalibration | None:
    """Logistic regression of "fall within horizon" on the signals, weights projected to ≥ 0."""
    ttf = np.asarray(arrays["time_to_fall_s"], np.float64)
    keep = ~np.isnan(ttf)
    label = fell_within(ttf, horizon_s)[keep].astype(np.float64)
    if label.sum() < 5 or (1 - label).sum() < 5:
        return None
    parts = _normalised_signals(arrays, scales)
    names = [k for k, v in parts.items() if np.isfinite(v[keep]).mean() > 0.5]
    if not names:
        return None
    x = np.stack([np.nan_to_num(parts[k][keep], nan=0.0) for k in names], axis=1)
    w, b = fit_non_negative_logistic(x, label)
    score = x @ w + b
    return RiskCalibration(
        weights={k: float(v) for k, v in zip(names, w, strict=True)},
        bias=b,
        horizon_s=horizon_s,
        auc=roc_auc(score, label.astype(bool)),
    )


def normalised_slip(slip: np.ndarray, scale: SignalScale) -> np.ndarray:
    """The paper's ``slip_t`` normalised to [0, 1]."""
    return scale.apply(slip)


def sensed_risk(arrays: Mapping[str, np.ndarray], scales: RiskScales | None = None) -> np.ndarray:
    """Risk from proprioceptive signals only (slip, tracking error, effort_std), in [0, 1].

    With a calibration (data with falls), the logistic fall probability. Without, a weighted mean of
    the normalised signals (:data:`RISK_WEIGHTS`) over those recorded for the sequence (a bag
    without commands drops the tracking term and renormalises the weights). NaN when none is finite.
    """
    scales = scales or fit_risk_scales(arrays)
    n = len(arrays["slip"])
    parts = _normalised_signals(arrays, scales)
    if scales.calibration is not None:
        cal = scales.calibration
        z = np.full(n, cal.bias)
        for name, w_k in cal.weights.items():
            z += w_k * np.nan_to_num(parts[name], nan=0.0)
        prob = 1.0 / (1.0 + np.exp(-z))
        return np.where(np.isfinite(parts["slip"]), prob, np.nan)
    total = np.zeros(n)
    weight = np.zeros(n)
    for name, values in parts.items():
        ok = np.isfinite(values)
        total[ok] += RISK_WEIGHTS[name] * values[ok]
        weight[ok] += RISK_WEIGHTS[name]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(weight > 0, total / np.maximum(weight, 1e-12), np.nan)


def stability_risk(
    arrays: Mapping[str, np.ndarray],
    scales: RiskScales | None = None,
    use_falls: bool = True,
    horizon_s: float = 2.0,
) -> np.ndarray:
    """Risk of instability per sequence, in [0, 1]; what the ``default`` loss learns to avoid.

    ``sensed_risk`` (slip, tracking error, effort_std, see module docstring), raised where the bag
    records a fall shortly after: a sequence ``t`` seconds before a fall (``t ≤ horizon_s``) has
    risk at least ``1 − 0.5·t/horizon_s`` (1 at the fall, 0.5 at the horizon).

    Args:
        arrays: dataset columns (``Dataset.arrays()``): ``slip``, ``v_applied`` and, when present,
            ``v_command``, ``effort_std``, ``time_to_fall_s``.
        scales: normalisation fitted on a training split; fitted on ``arrays`` when None.
        use_falls: include recorded falls (training labels). Pass False to score a signal that is
            available at run time, e.g. to measure its AUC against falls without using them.
        horizon_s: how long before a fall a sequence counts as falling.

    Returns:
        float64 (N,) in [0, 1]; NaN where no signal is finite.
    """
    risk = sensed_risk(arrays, scales or fit_risk_scales(arrays, horizon_s))
    if use_falls and "time_to_fall_s" in arrays:
        ttf = np.asarray(arrays["time_to_fall_s"], np.float64)
        near = fell_within(ttf, horizon_s)
        fall_risk = 1.0 - 0.5 * np.clip(ttf, 0.0, horizon_s) / horizon_s
        risk = np.where(near, np.fmax(risk, fall_risk), risk)
    return risk


def roc_auc(score: np.ndarray, label: np.ndarray) -> float:
    """Area under the ROC curve (Mann–Whitney, ties shared); NaN unless both classes are present."""
    score = np.asarray(score, np.float64)
    label = np.asarray(label, bool)
    n_pos, n_neg = int(label.sum()), int((~label).sum())
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    order = np.argsort(score, kind="mergesort")
    ranks = np.empty(len(score))
    sorted_scores = score[order]
    # average ranks over ties so that a constant score gives exactly 0.5
    _, start, counts = np.unique(sorted_scores, return_index=True, return_counts=True)
    avg = start + (counts + 1) / 2.0
    ranks[order] = np.repeat(avg, counts)
    return float((ranks[label].sum() - n_pos * (n_pos + 1) / 2.0) / (n_pos * n_neg))


def fall_auc(score: np.ndarray, time_to_fall_s: np.ndarray, horizon_s: float = 2.0) -> float:
    """AUC of ``score`` for "a fall follows within ``horizon_s``", over sequences of bags with falls.

    Rows whose ``time_to_fall_s`` is NaN (bag records no falls) or whose score is not finite are
    left out. Returns NaN when the data has no falls (or only falls).
    """
    score = np.asarray(score, np.float64)
    ttf = np.asarray(time_to_fall_s, np.float64)
    keep = ~np.isnan(ttf) & np.isfinite(score)
    return roc_auc(score[keep], fell_within(ttf, horizon_s)[keep])


def trunk_height(proprio: np.ndarray, feature_names: list[str]) -> np.ndarray:
    """Height of the trunk over its stance feet per row, m: minus the mean body-frame ``z`` of the
    feet in contact (``foot_pos/<foot>/z``, ``foot_contact/<foot>``), what a legged robot's own leg
    kinematics tell it. NaN where no foot is in contact or the features are absent.

    A trunk that sinks towards the ground is the sensed counterpart of the simulator's trunk dip
    (its height above the local ground below ``near_miss_height_m``): where the teaching data's
    falls are too few to show what a load does, the dips show it (pebble: ~5× more dips per
    crossing at 4 kg than at 0 kg in the full collection, docs/model.md)."""
    x = np.asarray(proprio, np.float64)
    index = {name: i for i, name in enumerate(feature_names)}
    feet = [
        name.split("/")[1]
        for name in feature_names
        if name.startswith("foot_pos/")
        and name.endswith("/z")
        and f"foot_contact/{name.split('/')[1]}" in index
    ]
    n = x.shape[0] if x.ndim == 2 else 0
    if not feet or n == 0:
        return np.full(n, np.nan)
    z = x[:, [index[f"foot_pos/{f}/z"] for f in feet]]
    contact = np.nan_to_num(x[:, [index[f"foot_contact/{f}"] for f in feet]], nan=0.0) > 0.5
    contact &= np.isfinite(z)
    count = contact.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        height = -np.where(contact, z, 0.0).sum(axis=1) / count
    return np.where(count > 0, height, np.nan)


class NearMissThresholds(BaseModel):
    """Where each sensed signal marks a near miss (fitted on the training split)."""

    model_config = ConfigDict(extra="forbid")

    slip: float = math.inf
    """Mean foot slip speed above which the row is a slip burst, m/s."""
    tracking: float = math.inf
    """Positive tracking error above which the legs did not deliver the command (a stumble), m/s."""
    effort: float = math.inf
    """Threshold on the effort-spread residual (what payload and speed do not explain)."""
    effort_coef: list[float] = Field(default_factory=lambda: [0.0, 0.0, 0.0])
    """``effort_std ≈ c0 + c1·payload + c2·speed`` on the training rows; the residual is the signal."""
    quantile: float = 0.98
    trunk: float = -math.inf
    """Trunk height over the stance feet (:func:`trunk_height`, m) below which the row is a trunk
    dip; the load is not regressed out (a loaded trunk sits lower, and a lower trunk is nearer the
    ground it falls on). -inf: no dips (no foot features)."""
    trunk_quantile: float = 0.01


def effort_residual(arrays: Mapping[str, np.ndarray], payload: np.ndarray, coef: list[float]) -> np.ndarray:
    n = len(arrays["slip"])
    effort = np.asarray(arrays.get("effort_std", np.full(n, np.nan)), np.float64)
    speed = np.nan_to_num(np.asarray(arrays["v_applied"], np.float64), nan=0.0)
    m = np.nan_to_num(np.asarray(payload, np.float64), nan=0.0)
    return np.asarray(effort - (coef[0] + coef[1] * m + coef[2] * speed))


def fit_near_miss_thresholds(
    arrays: Mapping[str, np.ndarray],
    payload: np.ndarray,
    quantile: float = 0.98,
    height: np.ndarray | None = None,
    trunk_quantile: float = 0.01,
) -> NearMissThresholds:
    """Per-signal ``quantile`` thresholds; the effort spread is first regressed on payload and speed,
    because a load raises it on easy ground as much as rough ground does (the payload shows in the
    efforts: docs/model.md, "Payload as an explicit estimate"). ``height`` (:func:`trunk_height`)
    gives the trunk-dip threshold, its ``trunk_quantile`` (the low tail)."""
    n = len(arrays["slip"])
    effort = np.asarray(arrays.get("effort_std", np.full(n, np.nan)), np.float64)
    speed = np.nan_to_num(np.asarray(arrays["v_applied"], np.float64), nan=0.0)
    m = np.nan_to_num(np.asarray(payload, np.float64), nan=0.0)
    ok = np.isfinite(effort)
    coef = [0.0, 0.0, 0.0]
    if ok.sum() > 3:
        x = np.stack([np.ones(int(ok.sum())), m[ok], speed[ok]], axis=1)
        coef = [float(c) for c in np.linalg.lstsq(x, effort[ok], rcond=None)[0]]

    def q(values: np.ndarray) -> float:
        finite = np.asarray(values, np.float64)
        finite = finite[np.isfinite(finite)]
        return float(np.quantile(finite, quantile)) if finite.size else math.inf

    heights = np.asarray([] if height is None else height, np.float64)
    heights = heights[np.isfinite(heights)]
    return NearMissThresholds(
        slip=q(arrays["slip"]),
        tracking=q(tracking_error(arrays)),
        effort=q(effort_residual(arrays, payload, coef)),
        effort_coef=coef,
        quantile=quantile,
        trunk=float(np.quantile(heights, trunk_quantile)) if heights.size else -math.inf,
        trunk_quantile=trunk_quantile,
    )


def trunk_dip_events(height: np.ndarray, thresholds: NearMissThresholds) -> np.ndarray:
    """0/1 (N,): the trunk is below its dip threshold over the stance feet (NaN height: no dip)."""
    with np.errstate(invalid="ignore"):
        return np.asarray(np.asarray(height, np.float64) < thresholds.trunk, np.float64)


def near_miss_events(
    arrays: Mapping[str, np.ndarray],
    payload: np.ndarray,
    thresholds: NearMissThresholds,
    steady: np.ndarray | None = None,
) -> np.ndarray:
    """0/1 (N,): a slip burst, a stumble (tracking error) or an unexplained effort spread.

    Args:
        arrays: dataset columns.
        payload: (N,) payload covariate, kg.
        thresholds: fitted on the training rows.
        steady: (N,) bool, the command has been held for a while: tracking error and effort spread
            count only there, since speeding up from a standstill or to a new command lags and
            strains the legs on any ground (None: everywhere).
    """
    with np.errstate(invalid="ignore"):
        slip = np.asarray(arrays["slip"], np.float64) > thresholds.slip
        track = tracking_error(arrays) > thresholds.tracking
        effort = effort_residual(arrays, payload, thresholds.effort_coef) > thresholds.effort
    if steady is not None:
        track &= steady
        effort &= steady
    return np.asarray(slip | track | effort, np.float64)


def steady_command(
    command: np.ndarray, stamp_ns: np.ndarray, runs: list[np.ndarray], hold_s: float = 1.0, tol: float = 0.05
) -> np.ndarray:
    """Bool (N,): the command has stayed within ``tol`` m/s of its current value for ``hold_s``.

    Args:
        command: (N,) commanded speed (NaN: unknown, never steady).
        stamp_ns: (N,) stamps.
        runs: row indices of each bag segment in time order (``panos.model.payload.group_runs``).
        hold_s: how long the command must have been held.
        tol: change below which the command counts as held.
    """
    cmd = np.asarray(command, np.float64)
    stamps = np.asarray(stamp_ns, np.int64)
    out = np.zeros(len(cmd), bool)
    for rows in runs:
        c = cmd[rows]
        changed = np.ones(len(rows), bool)
        changed[1:] = ~(np.abs(np.diff(c)) <= tol)
        last_change = stamps[rows][np.maximum.accumulate(np.where(changed, np.arange(len(rows)), 0))]
        # the segment start counts as a change (the robot starts from rest or a reset)
        out[rows] = np.isfinite(c) & (stamps[rows] - last_change >= hold_s * 1e9)
    return out
