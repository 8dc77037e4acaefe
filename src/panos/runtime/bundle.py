"""One deployable bundle: everything the robot's computer needs to run a trained model, without torch.

``panos export RUN_DIR --bundle DIR`` (:func:`panos.runtime.export.export_bundle`, needs the ``train``
extra) writes::

    DIR/
      bundle.json     typed config (BundleConfig): preset, proprio features and units, image and
                      token shapes, backbone settings, the payload estimator and its window, the
                      regulator with its safety limits, the run's price of a fall when it has one
      backbone.onnx   uint8 camera frames (B, H, W, 3) at the preset's image size → tokens
                      (B, n_v, d_v): resize (as the matrices of torch's antialiased bilinear resize),
                      then ``patchstats`` or DINOv2 (with its normalisation and token pooling)
      head.onnx       (tokens, raw proprio, windowed payload kg) → (speed m/s, confidence)
      manifest.json   every file's sha256 and size, the source run, the exporting versions
      parity.json     bundle against the torch path on the same inputs: max |Δ speed|,
                      |Δ payload|, |Δ confidence|, |Δ tokens|

The payload estimator's 1-s window is the small numpy step beside the graphs
(:class:`panos.model.payload.PayloadTracker`), fed once per camera frame as in training; its weights
are in ``bundle.json``.

This module is the bundle's format and its loader, :class:`Bundle`: onnxruntime, numpy and pydantic
only, never torch or the training code (the export is :mod:`panos.runtime.export`). ``panos run DIR
--robot …`` drives it through :func:`panos.runtime.factory.make_bundle_controller`. The manifest's
digests are checked at load, so a truncated copy is refused by name instead of driving a robot.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from panos.model.payload import PayloadEstimator, PayloadTracker
from panos.runtime.onnx_head import OnnxHead, PayloadFrame, onnx_session
from panos.runtime.regulator import RegulatorConfig

BUNDLE_FORMAT: Literal["panos-bundle/1"] = "panos-bundle/1"
CONFIG_FILE = "bundle.json"
MANIFEST_FILE = "manifest.json"
PARITY_FILE = "parity.json"
BACKBONE_FILE = "backbone.onnx"
HEAD_FILE = "head.onnx"
#: Files every bundle has (the manifest lists them with their digests).
BUNDLE_FILES = (CONFIG_FILE, BACKBONE_FILE, HEAD_FILE, PARITY_FILE)


class BundleError(ValueError):
    """A directory that is not a complete, intact bundle (the message names the file)."""


class BundleConfig(BaseModel):
    """``bundle.json``: what the runtime needs to rebuild the model path around the two graphs."""

    model_config = ConfigDict(extra="forbid")

    format: Literal["panos-bundle/1"] = BUNDLE_FORMAT
    source_run: str
    """The run directory it was exported from (as given)."""
    preset: str
    robot: str
    proprio_features: list[str]
    proprio_units: list[str] = Field(default_factory=list)
    image_size: int
    """Side of the square uint8 frames ``backbone.onnx`` takes (the preset's, as ingest stores them)."""
    n_tokens: int
    token_dim: int
    backbone: dict[str, Any]
    """The run's backbone settings (name, image_size, grid, token_pool, weights id)."""
    payload_estimator: PayloadEstimator | None = None
    payload_frame: PayloadFrame | None = None
    trained_payloads_kg: list[float] = Field(default_factory=list)
    regulator: RegulatorConfig
    """Caution, smoothing and the safety limits (clamp, slew, fallback, staleness)."""
    fall_price_s: float | None = None
    """The run's price of a fall in seconds, when its training used one."""


def is_bundle(path: str | Path) -> bool:
    """True when ``path`` is a directory with a ``bundle.json``."""
    return (Path(path) / CONFIG_FILE).is_file()


def sha256(path: Path) -> str:
    """Hex SHA-256 of a file (read by blocks)."""
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def verify_manifest(directory: str | Path) -> dict[str, Any]:
    """The manifest, after checking every listed file's size and sha256.

    Raises:
        BundleError: a missing manifest or file, or a digest that does not match (named).
    """
    root = Path(directory)
    path = root / MANIFEST_FILE
    if not path.is_file():
        raise BundleError(f"{path}: no manifest; export the bundle again (`panos export RUN --bundle DIR`)")
    manifest = json.loads(path.read_text(encoding="utf-8"))
    files: dict[str, dict[str, Any]] = manifest.get("files", {})
    for name in BUNDLE_FILES:
        if name not in files:
            raise BundleError(f"{path}: lists no {name}; export the bundle again")
    for name, entry in files.items():
        item = root / name
        if not item.is_file():
            raise BundleError(f"{item}: missing from the bundle; copy the whole directory")
        if item.stat().st_size != entry["bytes"] or sha256(item) != entry["sha256"]:
            raise BundleError(f"{item}: its sha256 does not match {MANIFEST_FILE} (a damaged copy?)")
    return manifest


class Bundle:
    """A loaded bundle: the encoder and the head of a :class:`ModelController`, on onnxruntime.

    Args:
        directory: the bundle directory.
        threads: intra-op threads per graph (1: the control loop shares the CPU).
        verify: check the manifest's digests (off only while the bundle is being written).

    Raises:
        BundleError: not a bundle, or a damaged one (named).
    """

    def __init__(self, directory: str | Path, threads: int = 1, verify: bool = True) -> None:
        self.directory = Path(directory)
        path = self.directory / CONFIG_FILE
        if not path.is_file():
            raise BundleError(f"{self.directory}: not a bundle (no {CONFIG_FILE})")
        self.manifest = verify_manifest(self.directory) if verify else {}
        self.config = BundleConfig.model_validate_json(path.read_text(encoding="utf-8"))
        self._backbone = onnx_session(self.directory / BACKBONE_FILE, threads)
        # the head graph and its per-frame payload estimate are the run's ``auto`` head's too
        self._head = OnnxHead(self.directory / HEAD_FILE, threads, payload_frame=self.config.payload_frame)
        if not self._head.takes_payload:
            raise BundleError(f"{self.directory / HEAD_FILE}: no payload_kg input; export the bundle again")

    @property
    def payload_estimate_kg(self) -> float | None:
        """The payload estimate (kg) behind the latest :meth:`predict` call."""
        return self._head.payload_estimate_kg

    @property
    def proprio_features(self) -> list[str]:
        """Proprio feature names, in the order :meth:`predict` expects them."""
        return list(self.config.proprio_features)

    @property
    def preset(self) -> str:
        """Robot preset of the training data."""
        return self.config.preset

    @property
    def has_payload_estimator(self) -> bool:
        """The run was trained with a payload estimator."""
        return self.config.payload_estimator is not None

    def payload_tracker(self) -> PayloadTracker | None:
        """A fresh 1-s payload window (None without an estimator)."""
        est = self.config.payload_estimator
        return None if est is None else PayloadTracker(est)

    def encode_images(self, images: np.ndarray) -> np.ndarray:
        """uint8 (B, H, W, 3) (or one (H, W, 3)) at the bundle's image size → tokens (B, n_v, d_v)."""
        batch = np.asarray(images, dtype=np.uint8)
        batch = batch[None] if batch.ndim == 3 else batch
        side = self.config.image_size
        if batch.shape[1:] != (side, side, 3):
            from PIL import Image

            # the preset's sensor view gives frames at this size already; anything else is resized
            batch = np.stack(
                [
                    np.asarray(Image.fromarray(f).resize((side, side), Image.Resampling.BILINEAR))
                    for f in batch
                ]
            )
        return np.asarray(self._backbone.run(["tokens"], {"image": np.ascontiguousarray(batch)})[0])

    def frame_payload_kg(self, proprio: np.ndarray) -> np.ndarray:
        """Per-frame payload estimate (B,) from raw proprio (0 without an estimator)."""
        return self._head.frame_payload_kg(proprio)

    def predict(
        self, tokens: np.ndarray, proprio: np.ndarray, payload_kg: np.ndarray | float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Speed (B,) m/s and confidence (B,); ``payload_kg`` is the windowed estimate (None: the
        per-frame one from ``proprio``)."""
        return self._head.predict(tokens, proprio, payload_kg)
