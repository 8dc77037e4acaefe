"""Export a trained head (normalisation + encoder + attention + MLP) to ONNX and check parity."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import torch

from panos.model.base import InferenceHead
from panos.model.predictor import load_model, load_spec

ONNX_INPUTS = ("tokens", "proprio")
ONNX_OUTPUTS = ("speed", "confidence")


def export_onnx(run_dir: str | Path, out_path: str | Path, opset: int = 17, samples: int = 16) -> float:
    """Write the run's head as ONNX (dynamic batch) and return the max |torch − onnxruntime| difference.

    Inputs ``tokens`` (B, n_v, d_v) float32 and ``proprio`` (B, d_P) float32 (raw: normalisation is in
    the graph); outputs ``speed`` (B,) m/s ≥ 0 and ``confidence`` (B,).
    """
    _, data = load_spec(run_dir)
    head = InferenceHead(load_model(run_dir)).eval()
    tokens = torch.zeros(2, data.n_tokens, data.token_dim)
    proprio = torch.zeros(2, len(data.proprio_features))
    target = Path(out_path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the legacy exporter's deprecation notice
            torch.onnx.export(
                head,
                (tokens, proprio),
                str(tmp),
                input_names=list(ONNX_INPUTS),
                output_names=list(ONNX_OUTPUTS),
                dynamic_axes={name: {0: "batch"} for name in (*ONNX_INPUTS, *ONNX_OUTPUTS)},
                opset_version=opset,
                dynamo=False,
            )
        os.replace(tmp, target)  # readers never see a half-written model
    finally:
        tmp.unlink(missing_ok=True)  # a failed export leaves nothing behind
    return onnx_parity(head, out_path, data.n_tokens, data.token_dim, len(data.proprio_features), samples)


def onnx_parity(
    head: InferenceHead,
    onnx_path: str | Path,
    n_tokens: int,
    token_dim: int,
    proprio_dim: int,
    samples: int = 16,
) -> float:
    """Max absolute difference of both outputs between torch and onnxruntime on random inputs."""
    import onnxruntime as ort

    rng = np.random.default_rng(0)
    mean = head.model.token_mean.numpy()
    std = head.model.token_std.numpy()
    pmean = head.model.proprio_mean.numpy()
    pstd = head.model.proprio_std.numpy()
    tokens = (mean + std * rng.normal(size=(samples, n_tokens, token_dim))).astype(np.float32)
    proprio = (pmean + pstd * rng.normal(size=(samples, proprio_dim))).astype(np.float32)
    session = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    got = session.run(list(ONNX_OUTPUTS), {"tokens": tokens, "proprio": proprio})
    with torch.no_grad():
        want = head(torch.from_numpy(tokens), torch.from_numpy(proprio))
    return float(max(np.abs(g - w.numpy()).max() for g, w in zip(got, want, strict=True)))
