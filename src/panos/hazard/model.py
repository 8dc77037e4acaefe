"""The fall hazard per metre travelled, by visual context, commanded speed and payload.

What the safe-speed targets need is ``λ(context, v, m)``: the probability of a fall per metre
walked on the terrain the camera sees, at commanded speed ``v`` with payload ``m``. It is fitted on
what a robot's logs hold — pooled image tokens, commands, odometry, proprioception, the recorded
falls and the payload — never on a simulator's terrain names or patch boundaries:

* **Context** = k-means cluster of the pooled visual tokens (:mod:`panos.data.contexts`, the
  same standardised PCA embedding as :func:`panos.model.targets.context_embedding`, without the
  payload). Each cluster has its own
  intercept and slopes, shrunk towards the pooled ones by a Gaussian prior (``shrinkage``), so a
  cluster with little evidence borrows from the others.
* **Near misses** carry the shape. A robot rarely falls, but it often nearly does: a row is a near
  miss when one of the sensed signals of :mod:`panos.data.signals` — foot slip (slip bursts),
  positive tracking error (stumbles: the legs did not deliver the command) or joint-effort spread
  (with the part that the payload and speed explain regressed out, since a load raises it on easy
  ground too) — exceeds its ``near_miss_quantile`` on the training rows. Their rate per metre is a
  Poisson regression ``log μ = a_k + b_k·v + c_k·m − Σ_j u_j·max(κ_j − v, 0)`` with ``b_k, c_k,
  u_j ≥ 0`` (softplus): a per-context slope plus a shared piecewise-linear speed shape, steeper
  below each knot ``κ_j`` (the training commands' metres-weighted quartiles), so monotone in speed.
  Log-linear alone over-predicted the slow end's near misses 1.7× on the full teaching collection,
  held out as in training (``rate_speed_shape``, docs/model.md).
* **Trunk dips** carry the load: a row is a dip when the trunk's height over its stance feet (leg
  kinematics, :func:`panos.data.signals.trunk_height`) is below a low quantile of the training
  rows'. Their rate is a second Poisson regression of the same form, ``log μ_dip = a'_k + b'_k·v +
  c'_k·m − Σ_j u'_j·max(κ_j − v, 0)``. Slip bursts and stumbles get *rarer* under load (a heavier
  trunk grips better), dips get more frequent, and falls are too few in hours of teleop to show
  the load by themselves.
* **Falls** calibrate it: ``log λ = γ0 + γ1·(log μ − ℓ̄) + δ_k + s_v·v + s_m,k·m·v`` with ``γ1,
  s_v, s_m,k ≥ 0`` and ``δ_k`` shrunk to 0, fitted by Poisson likelihood on the recorded falls (each
  fall spread over the rows of the ``fall_window_s`` before it). The load's effect grows with speed
  (``payload_speed_scaled``; ``s_m,k`` per kg at 1 m/s): a crawl under load is about as safe as
  without it, a trot is not. The payload slope ``s_m,k`` is the dip rate's slope ``c'_k`` times the
  context's dip prevalence (its dip rate relative to the average context's, capped at 1), over the
  rows' mean speed: falls per dip do not depend on the load, and the load acts where the trunk dips,
  not on flat ground (``payload_from: trunk-dips``; ``falls`` fits ``s_m,k`` on the falls, shrunk to
  their mean). λ is monotone non-decreasing in speed and payload by construction.
* **Uncertainty**: a Laplace approximation of the fall stage's posterior (the inverse Hessian of the
  penalised likelihood) gives ``sd(log λ)``; targets use the posterior mean, or the upper bound
  ``log λ + z·sd`` when ``ucb_z > 0``.
* **Falls withheld** (``labels: near-miss``, the usual case on a robot): the fall stage is not
  fitted; ``γ1 = 1``, the payload slopes from the dips, and ``γ0`` (log falls per near miss) and a
  speed slope come from the robot prior (:mod:`panos.hazard.prior`) or the config prior, with its
  sd, which widens the bound — that width is what training without falls costs.

Target speed of a (context, payload): the decision rule of :mod:`panos.hazard.rule` on this λ
(:mod:`panos.hazard.speeds`): least ``t(v) + C·λ``, with ``t`` the seconds per metre (``1/v``, or
with ``price_ground_speed`` at the ground speed the command makes, :mod:`panos.hazard.pace`) and
``C`` the price of a fall in seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from panos.hazard.pace import Pace

if TYPE_CHECKING:  # the fit needs torch; evaluating a fitted hazard (the run time) does not
    import torch


#: Settings an older run's ``hazard`` config may still hold that no longer exist (they changed
#: nothing): ``slow_factor``, unused since the decision rule.
RETIRED_HAZARD_SETTINGS: tuple[str, ...] = ("slow_factor",)

#: Where the piecewise rate shape puts its knots: these quantiles of the training rows' commands,
#: weighted by the metres walked at each (the middle half of what the logs drove, split at its median).
RATE_KNOT_QUANTILES: tuple[float, ...] = (0.25, 0.5, 0.75)

#: Prior sd of each knot's extra slope ``u_j`` (per m/s, log scale): the full teaching collection's
#: are 0–2.6, and a few events cannot push one to where it closes the slow end.
KNOT_SLOPE_PRIOR_SD = 2.0

#: The lags ``context_lag_m: auto`` chooses from (metres): the camera's view reaches the feet about
#: this far later. On the full teaching collection 1 m fitted best (docs/model.md).
CONTEXT_LAG_CANDIDATES_M: tuple[float, ...] = (0.0, 0.5, 1.0, 1.5)


class HazardConfig(BaseModel):
    """Settings of the hazard model and of the safe-speed targets built from it."""

    model_config = ConfigDict(extra="forbid")

    labels: Literal["falls+near-miss", "near-miss"] = "falls+near-miss"
    """What the hazard is fitted on: recorded falls and near misses, or near misses only (falls
    withheld, as on a robot that rarely falls)."""
    fall_budget: float = Field(default=0.02, gt=0.0, lt=1.0)
    """Allowed probability of a fall over one course: the benchmark's ``fall_budget`` (one name from
    the benchmark config to here). It sets the default price of a fall (``fall_cost_s``)."""
    course_length_m: float = Field(default=30.0, gt=0.0)
    """Length of the course the budget is for (the training mix's course when deriving the price)."""
    fall_cost_s: float | None = Field(default=None, gt=0.0)
    """The price of a fall in seconds: targets minimise ``1/v + fall_cost_s · λ`` per metre. None:
    derived from ``fall_budget`` (the price at which the model's expected falls on a
    ``course_length_m`` course of the training bags' context mix meet it; panos.hazard.speeds)."""
    clusters: int = Field(default=16, ge=1)
    """k-means contexts of the pooled visual tokens. 16, not 8: with 8, no context of the full
    benchmark's training data was concrete alone (concrete shared its clusters with the gravel or
    pebble seen ahead), and held-out calibration was worse (Brier 0.00945 vs 0.00938, AUC 0.909 vs
    0.916 on its three held-out bags; 24 clusters: 0.00943, 0.910). See docs/model.md."""
    context_dims: int = Field(default=16, ge=1)
    """Principal components of the pooled tokens the clusters are found in."""
    shrinkage: float = Field(default=4.0, ge=0.0)
    """Prior precision of each context's deviation from the pooled intercept and slopes."""
    ucb_z: float = Field(default=0.0, ge=0.0)
    """Targets use ``exp(log λ + z·sd)``: 0, the posterior mean (default; the price of a fall carries
    the caution), 1.645 the one-sided 95 % upper bound (every target at the floor on the benchmark's
    83 min of teleop, docs/model.md)."""
    fall_window_s: float = Field(default=1.0, gt=0.0)
    """A recorded fall is attributed to the rows of this many seconds before it."""
    rate_speed_shape: Literal["piecewise", "linear"] = "piecewise"
    """Speed shape of the near-miss and trunk-dip rates. ``piecewise`` (default): ``b_k·v`` plus a
    shared ``−Σ_j u_j·max(κ_j − v, 0)``, ``u_j ≥ 0``, knots ``κ_j`` at the training commands'
    metres-weighted quartiles (:data:`RATE_KNOT_QUANTILES`). On the full teaching collection the
    log-linear shape put 1.7× the near misses measured below 0.55 m/s, held out as in training; the
    knots cut the held-out deviance by 59 nats (near misses) and 22 (dips) for three parameters,
    and the 0.45 m/s course fall probability on ``mixed`` from 2.97 % to 1.60 % (docs/model.md).
    ``linear``: ``log μ = a_k + b_k·v + c_k·m``, the shape of hazards fitted before it."""
    context_lag_m: float | Literal["auto"] = "auto"
    """The hazard of the ground under the feet is fitted on the context of the frame that saw that
    ground: the row's context this many metres back along its walk
    (:func:`panos.data.contexts.trailing_contexts`), since the camera looks ahead of the feet. A
    frame's own context then prices the ground it shows, which the robot reaches next: its target is
    the rule's speed there (the regulator lowers the speed at once and raises it slowly). ``auto``
    (default): the candidate of :data:`CONTEXT_LAG_CANDIDATES_M` whose near-miss rate predicts a
    fifth of the training bags, held out, best (its Poisson deviance; 0 without the evidence to
    choose, :func:`panos.hazard.fit.choose_context_lag`). On the full teaching collection it picks
    1 m (deviance −362 nats against 0 m), and the falls predicted on concrete ground go from 3.4×
    those measured to 1.4×, on pebble from 0.8× to 1.0× (docs/model.md)."""
    near_miss_quantile: float = Field(default=0.98, gt=0.5, lt=1.0)
    """A signal above this quantile of its training values marks a near miss."""
    near_miss_log_ratio: float = -4.0
    """Prior ``γ0`` = log(falls per near miss), used when falls are withheld (and reported beside
    the fitted value when they are not)."""
    near_miss_log_ratio_sd: float = Field(default=1.0, ge=0.0)
    """Its standard deviation: the price of not knowing it."""
    near_miss_speed_slope: float = Field(default=0.0, ge=0.0)
    """Prior speed slope of log(falls per near miss), per m/s (falls withheld)."""
    payload_speed_scaled: bool = True
    """The payload term is ``s_m,k·m·v`` (the load matters more the faster the robot goes), not
    ``s_m,k·m``. The full teaching collection's pebble crossings fell ×1.0 from 0 to 4 kg at
    0.375–0.625 m/s, ×1.6 at 0.625–0.925 and ×2.4 above (teleop-plan.md, docs/model.md); a load
    term constant in speed put every slow speed over the budget at 3–4 kg (``infeasible``)."""
    robot_prior: Literal["auto", "off"] = "auto"
    """Falls withheld (or none recorded): ``auto`` takes falls per near miss (``near_miss_log_ratio``,
    its sd, ``near_miss_speed_slope``) and the near-miss thresholds from the robot prior shipped for
    the data's preset and robot (panos.hazard.prior), where there is one; ``off`` (or none shipped):
    the settings above and the data's own quantile thresholds."""
    trunk_dip_quantile: float = Field(default=0.01, gt=0.0, lt=0.5)
    """A row is a trunk dip when the trunk's height over its stance feet is below this quantile of
    the training rows' heights (panos.data.signals.trunk_height; the load is not regressed out)."""
    payload_from: Literal["trunk-dips", "falls"] = "trunk-dips"
    """Where the fall hazard's payload slope per context comes from. ``trunk-dips`` (default): the
    trunk-dip rate's payload slope in that context times its dip prevalence (its dip rate relative
    to the average context's, capped at 1: the load acts where the trunk dips, ~not on flat ground)
    times ``dip_payload_weight`` — falls per dip do not depend on the load; the falls set the level
    and the speed shape. Teaching data holds many more dips than falls, and the dips carry the load
    where the falls are too few to (docs/model.md). ``falls``: per-context slopes fitted on the
    falls, shrunk to their mean (the earlier fit). Without dips (no foot features) the falls decide
    either way."""
    dip_payload_weight: float = Field(default=0.5, ge=0.0)
    """Share of the trunk-dip rate's payload slope the fall hazard takes (``payload_from:
    trunk-dips``; 1: falls per dip independent of the load). 0.5: the sensed dips' slope (~0.5 per
    kg on pebble in ten teaching bags) is steeper than the falls' — on the benchmark's constant
    sweep, pebble fell ~×5 per crossing from 0 to 4.5 kg at 0.75–0.9 m/s (0.36 per kg) and gravel
    not at all; of 0, 0.3, 0.5, 0.7 and 1, 0.5 predicted the sweep's pebble falls best (binomial
    log-likelihood over its 18 speed × payload cells, docs/model.md)."""
    floor_slack: float = Field(default=0.1, gt=0.0)
    """Where even the slowest speeds break the budget (``infeasible``), the derived price allows this
    share of the budget in expected falls above the slowest speeds' own: as safe as the data allows
    to within a tenth of the budget, spent where speed is cheapest (flat ground), never the top of
    the price range."""
    price_by_payload: bool = True
    """The course budget holds at each payload: the price is derived per training payload (on the
    training rows' context mix at that payload) and interpolated in ``log C`` between them. False:
    one price for the training mix of payloads (a load that raises the hazard then also slows the
    light-load targets, and the heavy ones break the budget)."""
    speed_step: float = Field(default=0.05, gt=0.0)
    """Grid step of the target-speed search, m/s."""
    price_ground_speed: bool = False
    """The rule's seconds per metre are those of the ground speed a command makes in the context at
    the payload (:mod:`panos.hazard.pace`, fitted on the training rows' odometry), not ``1/v``: a
    slow command makes less ground than it names, and the references price measured times. Off by
    default until the full benchmark has judged it: on the demo it changed `panos`'s times by −1.0 s
    at 0 kg and +2.1 s at 4.5 kg (the price rose with it and took back what the slow contexts
    gained; docs/model.md)."""

    @field_validator("context_lag_m")
    @classmethod
    def _lag_not_negative(cls, value: float | str) -> float | str:
        if isinstance(value, float | int) and not value >= 0.0:
            raise ValueError(f"context_lag_m must be >= 0 metres or 'auto', got {value}")
        return value

    @model_validator(mode="before")
    @classmethod
    def _drop_retired(cls, data: Any) -> Any:
        """:data:`RETIRED_HAZARD_SETTINGS` are dropped from the ``config.json`` of runs trained
        before they were retired, so that they still load."""
        if isinstance(data, dict) and any(k in data for k in RETIRED_HAZARD_SETTINGS):
            data = {k: v for k, v in data.items() if k not in RETIRED_HAZARD_SETTINGS}
        return data

    @property
    def budget_per_m(self) -> float:
        """Falls per metre a uniform share of the course budget allows (reported for reference)."""
        return -math.log1p(-self.fall_budget) / self.course_length_m


@dataclass
class HazardInputs:
    """Per-row inputs of the hazard fit (rows of one split, any order)."""

    cluster: np.ndarray
    """(N,) int context cluster."""
    speed: np.ndarray
    """(N,) commanded speed, m/s."""
    payload: np.ndarray
    """(N,) payload covariate, kg (the payload as the robot reads it)."""
    exposure_m: np.ndarray
    """(N,) metres walked during the row's interval."""
    falls: np.ndarray
    """(N,) share of a recorded fall attributed to the row (sums to the number of falls)."""
    near_miss: np.ndarray
    """(N,) 0/1 near-miss events (slip bursts, stumbles, unexplained effort spread)."""
    trunk_dip: np.ndarray | None = None
    """(N,) 0/1 trunk dips (panos.data.signals.trunk_dip_events); None: not sensed."""


class HazardModel(BaseModel):
    """A fitted hazard model (JSON-ready; saved in the run's ``hazard.json``)."""

    model_config = ConfigDict(extra="forbid")

    labels: str
    clusters: int
    near_a: list[float]
    """Per-cluster near-miss intercept ``a_k``."""
    near_b: list[float]
    """Per-cluster near-miss speed slope ``b_k ≥ 0`` (per m/s, log scale)."""
    near_c: list[float]
    """Per-cluster near-miss payload slope ``c_k ≥ 0`` (per kg, log scale)."""
    speed_knots: list[float] = Field(default_factory=list)
    """Knots ``κ_j`` of the rates' piecewise speed shape, m/s (empty: log-linear in speed, as
    hazards fitted before it)."""
    near_u: list[float] = Field(default_factory=list)
    """Extra near-miss speed slope ``u_j ≥ 0`` below each knot (per m/s, log scale)."""
    dip_u: list[float] = Field(default_factory=list)
    """Extra trunk-dip speed slope below each knot (per m/s, log scale)."""
    ell_mean: float
    """``ℓ̄``: mean log near-miss rate of the training rows."""
    gamma0: float
    gamma1: float
    delta: list[float]
    slope_v: float
    slope_m: float
    """Mean over contexts of the direct payload slope ``s_m,k``."""
    slope_m_k: list[float]
    """Direct payload slope per context ``s_m,k ≥ 0`` (per kg, log scale), shrunk to their mean."""
    cov: list[list[float]]
    """Posterior covariance of (γ0, γ1, δ_1..K, s_v, s_m,1..K) in the Laplace approximation."""
    falls_fitted: float
    near_misses_fitted: float
    exposure_m: float
    dip_a: list[float] = Field(default_factory=list)
    """Per-cluster trunk-dip intercept (empty: no dips were sensed)."""
    dip_b: list[float] = Field(default_factory=list)
    """Per-cluster trunk-dip speed slope ``≥ 0`` (per m/s, log scale)."""
    dip_c: list[float] = Field(default_factory=list)
    """Per-cluster trunk-dip payload slope ``≥ 0`` (per kg, log scale)."""
    trunk_dips_fitted: float = 0.0
    dip_prevalence: list[float] = Field(default_factory=list)
    """Per-cluster trunk-dip rate at the training rows' mean speed and payload, relative to the
    metres-weighted average cluster's, capped at 1."""
    payload_from: str = "falls"
    """Where ``slope_m_k`` came from: ``trunk-dips`` (``dip_payload_weight · dip_c``) or ``falls``."""
    payload_speed_scaled: bool = False
    """The payload term is ``s_m,k·m·v`` (False: ``s_m,k·m``, the form of hazards fitted before it)."""
    pace: Pace | None = None
    """The ground speed a command makes (None: the rule prices ``1/v``, as hazards fitted before it)."""
    context_lag_m: float = 0.0
    """Contexts were fitted this many metres behind their frames (``HazardConfig.context_lag_m``):
    along a walk, the ground under the feet has the context of the frame this far back (0: the
    frame's own, as hazards fitted before it)."""

    def seconds_per_metre(self, cluster: np.ndarray, v: np.ndarray, m: np.ndarray) -> np.ndarray:
        """Seconds a metre takes at command ``v`` with payload ``m`` (broadcast): the pace's, else ``1/v``."""
        if self.pace is not None:
            return self.pace.seconds_per_metre(cluster, v, m)
        vv = np.broadcast_arrays(np.asarray(cluster), np.asarray(v, np.float64), np.asarray(m))[1]
        with np.errstate(divide="ignore"):
            return np.asarray(1.0 / vv)

    def load_term(self, v: np.ndarray, m: np.ndarray) -> np.ndarray:
        """What ``s_m,k`` multiplies: ``m·v`` or ``m``."""
        mm = np.asarray(m, np.float64)
        return mm * np.asarray(v, np.float64) if self.payload_speed_scaled else mm

    def log_near(self, cluster: np.ndarray, v: np.ndarray, m: np.ndarray) -> np.ndarray:
        """``log μ`` per metre."""
        k = np.asarray(cluster, np.int64)
        a, b, c = (np.asarray(x)[k] for x in (self.near_a, self.near_b, self.near_c))
        vv = np.asarray(v, np.float64)
        shape = speed_shape(vv, self.speed_knots, self.near_u)
        return np.asarray(a + b * vv + c * np.asarray(m, np.float64) + shape)

    def _design(self, cluster: np.ndarray, v: np.ndarray, m: np.ndarray) -> np.ndarray:
        """Gradient of ``log λ`` w.r.t. (γ0, γ1, δ, s_v, s_m,k) per row: (N, 2K + 3)."""
        k = np.asarray(cluster, np.int64)
        n, kk = len(k), self.clusters
        g = np.zeros((n, 2 * kk + 3))
        g[:, 0] = 1.0
        g[:, 1] = self.log_near(k, v, m) - self.ell_mean
        g[np.arange(n), 2 + k] = 1.0
        g[:, 2 + kk] = np.asarray(v, np.float64)
        g[np.arange(n), 3 + kk + k] = self.load_term(v, m)
        return g

    def log_hazard(self, cluster: np.ndarray, v: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Posterior mean and sd of ``log λ`` (falls per metre), broadcast over the inputs."""
        k, vv, mm = np.broadcast_arrays(
            np.asarray(cluster), np.asarray(v, np.float64), np.asarray(m, np.float64)
        )
        k, vv, mm = k.ravel(), vv.ravel(), mm.ravel()
        theta = np.asarray([self.gamma0, self.gamma1, *self.delta, self.slope_v, *self.slope_m_k])
        g = self._design(k, vv, mm)
        mean = g @ theta
        sd = np.sqrt(np.maximum(np.einsum("ni,ij,nj->n", g, np.asarray(self.cov), g), 0.0))
        return mean, sd

    def hazard(self, cluster: np.ndarray, v: np.ndarray, m: np.ndarray, z: float = 0.0) -> np.ndarray:
        """Falls per metre (``z > 0``: the upper credible bound ``exp(mean + z·sd)``)."""
        mean, sd = self.log_hazard(cluster, v, m)
        return np.asarray(np.exp(np.minimum(mean + z * sd, 20.0)))

    def fall_probability(
        self, cluster: np.ndarray, v: np.ndarray, m: np.ndarray, distance_m: np.ndarray
    ) -> np.ndarray:
        """Probability of a fall within ``distance_m`` (posterior mean hazard)."""
        lam = self.hazard(cluster, v, m)
        return np.asarray(-np.expm1(-lam * np.asarray(distance_m, np.float64)))


def speed_shape(v: np.ndarray, knots: list[float], slopes: list[float]) -> np.ndarray:
    """``−Σ_j u_j·max(κ_j − v, 0)``: the rates' shared piecewise speed shape (0 without knots)."""
    vv = np.asarray(v, np.float64)
    out = np.zeros(vv.shape)
    for knot, slope in zip(knots, slopes, strict=True):
        out -= slope * np.maximum(knot - vv, 0.0)
    return out


def rate_knots(
    speed: np.ndarray, metres: np.ndarray, quantiles: tuple[float, ...] = RATE_KNOT_QUANTILES
) -> list[float]:
    """Knots of the piecewise speed shape: metres-weighted quantiles of the commands walked.

    A knot is kept where at least 5 % of the metres lie on either side of it (a log that drove one
    or two speeds has no slow end to shape) and 0.05 m/s from the one before.

    Args:
        speed: (N,) commanded speed, m/s.
        metres: (N,) metres walked in each row.
        quantiles: where the knots go, as shares of the metres.
    """
    vv = np.asarray(speed, np.float64)
    w = np.maximum(np.asarray(metres, np.float64), 0.0)
    keep = np.isfinite(vv) & (w > 0)
    vv, w = vv[keep], w[keep]
    if len(vv) == 0:
        return []
    order = np.argsort(vv, kind="stable")
    vs, share = vv[order], np.cumsum(w[order]) / w.sum()
    knots: list[float] = []
    for q in quantiles:
        knot = float(vs[min(int(np.searchsorted(share, q)), len(vs) - 1)])
        below = float(w[vv < knot].sum() / w.sum())
        if min(below, 1.0 - below) >= 0.05 and (not knots or knot - knots[-1] >= 0.05):
            knots.append(knot)
    return knots


def _softplus(x: torch.Tensor) -> torch.Tensor:
    import torch

    return torch.nn.functional.softplus(x)


def _inv_softplus(y: float) -> float:
    return float(math.log(math.expm1(max(y, 1e-6))))


def _lbfgs(params: list[torch.Tensor], closure_fn: object, steps: int = 200) -> None:
    import torch

    opt = torch.optim.LBFGS(params, lr=1.0, max_iter=steps, line_search_fn="strong_wolfe")

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = closure_fn()  # type: ignore[operator]
        loss.backward()
        return loss

    opt.step(closure)


def _fit_rate(
    k: torch.Tensor,
    v: torch.Tensor,
    m: torch.Tensor,
    d: torch.Tensor,
    events: torch.Tensor,
    clusters: int,
    shrinkage: float,
    knots: list[float],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Poisson rate per metre ``log μ = a_k + b_k·v + c_k·m − Σ_j u_j·max(κ_j − v, 0)``, ``b_k, c_k,
    u_j ≥ 0`` (softplus), each cluster's deviation from the pooled terms shrunk by a Gaussian prior
    (precision ``shrinkage``); the knots' slopes ``u_j`` are shared by the clusters, with a Gaussian
    prior of sd :data:`KNOT_SLOPE_PRIOR_SD`.

    The loss is the penalised likelihood per event (not per row), so that L-BFGS's tolerances do not
    stop it near the softplus floor when events are rare among many rows.

    Returns:
        ``(a, b, c, u)``: per-cluster terms and the knots' slopes.
    """
    import torch

    tiny = 1e-12
    total_d = float(d.sum())
    count = float(events.sum())
    rate = (count + 0.5) / max(total_d, 1e-6)
    a0 = torch.tensor(math.log(rate), dtype=torch.float64, requires_grad=True)
    b0 = torch.tensor(_inv_softplus(0.5), dtype=torch.float64, requires_grad=True)
    c0 = torch.tensor(_inv_softplus(0.05), dtype=torch.float64, requires_grad=True)
    da = torch.zeros(clusters, dtype=torch.float64, requires_grad=True)
    db = torch.zeros(clusters, dtype=torch.float64, requires_grad=True)
    dc = torch.zeros(clusters, dtype=torch.float64, requires_grad=True)
    ur = torch.full((len(knots),), _inv_softplus(0.05), dtype=torch.float64, requires_grad=True)
    ramps = torch.stack([-torch.clamp(knot - v, min=0.0) for knot in knots], 1) if knots else None
    log_d = torch.log(d + tiny)

    def terms() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        return a0 + da, _softplus(b0 + db), _softplus(c0 + dc), _softplus(ur)

    def nll() -> torch.Tensor:
        a, b, c, u = terms()
        log_mu = a[k] + b[k] * v + c[k] * m
        if ramps is not None:
            log_mu = log_mu + ramps @ u
        loss = (torch.exp(log_mu) * d).sum() - (events * (log_mu + log_d)).sum()
        prior = 0.5 * shrinkage * ((da**2).sum() + (db**2).sum() + (dc**2).sum())
        # a knot's slope is what the slow end's events say, and ~0 where they are too few to say
        prior = prior + 0.5 * ((u / KNOT_SLOPE_PRIOR_SD) ** 2).sum()
        return (loss + prior) / max(count, 1.0)

    _lbfgs([a0, b0, c0, da, db, dc, ur], nll)
    with torch.no_grad():
        a, b, c, u = (t.detach().clone() for t in terms())
    return a, b, c, u


def _rate_tensors(
    data: HazardInputs,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(context, speed, payload (NaN as 0), metres (≥ 0), near misses) of the rows, as the fit reads them."""
    import torch

    return (
        torch.as_tensor(np.asarray(data.cluster, np.int64)),
        torch.as_tensor(np.asarray(data.speed, np.float64)),
        torch.as_tensor(np.nan_to_num(np.asarray(data.payload, np.float64), nan=0.0)),
        torch.as_tensor(np.maximum(np.asarray(data.exposure_m, np.float64), 0.0)),
        torch.as_tensor(np.asarray(data.near_miss, np.float64)),
    )


def rate_deviance(fit: HazardInputs, held: HazardInputs, config: HazardConfig) -> float:
    """Poisson deviance (nats, up to a constant of the events) of ``held``'s near misses under the
    near-miss rate fitted on ``fit`` (stage 1 of :func:`fit_hazard`, same form and knots): how well a
    choice of inputs, e.g. the contexts' lag, predicts rows it was not fitted on."""
    k, v, m, d, z = _rate_tensors(fit)
    knots = rate_knots(fit.speed, d.numpy()) if config.rate_speed_shape == "piecewise" else []
    a, b, c, u = _fit_rate(k, v, m, d, z, config.clusters, config.shrinkage, knots)
    kh, vh, mh, dh, zh = (t.numpy() for t in _rate_tensors(held))
    log_mu = a.numpy()[kh] + b.numpy()[kh] * vh + c.numpy()[kh] * mh + speed_shape(vh, knots, u.tolist())
    expected = np.exp(log_mu) * dh
    return float((expected - zh * np.log(np.maximum(expected, 1e-300))).sum())


def fit_hazard(data: HazardInputs, config: HazardConfig) -> HazardModel:
    """Fit the two stages (see the module docstring) on one split's rows."""
    import torch

    k_n = config.clusters
    k, v, m, d, z_near = _rate_tensors(data)
    y_fall = torch.as_tensor(np.asarray(data.falls, np.float64))
    tiny = 1e-12
    total_d = float(d.sum())

    knots = rate_knots(data.speed, d.numpy()) if config.rate_speed_shape == "piecewise" else []
    # Stage 1: near-miss rate, per-cluster intercepts and non-negative slopes, shrunk to pooled.
    a, b, c, u = _fit_rate(k, v, m, d, z_near, k_n, config.shrinkage, knots)
    # Stage 1b: trunk dips, the near misses that carry the load (same form, own rate).
    dips = None if data.trunk_dip is None else torch.as_tensor(np.asarray(data.trunk_dip, np.float64))
    dip_terms: tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor] | None = None
    if dips is not None and float(dips.sum()) >= 1.0:
        dip_terms = _fit_rate(k, v, m, d, dips, k_n, config.shrinkage, knots)
    dip_slope: np.ndarray | None = None
    prevalence: np.ndarray | None = None
    w = d / max(total_d, 1e-12)
    v_mean = max(float((w * v).sum()), 1e-3)
    scaled = config.payload_speed_scaled
    load = m * v if scaled else m
    if dip_terms is not None:
        # The load acts where the trunk dips: each context's dip rate at the rows' mean speed and
        # payload relative to the average context's (metres-weighted), capped at 1 — the full slope
        # where the trunk dips at least as often as on average, ~0 on flat ground (where a context
        # without dips would otherwise inherit the pooled slope through the shrinkage).
        m_mean = float((w * m).sum())
        da_, db_, dc_, du_ = (t.numpy() for t in dip_terms)
        dip_shape = speed_shape(np.asarray(v_mean), knots, du_.tolist())
        level = np.exp(da_ + db_ * v_mean + dc_ * m_mean + dip_shape)
        share = np.bincount(k.numpy(), weights=w.numpy(), minlength=k_n)
        prevalence = np.minimum(level / max(float((share * level).sum()), 1e-300), 1.0)
        if config.payload_from == "trunk-dips":
            # per kg at the rows' mean speed, where the dips' speed-free slope was measured
            dip_slope = config.dip_payload_weight * dc_ * prevalence / (v_mean if scaled else 1.0)
    with torch.no_grad():
        log_mu = a[k] + b[k] * v + c[k] * m + torch.as_tensor(speed_shape(v.numpy(), knots, u.tolist()))
        moving = d > 0
        ell_mean = float((log_mu[moving] * d[moving]).sum() / d[moving].sum()) if bool(moving.any()) else 0.0
        ell = log_mu - ell_mean

    n_params = 2 * k_n + 3
    falls_total = float(y_fall.sum())
    if config.labels == "near-miss" or falls_total < 1.0:
        # Falls withheld (or none recorded): the fall rate is the near-miss rate times the prior ratio.
        theta = np.zeros(n_params)
        theta[0] = ell_mean + config.near_miss_log_ratio
        theta[1] = 1.0
        theta[2 + k_n] = config.near_miss_speed_slope
        if dip_slope is not None:
            theta[3 + k_n :] = dip_slope
        cov = np.zeros((n_params, n_params))
        cov[0, 0] = config.near_miss_log_ratio_sd**2
        labels = "near-miss"
    else:
        # Stage 2: falls calibrate the near-miss rate (γ0, γ1 ≥ 0) plus shrunk per-cluster offsets, a
        # small non-negative direct speed slope and per-cluster non-negative payload slopes (payload
        # matters almost only on the roughest ground, docs/model.md).
        g0 = torch.tensor(math.log(falls_total / max(total_d, 1e-6)), dtype=torch.float64, requires_grad=True)
        g1r = torch.tensor(_inv_softplus(1.0), dtype=torch.float64, requires_grad=True)
        dl = torch.zeros(k_n, dtype=torch.float64, requires_grad=True)
        svr = torch.tensor(_inv_softplus(0.01), dtype=torch.float64, requires_grad=True)
        fixed_m = dip_slope is not None
        smr = torch.full((k_n,), _inv_softplus(0.01), dtype=torch.float64, requires_grad=not fixed_m)
        sm_fixed = torch.as_tensor(dip_slope if dip_slope is not None else np.zeros(k_n), dtype=torch.float64)

        def fall_nll_of(theta_t: torch.Tensor) -> torch.Tensor:
            g0_, g1_, dl_ = theta_t[0], theta_t[1], theta_t[2 : 2 + k_n]
            sv_, sm_ = theta_t[2 + k_n], theta_t[3 + k_n :]
            log_lam = g0_ + g1_ * ell + dl_[k] + sv_ * v + sm_[k] * load
            nll = (torch.exp(log_lam) * d).sum() - (y_fall * (log_lam + torch.log(d + tiny))).sum()
            # Priors: offsets and payload slopes shrunk like the near-miss deviations; γ1 near 1;
            # direct slopes small (unit sd).
            sm_bar = sm_.mean()
            prior = (
                0.5 * config.shrinkage * ((dl_**2).sum() + ((sm_ - sm_bar) ** 2).sum())
                + 0.5 * (g1_ - 1.0) ** 2
                + 0.5 * (sv_**2 + sm_bar**2)
            )
            return nll + prior

        def constrained() -> torch.Tensor:
            sm = sm_fixed if fixed_m else _softplus(smr)
            return torch.cat([g0[None], _softplus(g1r)[None], dl, _softplus(svr)[None], sm])

        def stage2() -> torch.Tensor:
            return fall_nll_of(constrained()) / max(falls_total, 1.0)

        _lbfgs([g0, g1r, dl, svr] + ([] if fixed_m else [smr]), stage2)
        with torch.no_grad():
            theta_t = constrained().detach()
        hess = torch.autograd.functional.hessian(fall_nll_of, theta_t).numpy()
        hess = 0.5 * (hess + hess.T) + 1e-6 * np.eye(n_params)
        # With the payload slopes taken from the dips, the Laplace approximation is over the rest
        # (the dip stage's own uncertainty is not propagated, like the near-miss stage's).
        free = np.arange(n_params) if not fixed_m else np.arange(3 + k_n)
        cov = np.zeros((n_params, n_params))
        cov[np.ix_(free, free)] = np.linalg.pinv(hess[np.ix_(free, free)])
        theta = theta_t.numpy()
        labels = "falls+near-miss"
    return HazardModel(
        labels=labels,
        clusters=k_n,
        near_a=a.tolist(),
        near_b=b.tolist(),
        near_c=c.tolist(),
        speed_knots=knots,
        near_u=u.tolist(),
        dip_u=[] if dip_terms is None else dip_terms[3].tolist(),
        ell_mean=ell_mean,
        gamma0=float(theta[0]),
        gamma1=float(theta[1]),
        delta=[float(x) for x in theta[2 : 2 + k_n]],
        slope_v=float(theta[2 + k_n]),
        slope_m=float(np.mean(theta[3 + k_n :])),
        slope_m_k=[float(x) for x in theta[3 + k_n :]],
        cov=cov.tolist(),
        falls_fitted=falls_total,
        near_misses_fitted=float(z_near.sum()),
        exposure_m=total_d,
        dip_a=[] if dip_terms is None else dip_terms[0].tolist(),
        dip_b=[] if dip_terms is None else dip_terms[1].tolist(),
        dip_c=[] if dip_terms is None else dip_terms[2].tolist(),
        trunk_dips_fitted=0.0 if dips is None else float(dips.sum()),
        dip_prevalence=[] if prevalence is None else prevalence.tolist(),
        payload_from="trunk-dips" if dip_slope is not None else "falls",
        payload_speed_scaled=scaled,
    )
