"""The ground speed a command buys: seconds per metre by context, command and payload.

The decision rule trades seconds against falls (:mod:`panos.hazard.rule`). A metre at command ``v``
does not take ``1/v`` seconds: a legged robot makes less ground than it is told, the more so the
slower it is told to walk, the rougher the ground and the heavier its load. On the simulated Go2's
demo runs a command of 0.3 m/s made 0.23 m/s, 0.45 made 0.39 and 0.6 made 0.55, and pebble under
4.5 kg made 0.24–0.27 at 0.31. Pricing ``1/v`` undercounts the time a slow command costs, so the
rule crawls where the crawl buys the least; the privileged references already price measured patch
times. :class:`Pace` is that ground speed, fitted on the training rows' odometry:

``u(k, v, m) = α_k + β_k·v + c·m`` (m/s), per visual context ``k`` (the hazard's k-means contexts),
each context's ``(α_k, β_k)`` shrunk towards the pooled pair by a ridge prior worth ``prior_rows``
rows, the payload slope ``c`` shared (the load slows every context alike, and one slope needs the
evidence of all). ``u`` is floored at ``floor_ratio · v`` and ``β_k`` at ``floor_ratio``, so the time
of a metre always falls with the command: the rule never reads "faster is slower".
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

#: The ground speed is never taken below this share of the command (nor the slope below it).
FLOOR_RATIO = 0.25


class Pace(BaseModel):
    """Ground speed per context: ``max(α_k + β_k·v + c·m, FLOOR_RATIO·v)`` m/s (JSON-ready)."""

    model_config = ConfigDict(extra="forbid")

    intercept: list[float]
    """Per context ``α_k``, m/s."""
    slope: list[float]
    """Per context ``β_k`` (ground m/s per commanded m/s; read as at least ``FLOOR_RATIO``)."""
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
        a, b = np.asarray(self.intercept)[k], np.maximum(np.asarray(self.slope), FLOOR_RATIO)[k]
        u = a + b * vv + self.payload_slope * np.nan_to_num(mm, nan=0.0)
        return np.asarray(np.maximum(u, FLOOR_RATIO * vv))

    def seconds_per_metre(self, cluster: np.ndarray, v: np.ndarray, m: np.ndarray) -> np.ndarray:
        """Seconds one metre takes at command ``v`` (inf at a zero command)."""
        with np.errstate(divide="ignore"):
            return np.asarray(1.0 / self.ground_speed(cluster, v, m))


class PaceConfig(BaseModel):
    """How :func:`fit_pace` fits the ground speed."""

    model_config = ConfigDict(extra="forbid")

    prior_rows: float = Field(default=200.0, ge=0.0)
    """Ridge weight of each context's deviation from the pooled ``(α, β)``, in rows' worth."""
    min_rows: int = Field(default=50, ge=3)
    """Fewer usable rows than this: no pace (the rule prices ``1/v``)."""
    min_command_mps: float = Field(default=0.1, gt=0.0)
    """Rows commanded slower than this (standing, starting) are left out."""


def fit_pace(
    cluster: np.ndarray,
    command: np.ndarray,
    ground: np.ndarray,
    payload: np.ndarray,
    clusters: int,
    config: PaceConfig | None = None,
) -> Pace | None:
    """Least squares of the ground speed on ``[1, v]`` per context and ``m`` shared (module docstring).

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
    # Unknowns: pooled (α, β), shared c, then per context (δα_k, δβ_k) under a ridge prior.
    n, kk = len(k), clusters
    x = np.zeros((n, 3 + 2 * kk))
    x[:, 0], x[:, 1], x[:, 2] = 1.0, v, m
    x[np.arange(n), 3 + k] = 1.0
    x[np.arange(n), 3 + kk + k] = v
    penalty = np.zeros(3 + 2 * kk)
    # the deviations' prior is on the scale of a typical row's regressors, so one weight fits both
    penalty[3 : 3 + kk] = cfg.prior_rows
    penalty[3 + kk :] = cfg.prior_rows * float(np.mean(v * v))
    gram = x.T @ x + np.diag(penalty) + 1e-9 * np.eye(len(penalty))
    theta = np.linalg.solve(gram, x.T @ u)
    alpha = theta[0] + theta[3 : 3 + kk]
    beta = np.maximum(theta[1] + theta[3 + kk :], FLOOR_RATIO)
    pace = Pace(intercept=alpha.tolist(), slope=beta.tolist(), payload_slope=float(theta[2]), rows=n)
    resid = u - pace.ground_speed(k, v, m)
    return pace.model_copy(update={"rmse_mps": float(np.sqrt(np.mean(resid**2)))})
