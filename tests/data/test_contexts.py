"""Visual contexts: one pooling, one k-means, one PCA embedding for the hazard's clusters, the
risk-curve neighbours and the coverage report."""

from __future__ import annotations

import numpy as np
import pytest

from panos.data.contexts import fit_kmeans, fit_pca_embedding, kmeans, pool_tokens, trailing_contexts
from panos.model.losses import DefaultLossConfig
from panos.model.targets import context_embedding
from panos.train.data import TokenStore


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


def test_kmeans_labels_are_the_nearest_centres() -> None:
    rng = np.random.default_rng(3)
    x = np.concatenate([rng.normal(c, 0.2, (40, 3)) for c in (-3.0, 3.0)])
    labels, centres = kmeans(x, 2, seed=0)
    assert centres.shape == (2, 3) and sorted(np.bincount(labels).tolist()) == [40, 40]
    nearest = ((x[:, None, :] - centres[None]) ** 2).sum(-1).argmin(axis=1)
    assert (labels == nearest).all()
    # fewer distinct rows than clusters: every centre is a row, no crash
    labels, centres = kmeans(np.zeros((5, 2)), 3)
    assert centres.shape == (3, 2) and (labels == 0).all()


def test_training_rows_pool_their_tokens_the_same_way() -> None:
    tokens = np.random.default_rng(2).normal(size=(3, 7, 5)).astype(np.float16)
    store = TokenStore([tokens], max_ram_gb=1.0)
    assert np.array_equal(store.pooled(np.arange(3)), pool_tokens(tokens.astype(np.float32)))
    assert pool_tokens(tokens[0]).shape == (1, 10)
    assert np.allclose(pool_tokens(tokens)[:, 5:], tokens.astype(np.float64).std(axis=1, ddof=1))


def test_trailing_contexts_look_back_along_each_walk_by_metres() -> None:
    # two walks of 0.25 m per row, interleaved in the arrays; contexts 0..9 and 10..19 by row
    walk_a, walk_b = np.arange(0, 20, 2), np.arange(1, 20, 2)
    cluster = np.zeros(20, np.int64)
    cluster[walk_a], cluster[walk_b] = np.arange(10), np.arange(10, 20)
    metres = np.full(20, 0.25)
    same = trailing_contexts(cluster, [walk_a, walk_b], metres, 0.0)
    np.testing.assert_array_equal(same, cluster)
    back = trailing_contexts(cluster, [walk_a, walk_b], metres, 1.0)
    # 1 m back is 4 rows of 0.25 m; the first 4 rows of a walk take its first row's context
    np.testing.assert_array_equal(back[walk_a], [0, 0, 0, 0, 0, 1, 2, 3, 4, 5])
    np.testing.assert_array_equal(back[walk_b], [10, 10, 10, 10, 10, 11, 12, 13, 14, 15])
    # standing still moves no ground under the feet: the context stays that of the frame 1 m back
    stop = metres.copy()
    stop[walk_a[5:8]] = 0.0
    held = trailing_contexts(cluster, [walk_a, walk_b], stop, 1.0)
    np.testing.assert_array_equal(held[walk_a], [0, 0, 0, 0, 0, 1, 1, 1, 1, 2])
    # NaN metres walk no ground (as 0 m); a row in no walk (an invalid one) keeps its own context
    nan = metres.copy()
    nan[walk_a[5:8]] = np.nan
    partial = trailing_contexts(cluster, [walk_a], nan, 1.0)
    np.testing.assert_array_equal(partial[walk_a], held[walk_a])
    np.testing.assert_array_equal(partial[walk_b], cluster[walk_b])
