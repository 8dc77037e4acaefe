"""Torch → ONNX, the one path: the head alone (``model.onnx``), the head with its payload input and
the deployable bundle.

:func:`export_graph` writes every graph (atomically, dynamic batch, opset 17): the head of
:func:`export_onnx` (``panos export RUN --onnx FILE``, and the ``auto`` head's ``RUN_DIR/model.onnx``
on first use for a run without a payload estimator, :mod:`panos.runtime.factory`), the head with its
payload input of :func:`export_payload_head` (the ``auto`` head's ``RUN_DIR/head_payload.onnx`` for a
run with one; the graph is the bundle's ``head.onnx``) and the backbone and head of
:func:`export_bundle` (``panos export RUN --bundle DIR``, format in :mod:`panos.runtime.bundle`).
Parity is checked against torch through the loaders the runtime uses
(:class:`~panos.runtime.onnx_head.OnnxHead`, :class:`~panos.runtime.bundle.Bundle`). Needs the
training install (torch); nothing on the robot imports this module.
"""

from __future__ import annotations

import json
import math
import os
import platform
import shutil
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from panos.hazard.online import run_fall_cost
from panos.runtime.bundle import (
    BACKBONE_FILE,
    BUNDLE_FILES,
    BUNDLE_FORMAT,
    CONFIG_FILE,
    HEAD_FILE,
    MANIFEST_FILE,
    PARITY_FILE,
    Bundle,
    BundleConfig,
    BundleError,
    is_bundle,
    sha256,
)
from panos.runtime.controller import feature_index
from panos.runtime.onnx_head import HEAD_INPUTS, HEAD_OUTPUTS, PAYLOAD_INPUT, OnnxHead, PayloadFrame
from panos.runtime.regulator import regulator_config


def export_graph(
    module: Any,
    args: tuple[Any, ...],
    path: str | Path,
    inputs: Sequence[str],
    outputs: Sequence[str],
    opset: int = 17,
) -> Path:
    """``module`` as an ONNX graph at ``path`` (dynamic batch on every input and output), written
    atomically: readers never see a half-written graph, and a failed export leaves nothing behind."""
    import torch

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the legacy exporter's deprecation notice
            torch.onnx.export(
                module,
                args,
                str(tmp),
                input_names=list(inputs),
                output_names=list(outputs),
                dynamic_axes={name: {0: "batch"} for name in (*inputs, *outputs)},
                opset_version=opset,
                dynamo=False,
            )
        os.replace(tmp, target)
    finally:
        tmp.unlink(missing_ok=True)
    return target


def export_onnx(run_dir: str | Path, out_path: str | Path, opset: int = 17, samples: int = 16) -> float:
    """Write the run's head alone as ONNX (``panos export RUN --onnx``, and the ``auto`` head's
    ``model.onnx``) and return the max |torch − onnxruntime| difference of its outputs.

    Inputs ``tokens`` (B, n_v, d_v) float32 and ``proprio`` (B, d_P) float32 (raw: normalisation is in
    the graph); outputs ``speed`` (B,) m/s ≥ 0 and ``confidence`` (B,).
    """
    import torch

    from panos.model.base import InferenceHead
    from panos.model.predictor import load_model, load_spec

    _, data = load_spec(run_dir)
    head = InferenceHead(load_model(run_dir)).eval()
    tokens = torch.zeros(2, data.n_tokens, data.token_dim)
    proprio = torch.zeros(2, len(data.proprio_features))
    export_graph(head, (tokens, proprio), out_path, HEAD_INPUTS, HEAD_OUTPUTS, opset)
    return head_parity(head, out_path, data.n_tokens, data.token_dim, samples)


def head_parity(head: Any, onnx_path: str | Path, n_tokens: int, token_dim: int, samples: int = 16) -> float:
    """Max absolute difference of both outputs between the torch head and :class:`OnnxHead` on
    random inputs around the head's normalisation."""
    import torch

    tokens, proprio = _random_inputs(head.model, n_tokens, token_dim, samples, np.random.default_rng(0))
    got = OnnxHead(onnx_path).predict(tokens, proprio)
    with torch.no_grad():
        want = head(torch.from_numpy(tokens), torch.from_numpy(proprio))
    return float(max(np.abs(g - w.numpy().reshape(-1)).max() for g, w in zip(got, want, strict=True)))


def _random_inputs(
    model: Any, n_tokens: int, token_dim: int, samples: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """float32 tokens (samples, n_tokens, token_dim) and raw proprio (samples, d_P) drawn around a
    head's normalisation (the parity checks' inputs)."""
    mean, std = model.token_mean.numpy(), model.token_std.numpy()
    pmean, pstd = model.proprio_mean.numpy(), model.proprio_std.numpy()
    tokens = (mean + std * rng.normal(size=(samples, n_tokens, token_dim))).astype(np.float32)
    proprio = (pmean + pstd * rng.normal(size=(samples, len(pmean)))).astype(np.float32)
    return tokens, proprio


def payload_frame(model: Any) -> PayloadFrame | None:
    """The per-frame payload estimator of a head (``SpeedModel.estimate_payload``'s weights) for
    :class:`OnnxHead` (None: the head has none)."""
    if not model.dims.payload:
        return None
    return PayloadFrame(
        bias=float(model.payload_bias.reshape(-1)[0]),
        w_lin=[float(v) for v in model.payload_w_lin.reshape(-1)],
        w_abs=[float(v) for v in model.payload_w_abs.reshape(-1)],
    )


def export_head_graph(predictor: Any, out_path: str | Path, opset: int = 17) -> Path:
    """Write the head with its payload input: ``tokens``, raw ``proprio`` and ``payload_kg`` (B,)
    → ``speed``, ``confidence`` (the bundle's ``head.onnx``, the ``auto`` head's
    ``head_payload.onnx``). A head without a payload estimator ignores the payload input."""
    import torch

    data = predictor.data
    tokens = torch.zeros(2, data.n_tokens, data.token_dim)
    proprio = torch.zeros(2, len(data.proprio_features))
    payload = torch.zeros(2)
    return export_graph(
        _head_graph(predictor.head, predictor.has_payload_estimator),
        (tokens, proprio, payload),
        out_path,
        [*HEAD_INPUTS, PAYLOAD_INPUT],
        HEAD_OUTPUTS,
        opset,
    )


def export_payload_head(predictor: Any, out_path: str | Path, opset: int = 17, samples: int = 16) -> float:
    """Write a loaded run's (``SpeedPredictor``) head with its payload input
    (:func:`export_head_graph`) and return the max |torch − onnxruntime| difference of
    :func:`payload_head_parity`."""
    export_head_graph(predictor, out_path, opset)
    return payload_head_parity(predictor, out_path, samples)


def payload_head_parity(predictor: Any, onnx_path: str | Path, samples: int = 16) -> float:
    """Max absolute difference of speed, confidence and the payload estimate they report between
    ``SpeedPredictor.predict`` and :class:`OnnxHead` on the head with its payload input.

    Random tokens and proprio around the head's normalisation; each batch once with random windowed
    payloads and once without (the per-frame estimate), then one sample at a time with a scalar
    payload, as the controller calls it.
    """
    rng = np.random.default_rng(0)
    model = predictor.head.model
    n_tokens, token_dim = predictor.token_shape
    tokens, proprio = _random_inputs(model, n_tokens, token_dim, samples, rng)
    # loads around those trained on, beyond them too (the estimate extrapolates)
    top = max([*predictor.trained_payloads_kg, 5.0])
    payloads = rng.uniform(-0.5 * top, 2.0 * top, samples).astype(np.float32)
    head = OnnxHead(onnx_path, payload_frame=payload_frame(model))
    cases: list[tuple[np.ndarray, np.ndarray, np.ndarray | float | None]] = [
        (tokens, proprio, payloads),
        (tokens, proprio, None),
    ]
    cases += [(tokens[i], proprio[i], float(payloads[i])) for i in range(min(samples, 4))]
    diffs: list[float] = []
    for t, p, m in cases:
        want = predictor.predict(t, p, payload_kg=m)
        got = head.predict(t, p, payload_kg=m)
        diffs += [float(np.abs(g - w).max()) for g, w in zip(got, want, strict=True)]
        kg_want, kg_got = predictor.payload_estimate_kg, head.payload_estimate_kg
        if (kg_want is None) != (kg_got is None):
            return math.inf  # one reports an estimate, the other not: not the same head
        if kg_want is not None and kg_got is not None:
            diffs.append(abs(kg_want - kg_got))
    return float(np.max(diffs))  # NaN stays NaN (fails every ``<=`` check), unlike max()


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

    run = Path(run_dir)
    predictor = SpeedPredictor.from_run(run)
    spec, data = predictor.spec, predictor.data
    side = int(OnlineSensors(data.preset).image_size)
    backbone = backbone_from_config(spec.backbone, device="cpu")
    frame = payload_frame(predictor.head.model) if data.payload_estimator is not None else None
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
        fall_price_s=run_fall_cost(run),
    )
    target = Path(out_dir)
    if target.exists() and not is_bundle(target) and any(target.iterdir()):
        raise BundleError(f"{target}: exists and is not a bundle; give a new or empty directory")
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        image = torch.zeros(2, side, side, 3, dtype=torch.uint8)
        export_graph(_backbone_graph(backbone, side), (image,), tmp / BACKBONE_FILE, ["image"], ["tokens"])
        export_head_graph(predictor, tmp / HEAD_FILE)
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
        name: {"sha256": sha256(directory / name), "bytes": (directory / name).stat().st_size}
        for name in BUNDLE_FILES
    }
    weights = run / "model.safetensors"
    manifest = {
        "format": BUNDLE_FORMAT,
        "files": files,
        "source": {
            "run": str(run),
            "weights_sha256": sha256(weights) if weights.is_file() else None,
        },
        "exported_with": {
            "panos": version("panos"),
            "torch": version("torch"),
            "onnxruntime": version("onnxruntime"),
            "python": platform.python_version(),
        },
    }
    (directory / MANIFEST_FILE).write_text(json.dumps(manifest, indent=2), encoding="utf-8")
