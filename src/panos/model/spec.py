"""What a trained run directory's ``config.json`` says about the model (read without running code).

:class:`ModelSpec` is the part of the training config a predictor needs: the variant, the
backbone and what was fitted on the data (feature names, token shape, payloads, risk scales).
``panos.train.config.TrainConfig`` extends it with the training settings; a predictor reads the same
file as a ``ModelSpec`` and ignores those.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from panos.data.signals import RiskScales
from panos.features.backbones import BackboneConfig
from panos.model.configuration import PanosConfig, VariantConfig
from panos.model.payload import PayloadEstimator


class SchemaMismatchError(ValueError):
    """Data whose features differ from those a model was trained on."""


class FittedData(BaseModel):
    """Facts about the training data, fixed when training starts."""

    model_config = ConfigDict(extra="forbid")

    proprio_features: list[str]
    """Proprio feature names, in the order the model reads them."""
    proprio_units: list[str] = Field(default_factory=list)
    preset: str
    robot: str
    n_tokens: int
    token_dim: int
    token_key: str
    """Token cache key of the backbone the head was trained on."""
    trained_payloads_kg: list[float] = Field(default_factory=list)
    """Distinct payload tags of the training bags."""
    risk_scales: RiskScales = Field(default_factory=RiskScales)
    """Normalisation of :func:`panos.data.signals.stability_risk`, fitted on the training split."""
    payload_estimator: PayloadEstimator | None = None
    """Linear payload estimator fitted on the training bags' tags (None: fewer than two payloads)."""
    datasets: list[str] = Field(default_factory=list)
    train_bags: list[str] = Field(default_factory=list)
    val_bags: list[str] = Field(default_factory=list)

    def check_features(self, features: list[str], where: str = "data") -> None:
        """Refuse ``features`` unless identical (names and order) to the trained ones.

        Raises:
            SchemaMismatchError: naming the missing, unexpected or reordered features.
        """
        if list(features) == self.proprio_features:
            return
        missing = [f for f in self.proprio_features if f not in features]
        extra = [f for f in features if f not in self.proprio_features]
        parts = []
        if missing:
            parts.append(f"missing {missing[:10]}{' …' if len(missing) > 10 else ''}")
        if extra:
            parts.append(f"unexpected {extra[:10]}{' …' if len(extra) > 10 else ''}")
        if not parts:
            parts.append("same names in a different order")
        raise SchemaMismatchError(
            f"{where}: proprio features differ from the model's ({len(features)} vs "
            f"{len(self.proprio_features)}): " + "; ".join(parts)
        )


class ModelSpec(BaseModel):
    """Model-facing view of ``config.json``; training-only fields are ignored."""

    model_config = ConfigDict(extra="ignore")

    variant: VariantConfig = Field(default_factory=PanosConfig)
    """Model variant and its sizes."""
    backbone: BackboneConfig = Field(default_factory=BackboneConfig)
    """Backbone that produces the tokens."""
    data: FittedData | None = None
    """Filled when training starts."""
    fall_cost_s: float | None = Field(default=None, gt=0.0)
    """The price of a fall in seconds behind the head's targets (the decision rule's ``C`` in
    ``1/v + C·λ``): the setting ``hazard.fall_cost_s`` or the price derived from the fall budget,
    filled when the hazard is fitted (None: no hazard targets, e.g. ``risk-curve`` or the paper
    loss). How it was set is in the run's ``report.json`` (``hazard.fall_cost_source``)."""
