"""One deployable bundle: everything the robot's computer needs to run a trained model, without torch.

``panos export RUN_DIR --bundle DIR`` (:func:`export_bundle`, needs the ``train`` extra) writes::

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

``panos run DIR --robot …`` loads it with :func:`make_bundle_controller`: onnxruntime, numpy and
pydantic only (this module imports torch only inside :func:`export_bundle`). The manifest's digests
are checked at load, so a truncated copy is refused by name instead of driving a robot.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import shutil
import warnings
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from panos.model.payload import PayloadEstimator, PayloadTracker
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


class PayloadFrame(BaseModel):
    """The head's per-frame payload estimate (kg) from raw proprio: ``bias + p·w_lin + |p|·w_abs``.

    Used when no windowed estimate is there yet (before the first camera frame).
    """

    model_config = ConfigDict(extra="forbid")

    bias: float
    w_lin: list[float]
    w_abs: list[float]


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


# --- run time (no torch) --------------------------------------------------------------------------


def is_bundle(path: str | Path) -> bool:
    """True when ``path`` is a directory with a ``bundle.json``."""
    return (Path(path) / CONFIG_FILE).is_file()


def _sha256(path: Path) -> str:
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
        if item.stat().st_size != entry["bytes"] or _sha256(item) != entry["sha256"]:
            raise BundleError(f"{item}: its sha256 does not match {MANIFEST_FILE} (a damaged copy?)")
    return manifest


def _session(path: Path, threads: int) -> Any:
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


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
        self._backbone = _session(self.directory / BACKBONE_FILE, threads)
        self._head = _session(self.directory / HEAD_FILE, threads)
        frame = self.config.payload_frame
        self._frame = (
            None
            if frame is None
            else (frame.bias, np.asarray(frame.w_lin, np.float64), np.asarray(frame.w_abs, np.float64))
        )
        self.payload_estimate_kg: float | None = None
        """The payload estimate (kg) behind the latest :meth:`predict` call."""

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
        p = np.asarray(proprio, np.float64)
        p = p[None] if p.ndim == 1 else p
        if self._frame is None:
            return np.zeros(len(p))
        bias, w_lin, w_abs = self._frame
        return np.asarray(bias + p @ w_lin + np.abs(p) @ w_abs)

    def predict(
        self, tokens: np.ndarray, proprio: np.ndarray, payload_kg: np.ndarray | float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Speed (B,) m/s and confidence (B,); ``payload_kg`` is the windowed estimate (None: the
        per-frame one from ``proprio``)."""
        t = np.asarray(tokens, dtype=np.float32)
        p = np.asarray(proprio, dtype=np.float32)
        t = t[None] if t.ndim == 2 else t
        p = p[None] if p.ndim == 1 else p
        if payload_kg is None:
            m = self.frame_payload_kg(p).astype(np.float32)
        else:
            m = np.broadcast_to(np.asarray(payload_kg, np.float32).reshape(-1), (len(p),)).copy()
        if self.has_payload_estimator:
            self.payload_estimate_kg = float(m.mean())
        speed, confidence = self._head.run(
            ["speed", "confidence"], {"tokens": t, "proprio": p, "payload_kg": m}
        )
        return np.asarray(speed).reshape(-1), np.asarray(confidence).reshape(-1)


def make_bundle_controller(
    directory: str | Path,
    caution: float | None = None,
    *,
    async_encode: bool = False,
    **regulator_overrides: Any,
) -> Any:
    """The :class:`panos.runtime.controller.ModelController` of a bundle (what ``panos run`` drives).

    Args:
        directory: the bundle.
        caution: regulator caution in [0, 1] (None: the bundle's).
        async_encode: encode frames on a worker thread (robots).
        **regulator_overrides: fields of :class:`RegulatorConfig` or ``SafetyLimits`` over the
            bundle's (e.g. ``control_period_s`` for the loop's rate).
    """
    from panos.data.online import OnlineSensors
    from panos.runtime.controller import ModelController, feature_index
    from panos.runtime.regulator import Regulator
    from panos.runtime.safety import SafetyLimits

    bundle = Bundle(directory)
    preset = bundle.preset
    feature_index(bundle.proprio_features, OnlineSensors(preset).feature_names, preset)
    base = bundle.config.regulator.model_dump()
    limit_keys = set(SafetyLimits.model_fields)
    limits = {k: v for k, v in regulator_overrides.items() if k in limit_keys}
    rest = {k: v for k, v in regulator_overrides.items() if k not in limit_keys}
    config = RegulatorConfig.model_validate(
        {
            **base,
            **rest,
            **({} if caution is None else {"caution": caution}),
            "limits": {**base["limits"], **limits},
        }
    )
    return ModelController(
        encoder=bundle,
        head=bundle,
        proprio_features=bundle.proprio_features,
        sensors_factory=lambda: OnlineSensors(preset),
        regulator=Regulator(config),
        async_encode=async_encode,
        name=f"bundle:{directory}",
        payload_tracker=bundle.payload_tracker(),
    )


# --- export (training install: torch) -------------------------------------------------------------


def _resize_matrices(in_h: int, in_w: int, size: int) -> tuple[Any, Any]:
    """(S, H) and (S, W) matrices with ``A @ x @ B.T`` = torch's antialiased bilinear resize of x.

    The resize is linear and separable, so resizing the basis images gives its matrices exactly; the
    ONNX exporter has no antialiased resize, and a graph of two MatMuls needs none.
    """
    import torch

    f = torch.nn.functional.interpolate
    # the identity image resized along one axis is that axis' matrix (torch takes another path for
    # images one pixel wide, so the basis is resized as one square image)
    a = f(
        torch.eye(in_h)[None, None], size=(size, in_h), mode="bilinear", antialias=True, align_corners=False
    )
    b = f(
        torch.eye(in_w)[None, None], size=(in_w, size), mode="bilinear", antialias=True, align_corners=False
    )
    return a[0, 0].contiguous(), b[0, 0].T.contiguous()


def _backbone_graph(backbone: Any, in_size: int) -> Any:
    """A torch module: uint8 frames (B, H, W, 3) → the backbone's tokens, as ``encode`` computes them."""
    import torch

    from panos.features.backbones import patch_statistics

    class BackboneGraph(torch.nn.Module):
        rows: torch.Tensor
        cols_t: torch.Tensor
        mean: torch.Tensor
        std: torch.Tensor

        def __init__(self) -> None:
            super().__init__()
            self.size = int(backbone.image_size)
            self.resize = self.size != in_size
            a, b = _resize_matrices(in_size, in_size, self.size)
            self.register_buffer("rows", a)
            self.register_buffer("cols_t", b.T.contiguous())
            self.kind = backbone.name
            if self.kind == "dinov2":
                self.model = backbone.model
                self.register_buffer("mean", backbone._mean.cpu())
                self.register_buffer("std", backbone._std.cpu())
                self.pool = int(backbone.token_pool)
                self.side = self.size // int(backbone.patch_size)
                self.dim = int(backbone.dim)
            else:
                self.grid = int(backbone.grid)

        def forward(self, image: torch.Tensor) -> torch.Tensor:
            x = image.permute(0, 3, 1, 2).float() / 255.0
            if self.resize:
                x = torch.matmul(torch.matmul(self.rows, x), self.cols_t)
            if self.kind != "dinov2":
                return patch_statistics(x, self.grid)
            x = (x - self.mean) / self.std
            out = self.model(pixel_values=x).last_hidden_state[:, 1:].float()
            if self.pool > 1:
                grid = out.transpose(1, 2).reshape(out.shape[0], self.dim, self.side, self.side)
                out = torch.nn.functional.avg_pool2d(grid, self.pool).flatten(2).transpose(1, 2)
            return out

    return BackboneGraph().eval()


def _head_graph(head: Any, has_payload: bool) -> Any:
    import torch

    class HeadGraph(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.head = head

        def forward(
            self, tokens: torch.Tensor, proprio: torch.Tensor, payload_kg: torch.Tensor
        ) -> tuple[torch.Tensor, torch.Tensor]:
            if has_payload:
                return self.head(tokens, proprio, payload_kg)  # type: ignore[no-any-return]
            speed, confidence = self.head(tokens, proprio, None)
            # payload_kg[:0] sums to exactly 0: every bundle's head has the same three inputs
            return speed + payload_kg[:0].sum(), confidence

    return HeadGraph().eval()


def _export(module: Any, args: tuple[Any, ...], path: Path, inputs: list[str], outputs: list[str]) -> None:
    import torch

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the legacy exporter's deprecation notice
        torch.onnx.export(
            module,
            args,
            str(path),
            input_names=inputs,
            output_names=outputs,
            dynamic_axes={name: {0: "batch"} for name in (*inputs, *outputs)},
            opset_version=17,
            dynamo=False,
        )


def _texture(rng: np.random.Generator, side: int) -> np.ndarray:
    """A camera-like frame: smooth random texture (patch statistics vary as on terrain)."""
    coarse = rng.integers(0, 256, (max(2, side // 16), max(2, side // 16), 3)).astype(np.uint8)
    from PIL import Image

    image = np.asarray(Image.fromarray(coarse).resize((side, side), Image.Resampling.BICUBIC))
    noise = rng.normal(0.0, 12.0, image.shape)
    return np.clip(image + noise, 0, 255).astype(np.uint8)


def parity_inputs(
    preset: str,
    side: int,
    mean: np.ndarray,
    std: np.ndarray,
    frames: int,
    seed: int = 0,
    bag: Path | None = None,
) -> tuple[list[np.ndarray], np.ndarray, np.ndarray, str]:
    """(images, proprio (N, d_P) in the sensors' order, stamps ns, what they are).

    From ``bag``: the preset's sensor view fed with the bag's messages, sampled at every camera
    frame (what the robot computes). Without one: camera-like textures and proprio drawn around the
    run's normalisation.
    """
    if bag is not None:
        from panos.data.bagio import BagSource
        from panos.data.online import OnlineSensors

        sensors = OnlineSensors(preset)
        camera = sensors.preset.streams["camera"].topic
        images: list[np.ndarray] = []
        rows: list[np.ndarray] = []
        seen: list[int] = []
        with BagSource(bag) as source:
            for topic, stamp, msg in source.messages(sensors.topics):
                sensors.push(topic, msg, stamp)
                if topic != camera:
                    continue
                image, _ = sensors.image(stamp)
                proprio, _ = sensors.proprio(stamp)
                if image is None or proprio is None or not np.isfinite(proprio).all():
                    continue
                images.append(image)
                rows.append(np.asarray(proprio, np.float64))
                seen.append(int(stamp))
                if len(images) >= frames:
                    break
        if not images:
            raise BundleError(f"{bag}: no camera frame with a full proprio vector for preset {preset!r}")
        return images, np.stack(rows), np.asarray(seen, np.int64), f"bag {bag}"
    rng = np.random.default_rng(seed)
    images = [_texture(rng, side) for _ in range(frames)]
    proprio = mean + std * rng.normal(size=(frames, len(mean)))
    stamps = (np.arange(frames, dtype=np.int64) + 1) * 100_000_000  # 10 Hz camera
    return images, proprio, stamps, f"synthetic ({frames} textures, proprio around the run's normalisation)"


def export_bundle(
    run_dir: str | Path,
    out_dir: str | Path,
    *,
    caution: float | None = None,
    frames: int = 32,
    bag: str | Path | None = None,
    seed: int = 0,
) -> dict[str, Any]:
    """Write the bundle of ``run_dir`` into ``out_dir`` (replaced atomically) and return its parity.

    Args:
        run_dir: a trained run (``config.json`` + ``model.safetensors``).
        out_dir: the bundle directory (created; an existing bundle there is replaced).
        caution: the bundle's default regulator caution (None: the regulator's default).
        frames: camera frames of the parity check.
        bag: a recorded bag of the run's preset for the parity check (None: synthetic inputs).
        seed: of the synthetic inputs.

    Returns:
        The parity report (``parity.json``).
    """
    import torch

    from panos.data.online import OnlineSensors
    from panos.features.backbones import backbone_from_config
    from panos.model.predictor import SpeedPredictor
    from panos.runtime.controller import regulator_config

    run = Path(run_dir)
    predictor = SpeedPredictor.from_run(run)
    spec, data = predictor.spec, predictor.data
    side = int(OnlineSensors(data.preset).image_size)
    backbone = backbone_from_config(spec.backbone, device="cpu")
    model = predictor.head.model
    has_payload = data.payload_estimator is not None
    frame = None
    if has_payload:
        frame = PayloadFrame(
            bias=float(model.payload_bias.reshape(-1)[0]),
            w_lin=[float(v) for v in model.payload_w_lin.reshape(-1)],
            w_abs=[float(v) for v in model.payload_w_abs.reshape(-1)],
        )
    settings = spec.backbone.model_dump(mode="json")
    settings["key"] = backbone.key
    config = BundleConfig(
        source_run=str(run),
        preset=data.preset,
        robot=data.robot,
        proprio_features=list(data.proprio_features),
        proprio_units=list(data.proprio_units),
        image_size=side,
        n_tokens=data.n_tokens,
        token_dim=data.token_dim,
        backbone=settings,
        payload_estimator=data.payload_estimator,
        payload_frame=frame,
        trained_payloads_kg=list(data.trained_payloads_kg),
        regulator=regulator_config(caution),
        fall_price_s=_fall_price(spec),
    )
    target = Path(out_dir)
    if target.exists() and not is_bundle(target) and any(target.iterdir()):
        raise BundleError(f"{target}: exists and is not a bundle; give a new or empty directory")
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        image = torch.zeros(2, side, side, 3, dtype=torch.uint8)
        _export(_backbone_graph(backbone, side), (image,), tmp / BACKBONE_FILE, ["image"], ["tokens"])
        tokens = torch.zeros(2, data.n_tokens, data.token_dim)
        proprio = torch.zeros(2, len(data.proprio_features))
        payload = torch.zeros(2)
        _export(
            _head_graph(predictor.head, has_payload),
            (tokens, proprio, payload),
            tmp / HEAD_FILE,
            ["tokens", "proprio", "payload_kg"],
            ["speed", "confidence"],
        )
        (tmp / CONFIG_FILE).write_text(config.model_dump_json(indent=2), encoding="utf-8")
        report = _parity(predictor, backbone, tmp, config, frames, seed, Path(bag) if bag else None)
        (tmp / PARITY_FILE).write_text(json.dumps(report, indent=2), encoding="utf-8")
        _write_manifest(tmp, run)
        if target.exists():
            shutil.rmtree(target)
        os.replace(tmp, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return report


def _fall_price(spec: Any) -> float | None:
    """The run's price of a fall (s), where its training config names one."""
    for owner in (spec, getattr(spec, "variant", None), getattr(spec, "targets", None)):
        for name in ("fall_price_s", "price_of_fall_s", "fall_cost_s"):
            value = getattr(owner, name, None)
            if isinstance(value, int | float) and math.isfinite(value):
                return float(value)
    return None


def _parity(
    predictor: Any,
    backbone: Any,
    directory: Path,
    config: BundleConfig,
    frames: int,
    seed: int,
    bag: Path | None,
) -> dict[str, Any]:
    """Run the torch path and the bundle on the same frames; the largest differences."""
    from panos.data.online import OnlineSensors
    from panos.runtime.controller import feature_index

    sensors = OnlineSensors(config.preset)
    index = feature_index(config.proprio_features, sensors.feature_names, config.preset)
    model = predictor.head.model
    mean = np.zeros(len(sensors.feature_names))
    std = np.ones(len(sensors.feature_names))
    mean[index] = model.proprio_mean.numpy()
    std[index] = model.proprio_std.numpy()
    images, proprio_all, stamps, what = parity_inputs(
        config.preset, config.image_size, mean, std, frames, seed, bag
    )
    proprio = proprio_all[:, index]
    bundle = Bundle(directory, verify=False)  # the manifest is written after this check
    torch_window = predictor.payload_tracker()
    bundle_window = bundle.payload_tracker()
    d_speed = d_conf = d_payload = d_tokens = 0.0
    for image, p, stamp in zip(images, proprio, stamps, strict=True):
        want_tokens = predictor.encode_images(image)
        got_tokens = bundle.encode_images(image)
        d_tokens = max(d_tokens, float(np.abs(want_tokens - got_tokens).max()))
        x = p[None].astype(np.float32)
        want_m = None if torch_window is None else torch_window.update(int(stamp), p)
        got_m = None if bundle_window is None else bundle_window.update(int(stamp), p)
        for m_torch, m_bundle in ((want_m, got_m), (None, None)):  # windowed, then per-frame
            s_want, c_want = predictor.predict(want_tokens, x, payload_kg=m_torch)
            s_got, c_got = bundle.predict(got_tokens, x, payload_kg=m_bundle)
            d_speed = max(d_speed, float(np.abs(s_want - s_got).max()))
            d_conf = max(d_conf, float(np.abs(c_want - c_got).max()))
            if predictor.payload_estimate_kg is not None and bundle.payload_estimate_kg is not None:
                d_payload = max(d_payload, abs(predictor.payload_estimate_kg - bundle.payload_estimate_kg))
    return {
        "inputs": what,
        "frames": len(images),
        "max_abs_speed_mps": d_speed,
        "max_abs_payload_kg": d_payload,
        "max_abs_confidence": d_conf,
        "max_abs_tokens": d_tokens,
        "payload_estimator": config.payload_estimator is not None,
        "targets": {"max_abs_speed_mps": 1e-4, "max_abs_payload_kg": 1e-3},
        "passed": d_speed <= 1e-4 and d_payload <= 1e-3,
    }


def _write_manifest(directory: Path, run: Path) -> None:
    from importlib import metadata

    def version(name: str) -> str | None:
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return None

    files = {
        name: {"sha256": _sha256(directory / name), "bytes": (directory / name).stat().st_size}
        for name in BUNDLE_FILES
    }
    weights = run / "model.safetensors"
    manifest = {
        "format": BUNDLE_FORMAT,
        "files": files,
        "source": {
            "run": str(run),
            "weights_sha256": _sha256(weights) if weights.is_file() else None,
        },
        "exported_with": {
            "panos": version("panos"),
            "torch": version("torch"),
            "onnxruntime": version("onnxruntime"),
            "python": platform.python_version(),
        },
    }
    (directory / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2), encoding="utf-8")
