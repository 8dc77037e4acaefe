"""Model benchmarks: head latency at batch 1, training throughput on cached tokens, backbone speed.

Run ``python -m benchmarks.model [--device cuda] [--threads N] [--quick]``; prints a summary and
writes ``benchmarks/results/model.json``. Nothing is downloaded: DINOv2 is a randomly initialised
ViT-S/14 (the speed of a network does not depend on its weights).

Targets (docs/model.md, "Speed"): head p99 ≤ 1 ms at batch 1 on CPU; one epoch over 14k cached
sequences in ≤ 10 s on 2 cores.
"""

from __future__ import annotations

import argparse
import io
import platform
import time
import warnings
from pathlib import Path

import numpy as np
import torch

from panos.config import atomic_write_json
from panos.features.backbones import Dinov2Backbone, PatchStatsBackbone
from panos.model.base import InferenceHead, ModelDims
from panos.model.configuration import variant_config
from panos.model.factory import make_model
from panos.model.losses import DefaultLoss, DefaultLossConfig
from panos.train.data import TokenStore
from panos.train.loop import TrainModule

RESULTS = Path(__file__).parent / "results" / "model.json"
#: Token shapes: the offline default at 224 px (8×8 grid), DINOv2 ViT-S/14 at 224 px with the
#: default 2×2 token pooling (8×8 tokens), and unpooled (16×16 tokens).
SHAPES = {"patchstats": (64, 12), "dinov2_vits14": (64, 384), "dinov2_vits14_unpooled": (256, 384)}
PROPRIO_DIM = 56  # Go2: 12 joints × (pos, vel, effort) + 4 feet × (pos xyz, slip distance, slip speed)


def _percentiles(samples: list[float]) -> dict[str, float]:
    ms = np.asarray(samples) * 1e3
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)), "n": len(ms)}


def head_latency(n_tokens: int, dim: int, device: str, iters: int) -> dict[str, object]:
    """Batch-1 latency of the exported head, torch (inference mode) and onnxruntime (CPU)."""
    torch.manual_seed(0)
    head = InferenceHead(make_model(variant_config("panos"), ModelDims(n_tokens, dim, PROPRIO_DIM))).eval()
    head = head.to(device)
    tokens = np.random.default_rng(0).normal(size=(1, n_tokens, dim)).astype(np.float32)
    proprio = np.random.default_rng(1).normal(size=(1, PROPRIO_DIM)).astype(np.float32)
    samples = []
    with torch.inference_mode():
        for i in range(iters + 50):
            t0 = time.perf_counter()
            speed, _ = head(torch.from_numpy(tokens).to(device), torch.from_numpy(proprio).to(device))
            float(speed[0])  # includes the device → host copy the regulator needs
            if i >= 50:
                samples.append(time.perf_counter() - t0)
    out: dict[str, object] = {"torch": _percentiles(samples)}
    import onnxruntime as ort

    sink = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            head.cpu(),
            (torch.from_numpy(tokens), torch.from_numpy(proprio)),
            sink,
            input_names=["tokens", "proprio"],
            output_names=["speed", "confidence"],
            dynamic_axes={"tokens": {0: "b"}, "proprio": {0: "b"}},
            dynamo=False,
        )
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    session = ort.InferenceSession(sink.getvalue(), options, providers=["CPUExecutionProvider"])
    feed = {"tokens": tokens, "proprio": proprio}
    samples = []
    for i in range(iters + 50):
        t0 = time.perf_counter()
        session.run(["speed"], feed)
        if i >= 50:
            samples.append(time.perf_counter() - t0)
    out["onnxruntime_cpu"] = _percentiles(samples)
    return out


def train_throughput(n_tokens: int, dim: int, device: str, sequences: int, batch: int) -> dict[str, float]:
    """Seconds for one training epoch (default loss) over ``sequences`` cached float16 tokens."""
    rng = np.random.default_rng(0)
    store = TokenStore([rng.normal(size=(sequences, n_tokens, dim)).astype(np.float16)], max_ram_gb=64)
    torch.manual_seed(0)
    model = make_model(variant_config("panos"), ModelDims(n_tokens, dim, PROPRIO_DIM))
    module = TrainModule(model, DefaultLoss(DefaultLossConfig())).to(device)
    optimizer = torch.optim.AdamW(module.parameters(), lr=1e-3)
    columns = {
        "proprio": torch.randn(sequences, PROPRIO_DIM),
        **{k: torch.rand(sequences) for k in ("v_applied", "slip", "target", "weight", "confidence_target")},
    }
    order = rng.permutation(sequences)
    dev = torch.device(device)

    def epoch() -> float:
        t0 = time.perf_counter()
        for lo in range(0, sequences, batch):
            rows = order[lo : lo + batch]
            index = torch.from_numpy(rows)
            b = {k: v[index].to(dev) for k, v in columns.items()}
            b["tokens"] = store.get(rows).to(dev)
            loss = module(b).total
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(module.parameters(), 1.0)
            optimizer.step()
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        return time.perf_counter() - t0

    epoch()  # warm-up (allocator, kernels)
    seconds = epoch()
    return {
        "sequences": sequences,
        "batch": batch,
        "epoch_s": seconds,
        "sequences_per_s": sequences / seconds,
    }


def backbone_throughput(device: str, images: int) -> dict[str, dict[str, float]]:
    """Milliseconds per 224 px image for each backbone (batch 8)."""
    from transformers import Dinov2Config, Dinov2Model

    torch.manual_seed(0)
    vits14 = Dinov2Config(
        hidden_size=384,
        num_hidden_layers=12,
        num_attention_heads=6,
        intermediate_size=1536,
        patch_size=14,
        image_size=518,
    )
    backbones = {
        "patchstats": PatchStatsBackbone(image_size=224, grid=8),
        "dinov2_vits14_random": Dinov2Backbone(Dinov2Model(vits14), "random", 224, device, token_pool=2),
    }
    batch = np.random.default_rng(0).integers(0, 255, (8, 224, 224, 3), dtype=np.uint8)
    out = {}
    for name, backbone in backbones.items():
        backbone.encode(batch)  # warm-up
        t0 = time.perf_counter()
        done = 0
        while done < images:
            backbone.encode(batch)
            done += len(batch)
        seconds = time.perf_counter() - t0
        out[name] = {
            "ms_per_image": 1e3 * seconds / done,
            "images": done,
            "n_tokens": backbone.n_tokens,
            "dim": backbone.dim,
        }
    return out


def main() -> None:
    """Run every benchmark and write the results."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="fewer iterations (smoke run)")
    parser.add_argument("--out", type=Path, default=RESULTS)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    iters = 300 if args.quick else 2000
    results: dict[str, object] = {
        "device": args.device,
        "threads": args.threads,
        "torch": torch.__version__,
        "machine": platform.processor() or platform.machine(),
        "proprio_dim": PROPRIO_DIM,
        "head_latency_batch1": {},
        "train_epoch": {},
    }
    for name, (n, d) in SHAPES.items():
        results["head_latency_batch1"][name] = head_latency(n, d, args.device, iters)  # type: ignore[index]
        print(name, "head latency", results["head_latency_batch1"][name])  # type: ignore[index]
    for name, (n, d) in SHAPES.items():
        results["train_epoch"][name] = train_throughput(n, d, args.device, 14_000, 256)  # type: ignore[index]
        print(name, "train epoch", results["train_epoch"][name])  # type: ignore[index]
    results["backbone"] = backbone_throughput(args.device, 16 if args.quick else 48)
    print("backbone", results["backbone"])
    atomic_write_json(args.out, results)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
