"""A robot's prior for training without falls: falls per near miss by speed (and load, through the
trunk dips), with the near-miss thresholds it counts them by.

Where the teaching data holds no fall (a demo's short random-teleop bags, or falls withheld), the
fall stage of :mod:`panos.hazard.model` cannot be fitted, and a flat guess of falls per near miss
(``near_miss_log_ratio``, one per ~55) puts a robot's slowest speeds over any course budget: the
price goes to the top of its range and every target to the floor. A robot prior replaces that guess
with what this robot's own teaching data measured:

* ``log λ = log μ(context, v, m) + r0 + r_v·v + s_m,k·m·v`` — falls per metre are the near-miss rate
  ``μ`` (of the data at hand, counted with the prior's *absolute* thresholds, so that a near miss
  means the same event on every dataset of this robot) times falls per near miss ``exp(r0 + r_v·v)``;
  the load enters through the trunk dips (``s_m,k``: the dip rate's payload slope, as in the fit
  with falls, ``payload_from: trunk-dips``), growing with speed (``payload_speed_scaled``; a prior
  fitted before it has the term ``s_m,k·m``, and a hazard trained on it takes that form);
* ``r0`` and ``r_v ≥ 0`` are fitted on the falls of teaching data by Poisson likelihood, ``r0``'s sd
  from its curvature (it is the prior's ``near_miss_log_ratio_sd``).

It is used only in the ``near-miss`` mode (falls withheld or none recorded), for datasets of the same
preset and robot (``HazardConfig.robot_prior: auto``); the mode with falls stays on the data's own
falls and thresholds. Shipped priors live in ``panos/hazard/priors/<preset>-<robot>.json``; refit one
with ``python -m panos.train.prior_fit DATASET [DATASET …] --out FILE`` (the datasets' tokens are
extracted by ``panos features`` first; the command is recorded in the file).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from panos.data.signals import NearMissThresholds
from panos.hazard.model import HazardInputs, HazardModel

PRIOR_DIR = Path(__file__).with_name("priors")
REFIT_COMMAND = "python -m panos.train.prior_fit DATASET [DATASET ...] --out FILE"


class RobotPrior(BaseModel):
    """Falls per near miss of one robot (preset + robot), with the thresholds that define a near miss."""

    model_config = ConfigDict(extra="forbid")

    preset: str
    robot: str
    thresholds: NearMissThresholds
    """Absolute near-miss thresholds (slip, tracking, effort residual, trunk height) of the fit."""
    log_falls_per_near_miss: float
    """``r0``: log falls per near miss at 0 m/s (the speed term on top)."""
    log_falls_per_near_miss_sd: float = Field(ge=0.0)
    speed_slope: float = Field(ge=0.0)
    """``r_v``: per m/s, log scale."""
    payload_speed_scaled: bool = False
    """The form of the load's term ``r0`` and ``r_v`` were fitted beside: ``s_m,k·m·v`` (True) or
    ``s_m,k·m`` (a prior fitted before the form existed); a hazard trained on it takes the same."""
    rate_speed_shape: Literal["piecewise", "linear"] = "linear"
    """The near-miss rate's speed shape ``r0`` and ``r_v`` were fitted beside (``linear``: a prior
    fitted before the piecewise shape existed); a hazard trained on it takes the same."""
    context_lag_m: float | None = Field(default=None, ge=0.0)
    """How far behind its frame the ground under the feet took its context in the fit
    (``HazardConfig.context_lag_m``, chosen there by ``auto`` on the prior's teaching data: the
    camera's geometry on this robot). A hazard of the same robot whose own data cannot choose takes
    it (None: a prior fitted before the lag existed, at the frames' own contexts)."""
    fitted_on: dict[str, Any] = Field(default_factory=dict)
    """What it was fitted on: datasets, bags, falls, near misses, trunk dips, metres."""
    command: str = REFIT_COMMAND
    """The command that refits it."""


def prior_path(preset: str, robot: str) -> Path:
    """Where the shipped prior of ``preset`` + ``robot`` lives."""
    safe = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in f"{preset}-{robot}")
    return PRIOR_DIR / f"{safe}.json"


def load_robot_prior(preset: str, robot: str) -> RobotPrior | None:
    """The shipped prior of ``preset`` + ``robot`` (None: none shipped, or unreadable)."""
    path = prior_path(preset, robot)
    try:
        prior = RobotPrior.model_validate_json(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return prior if (prior.preset, prior.robot) == (preset, robot) else None


def fit_fall_ratio(inputs: HazardInputs, near_only: HazardModel) -> tuple[float, float, float]:
    """``(r0, sd of r0, r_v)``: falls per near miss by speed, on ``inputs``' falls.

    Args:
        inputs: rows with falls (their near misses counted as ``near_only`` was fitted).
        near_only: the ``near-miss`` mode hazard of the same rows (its near-miss stage and payload
            slopes give the offset ``log μ + s_m,k·m``).
    """
    import torch

    k = np.asarray(inputs.cluster, np.int64)
    v = np.asarray(inputs.speed, np.float64)
    m = np.nan_to_num(np.asarray(inputs.payload, np.float64), nan=0.0)
    offset = near_only.log_near(k, v, m) + np.asarray(near_only.slope_m_k)[k] * near_only.load_term(v, m)
    d = np.maximum(np.asarray(inputs.exposure_m, np.float64), 0.0)
    y = np.asarray(inputs.falls, np.float64)
    falls = float(y.sum())
    if falls < 1.0:
        raise ValueError("the teaching data holds no fall: a prior of falls per near miss needs some")
    base = math.log(falls / max(float((np.exp(offset) * d).sum()), 1e-300))
    o = torch.as_tensor(offset + np.log(d + 1e-12))
    vt, yt, dt = torch.as_tensor(v), torch.as_tensor(y), torch.as_tensor(d)
    r0 = torch.tensor(base, dtype=torch.float64, requires_grad=True)
    rv_raw = torch.tensor(-3.0, dtype=torch.float64, requires_grad=True)
    moving = dt > 0

    def nll() -> torch.Tensor:
        eta = r0 + torch.nn.functional.softplus(rv_raw) * vt
        log_rate = eta + o
        loss = torch.exp(log_rate[moving]).sum() - (yt * log_rate)[moving].sum()
        return loss / falls

    opt = torch.optim.LBFGS([r0, rv_raw], lr=1.0, max_iter=200, line_search_fn="strong_wolfe")

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = nll()
        loss.backward()
        return loss

    opt.step(closure)
    rv = float(torch.nn.functional.softplus(rv_raw).detach())
    # sd of r0: the Poisson curvature in r0 is the expected falls (= the recorded ones at the optimum)
    sd = 1.0 / math.sqrt(max(falls, 1.0))
    return float(r0.detach()), sd, rv
