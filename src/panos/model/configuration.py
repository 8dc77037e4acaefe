"""Configs of the model variants (one per variant, lerobot-style), chosen by the ``variant`` tag.

* ``panos`` — the full method: raw proprioception → FC encoder (width d_P) as the pointer
  attention's query over the visual tokens.
* ``extero-only`` — VERN-style baseline: visual tokens only; the attention query is a learned
  constant, so the head cannot know the payload.
* ``pca-vision`` — VAPOR/ProNav-style baseline: a PCA of the proprioception (k components, fitted on
  the training split and saved with the model) replaces the raw vector.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field


class _HeadConfig(BaseModel):
    """Settings shared by every variant."""

    model_config = ConfigDict(extra="forbid")

    attention_dim: int = Field(default=64, ge=1)
    """Width of the pointer attention's ``tanh(W1 F_visual + W2 query)``."""
    mlp_hidden: int = Field(default=64, ge=1)
    """Hidden width of the velocity MLP and of the confidence head."""
    mlp_layers: int = Field(default=2, ge=1)
    """Hidden layers of the velocity MLP."""


class PanosConfig(_HeadConfig):
    """The full method (docs/model.md, "The method as the paper states it")."""

    variant: Literal["panos"] = "panos"
    head_input: Literal["context+proprio", "context"] = "context+proprio"
    """What the velocity MLP reads. ``context`` is the paper's literal ``MLP(c_t)``: proprio then
    acts only through the softmax over visual tokens, a bottleneck that cannot say "same terrain,
    heavier load, slower". ``context+proprio`` (default) also feeds ``F_proprio`` to the MLP."""
    payload_input: bool = True
    """The velocity MLP also reads the explicit payload estimate (:mod:`panos.model.payload`,
    1-s means of leg efforts, positions and speeds, linear so that it extrapolates), when the
    training data let one be fitted (at least two tagged payloads)."""


class ExteroOnlyConfig(_HeadConfig):
    """Exteroception-only baseline (VERN-style)."""

    variant: Literal["extero-only"] = "extero-only"


class PcaVisionConfig(_HeadConfig):
    """PCA-of-proprioception + vision baseline (VAPOR/ProNav-style)."""

    variant: Literal["pca-vision"] = "pca-vision"
    pca_components: int = Field(default=8, ge=1)
    """Principal components ``k`` kept (capped at d_P)."""


VariantConfig = Annotated[PanosConfig | ExteroOnlyConfig | PcaVisionConfig, Field(discriminator="variant")]
VariantName = Literal["panos", "extero-only", "pca-vision"]


def variant_config(name: str) -> PanosConfig | ExteroOnlyConfig | PcaVisionConfig:
    """The default config of variant ``name``."""
    match name:
        case "panos":
            return PanosConfig()
        case "extero-only":
            return ExteroOnlyConfig()
        case "pca-vision":
            return PcaVisionConfig()
        case _:
            raise ValueError(f"unknown variant {name!r}; choose panos, extero-only or pca-vision")
