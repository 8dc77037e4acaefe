"""Visual contexts: one PCA embedding for the hazard's clusters and the risk-curve neighbours."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from panos.hazard.contexts import fit_kmeans, fit_pca_embedding, pool_tokens
from panos.model.losses import DefaultLossConfig
from panos.model.targets import context_embedding


def test_kmeans_separates_clear_clusters() -> None:
    rng = np.random.default_rng(0)
    pooled = np.concatenate([rng.normal(c, 0.1, (50, 6)) for c in (-2.0, 0.0, 2.0)])
    km = fit_kmeans(pooled, 3, 4)
    label = km.assign(pooled)
    assert all(len(set(label[i * 50 : (i + 1) * 50])) == 1 for i in range(3))
    assert len(set(label)) == 3


def test_one_embedding_behind_both_context_definitions() -> None:
    rng = np.random.default_rng(1)
    pooled = rng.normal(size=(200, 10)) @ rng.normal(size=(10, 10))
    config = DefaultLossConfig(context_dims=4)
    km = fit_kmeans(pooled, 5, 4)
    emb = fit_pca_embedding(pooled, 4)
    # the k-means coordinates are the embedding's; the risk-curve context is it plus the payload
    assert np.allclose(km.embed(pooled), emb.embed(pooled))
    ctx = context_embedding(pooled, np.full(200, 2.0), config)
    assert np.allclose(ctx[:, :4], emb.embed(pooled), atol=1e-5)
    assert np.allclose(ctx[:, 4], 2.0 / config.payload_scale_kg)
    # unit total variance, not whitened: the leading component keeps its dominance
    z = emb.embed(pooled)
    assert (z**2).sum(axis=1).mean() == pytest.approx(1.0)
    assert z[:, 0].var() > z[:, 3].var()


def test_pooled_tokens_match_the_training_rows() -> None:
    tokens = np.random.default_rng(2).normal(size=(3, 7, 5)).astype(np.float32)
    t = torch.from_numpy(tokens)
    training = torch.cat([t.mean(dim=1), t.std(dim=1)], dim=1).numpy()  # TokenStore.pooled
    assert np.allclose(pool_tokens(tokens), training, atol=1e-6)
    assert pool_tokens(tokens[0]).shape == (1, 10)
