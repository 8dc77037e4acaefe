"""Visual contexts of a dataset's rows: pooled image tokens, their PCA embedding, k-means clusters.

One pooling (:func:`pool_tokens`: mean and sample std over a frame's tokens) and one k-means
(:func:`kmeans`: k-means++ seeding, then Lloyd) serve every context of the project: the hazard's
clusters (:class:`KMeans`, in training and on the robot, :mod:`panos.hazard.online`), the neighbour
search of the ``risk-curve`` targets (:func:`panos.model.targets.context_embedding`, which appends
the payload to this module's embedding) and the terrain contexts of the coverage report
(:mod:`panos.data.coverage`). The embedding's coordinates are not whitened: the leading components
(terrain classes) keep their dominance over the noise directions; they are scaled to unit total
variance, so one unit is comparable to the spread of the visual context. Learned from images only —
no terrain name or patch boundary enters.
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
    """(B, n_v, d_v) tokens (or one frame's (n_v, d_v)) → (B, 2·d_v) float64: mean and sample std
    over the tokens, the visual context summary of a row."""
    t = np.asarray(tokens, np.float64)
    if t.ndim == 2:
        t = t[None]
    return np.concatenate([t.mean(axis=1), t.std(axis=1, ddof=1)], axis=1)


def _nearest(x: np.ndarray, centres: np.ndarray, block: int = 65536) -> np.ndarray:
    """Index of the nearest centre of each row (by blocks of rows: bounded memory)."""
    return np.concatenate(
        [
            ((x[i : i + block, None, :] - centres[None]) ** 2).sum(-1).argmin(axis=1)
            for i in range(0, len(x), block)
        ]
    )


def kmeans(x: np.ndarray, k: int, seed: int = 0, iters: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """k-means++ seeding, then Lloyd iterations, of the rows of ``x`` (N, D).

    Returns:
        ``(labels, centres)``: (N,) int cluster of each row (its last assignment) and (K, D) centres,
        ``K = min(k, N)`` (a centre with no row keeps its place).
    """
    rng = np.random.default_rng(seed)
    n = len(x)
    k = max(1, min(k, n))
    centres = [x[rng.integers(n)]]
    d2 = ((x - centres[0]) ** 2).sum(axis=1)
    for _ in range(1, k):
        total = d2.sum()
        pick = rng.integers(n) if total <= 0 else rng.choice(n, p=d2 / total)
        centres.append(x[pick])
        d2 = np.minimum(d2, ((x - centres[-1]) ** 2).sum(axis=1))
    c = np.asarray(centres)
    labels = np.zeros(n, np.int64)
    for _ in range(iters):
        labels = _nearest(x, c)
        new = np.asarray([x[labels == j].mean(axis=0) if (labels == j).any() else c[j] for j in range(k)])
        if np.allclose(new, c):
            break
        c = new
    return labels, c


class KMeans(PcaEmbedding):
    """k-means centroids in the context embedding (and the embedding's projection)."""

    centroids: list[list[float]]
    """(K, k) cluster centres in embedding coordinates."""

    def assign(self, pooled: np.ndarray) -> np.ndarray:
        """Nearest centroid of each row."""
        return _nearest(self.embed(pooled), np.asarray(self.centroids))


def fit_kmeans(pooled: np.ndarray, k: int, dims: int, seed: int = 0, iters: int = 50) -> KMeans:
    """:func:`kmeans` on the standardised PCA embedding of the pooled tokens."""
    emb = fit_pca_embedding(pooled, dims)
    _, centres = kmeans(emb.embed(pooled), k, seed, iters)
    return KMeans(**emb.model_dump(), centroids=centres.tolist())


def trailing_contexts(
    cluster: np.ndarray, runs: list[np.ndarray], metres: np.ndarray, lag_m: float
) -> np.ndarray:
    """Each row's context ``lag_m`` metres back along its walk: that of the frame that saw the ground
    now under the robot's feet (the camera looks ahead of them).

    Args:
        cluster: (N,) context of each row's own frame.
        runs: row indices of each walk, each sorted by time (:func:`panos.model.payload.group_runs`);
            a context never crosses from one walk into another.
        metres: (N,) metres walked in each row's interval (:func:`panos.hazard.fit.row_exposure`).
        lag_m: how far back; 0 gives ``cluster`` unchanged.

    Returns:
        (N,) the context of the latest row of the same walk that started at least ``lag_m`` before
        the row, or the walk's first row for rows within its first ``lag_m`` (the frame that saw their
        ground is not in the log); rows in no run keep their own.
    """
    out = np.asarray(cluster, np.int64).copy()
    if lag_m <= 0.0:
        return out
    walked = np.maximum(np.nan_to_num(np.asarray(metres, np.float64), nan=0.0), 0.0)
    for rows in runs:
        # metres walked when each row began (a running sum, as the run time's odometer adds them)
        start = np.concatenate(([0.0], np.cumsum(walked[rows])[:-1]))
        back = np.searchsorted(start, start - lag_m, side="right") - 1
        out[rows] = np.asarray(cluster, np.int64)[rows[np.maximum(back, 0)]]
    return out
