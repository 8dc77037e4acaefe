"""``TrainConfig``: everything a training run needs, saved as the run's ``config.json``."""

from __future__ import annotations

from pydantic import ConfigDict, Field

from panos.hazard.model import HazardConfig
from panos.model.losses import DefaultLossConfig, LossConfig
from panos.model.spec import ModelSpec

#: Fields of a run's saved config that training fills in from the data (the fitted normalisation and
#: estimators, the price of a fall derived from the budget): not settings, so never compared as such.
FILLED_BY_TRAINING = frozenset({"data", "fall_cost_s"})


class TrainConfig(ModelSpec):
    """Training settings on top of the model spec (variant, backbone, fitted data).

    Unknown keys are refused (a typo in a config file fails loudly instead of being ignored).
    """

    model_config = ConfigDict(extra="forbid")

    loss: LossConfig = Field(default_factory=DefaultLossConfig)
    """``default`` (safe-speed regression) or ``paper`` (the paper's loss, exactly)."""
    epochs: int = Field(default=30, ge=1)
    batch_size: int = Field(default=256, ge=2)
    """Global batch (split over DDP ranks)."""
    lr: float = Field(default=1e-3, gt=0.0)
    weight_decay: float = Field(default=1e-4, ge=0.0)
    grad_clip: float = Field(default=1.0, gt=0.0)
    seed: int = 0
    val_fraction: float = Field(default=0.2, ge=0.0, lt=1.0)
    """Share of sequences held out, by whole bags (or contiguous blocks with one bag)."""
    checkpoint_every: int = Field(default=1, ge=1)
    """Epochs between periodic checkpoints."""
    keep_checkpoints: int = Field(default=3, ge=1)
    """Periodic checkpoints kept (older ones are deleted)."""
    device: str = "cpu"
    """``cpu`` or ``cuda`` (with torchrun, each rank uses ``cuda:LOCAL_RANK``)."""
    horizon_s: float = Field(default=2.0, gt=0.0)
    """Sequences this close before a recorded fall count as falling (risk and AUC)."""
    hazard: HazardConfig = Field(default_factory=HazardConfig)
    """Fall hazard per metre (near misses + recorded falls) behind the safe-speed targets."""
    payload_ridge: float = Field(default=1e-3, gt=0.0)
    """Diagonal loading of the payload estimator's residual covariance (standardised features;
    > 0: a constant feature would make it singular)."""
    max_ram_tokens_gb: float = Field(default=8.0, ge=0.0)
    """Token caches up to this size are loaded into memory; larger ones are read from the memmap."""
