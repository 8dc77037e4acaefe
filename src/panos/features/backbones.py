"""Visual backbones that turn camera frames into the tokens ``F_visual ∈ R^{n_v×d_v}`` (docs/model.md).

Two backbones sit behind one small interface (:class:`Backbone`):

* ``patchstats`` — the offline default. No weights, no download: every image is cut into a
  ``grid × grid`` array of patches and each patch is described by colour and texture statistics
  (mean/std of RGB, grey-level contrast, gradient energy along x and y, Laplacian energy, colour
  saturation). Terrain classes that matter for walking (smooth concrete, grass, gravel, pebbles)
  differ exactly in those statistics, so the demo learns on a fresh machine.
* ``dinov2`` — the paper's frozen DINOv2 through ``transformers.Dinov2Model``, patch tokens with the
  CLS token dropped, images resized to a multiple of the patch size and normalised with the
  ImageNet mean/std that DINOv2's image processor uses.

Every backbone has a :attr:`Backbone.key` that names the backbone, its weights and the image
settings; the token cache is keyed by it so that tokens of different backbones never mix.
"""

from __future__ import annotations

import hashlib
import json
from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

BackboneName = Literal["patchstats", "dinov2"]

#: ImageNet statistics, the normalisation of DINOv2's ``BitImageProcessor``.
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

#: Number of statistics ``patchstats`` computes per patch (see :func:`patch_statistics`).
PATCHSTATS_DIM = 12


class BackboneConfig(BaseModel):
    """Which backbone produces the visual tokens, and with which image settings."""

    model_config = ConfigDict(extra="forbid")

    name: BackboneName = "patchstats"
    """``patchstats`` (offline default) or ``dinov2``."""
    model_path: str | None = None
    """DINOv2 weights: a local directory saved with ``save_pretrained`` or a hub name."""
    image_size: int = 224
    """Images are resized to this square size (rounded down to a multiple of the patch size)."""
    grid: int = 8
    """``patchstats`` only: patches per side, so ``n_v = grid²``."""
    token_pool: int = Field(default=2, ge=1)
    """``dinov2`` only: average-pool the patch-token grid by this factor per side (2: ViT-S/14 at
    224 px gives 8 × 8 = 64 tokens instead of 16 × 16). The head's attention and the token cache
    cost scale with ``n_v``; terrain ahead is coarse, so 28 px cells lose little."""
    device: str = "cpu"
    """Device used to extract tokens (``cpu`` or ``cuda``)."""
    batch_size: int = 32
    """Images per forward pass while extracting tokens."""


class Backbone(ABC):
    """A frozen image encoder: uint8 images in, float32 tokens out."""

    name: str
    """Backbone family (``patchstats`` or ``dinov2``)."""
    image_size: int
    """Square size the images are resized to before encoding."""

    @property
    @abstractmethod
    def key(self) -> str:
        """Cache key: backbone name + weights id + image settings (safe as a directory name)."""

    @property
    @abstractmethod
    def n_tokens(self) -> int:
        """Number of visual tokens ``n_v`` per image."""

    @property
    @abstractmethod
    def dim(self) -> int:
        """Token width ``d_v``."""

    @abstractmethod
    def encode(self, images: np.ndarray) -> np.ndarray:
        """Encode uint8 images (B, H, W, 3) to float32 tokens (B, n_v, d_v)."""


def _resize_batch(images: np.ndarray, size: tuple[int, int]) -> torch.Tensor:
    """uint8 (B, H, W, 3) -> float32 (B, 3, h, w) in [0, 1], bilinear with antialiasing."""
    frames = np.asarray(images, dtype=np.uint8)
    if not frames.flags.writeable:  # decoded frames can be read-only views; torch needs to own them
        frames = frames.copy()
    x = torch.from_numpy(np.ascontiguousarray(frames)).permute(0, 3, 1, 2).float().div_(255.0)
    if tuple(x.shape[-2:]) != size:
        x = torch.nn.functional.interpolate(
            x, size=size, mode="bilinear", antialias=True, align_corners=False
        )
    return x


def patch_statistics(x: torch.Tensor, grid: int) -> torch.Tensor:
    """Colour and texture statistics of a ``grid × grid`` patch array.

    Args:
        x: images (B, 3, S, S) in [0, 1], ``S`` a multiple of ``grid``.
        grid: patches per side.

    Returns:
        (B, grid², 12): mean R, G, B; std R, G, B; grey std (local contrast); mean |∂x|, mean |∂y|
        (gradient energy, the scale of surface texture); mean |Laplacian| (fine roughness); mean
        saturation; grey range within the patch. Values are scaled to roughly unit range so that
        the model's token normalisation starts from sensible numbers.
    """
    b, _, s, _ = x.shape
    p = s // grid
    grey = (0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2]).unsqueeze(1)
    gx = torch.zeros_like(grey)
    gy = torch.zeros_like(grey)
    gx[..., :, 1:] = (grey[..., :, 1:] - grey[..., :, :-1]).abs()
    gy[..., 1:, :] = (grey[..., 1:, :] - grey[..., :-1, :]).abs()
    lap = torch.nn.functional.conv2d(
        torch.nn.functional.pad(grey, (1, 1, 1, 1), mode="replicate"),
        torch.tensor([[[[0.0, 1.0, 0.0], [1.0, -4.0, 1.0], [0.0, 1.0, 0.0]]]]),
    ).abs()
    sat = x.amax(dim=1, keepdim=True) - x.amin(dim=1, keepdim=True)

    def pool_mean(t: torch.Tensor) -> torch.Tensor:
        return torch.nn.functional.avg_pool2d(t, p)

    mean_rgb = pool_mean(x)
    std_rgb = (pool_mean(x * x) - mean_rgb**2).clamp_min(0.0).sqrt()
    grey_mean = pool_mean(grey)
    grey_std = (pool_mean(grey * grey) - grey_mean**2).clamp_min(0.0).sqrt()
    grey_range = torch.nn.functional.max_pool2d(grey, p) + torch.nn.functional.max_pool2d(-grey, p)
    feats = torch.cat(
        [
            mean_rgb,
            4.0 * std_rgb,
            4.0 * grey_std,
            8.0 * pool_mean(gx),
            8.0 * pool_mean(gy),
            4.0 * pool_mean(lap),
            pool_mean(sat),
            grey_range,
        ],
        dim=1,
    )  # (B, 12, grid, grid)
    return feats.flatten(2).transpose(1, 2).contiguous().reshape(b, grid * grid, PATCHSTATS_DIM)


class PatchStatsBackbone(Backbone):
    """Offline default backbone: per-patch colour/texture statistics, no weights."""

    name = "patchstats"

    def __init__(self, image_size: int = 224, grid: int = 8) -> None:
        if grid < 1 or image_size < grid:
            raise ValueError(f"patchstats: need image_size >= grid >= 1 (got {image_size}, {grid})")
        self.grid = grid
        self.image_size = (image_size // grid) * grid

    @property
    def key(self) -> str:
        return f"patchstats-v1-g{self.grid}-s{self.image_size}"

    @property
    def n_tokens(self) -> int:
        return self.grid * self.grid

    @property
    def dim(self) -> int:
        return PATCHSTATS_DIM

    @torch.inference_mode()
    def encode(self, images: np.ndarray) -> np.ndarray:
        x = _resize_batch(images, (self.image_size, self.image_size))
        return patch_statistics(x, self.grid).numpy().astype(np.float32, copy=False)


class Dinov2Backbone(Backbone):
    """Frozen DINOv2 (``transformers.Dinov2Model``): patch tokens of the last layer, CLS dropped.

    Args:
        model: a loaded ``Dinov2Model`` (eval mode, frozen here).
        weights_id: short id of the weights, part of the cache key.
        image_size: requested square size; rounded down to a multiple of the patch size (times
            ``token_pool``, so the patch grid pools evenly).
        device: torch device for the forward pass.
        token_pool: average-pool the patch-token grid by this factor per side.
    """

    name = "dinov2"

    def __init__(
        self,
        model: torch.nn.Module,
        weights_id: str,
        image_size: int,
        device: str = "cpu",
        token_pool: int = 1,
    ) -> None:
        self.model = model.eval().requires_grad_(False).to(device)
        self.device = torch.device(device)
        config: Any = model.config
        self.patch_size = int(config.patch_size)
        self._dim = int(config.hidden_size)
        if token_pool < 1:
            raise ValueError(f"dinov2: token_pool must be >= 1, got {token_pool}")
        self.token_pool = token_pool
        cell = self.patch_size * token_pool
        self.image_size = max(cell, (image_size // cell) * cell)
        self.weights_id = weights_id
        self._mean = torch.tensor(IMAGENET_MEAN, device=self.device).view(1, 3, 1, 1)
        self._std = torch.tensor(IMAGENET_STD, device=self.device).view(1, 3, 1, 1)

    @property
    def key(self) -> str:
        pooled = f"-p{self.token_pool}" if self.token_pool > 1 else ""
        return f"dinov2-{self.weights_id}-s{self.image_size}{pooled}"

    @property
    def n_tokens(self) -> int:
        return (self.image_size // (self.patch_size * self.token_pool)) ** 2

    @property
    def dim(self) -> int:
        return self._dim

    @torch.inference_mode()
    def encode(self, images: np.ndarray) -> np.ndarray:
        x = _resize_batch(images, (self.image_size, self.image_size)).to(self.device)
        x = (x - self._mean) / self._std
        out = self.model(pixel_values=x).last_hidden_state  # (B, 1 + n_patches, d_v); token 0 is CLS
        patches = out[:, 1:].float()
        if self.token_pool > 1:
            side = self.image_size // self.patch_size
            grid = patches.transpose(1, 2).reshape(len(patches), self._dim, side, side)
            grid = torch.nn.functional.avg_pool2d(grid, self.token_pool)
            patches = grid.flatten(2).transpose(1, 2)
        return patches.cpu().numpy()


def _weights_id(model_path: str, config_dict: dict[str, object]) -> str:
    """Short stable id of a DINOv2 checkpoint: its name, config and (when local) weight files."""
    # Path- and version-dependent entries would give one checkpoint several ids.
    stable = {k: v for k, v in config_dict.items() if not k.startswith("_") and k != "transformers_version"}
    digest = hashlib.sha1(json.dumps(stable, sort_keys=True, default=str).encode())
    path = Path(model_path)
    if path.is_dir():
        # Size and the first MiB of each weight file tell checkpoints apart without hashing GBs.
        for weights in sorted(path.glob("*.safetensors")) + sorted(path.glob("*.bin")):
            digest.update(weights.name.encode() + str(weights.stat().st_size).encode())
            with weights.open("rb") as handle:
                digest.update(handle.read(1 << 20))
    else:
        digest.update(model_path.encode())
    stem = "".join(c if c.isalnum() else "_" for c in path.name or model_path)[:24]
    return f"{stem}-{digest.hexdigest()[:8]}"


def load_backbone(
    name: str,
    model_path: str | None = None,
    device: str = "cpu",
    image_size: int = 224,
    grid: int = 8,
    token_pool: int = 2,
) -> Backbone:
    """Build a backbone by name.

    Args:
        name: ``patchstats`` or ``dinov2``.
        model_path: for ``dinov2``, a local directory (``save_pretrained``) or a hub name
            (downloaded by ``transformers`` only when the hub is reachable and allowed).
        device: torch device for the forward pass.
        image_size: square size the images are resized to.
        grid: ``patchstats`` patches per side.
        token_pool: ``dinov2`` patch-grid pooling per side (see :class:`BackboneConfig`).

    Returns:
        The backbone, ready to :meth:`Backbone.encode`.

    Raises:
        ValueError: unknown name, or ``dinov2`` without ``model_path``.
    """
    match name:
        case "patchstats":
            return PatchStatsBackbone(image_size=image_size, grid=grid)
        case "dinov2":
            if not model_path:
                raise ValueError(
                    "backbone 'dinov2' needs --model-path: a directory saved with save_pretrained "
                    "or a hub name such as facebook/dinov2-small"
                )
            from transformers import Dinov2Model

            model = Dinov2Model.from_pretrained(model_path)
            weights = _weights_id(model_path, model.config.to_dict())
            return Dinov2Backbone(model, weights, image_size, device, token_pool=token_pool)
        case _:
            raise ValueError(f"unknown backbone {name!r}; choose 'patchstats' or 'dinov2'")


def backbone_from_config(config: BackboneConfig, device: str | None = None) -> Backbone:
    """:func:`load_backbone` from a :class:`BackboneConfig`."""
    return load_backbone(
        config.name,
        model_path=config.model_path,
        device=device or config.device,
        image_size=config.image_size,
        grid=config.grid,
        token_pool=config.token_pool,
    )
