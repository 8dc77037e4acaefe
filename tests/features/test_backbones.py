"""Backbones and the resumable token cache (tiny random DINOv2, never a download)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
import typer
from tests.train.synthetic import make_synthetic_dataset, terrain_image
from typer.testing import CliRunner

from panos.features import cli as features_cli
from panos.features.backbones import load_backbone
from panos.features.cache import extract_tokens, load_tokens, read_meta


@pytest.fixture(scope="module")
def tiny_dinov2(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from transformers import Dinov2Config, Dinov2Model

    torch.manual_seed(0)
    config = Dinov2Config(
        hidden_size=32,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=64,
        patch_size=14,
        image_size=56,
    )
    path = tmp_path_factory.mktemp("dinov2")
    Dinov2Model(config).save_pretrained(path)
    return path


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_synthetic_dataset(
        tmp_path_factory.mktemp("ds") / "d", payloads_kg=(0.0,), bags_per_payload=2, sequences_per_bag=12
    )


def test_patchstats_shape_and_texture() -> None:
    rng = np.random.default_rng(0)
    backbone = load_backbone("patchstats", image_size=32, grid=4)
    images = np.stack([terrain_image(t, 32, rng) for t in ("concrete", "gravel")])
    tokens = backbone.encode(images)
    assert tokens.shape == (2, backbone.n_tokens, backbone.dim) == (2, 16, 12)
    assert tokens.dtype == np.float32
    gradient_energy = tokens[:, :, 7].mean(axis=1)  # mean |∂x|
    assert gradient_energy[1] > 5 * gradient_energy[0]  # gravel is far more textured than concrete
    np.testing.assert_array_equal(tokens, backbone.encode(images))


def test_dinov2_loads_from_directory_and_drops_cls(tiny_dinov2: Path) -> None:
    from transformers import Dinov2Model

    backbone = load_backbone("dinov2", model_path=str(tiny_dinov2), image_size=60, token_pool=1)
    assert backbone.image_size == 56  # rounded down to a multiple of the patch size
    assert (backbone.n_tokens, backbone.dim) == (16, 32)
    images = np.random.default_rng(0).integers(0, 255, (2, 40, 40, 3), dtype=np.uint8)
    tokens = backbone.encode(images)
    assert tokens.shape == (2, 16, 32)
    reference = Dinov2Model.from_pretrained(tiny_dinov2).eval()
    x = torch.nn.functional.interpolate(
        torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255,
        size=(56, 56),
        mode="bilinear",
        antialias=True,
        align_corners=False,
    )
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    with torch.no_grad():
        want = reference(pixel_values=(x - mean) / std).last_hidden_state[:, 1:]
    np.testing.assert_allclose(tokens, want.numpy(), atol=1e-5)
    assert backbone.key.startswith("dinov2-") and backbone.key.endswith("-s56")


def test_dinov2_token_pool_averages_the_patch_grid(tiny_dinov2: Path) -> None:
    full = load_backbone("dinov2", model_path=str(tiny_dinov2), image_size=56, token_pool=1)
    pooled = load_backbone("dinov2", model_path=str(tiny_dinov2), image_size=56, token_pool=2)
    assert (full.n_tokens, pooled.n_tokens) == (16, 4)
    assert pooled.key != full.key  # pooled tokens get their own cache
    images = np.random.default_rng(1).integers(0, 255, (2, 56, 56, 3), dtype=np.uint8)
    grid = full.encode(images).reshape(2, 4, 4, 32)  # row-major 4 × 4 patch grid
    want = grid.reshape(2, 2, 2, 2, 2, 32).mean(axis=(2, 4)).reshape(2, 4, 32)
    np.testing.assert_allclose(pooled.encode(images), want, atol=1e-5)


def test_dinov2_needs_model_path() -> None:
    with pytest.raises(ValueError, match="model-path"):
        load_backbone("dinov2")
    with pytest.raises(ValueError, match="unknown backbone"):
        load_backbone("resnet")


def test_cache_resumes_and_is_reused(tiny_dinov2: Path, dataset: Path) -> None:
    backbone = load_backbone("dinov2", model_path=str(tiny_dinov2), image_size=56)
    meta = extract_tokens(dataset, backbone, batch_size=5, max_rows=10)  # a "killed" run
    assert not meta.complete and meta.rows_done == 10
    with pytest.raises(RuntimeError, match="10/24"):
        load_tokens(dataset, backbone.key)
    seen: list[int] = []
    meta = extract_tokens(dataset, backbone, batch_size=5, progress=lambda done, total: seen.append(done))
    assert meta.complete and seen[0] == 10 and seen[-1] == 24
    tokens = np.asarray(load_tokens(dataset, backbone.key), np.float32)
    images = np.stack([dataset_image(dataset, i) for i in range(24)])
    np.testing.assert_allclose(tokens, backbone.encode(images), atol=2e-2, rtol=1e-2)  # float16 cache
    stamp = (dataset / "tokens" / backbone.key / "tokens.npy").stat().st_mtime_ns
    extract_tokens(dataset, backbone)  # finished: reused, not rewritten
    assert (dataset / "tokens" / backbone.key / "tokens.npy").stat().st_mtime_ns == stamp


def dataset_image(root: Path, index: int) -> np.ndarray:
    from panos.data.store import Dataset

    data = Dataset(root)
    for rows, blobs in data.iter_images(64):
        if index in rows:
            return data.decode_image(blobs[int(np.flatnonzero(rows == index)[0])])
    raise IndexError(index)


def test_features_cli(tiny_dinov2: Path, dataset: Path) -> None:
    app = typer.Typer()
    features_cli.register(app)
    app.command("noop")(lambda: None)  # a second command keeps `features` a sub-command
    result = CliRunner().invoke(
        app,
        [
            "features",
            str(dataset),
            "--backbone",
            "dinov2",
            "--model-path",
            str(tiny_dinov2),
            "--image-size",
            "56",  # 2 × 2 cells of 2 × 2 patches with the default token pooling
            "--batch-size",
            "8",
        ],
    )
    assert result.exit_code == 0, result.output
    key = load_backbone("dinov2", model_path=str(tiny_dinov2), image_size=56).key
    meta = read_meta(dataset, key)
    assert meta is not None and meta.complete and (meta.n_tokens, meta.dim) == (4, 32)
