"""Payload as an explicit estimate: the load read back from 1-s means of the leg proprioception.

Measured in the simulator (docs/model.md, "Payload as an explicit estimate"): the load shows in the
signed means of the joint efforts over a gait cycle (what holds the trunk up), in the joint angles
and in the feet's positions in the body frame (the trunk sags under it); |joint effort| and
|joint velocity| carry the speed, which changes effort as much as a few kg do. So the estimate is
*linear* in

    φ(P) = [ P_j, |P_k| ]   (j: joint angles, velocities, efforts, foot positions; k: efforts, velocities)

averaged over :data:`PAYLOAD_WINDOW_S`, with the weights fitted on the training bags' payload tags.

The weights come from a *calibration* fit, not a regression of the tag on φ: each feature is
regressed on the load, ``φ = a + b·kg + e``, and the load is read back by generalised least squares,
``kg = bᵀΣ⁻¹(φ − a) / bᵀΣ⁻¹b`` with Σ the covariance of ``e``. A regression of the tag on noisy 1-s
means shrinks towards the training mean (on the teaching bags its run means were 0.5 kg high at
0 kg and 1.2 kg low at 4 kg); the calibration estimate is unbiased in the load at every payload, so
its run means land on the truth and it extrapolates past the heaviest training payload.

The estimate is a linear function of φ, so the 1-s mean of per-frame estimates equals the estimate of
the 1-s mean of φ: training (:func:`trailing_mean` over the rows of a bag segment, which are the
camera frames) and run time (:class:`PayloadTracker`, updated once per camera frame with the
proprio vector ingest would have stored for it) average the same frames.

A 1-s estimate still swings by ~0.6 kg (gait, stones, speed changes). What the robot *believes* is
:class:`PayloadLevel`: the mean of the 1-s estimates since the load last changed, a change found by
a two-sided CUSUM on the estimates (a pick-up or a drop of ≥ 1.5 kg is found within ~1 s of its
first full window). Training feeds the head the same level, computed causally along each sequence
(:func:`causal_level`), so the head's payload input is as clean in training as at run time.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Literal, Protocol

import numpy as np
from pydantic import BaseModel, ConfigDict

from panos.model.payload_level import (
    CHANGE_DRIFT_KG,
    CHANGE_THRESHOLD_KG_S,
    MIN_SEGMENT_S,
    PAYLOAD_WINDOW_S,
    PayloadLevel,
)

_NS = 1_000_000_000


class PayloadEstimator(BaseModel):
    """A fitted linear payload estimator, saved in the run's ``config.json``.

    ``kg = bias + Σ_j w_lin[j]·mean(P_j) + Σ_j w_abs[j]·mean(|P_j|)`` over the proprio vector ``P``
    (weights are zero outside the leg features).
    """

    model_config = ConfigDict(extra="forbid")

    w_lin: list[float]
    """Weight of each proprio entry's window mean (joint angles, velocities, efforts, foot positions)."""
    w_abs: list[float]
    """Weight of each proprio entry's magnitude (joint efforts and velocities)."""
    bias: float
    window_s: float = PAYLOAD_WINDOW_S
    ridge: float = 0.0
    method: Literal["ridge", "calibration"] = "ridge"
    """How the weights were fitted: ``calibration`` (:func:`fit_payload_estimator`); ``ridge``, a
    regression of the tag on the features (the runs trained before the calibration fit)."""
    train_mae_kg: float | None = None
    """Mean absolute error of the 1-s estimate on the rows it was fitted on."""
    change_threshold_kg_s: float = CHANGE_THRESHOLD_KG_S
    """CUSUM threshold of the run-time level (:class:`PayloadLevel`)."""
    change_drift_kg: float = CHANGE_DRIFT_KG
    """CUSUM drift of the run-time level."""
    min_segment_s: float = MIN_SEGMENT_S
    """Averaging time of a level before it is tested for a change."""
    gap_s: float = 0.5
    """Frames further apart than this start the window and the level afresh at run time, as ingest
    starts a new segment there (the preset's ``gap_s``)."""

    def estimate(self, mean_p: np.ndarray, mean_abs_p: np.ndarray) -> np.ndarray:
        """kg (N,) from the window means of ``P`` and ``|P|`` (each (N, d_P) or (d_P,))."""
        lin = np.nan_to_num(np.asarray(mean_p, np.float64), nan=0.0)
        mag = np.nan_to_num(np.asarray(mean_abs_p, np.float64), nan=0.0)
        return np.asarray(self.bias + lin @ np.asarray(self.w_lin) + mag @ np.asarray(self.w_abs))


def feature_masks(proprio_features: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Bool masks over the proprio vector: entries used linearly, entries used by magnitude."""
    names = list(proprio_features)
    # Both naming styles: the presets' ``joint_pos/<joint>`` and ``<joint>.position`` (URDF-style).
    lin = np.array(
        [
            n.startswith(("joint_pos/", "joint_vel/", "joint_effort/", "foot_pos/"))
            or n.endswith(("_joint.position", "_joint.velocity", "_joint.effort"))
            for n in names
        ],
        bool,
    )
    mag = np.array(
        [
            n.startswith(("joint_effort/", "joint_vel/")) or n.endswith(("_joint.effort", "_joint.velocity"))
            for n in names
        ],
        bool,
    )
    return lin, mag


def group_runs(group: np.ndarray, stamp_ns: np.ndarray) -> list[np.ndarray]:
    """Row indices of each group, each sorted by stamp (one sort for all groups)."""
    _, inverse = np.unique(np.asarray([str(g) for g in group]), return_inverse=True)
    order = np.lexsort((np.asarray(stamp_ns, np.int64), inverse))
    cuts = np.flatnonzero(np.diff(inverse[order])) + 1
    return [r for r in np.split(order, cuts) if len(r)]


def trailing_mean(
    values: np.ndarray, stamp_ns: np.ndarray, group: np.ndarray, window_s: float = PAYLOAD_WINDOW_S
) -> np.ndarray:
    """Mean of each row and the earlier rows of its group within ``window_s`` (``(t − w, t]``).

    Args:
        values: (N, F); NaN entries count as 0 (rows with NaN proprio are excluded from training).
        stamp_ns: (N,) row stamps.
        group: (N,) group label (bag/segment); rows of a group need not be contiguous.
        window_s: window length.

    Returns:
        (N, F) float64.
    """
    x = np.nan_to_num(np.asarray(values, np.float64), nan=0.0)
    stamps = np.asarray(stamp_ns, np.int64)
    out = np.empty_like(x)
    window = int(window_s * _NS)
    for rows in group_runs(group, stamps):
        t = stamps[rows]
        csum = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x[rows], axis=0)])
        start = np.searchsorted(t, t - window, side="right")
        end = np.arange(1, len(rows) + 1)
        out[rows] = (csum[end] - csum[start]) / (end - start)[:, None]
    return out


def full_window(stamp_ns: np.ndarray, group: np.ndarray, window_s: float = PAYLOAD_WINDOW_S) -> np.ndarray:
    """Bool (N,): the row's group started at least 0.9 × ``window_s`` before it (a full window).

    The first frames of a bag or segment average only a few gait phases; the estimator is fitted on
    full windows only (they are still estimated, with their larger error, at run time).
    """
    stamps = np.asarray(stamp_ns, np.int64)
    start = np.zeros(len(stamps), np.int64)
    for rows in group_runs(group, stamps):
        start[rows] = stamps[rows[0]]
    return np.asarray(stamps - start >= 0.9 * window_s * _NS)


def window_features(
    proprio: np.ndarray, stamp_ns: np.ndarray, group: np.ndarray, window_s: float = PAYLOAD_WINDOW_S
) -> tuple[np.ndarray, np.ndarray]:
    """Trailing window means of ``P`` and ``|P|`` per row (the estimator's inputs in training)."""
    p = np.asarray(proprio, np.float64)
    both = trailing_mean(np.concatenate([p, np.abs(p)], axis=1), stamp_ns, group, window_s)
    return both[:, : p.shape[1]], both[:, p.shape[1] :]


def fit_payload_estimator(
    proprio_features: Sequence[str],
    mean_p: np.ndarray,
    mean_abs_p: np.ndarray,
    payload_kg: np.ndarray,
    ridge: float = 1e-3,
    window_s: float = PAYLOAD_WINDOW_S,
) -> PayloadEstimator | None:
    """Calibration fit of the estimator on the window means (module doc): each standardised feature
    regressed on the tag, the tag read back by generalised least squares.

    Returns None when fewer than two distinct payloads are tagged (no payload direction to learn),
    no leg feature is present, or no feature moves with the load.

    Args:
        proprio_features: names of the proprio entries.
        mean_p, mean_abs_p: (N, d_P) window means of ``P`` and ``|P|``.
        payload_kg: (N,) tags (NaN rows are left out).
        ridge: loading of the residual covariance's diagonal (standardised features): it keeps Σ
            invertible where features are collinear or constant; ``d/N`` more is added for ``d``
            features on ``N`` rows, so that a few rows do not fit their own noise.
        window_s: the window the means were taken over (saved with the estimator).
    """
    lin, mag = feature_masks(proprio_features)
    y = np.asarray(payload_kg, np.float64)
    keep = np.isfinite(y)
    if len(np.unique(y[keep])) < 2 or not (lin.any() or mag.any()):
        return None
    x = np.concatenate([np.asarray(mean_p)[:, lin], np.asarray(mean_abs_p)[:, mag]], axis=1)[keep]
    y = y[keep]
    mu, sd = x.mean(axis=0), x.std(axis=0)
    sd = np.where(sd > 1e-9, sd, 1.0)
    z = (x - mu) / sd
    y_mean = float(y.mean())
    design = np.stack([np.ones(len(y)), y - y_mean], axis=1)
    (offset, per_kg), *_ = np.linalg.lstsq(design, z, rcond=None)
    resid = z - design @ np.stack([offset, per_kg])
    loading = ridge + z.shape[1] / len(z)
    cov = resid.T @ resid / max(len(z) - 2, 1) + loading * np.eye(z.shape[1])
    read = np.linalg.solve(cov, per_kg)
    gain = float(per_kg @ read)
    if not gain > 1e-12:
        return None
    w_z = read / gain  # kg = y_mean + w_z · (z − offset)
    w = w_z / sd
    bias = y_mean - float(w_z @ (offset + mu / sd))
    w_lin = np.zeros(len(lin))
    w_abs = np.zeros(len(mag))
    w_lin[lin] = w[: int(lin.sum())]
    w_abs[mag] = w[int(lin.sum()) :]
    est = PayloadEstimator(
        w_lin=w_lin.tolist(),
        w_abs=w_abs.tolist(),
        bias=bias,
        window_s=window_s,
        ridge=ridge,
        method="calibration",
    )
    pred = est.estimate(np.asarray(mean_p)[keep], np.asarray(mean_abs_p)[keep])
    est.train_mae_kg = float(np.abs(pred - y).mean())
    return est


def mae_by_payload(estimate: np.ndarray, payload_kg: np.ndarray) -> dict[str, float]:
    """Mean absolute error of ``estimate`` per payload tag (``{"3": 0.21, …}``)."""
    est = np.asarray(estimate, np.float64)
    tag = np.asarray(payload_kg, np.float64)
    ok = np.isfinite(est) & np.isfinite(tag)
    return {f"{p:g}": float(np.abs(est[ok & (tag == p)] - p).mean()) for p in sorted(set(tag[ok].tolist()))}


def level_of(estimator: PayloadEstimator) -> PayloadLevel:
    """A :class:`~panos.model.payload_level.PayloadLevel` with the settings saved with ``estimator``."""
    return PayloadLevel(
        estimator.change_threshold_kg_s,
        estimator.change_drift_kg,
        estimator.min_segment_s,
        estimator.window_s,
    )


def causal_level(
    estimate_kg: np.ndarray, stamp_ns: np.ndarray, group: np.ndarray, estimator: PayloadEstimator
) -> np.ndarray:
    """(N,) :class:`PayloadLevel` of each row along its group in stamp order, as the robot would have
    believed it at that frame (NaN estimates are passed over and keep the level)."""
    est = np.asarray(estimate_kg, np.float64)
    out = np.full(len(est), np.nan)
    level = level_of(estimator)
    stamps = np.asarray(stamp_ns, np.int64)
    for rows in group_runs(group, stamps):
        level.reset()
        for r in rows:
            out[r] = level.update(int(stamps[r]), float(est[r]))
    return out


class PayloadTracker:
    """Run-time payload estimate: the estimator on the trailing window of per-frame proprio vectors,
    and the level the robot believes (:class:`PayloadLevel`) over those window estimates.

    Call :meth:`update` once per camera frame with the proprio vector at the frame's stamp (what a
    dataset row stores); :attr:`window_kg` is then the same number training saw for that row, and
    :attr:`estimate_kg` the level :func:`causal_level` gave it.

    A run trained before the level existed (``method`` ``ridge``: its head read the 1-s window)
    gets the window from :meth:`update`, as it was trained. Frames further apart than the
    estimator's ``gap_s`` start the window and the level afresh, as ingest starts a new segment
    there (the run mean goes on).

    Args:
        estimator: the fitted estimator.
    """

    def __init__(self, estimator: PayloadEstimator) -> None:
        self.estimator = estimator
        self._window_ns = int(estimator.window_s * _NS)
        self._gap_ns = int(estimator.gap_s * _NS)
        self._level_fed = estimator.method != "ridge"
        self._samples: deque[tuple[int, np.ndarray]] = deque()
        self.level = level_of(estimator)
        self.window_kg = float("nan")
        """The 1-s window estimate of the latest frame."""
        self.estimate_kg = float("nan")
        """The level: the load as the robot believes it (the window for a ``ridge`` run)."""
        self._sum = 0.0
        self._count = 0

    def reset(self) -> None:
        """Forget the window, the level and the run mean."""
        self._samples.clear()
        self.level.reset()
        self.window_kg = self.estimate_kg = float("nan")
        self._sum, self._count = 0.0, 0

    def update(self, stamp_ns: int, proprio: np.ndarray) -> float:
        """Add one frame's proprio vector; returns the new level (kg)."""
        p = np.nan_to_num(np.asarray(proprio, np.float64), nan=0.0)
        if self._samples and stamp_ns <= self._samples[-1][0]:
            return self.estimate_kg  # the same (or an older) frame again
        if self._samples and stamp_ns - self._samples[-1][0] > self._gap_ns:
            self._samples.clear()  # a new segment, as ingest cuts one here
            self.level.reset(forget_changes=False)
        self._samples.append((int(stamp_ns), p))
        while self._samples and self._samples[0][0] <= stamp_ns - self._window_ns:
            self._samples.popleft()
        stacked = np.stack([s for _, s in self._samples])
        self.window_kg = float(self.estimator.estimate(stacked.mean(axis=0), np.abs(stacked).mean(axis=0)))
        level = self.level.update(int(stamp_ns), self.window_kg)
        self.estimate_kg = level if self._level_fed else self.window_kg
        self._sum += self.window_kg
        self._count += 1
        return self.estimate_kg

    @property
    def run_mean_kg(self) -> float | None:
        """Mean of the 1-s window estimates since :meth:`reset` (None before the first frame)."""
        return self._sum / self._count if self._count else None


class _Window(Protocol):
    def reset(self) -> None: ...

    def update(self, stamp_ns: int, proprio: np.ndarray) -> float: ...


class FrozenPayloadTracker:
    """A payload window whose estimate is held at its value after the run's first ``after_s``
    seconds: the "no adaptation" ablation (``panos-frozen`` in the benchmark).

    Until ``after_s`` has passed since the first frame of the run the inner tracker's estimate is
    passed through; the first frame at or past it fixes the estimate (a full window, for
    ``after_s`` ≥ the estimator's window), which every later frame returns. :attr:`run_mean_kg`
    is the mean of what was returned, so the run's reported estimate is the frozen one too.

    Args:
        inner: the run-time tracker (:class:`PayloadTracker`).
        after_s: seconds after the first frame at which the estimate freezes.
    """

    def __init__(self, inner: _Window, after_s: float = 1.0) -> None:
        if not after_s >= 0.0:
            raise ValueError(f"after_s must be ≥ 0, got {after_s}")
        self.inner = inner
        self.after_s = float(after_s)
        self.estimate_kg = float("nan")
        self.frozen_kg: float | None = None
        self._first_ns: int | None = None
        self._last_ns: int | None = None
        self._sum = 0.0
        self._count = 0

    def reset(self) -> None:
        """Forget the window, the frozen value and the run mean."""
        self.inner.reset()
        self.estimate_kg = float("nan")
        self.frozen_kg = None
        self._first_ns = self._last_ns = None
        self._sum, self._count = 0.0, 0

    def update(self, stamp_ns: int, proprio: np.ndarray) -> float:
        """Add one frame; returns the (possibly frozen) estimate (kg)."""
        if self._last_ns is not None and stamp_ns <= self._last_ns:
            return self.estimate_kg  # the same (or an older) frame again
        self._last_ns = int(stamp_ns)
        if self.frozen_kg is None:
            self.estimate_kg = self.inner.update(stamp_ns, proprio)
            if self._first_ns is None:
                self._first_ns = int(stamp_ns)
            if stamp_ns - self._first_ns >= self.after_s * _NS:
                self.frozen_kg = self.estimate_kg
        self._sum += self.estimate_kg
        self._count += 1
        return self.estimate_kg

    @property
    def window_kg(self) -> float:
        """The inner tracker's latest 1-s window estimate (NaN when it has none)."""
        return float(getattr(self.inner, "window_kg", float("nan")))

    @property
    def level(self) -> PayloadLevel | None:
        """The inner tracker's level (its changes are found, though not followed)."""
        return getattr(self.inner, "level", None)

    @property
    def run_mean_kg(self) -> float | None:
        """Mean of the returned estimates since :meth:`reset` (None before the first frame)."""
        return self._sum / self._count if self._count else None
