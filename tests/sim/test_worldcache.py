"""Compiled worlds from the cache walk exactly as freshly built ones."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from panos.sim.session import SessionConfig, SimSession
from panos.sim.world import WorldConfig
from panos.sim.worldcache import WORLD_CACHE_ENV, world_dir, world_for, world_key


def _walk(cfg: WorldConfig, reuse: bool) -> np.ndarray:
    session = SimSession(SessionConfig(world=cfg, messages=False, reuse_world=reuse))
    session.reset(-0.5, 0.0, 0.0, np.random.default_rng(5))
    xs = [session.tick(0.6, 0.0, session.steering()).position.copy() for _ in range(60)]
    session.close()
    return np.array(xs)


def test_cached_world_walks_like_a_fresh_one(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PANOS_CACHE", str(tmp_path))
    cfg = WorldConfig(course="test", payload_kg=2.0, seed=11)
    fresh = _walk(cfg, reuse=False)
    assert not world_dir(cfg).exists()
    first = _walk(cfg, reuse=True)  # builds and keeps it
    assert (world_dir(cfg) / "model.mjb").exists()
    again = _walk(cfg, reuse=True)  # from the cache
    assert np.array_equal(fresh, first) and np.array_equal(fresh, again)
    w = world_for(cfg)
    assert w.height_maps and all(hm.z.size for hm in w.height_maps.values())


def test_key_follows_the_configuration(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PANOS_CACHE", str(tmp_path))
    a = WorldConfig(course="test", payload_kg=2.0, seed=11)
    assert world_key(a) == world_key(WorldConfig(course="test", payload_kg=2.0, seed=11))
    assert world_key(a) != world_key(WorldConfig(course="test", payload_kg=2.5, seed=11))
    assert world_key(a) != world_key(WorldConfig(course="test", payload_kg=2.0, seed=12))
    assert world_key(a) != world_key(
        WorldConfig(course="test", payload_kg=2.0, seed=11, payload_schedule=((1.0, 0.0),))
    )


def test_damaged_entry_is_rebuilt_and_the_switch_turns_it_off(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("PANOS_CACHE", str(tmp_path))
    cfg = WorldConfig(course="test", payload_kg=0.0, seed=3)
    world_for(cfg)
    (world_dir(cfg) / "index.npz").write_bytes(b"not an npz")
    assert world_for(cfg).model.ngeom > 0  # rebuilt, not an error
    assert np.load(world_dir(cfg) / "index.npz")["feet_geoms"].size == 4  # and kept again
    monkeypatch.setenv(WORLD_CACHE_ENV, "0")
    other = WorldConfig(course="test", payload_kg=0.0, seed=4)
    world_for(other)
    assert not world_dir(other).exists()
