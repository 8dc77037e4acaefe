"""``SpeedPredictor``: a trained head loaded from its run directory for run-time use.

Loading reads ``config.json`` (pydantic) and ``model.safetensors`` (tensors only): nothing from the
run directory is executed. ``predict`` is built for the 50 Hz regulator: batch 1 on CPU, no autograd,
one small forward pass (see ``benchmarks/model.py`` for its latency).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file

from panos.features.backbones import Backbone, BackboneConfig, backbone_from_config
from panos.model.base import InferenceHead, ModelDims, SpeedModel
from panos.model.factory import make_model
from panos.model.payload import PayloadTracker
from panos.model.spec import FittedData, ModelSpec

CONFIG_FILE = "config.json"
WEIGHTS_FILE = "model.safetensors"


def load_spec(run_dir: str | Path) -> tuple[ModelSpec, FittedData]:
    """Read a run's ``config.json`` as a :class:`ModelSpec` (with its fitted data)."""
    path = Path(run_dir) / CONFIG_FILE
    if not path.is_file():
        raise FileNotFoundError(f"{run_dir}: not a trained run (no {CONFIG_FILE})")
    spec = ModelSpec.model_validate_json(path.read_text(encoding="utf-8"))
    if spec.data is None:
        raise ValueError(f"{path}: the run never started training (no fitted data)")
    return spec, spec.data


def build_model(spec: ModelSpec, data: FittedData) -> SpeedModel:
    """An untrained head of the run's variant and input sizes."""
    dims = ModelDims(
        data.n_tokens, data.token_dim, len(data.proprio_features), payload=data.payload_estimator is not None
    )
    return make_model(spec.variant, dims)


def load_model(run_dir: str | Path, weights: str | Path | None = None, device: str = "cpu") -> SpeedModel:
    """The run's head with its final (or the given) weights, in eval mode."""
    spec, data = load_spec(run_dir)
    model = build_model(spec, data)
    path = Path(weights) if weights is not None else Path(run_dir) / WEIGHTS_FILE
    state = load_file(str(path), device=device)
    model.load_state_dict({k.removeprefix("model."): v for k, v in state.items() if k.startswith("model.")})
    return model.to(device).eval()


class SpeedPredictor:
    """A trained head: tokens + raw proprioception → (speed m/s, confidence [0, 1]).

    Args:
        model: the head.
        spec: the run's model spec.
        data: what the head was trained on.
        device: torch device.
    """

    def __init__(self, model: SpeedModel, spec: ModelSpec, data: FittedData, device: str = "cpu") -> None:
        self.device = torch.device(device)
        self.head = InferenceHead(model.to(self.device).eval())
        self.spec = spec
        self.data = data
        self._backbone: Backbone | None = None
        self.payload_estimate_kg: float | None = None
        """The payload estimate (kg) behind the latest :meth:`predict` call (its batch mean)."""

    @classmethod
    def from_run(cls, run_dir: str | Path, device: str = "cpu") -> SpeedPredictor:
        """Load ``run_dir`` (``config.json`` + ``model.safetensors``) without executing code."""
        spec, data = load_spec(run_dir)
        return cls(load_model(run_dir, device=device), spec, data, device=device)

    @property
    def proprio_features(self) -> list[str]:
        """Proprio feature names, in the order ``predict`` expects them."""
        return list(self.data.proprio_features)

    @property
    def preset(self) -> str:
        """Robot preset of the training data."""
        return self.data.preset

    @property
    def backbone(self) -> BackboneConfig:
        """Backbone settings (``name``, ``model_path``, ``image_size``)."""
        return self.spec.backbone

    @property
    def trained_payloads_kg(self) -> list[float]:
        """Payload tags seen in training."""
        return list(self.data.trained_payloads_kg)

    @property
    def token_shape(self) -> tuple[int, int]:
        """``(n_v, d_v)`` the head expects."""
        return self.data.n_tokens, self.data.token_dim

    def encode_images(self, images: np.ndarray) -> np.ndarray:
        """uint8 (B, H, W, 3) (or one (H, W, 3)) → float32 tokens (B, n_v, d_v); backbone loaded lazily."""
        if self._backbone is None:
            self._backbone = backbone_from_config(self.spec.backbone, device=str(self.device))
        batch = images[None] if images.ndim == 3 else images
        return self._backbone.encode(batch)

    @property
    def has_payload_estimator(self) -> bool:
        """A payload estimator was fitted with the head."""
        return self.data.payload_estimator is not None

    def payload_tracker(self) -> PayloadTracker | None:
        """A fresh run-time payload window (None when the run has no estimator)."""
        est = self.data.payload_estimator
        return None if est is None else PayloadTracker(est)

    def predict(
        self, tokens: np.ndarray, proprio: np.ndarray, payload_kg: np.ndarray | float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Speed (B,) in m/s (≥ 0) and confidence (B,) in [0, 1].

        Args:
            tokens: (B, n_v, d_v) or (n_v, d_v), any float dtype.
            proprio: (B, d_P) or (d_P,), raw, ordered as :attr:`proprio_features`.
            payload_kg: the windowed payload estimate (:meth:`payload_tracker`), scalar or (B,);
                None: the per-frame estimate from ``proprio``.
        """
        t = torch.as_tensor(np.asarray(tokens), device=self.device)
        p = torch.as_tensor(np.asarray(proprio, dtype=np.float32), device=self.device)
        if t.ndim == 2:
            t = t.unsqueeze(0)
        if p.ndim == 1:
            p = p.unsqueeze(0)
        m: torch.Tensor | None = None
        if payload_kg is not None and self.has_payload_estimator:
            m = torch.as_tensor(np.asarray(payload_kg, np.float32), device=self.device).reshape(-1)
            m = m.expand(p.shape[0]) if m.numel() == 1 else m
        with torch.inference_mode():
            speed, confidence = self.head(t.float(), p, m)
            if self.has_payload_estimator:
                used = m if m is not None else self.head.model.estimate_payload(p)
                self.payload_estimate_kg = float(used.float().mean())
        return speed.cpu().numpy(), confidence.cpu().numpy()
