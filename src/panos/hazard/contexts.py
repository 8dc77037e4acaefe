"""Visual contexts: the standardised PCA embedding of pooled image tokens and its k-means clusters.

One embedding serves both context definitions of the project: the hazard's clusters (this module's
:class:`KMeans`) and the neighbour search of the ``risk-curve`` targets
(:func:`panos.model.targets.context_embedding`, which appends the payload). The coordinates are not
whitened: the leading components (terrain classes) keep their dominance over the noise directions;
they are scaled to unit total variance, so one unit is comparable to the spread of the visual context.
Learned from images only — no terrain name or patch boundary enters.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict


class PcaEmbedding(BaseModel):
    """Standardise, project on the leading principal components, scale to unit total variance."""

    model_config = ConfigDict(extra="forbid")

    mean: list[float]
    """Per-feature mean of the fitted rows."""
    scale: list[float]
    """Per-feature standard deviation (floored at 1e-6)."""
    components: list[list[float]]
    """(k, D) leading right singular vectors of the standardised rows."""
    norm: float
    """Root of the mean squared norm of the projection: the coordinates' scale."""

    def embed(self, pooled: np.ndarray) -> np.ndarray:
        """(N, D) pooled tokens → (N, k) coordinates."""
        x = (np.asarray(pooled, np.float64) - np.asarray(self.mean)) / np.asarray(self.scale)
        return np.asarray((x @ np.asarray(self.components).T) / self.norm)


def fit_pca_embedding(pooled: np.ndarray, dims: int) -> PcaEmbedding:
    """The embedding of ``pooled`` (N, D) rows on at most ``dims`` components."""
    x = np.asarray(pooled, np.float64)
    mean, scale = x.mean(axis=0), np.maximum(x.std(axis=0), 1e-6)
    _, s, vt = np.linalg.svd((x - mean) / scale, full_matrices=False)
    q = min(dims, vt.shape[0])
    norm = math.sqrt(max(float((s[:q] ** 2).sum()) / max(len(x), 1), 1e-12))
    return PcaEmbedding(mean=mean.tolist(), scale=scale.tolist(), components=vt[:q].tolist(), norm=norm)


def pool_tokens(tokens: np.ndarray) -> np.ndarray:
    """(B, n_v, d_v) tokens → (B, 2·d_v): mean and (sample) std over tokens, the visual context summary
    (what :meth:`panos.train.data.TokenStore.pooled` gives the training rows)."""
    t = np.asarray(tokens, np.float64)
    if t.ndim == 2:
        t = t[None]
    return np.concatenate([t.mean(axis=1), t.std(axis=1, ddof=1)], axis=1)


class KMeans(PcaEmbedding):
    """k-means centroids in the context embedding (and the embedding's projection)."""

    centroids: list[list[float]]
    """(K, k) cluster centres in embedding coordinates."""

    def assign(self, pooled: np.ndarray) -> np.ndarray:
        """Nearest centroid of each row."""
        z = self.embed(pooled)
        c = np.asarray(self.centroids)
        d = ((z[:, None, :] - c[None]) ** 2).sum(-1)
        return np.asarray(d.argmin(axis=1))


def fit_kmeans(pooled: np.ndarray, k: int, dims: int, seed: int = 0, iters: int = 50) -> KMeans:
    """k-means++ then Lloyd on the standardised PCA of the pooled tokens."""
    emb = fit_pca_embedding(pooled, dims)
    z = emb.embed(pooled)
    rng = np.random.default_rng(seed)
    k = max(1, min(k, len(z)))
    centroids = [z[rng.integers(len(z))]]
    for _ in range(1, k):
        d = np.min(((z[:, None, :] - np.asarray(centroids)[None]) ** 2).sum(-1), axis=1)
        total = d.sum()
        pick = rng.integers(len(z)) if total <= 0 else rng.choice(len(z), p=d / total)
        centroids.append(z[pick])
    c = np.asarray(centroids)
    for _ in range(iters):
        label = ((z[:, None, :] - c[None]) ** 2).sum(-1).argmin(axis=1)
        new = np.asarray([z[label == j].mean(axis=0) if (label == j).any() else c[j] for j in range(k)])
        if np.allclose(new, c):
            break
        c = new
    return KMeans(**emb.model_dump(), centroids=c.tolist())
