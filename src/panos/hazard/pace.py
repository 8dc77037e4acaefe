"""The ground speed a command buys: seconds per metre by context, command and payload.

The decision rule trades seconds against falls (:mod:`panos.hazard.rule`). A metre at command ``v``
does not take ``1/v`` seconds: a legged robot makes less ground than it is told, and how much less
depends on the command. On the demo's teaching rows (steady commands, odometry) the simulated Go2
made 80 % of 0.35 m/s, 89 % of 0.45, 94 % of 0.55, ~91 % of 0.65–0.95 and 85 % of 1.1; in the
constant-speed runs 0.3 m/s made 0.23. Pricing ``1/v`` undercounts what a slow command costs, so the
rule crawls where crawling buys least; the privileged references already price measured patch
times. :class:`Pace` is that ground speed, fitted on the training rows:

``u(k, v, m) = u0 + a_k + ∫_{κ0}^{v} max(s(w) + b_k, FLOOR_RATIO) dw + c·m``

with ``s`` a pooled piecewise-constant slope between knots ``κ`` (every ``knot_step_mps`` across
the commands driven: the curve bends, a line through it put the ground speed *above* the command's
share at the slow end), per-context offsets ``a_k`` and slope shifts ``b_k`` shrunk to 0 by a ridge
prior worth ``prior_rows`` rows, and one shared payload slope ``c``. The slope floor keeps ``u``
rising with the command, so the time of a metre always falls with it; ``u`` is also floored at
``FLOOR_RATIO · v``. Beyond the knots the end segments' slopes continue.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

#: The ground speed's slope in the command, and its ratio to it, are never taken below this.
FLOOR_RATIO = 0.25


class Pace(BaseModel):
    """Ground speed per context, piecewise linear in the command (module docstring; JSON-ready)."""

    model_config = ConfigDict(extra="forbid")

    knots_mps: list[float]
    """``κ_0 < … < κ_J``: where the pooled slope may change (commands, m/s)."""
    slopes: list[float]
    """``s_j``: pooled ground m/s per commanded m/s on ``[κ_j, κ_{j+1}]`` (J values; the first and
    last also below ``κ_0`` and above ``κ_J``)."""
    base_mps: float
    """``u0``: the pooled ground speed at ``κ_0`` and no payload."""
    offset: list[float]
    """Per context ``a_k``, m/s."""
    slope_shift: list[float]
    """Per context ``b_k``, added to every segment's slope."""
    payload_slope: float = 0.0
    """Shared ``c``, m/s per kg (negative: a load slows the robot)."""
    rows: int = 0
    """Training rows it was fitted on."""
    rmse_mps: float = 0.0
    """Root-mean-square residual of the ground speed on those rows."""

    def ground_speed(self, cluster: np.ndarray, v: np.ndarray, m: np.ndarray) -> np.ndarray:
        """Ground speed (m/s) at command ``v`` and payload ``m`` in each ``cluster`` (broadcast)."""
        k, vv, mm = np.broadcast_arrays(
            np.asarray(cluster, np.int64), np.asarray(v, np.float64), np.asarray(m, np.float64)
        )
        knots = np.asarray(self.knots_mps, np.float64)
        shift = np.asarray(self.slope_shift, np.float64)[k].reshape(-1, 1)
        base = self.base_mps + np.asarray(self.offset, np.float64)[k] + self.payload_slope * np.nan_to_num(mm)
        slopes = np.maximum(np.asarray(self.slopes, np.float64)[None, :] + shift, FLOOR_RATIO)
        u = base + (slopes * _segments(vv.ravel(), knots)).sum(axis=1).reshape(vv.shape)
        return np.asarray(np.maximum(u, FLOOR_RATIO * vv))

    def seconds_per_metre(self, cluster: np.ndarray, v: np.ndarray, m: np.ndarray) -> np.ndarray:
        """Seconds one metre takes at command ``v`` (inf where the ground speed is 0)."""
        with np.errstate(divide="ignore"):
            return np.asarray(1.0 / self.ground_speed(cluster, v, m))


class PaceConfig(BaseModel):
    """How :func:`fit_pace` fits the ground speed."""

    model_config = ConfigDict(extra="forbid")

    knot_step_mps: float = Field(default=0.15, gt=0.0)
    """Spacing of the knots across the commands driven (2nd to 98th percentile)."""
    prior_rows: float = Field(default=200.0, ge=0.0)
    """Ridge weight of each context's offset and slope shift, in rows' worth."""
    min_rows: int = Field(default=50, ge=3)
    """Fewer usable rows than this: no pace (the rule prices ``1/v``)."""
    min_command_mps: float = Field(default=0.1, gt=0.0)
    """Rows commanded slower than this (standing, starting) are left out."""


def _segments(v: np.ndarray, knots: np.ndarray) -> np.ndarray:
    """(N, J) how far each command runs through each segment (the end ones unbounded outward)."""
    j_n = len(knots) - 1
    out = np.zeros((len(v), j_n))
    for j in range(j_n):
        lo = -np.inf if j == 0 else knots[j]
        hi = np.inf if j == j_n - 1 else knots[j + 1]
        out[:, j] = np.clip(v, lo, hi) - np.clip(knots[0] if j == 0 else lo, lo, hi)
    return out


def fit_pace(
    cluster: np.ndarray,
    command: np.ndarray,
    ground: np.ndarray,
    payload: np.ndarray,
    clusters: int,
    config: PaceConfig | None = None,
) -> Pace | None:
    """Least squares of the ground speed on the pooled segments, the payload and each context's
    offset and slope shift under a ridge prior (module docstring).

    Args:
        cluster: (N,) context of each row.
        command: (N,) commanded forward speed, m/s (rows where it was held steady).
        ground: (N,) forward speed the odometry measured, m/s.
        payload: (N,) the hazard's payload covariate, kg.
        clusters: number of contexts.
        config: fit settings.

    Returns:
        The fitted pace, or None with fewer than ``min_rows`` usable rows.
    """
    cfg = config or PaceConfig()
    k = np.asarray(cluster, np.int64)
    v = np.asarray(command, np.float64)
    u = np.asarray(ground, np.float64)
    m = np.nan_to_num(np.asarray(payload, np.float64), nan=0.0)
    use = np.isfinite(v) & np.isfinite(u) & (v >= cfg.min_command_mps) & (k >= 0) & (k < clusters)
    if int(use.sum()) < cfg.min_rows:
        return None
    k, v, u, m = k[use], v[use], u[use], m[use]
    lo, hi = (float(x) for x in np.percentile(v, [2, 98]))
    n_seg = max(1, math.ceil((hi - lo) / cfg.knot_step_mps - 1e-9)) if hi > lo else 1
    knots = np.linspace(lo, max(hi, lo + cfg.knot_step_mps), n_seg + 1)
    seg = _segments(v, knots)
    n, kk = len(k), clusters
    # unknowns: u0, the pooled slopes, c, then per context (a_k, b_k) under the ridge prior
    x = np.zeros((n, 2 + n_seg + 2 * kk))
    x[:, 0] = 1.0
    x[:, 1 : 1 + n_seg] = seg
    x[:, 1 + n_seg] = m
    x[np.arange(n), 2 + n_seg + k] = 1.0
    x[np.arange(n), 2 + n_seg + kk + k] = v - knots[0]
    penalty = np.zeros(x.shape[1])
    # the slope shifts' prior on the scale of a typical row's distance from κ_0, so one weight fits both
    penalty[2 + n_seg : 2 + n_seg + kk] = cfg.prior_rows
    penalty[2 + n_seg + kk :] = cfg.prior_rows * float(np.mean((v - knots[0]) ** 2))
    gram = x.T @ x + np.diag(penalty) + 1e-9 * np.eye(len(penalty))
    theta = np.linalg.solve(gram, x.T @ u)
    pace = Pace(
        knots_mps=knots.tolist(),
        slopes=theta[1 : 1 + n_seg].tolist(),
        base_mps=float(theta[0]),
        offset=theta[2 + n_seg : 2 + n_seg + kk].tolist(),
        slope_shift=theta[2 + n_seg + kk :].tolist(),
        payload_slope=float(theta[1 + n_seg]),
        rows=n,
    )
    resid = u - pace.ground_speed(k, v, m)
    return pace.model_copy(update={"rmse_mps": float(np.sqrt(np.mean(resid**2)))})
