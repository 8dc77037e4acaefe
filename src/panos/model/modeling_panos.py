"""PANOS (docs/model.md): raw proprioception, encoded at its own width, queries the visual tokens."""

from __future__ import annotations

import torch

from panos.model.base import ModelDims, SpeedModel
from panos.model.configuration import PanosConfig
from panos.model.layers import ProprioEncoder


class PanosModel(SpeedModel):
    """``F_proprio = FC(P_t)`` (width d_P) is the pointer-attention query; see :class:`PanosConfig`."""

    def __init__(self, config: PanosConfig, dims: ModelDims) -> None:
        extra = dims.proprio_dim if config.head_input == "context+proprio" else 0
        super().__init__(
            dims,
            dims.proprio_dim,
            extra,
            config.attention_dim,
            config.mlp_hidden,
            config.mlp_layers,
            use_payload=config.payload_input,
        )
        self.config = config
        self.proprio_encoder = ProprioEncoder(dims.proprio_dim)

    def encode_proprio(self, proprio_n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        encoded = self.proprio_encoder(proprio_n)
        return encoded, encoded if self.config.head_input == "context+proprio" else None
