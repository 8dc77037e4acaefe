"""The velocity head shared by every variant: normalisation, pointer attention, velocity MLP.

A variant only decides what the attention's query is and what the MLP reads besides the context
(:meth:`SpeedModel.encode_proprio`). Normalisation statistics (tokens, proprio, speed, slip range)
are registered buffers: they are saved in ``model.safetensors`` and exported to ONNX with the
weights, so a caller feeds raw tokens and raw proprioception.
"""

from __future__ import annotations

from abc import abstractmethod
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from panos.model.layers import PointerAttention, mlp


@dataclass(frozen=True)
class ModelDims:
    """Input sizes of a head."""

    n_tokens: int
    """``n_v``."""
    token_dim: int
    """``d_v``."""
    proprio_dim: int
    """``d_P``."""
    payload: bool = False
    """A payload estimator was fitted (:mod:`panos.model.payload`): the head carries it as buffers
    and a payload-aware variant reads its estimate."""


@dataclass(frozen=True)
class NormStats:
    """Normalisation fitted on the training split (numpy, float)."""

    token_mean: np.ndarray
    """(d_v,) mean over sequences and tokens."""
    token_std: np.ndarray
    proprio_mean: np.ndarray
    """(d_P,)."""
    proprio_std: np.ndarray
    speed_mean: float
    speed_std: float
    slip_lo: float
    """Slip that maps to 0 (confidence 1)."""
    slip_hi: float
    """Slip that maps to 1 (confidence 0)."""


class SpeedOutput(NamedTuple):
    """What a head returns for a batch."""

    speed: torch.Tensor
    """(B,) predicted forward speed, m/s (unclamped; :class:`InferenceHead` clamps at 0)."""
    confidence: torch.Tensor
    """(B,) predicted confidence in [0, 1] (learned ``1 − slip`` or ``1 − risk``)."""
    context: torch.Tensor
    """(B, d_v) ``c_t`` over normalised tokens."""
    attention: torch.Tensor
    """(B, n_v) pointer attention, sums to one."""
    payload: torch.Tensor | None = None
    """(B,) payload estimate the head used, kg (None without an estimator)."""


class SpeedModel(nn.Module):
    """Base of every variant.

    Args:
        dims: input sizes.
        query_dim: width of the attention query the variant produces.
        extra_dim: width of the proprio features the variant appends to the MLP input (0: none).
        attention_dim, mlp_hidden, mlp_layers: head sizes.
        use_payload: the velocity MLP also reads the payload estimate (needs ``dims.payload``).
    """

    token_mean: torch.Tensor
    token_std: torch.Tensor
    proprio_mean: torch.Tensor
    proprio_std: torch.Tensor
    speed_mean: torch.Tensor
    speed_std: torch.Tensor
    slip_lo: torch.Tensor
    slip_hi: torch.Tensor
    payload_w_lin: torch.Tensor
    payload_w_abs: torch.Tensor
    payload_bias: torch.Tensor
    payload_mean: torch.Tensor
    payload_std: torch.Tensor

    def __init__(
        self,
        dims: ModelDims,
        query_dim: int,
        extra_dim: int,
        attention_dim: int,
        mlp_hidden: int,
        mlp_layers: int,
        use_payload: bool = False,
    ) -> None:
        super().__init__()
        self.dims = dims
        self.uses_payload = bool(use_payload and dims.payload)
        self.attention = PointerAttention(dims.token_dim, query_dim, attention_dim)
        head_in = dims.token_dim + extra_dim + (1 if self.uses_payload else 0)
        self.velocity_mlp = mlp(head_in, mlp_hidden, mlp_layers, 1)
        self.confidence_mlp = mlp(head_in, mlp_hidden, 1, 1)
        self.register_buffer("token_mean", torch.zeros(dims.token_dim))
        self.register_buffer("token_std", torch.ones(dims.token_dim))
        self.register_buffer("proprio_mean", torch.zeros(dims.proprio_dim))
        self.register_buffer("proprio_std", torch.ones(dims.proprio_dim))
        self.register_buffer("speed_mean", torch.zeros(()))
        self.register_buffer("speed_std", torch.ones(()))
        self.register_buffer("slip_lo", torch.zeros(()))
        self.register_buffer("slip_hi", torch.ones(()))
        if dims.payload:
            self.register_buffer("payload_w_lin", torch.zeros(dims.proprio_dim))
            self.register_buffer("payload_w_abs", torch.zeros(dims.proprio_dim))
            self.register_buffer("payload_bias", torch.zeros(()))
            self.register_buffer("payload_mean", torch.zeros(()))
            self.register_buffer("payload_std", torch.ones(()))

    def set_payload_estimator(
        self, w_lin: np.ndarray, w_abs: np.ndarray, bias: float, mean: float, std: float
    ) -> None:
        """Copy a fitted linear payload estimator (and the estimate's training mean/std) into the buffers."""
        if not self.dims.payload:
            raise ValueError("this head was built without a payload estimator (ModelDims.payload=False)")
        with torch.no_grad():
            self.payload_w_lin.copy_(torch.as_tensor(np.asarray(w_lin), dtype=torch.float32))
            self.payload_w_abs.copy_(torch.as_tensor(np.asarray(w_abs), dtype=torch.float32))
            self.payload_bias.fill_(float(bias))
            self.payload_mean.fill_(float(mean))
            self.payload_std.fill_(max(float(std), 0.1))

    def estimate_payload(self, proprio: torch.Tensor) -> torch.Tensor:
        """Per-frame payload estimate, kg, from raw proprio (B, d_P) (no window: the ONNX path)."""
        p = proprio.float()
        return self.payload_bias + p @ self.payload_w_lin + p.abs() @ self.payload_w_abs

    def set_normalisation(self, stats: NormStats) -> None:
        """Copy fitted statistics into the buffers (stds floored so no feature divides by ~0)."""
        with torch.no_grad():
            self.token_mean.copy_(torch.as_tensor(stats.token_mean, dtype=torch.float32))
            self.token_std.copy_(torch.as_tensor(stats.token_std, dtype=torch.float32).clamp_min(1e-3))
            self.proprio_mean.copy_(torch.as_tensor(stats.proprio_mean, dtype=torch.float32))
            self.proprio_std.copy_(torch.as_tensor(stats.proprio_std, dtype=torch.float32).clamp_min(1e-3))
            self.speed_mean.fill_(float(stats.speed_mean))
            self.speed_std.fill_(max(float(stats.speed_std), 1e-3))
            self.slip_lo.fill_(float(stats.slip_lo))
            self.slip_hi.fill_(max(float(stats.slip_hi), float(stats.slip_lo) + 1e-6))

    def normalise_proprio(self, proprio: torch.Tensor) -> torch.Tensor:
        """Raw (B, d_P) -> standardised."""
        return (proprio - self.proprio_mean) / self.proprio_std

    def confidence_from_slip(self, slip: torch.Tensor) -> torch.Tensor:
        """The paper's ``Confidence_t = 1 − slip_t``, slip normalised to [0, 1] with the saved range."""
        return 1.0 - ((slip - self.slip_lo) / (self.slip_hi - self.slip_lo)).clamp(0.0, 1.0)

    @abstractmethod
    def encode_proprio(self, proprio_n: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Normalised proprio (B, d_P) -> (attention query (B, d_q), MLP extra input (B, e) or None)."""

    def forward(
        self, tokens: torch.Tensor, proprio: torch.Tensor, payload_kg: torch.Tensor | None = None
    ) -> SpeedOutput:
        """Args: raw tokens (B, n_v, d_v), raw proprioception (B, d_P), and the payload estimate (B,)
        kg over its window (:class:`panos.model.payload.PayloadTracker`); without it, the per-frame
        estimate from ``proprio``."""
        tokens_n = (tokens.float() - self.token_mean) / self.token_std
        query, extra = self.encode_proprio(self.normalise_proprio(proprio.float()))
        context, attention = self.attention(tokens_n, query)
        features = context if extra is None else torch.cat([context, extra], dim=-1)
        payload: torch.Tensor | None = None
        if self.dims.payload:
            payload = self.estimate_payload(proprio) if payload_kg is None else payload_kg.float()
        if self.uses_payload:
            assert payload is not None
            payload_n = ((payload - self.payload_mean) / self.payload_std).unsqueeze(-1)
            features = torch.cat([features, payload_n], dim=-1)
        speed = self.speed_mean + self.speed_std * self.velocity_mlp(features).squeeze(-1)
        # The confidence head reads detached features: it is an auxiliary read-out for the
        # regulator and must not change what the velocity loss (paper or default) trains.
        confidence = torch.sigmoid(self.confidence_mlp(features.detach()).squeeze(-1))
        return SpeedOutput(speed, confidence, context, attention, payload)


class InferenceHead(nn.Module):
    """Run-time view of a head: (tokens, proprio) -> (speed ≥ 0, confidence); the ONNX graph."""

    model: SpeedModel

    def __init__(self, model: SpeedModel) -> None:
        super().__init__()
        self.model = model

    def forward(
        self, tokens: torch.Tensor, proprio: torch.Tensor, payload_kg: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Args: tokens (B, n_v, d_v), proprio (B, d_P), optional windowed payload estimate (B,).
        Returns speed (B,), confidence (B,)."""
        out = self.model(tokens, proprio, payload_kg)
        # proprio[:, :0] sums to exactly 0 (never NaN): it keeps `proprio` a graph input for the
        # variants that ignore it, so every exported head has the same signature.
        speed = out.speed.clamp_min(0.0) + proprio[:, :0].sum(dim=1)
        return speed, out.confidence
