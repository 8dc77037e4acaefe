"""The online speed regulator: model prediction → smoothed, caution-shaped request → safety guard.

Caution (``c ∈ [0, 1]``, saved with every run) trades speed for smoothness in a principled way.
The model gives, per control step, a speed ``v̂`` and a confidence ``κ = 1 − normalised slip``
(``docs/model.md``, "The method as the paper states it"). The regulator keeps exponentially
weighted estimates of the mean ``m`` and the standard deviation ``σ`` of ``v̂`` over the last second
(how much the prediction jitters with image noise and gait phase) and of ``κ``, and requests

    v_req = m · (1 − c · (1 − κ̄)) − c · z · σ,        z = 1.645,

then the guard (:mod:`panos.runtime.safety`) clamps and slew-limits it. At ``c = 0`` this is the
smoothed point prediction. At ``c = 1`` it is a one-sided lower confidence bound: the prediction is
discounted by the model's own doubt that the feet will hold (a slip-prone context halves the speed
at κ = 0.5) and lowered to the ~5 % quantile of the recent prediction distribution (Gaussian
reading of σ), so the robot only goes as fast as the model is consistently sure of. In between the
two are interpolated linearly. Caution also softens speed-ups (rising slew limit × (1 − c/2)),
because every acceleration is felt as jerk by the IMUs.

Smoothing: ``m`` is an EMA with time constant ``smoothing_tau_s`` (0.3 s: a few camera frames), so
one noisy frame moves the request by a fraction of its error; σ uses ``spread_tau_s``. Non-finite
predictions never enter the filters (the guard sees them and falls back).

Look-ahead (fast down, slow up): the visual tokens already see the ground ahead, so the prediction
drops *before* the robot reaches a harder patch (in the simulator 64 % of pebble falls happen in its
first 3 m: being slow on arrival is what counts). The shaped request is therefore passed through an
asymmetric follower: a lower request is taken at once, a higher one is approached with time constant
``increase_tau_s`` (1 s), so the robot slows as soon as it sees rough ground and speeds up again only
when the prediction has stayed high for a while — also after leaving a patch, when the camera no
longer sees the ground under the hind feet. ``increase_tau_s = 0`` restores the symmetric filter.
"""

from __future__ import annotations

import math
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from panos.runtime.safety import SafetyGuard, SafetyLimits

#: One-sided 95 % standard-normal quantile: at full caution the request is a ~5 % lower bound.
LOWER_QUANTILE_Z = 1.645


class RegulatorConfig(BaseModel):
    """Settings of the regulator (saved beside every run it drives).

    Attributes:
        caution: ``c`` in the module formula; 0 = point prediction, 1 = lower confidence bound.
        smoothing_tau_s: EMA time constant of the speed and confidence estimates.
        spread_tau_s: EMA time constant of the prediction's variance.
        quantile_z: ``z`` in the module formula.
        increase_tau_s: time constant of the request's rises (decreases are immediate); 0: off.
        limits: the safety guard's hard limits.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    caution: float = Field(default=0.25, ge=0.0, le=1.0)
    smoothing_tau_s: float = Field(default=0.3, gt=0.0)
    spread_tau_s: float = Field(default=1.0, gt=0.0)
    quantile_z: float = Field(default=LOWER_QUANTILE_Z, ge=0.0)
    increase_tau_s: float = Field(default=1.0, ge=0.0)
    limits: SafetyLimits = Field(default_factory=SafetyLimits)


def regulator_config(
    caution: float | None = None, base: RegulatorConfig | None = None, **overrides: Any
) -> RegulatorConfig:
    """``base`` (default: :class:`RegulatorConfig`'s defaults) with keyword overrides.

    Keys of :class:`SafetyLimits` (``v_max_mps``, ``fallback_mps``, …) go to the limits, the others
    (``smoothing_tau_s``, …) to the regulator; ``caution`` (None: the base's); unknown keys are
    refused by pydantic.
    """
    start = base or RegulatorConfig()
    limit_keys = set(SafetyLimits.model_fields)
    limits = {k: v for k, v in overrides.items() if k in limit_keys}
    rest = {k: v for k, v in overrides.items() if k not in limit_keys}
    return RegulatorConfig.model_validate(
        {
            **start.model_dump(),
            **rest,
            **({} if caution is None else {"caution": caution}),
            "limits": {**start.limits.model_dump(), **limits},
        }
    )


class _Ema:
    """Exponentially weighted mean and variance with a fixed step (one control period)."""

    def __init__(self, period_s: float, tau_s: float, spread_tau_s: float) -> None:
        self.alpha = 1.0 - math.exp(-period_s / tau_s)
        self.beta = 1.0 - math.exp(-period_s / spread_tau_s)
        self.mean = math.nan
        self.var = 0.0
        self._vmean = math.nan

    def reset(self) -> None:
        self.mean, self.var, self._vmean = math.nan, 0.0, math.nan

    def update(self, x: float) -> None:
        if not math.isfinite(self.mean):
            self.mean = self._vmean = x
            self.var = 0.0
            return
        self.mean += self.alpha * (x - self.mean)
        # West's exponentially weighted variance around its own (slower) mean.
        delta = x - self._vmean
        self._vmean += self.beta * delta
        self.var = (1.0 - self.beta) * (self.var + self.beta * delta * delta)

    @property
    def std(self) -> float:
        return math.sqrt(max(self.var, 0.0))


class Regulator:
    """Prediction → safe forward-speed command, one call per control period.

    Args:
        config: caution, smoothing and safety limits.
        initial_mps: the robot's speed before the first step (see :class:`SafetyGuard`).
    """

    def __init__(self, config: RegulatorConfig | None = None, initial_mps: float | None = None) -> None:
        self.config = config or RegulatorConfig()
        period = self.config.limits.control_period_s
        self.guard = SafetyGuard(self.config.limits, initial_mps)
        self._speed = _Ema(period, self.config.smoothing_tau_s, self.config.spread_tau_s)
        self._conf = _Ema(period, self.config.smoothing_tau_s, self.config.spread_tau_s)
        self.last_request_mps = math.nan
        tau_up = self.config.increase_tau_s
        self._rise = 1.0 if tau_up <= 0 else 1.0 - math.exp(-period / tau_up)
        self._held = math.nan

    def reset(self, initial_mps: float | None = None) -> None:
        """Start a new run: forget filters and command history (the intervention log is kept)."""
        self.guard.reset(initial_mps)
        self._speed.reset()
        self._conf.reset()
        self.last_request_mps = math.nan
        self._held = math.nan

    def request(self, speed_mps: float | None, confidence: float | None) -> float | None:
        """Update the filters with one prediction and return the shaped request (before the guard).

        Returns None when there is no prediction this step, NaN when it is non-finite (so the
        guard logs it and falls back for this step).
        """
        c = self.config.caution
        if speed_mps is None:
            return None
        v = float(speed_mps)
        k = math.nan if confidence is None else float(confidence)
        if not math.isfinite(v):
            return math.nan
        self._speed.update(v)
        if math.isfinite(k):
            self._conf.update(min(max(k, 0.0), 1.0))
        kappa = self._conf.mean if math.isfinite(self._conf.mean) else 0.0  # unknown → no trust
        shaped = self._speed.mean * (1.0 - c * (1.0 - kappa)) - c * self.config.quantile_z * self._speed.std
        # Fast down, slow up (module docstring).
        if not math.isfinite(self._held) or shaped <= self._held:
            self._held = shaped
        else:
            self._held += self._rise * (shaped - self._held)
        return self._held

    def step(
        self,
        t_s: float,
        speed_mps: float | None,
        confidence: float | None,
        image_age_s: float | None,
        proprio_age_s: float | None,
    ) -> float:
        """One control step: filter and shape the prediction, then pass it through the guard.

        Args:
            t_s: time of the step (for the intervention log).
            speed_mps: the model's predicted speed (None: no prediction yet).
            confidence: the model's confidence in [0, 1] (None/NaN: unknown, treated as 0).
            image_age_s: age of the image behind the prediction.
            proprio_age_s: age of the proprioception behind it.

        Returns:
            The forward-speed command to send (m/s).
        """
        req = self.request(speed_mps, confidence)
        self.last_request_mps = math.nan if req is None else req
        return self.guard.step(
            t_s,
            req,
            image_age_s,
            proprio_age_s,
            accel_scale=1.0 - 0.5 * self.config.caution,
        )

    def summary(self) -> dict[str, Any]:
        """Intervention counts plus the regulator settings (JSON-ready)."""
        return {**self.guard.summary(), "regulator": self.config.model_dump()}
