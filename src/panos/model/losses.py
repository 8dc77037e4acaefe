"""Training losses: the paper's, exactly, and the non-degenerate ``default``.

``paper`` (docs/model.md, "The method as the paper states it"): the top ``select_fraction`` of the
batch by ``‖c_t‖ · Confidence_t`` (the in-batch ``argmax_{S_t}(c_t · Confidence_t)``) is selected,
``L_vel = mean (v̂ − v_applied)²`` over it, ``L_slip = mean slip`` over the batch, ``L_total =
max(L_vel − α·L_slip, 0)`` with α learnable. Slip is data, so ``∂L_total/∂α = −L_slip < 0`` on every
step: gradient descent raises α without bound until the clamp is active, and then no parameter gets
a gradient — the loss degenerates (docs/model.md).

``default``: confidence-weighted regression toward a per-sequence *safe speed* target, the highest
(risk-discounted) speed that was held with low risk in the same visual–payload context
(:mod:`panos.model.targets`). The target is fixed data, the loss a weighted mean of squares: it is
bounded below by 0, minimised by the target, and cannot degenerate.

Both add an auxiliary term that trains the confidence read-out (on detached features).
"""

from __future__ import annotations

from typing import Annotated, Literal, NamedTuple

import torch
from pydantic import BaseModel, ConfigDict, Field
from torch import nn

from panos.model.base import SpeedModel, SpeedOutput


class PaperLossConfig(BaseModel):
    """The paper's loss (exact)."""

    model_config = ConfigDict(extra="forbid")

    loss: Literal["paper"] = "paper"
    select_fraction: float = Field(default=0.25, gt=0.0, le=1.0)
    """Fraction of the batch selected by ``‖c_t‖·Confidence_t``."""
    alpha_init: float = 0.1
    """Initial value of the learnable α."""
    confidence_weight: float = Field(default=1.0, ge=0.0)
    """Weight of the auxiliary confidence read-out loss."""


class DefaultLossConfig(BaseModel):
    """Confidence-weighted regression toward the safe speed of the sequence's context."""

    model_config = ConfigDict(extra="forbid")

    loss: Literal["default"] = "default"
    targets: Literal["hazard", "risk-curve"] = "hazard"
    """Where the per-sequence safe speed comes from: the fall hazard per metre of the context,
    speed and payload (:mod:`panos.hazard.model`, ``TrainConfig.hazard``), or the earlier per-2-s
    risk curves of the 512-neighbour contexts (:mod:`panos.model.targets`)."""
    label: Literal["command", "odometry"] = "command"
    """Speed space of the safe-speed targets: the operator's command where the bag records it
    (what the regulator outputs), or odometry's ``v_applied`` (see ``command_space_speed``)."""
    neighbours: int = Field(default=512, ge=2)
    """Sequences that form a sequence's visual–payload context (k nearest neighbours). Must span
    many passes at different speeds (one pass is a few dozen sequences)."""
    risk_budget: float = Field(default=0.3, gt=0.0, lt=1.0)
    """A speed is admissible in a context when the mean risk of the context's passes at about that
    speed (and at every slower speed) stays below this, for the sensed risk (a weighted mean of
    normalised slip, tracking error and effort spread) used when the data holds too few falls to
    calibrate it."""
    fall_risk_budget: float = Field(default=0.0125, gt=0.0, lt=1.0)
    """The same bound when the risk is calibrated on recorded falls, i.e. a probability of falling
    within the horizon (2 s). Its scale differs from the sensed risk's: 1.25 % per 2 s is already a
    ~6 % chance of a fall over a 6 m patch at 0.6 m/s, so the budget is much tighter. Chosen on
    held-out simulator seeds (docs/model.md), not on the benchmark's."""
    speed_bin: float = Field(default=0.1, gt=0.0)
    """Width, m/s, of the speed bins of a context's risk-versus-speed curve."""
    min_bin_count: int = Field(default=12, ge=1)
    """Sequences a speed bin needs to count as evidence (about one second of driving)."""
    slow_factor: float = Field(default=0.8, gt=0.0, le=1.0)
    """With no admissible speed, the target is this fraction of the slowest speed driven there."""
    weight_floor: float = Field(default=0.25, ge=0.0, le=1.0)
    """Regression weight = ``max(1 − r, weight_floor)`` (confidence weighting)."""
    context_dims: int = Field(default=16, ge=1)
    """Principal components of the pooled visual tokens used for the context distance."""
    payload_scale_kg: float = Field(default=0.5, gt=0.0)
    """Payload difference that counts as one unit of context distance (payload tag, training only)."""
    confidence_weight: float = Field(default=1.0, ge=0.0)
    """Weight of the auxiliary confidence read-out loss."""


LossConfig = Annotated[PaperLossConfig | DefaultLossConfig, Field(discriminator="loss")]


class LossOutput(NamedTuple):
    """A loss value and its named terms (detached, for logging)."""

    total: torch.Tensor
    terms: dict[str, torch.Tensor]


def select_confident(context: torch.Tensor, confidence: torch.Tensor, fraction: float) -> torch.Tensor:
    """Indices of the top ``fraction`` of the batch by ``‖c_t‖ · Confidence_t`` (at least one).

    This is the paper's in-batch ``argmax_{S_t}(c_t · Confidence_t)``: the sequences whose
    confidence-weighted context dominates train the velocity head.
    """
    k = max(1, round(fraction * context.shape[0]))
    score = context.detach().norm(dim=-1) * confidence.detach()
    return torch.topk(score, k).indices


class PaperLoss(nn.Module):
    """``max(L_vel(selected) − α·L_slip, 0)`` with learnable α (see module docstring)."""

    def __init__(self, config: PaperLossConfig) -> None:
        super().__init__()
        self.config = config
        self.alpha = nn.Parameter(torch.tensor(float(config.alpha_init)))

    def forward(self, out: SpeedOutput, batch: dict[str, torch.Tensor], model: SpeedModel) -> LossOutput:
        confidence = model.confidence_from_slip(batch["slip"])
        chosen = select_confident(out.context, confidence, self.config.select_fraction)
        l_vel = ((out.speed[chosen] - batch["v_applied"][chosen]) ** 2).mean()
        l_slip = (1.0 - confidence).mean()  # normalised slip of the whole batch
        paper = torch.clamp(l_vel - self.alpha * l_slip, min=0.0)
        aux = ((out.confidence - confidence) ** 2).mean()
        total = paper + self.config.confidence_weight * aux
        terms = {"loss": paper, "l_velocity": l_vel, "l_slip": l_slip, "alpha": self.alpha, "confidence": aux}
        return LossOutput(total, {k: v.detach() for k, v in terms.items()})


class DefaultLoss(nn.Module):
    """``Σ w (v̂ − v_safe)² / Σ w`` with ``w = max(1 − risk, floor)`` (see module docstring)."""

    def __init__(self, config: DefaultLossConfig) -> None:
        super().__init__()
        self.config = config

    def forward(self, out: SpeedOutput, batch: dict[str, torch.Tensor], model: SpeedModel) -> LossOutput:
        del model
        weight = batch["weight"]
        main = (weight * (out.speed - batch["target"]) ** 2).sum() / weight.sum().clamp_min(1e-8)
        aux = ((out.confidence - batch["confidence_target"]) ** 2).mean()
        total = main + self.config.confidence_weight * aux
        terms = {
            "loss": main,
            "l_velocity": ((out.speed - batch["v_applied"]) ** 2).mean(),
            "confidence": aux,
        }
        return LossOutput(total, {k: v.detach() for k, v in terms.items()})


def make_loss(config: PaperLossConfig | DefaultLossConfig) -> PaperLoss | DefaultLoss:
    """The loss module of ``config.loss``."""
    match config:
        case PaperLossConfig():
            return PaperLoss(config)
        case DefaultLossConfig():
            return DefaultLoss(config)
        case _:
            raise TypeError(f"unknown loss config {type(config).__name__}")
