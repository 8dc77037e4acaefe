"""Compiled worlds, kept on disk by content: a world is built once per configuration.

Building a world (the stones, their height maps and cap meshes, then MuJoCo's compiler) costs
~1.5 s; a benchmark walks the same course, seed and payload once per method, so most builds repeat
one already made. :func:`world_for` keeps each compiled model as MuJoCo's own binary file (MJB,
the model's arrays as they are, so a run on it is the run on a freshly compiled one: tested) with
the index arrays beside it (``.npz`` and JSON, never a pickle), under
``$PANOS_CACHE/worlds/<key>/``. The key digests the configuration, the syntax trees of the modules
that build a world, the Go2 files and the MuJoCo version, so a change to any of them builds anew.
``PANOS_WORLD_CACHE=0`` turns the cache off.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import asdict
from importlib import metadata
from pathlib import Path

import mujoco
import numpy as np

from panos.sim.courses import get_course
from panos.sim.terrain import HeightMap
from panos.sim.world import World, WorldConfig, build_world

#: Environment switch: ``0`` builds every world afresh.
WORLD_CACHE_ENV = "PANOS_WORLD_CACHE"
_BUILDERS = (
    "panos.sim.world",
    "panos.sim.terrain",
    "panos.sim.courses",
    "panos.sim.payload",
    "panos.sim.assets",
)
_ARRAYS = (
    "geom_is_terrain",
    "geom_patch",
    "feet_geoms",
    "fall_geoms",
    "qpos_adr",
    "dof_adr",
    "actuators",
    "torque_limit",
    "imu_adr",
    "stone_geoms",
    "cap_geoms",
    "cap_x",
)


@functools.lru_cache(maxsize=1)
def _builder_digest() -> str:
    import importlib.util

    from panos.sim.assets import go2_assets
    from panos.sim.provenance import code_fingerprint

    h = hashlib.sha256()
    for name in _BUILDERS:
        spec = importlib.util.find_spec(name)
        assert spec is not None and spec.origin is not None
        h.update(name.encode())
        h.update(code_fingerprint(Path(spec.origin).read_text()).encode())
    assets = go2_assets()
    h.update(assets.mjcf.read_bytes())
    for path in sorted(p for p in assets.meshdir.rglob("*") if p.is_file()):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    h.update(f"mujoco=={metadata.version('mujoco')}".encode())
    return h.hexdigest()


def world_key(cfg: WorldConfig) -> str:
    """The cache key of a world: its configuration and the code and files that build it."""
    text = json.dumps(asdict(cfg), sort_keys=True, default=str)
    return hashlib.sha256((text + _builder_digest()).encode()).hexdigest()[:20]


def world_dir(cfg: WorldConfig) -> Path:
    """Where the world of ``cfg`` is kept."""
    from panos.sim.provenance import cache_root

    return cache_root() / "worlds" / world_key(cfg)


def world_for(cfg: WorldConfig) -> World:
    """The world of ``cfg``: from the cache when it was built before, else built and kept."""
    if os.environ.get(WORLD_CACHE_ENV, "1") == "0":
        return build_world(cfg)
    folder = world_dir(cfg)
    try:
        return load_world(folder, cfg)
    except (OSError, ValueError, KeyError):  # not there, or damaged: build it (anew)
        if folder.exists():
            shutil.rmtree(folder, ignore_errors=True)
    world = build_world(cfg)
    with contextlib.suppress(OSError):  # a read-only or full cache costs a rebuild, nothing else
        save_world(world, folder)
    return world


def save_world(world: World, folder: Path) -> None:
    """Write ``world`` into ``folder`` atomically (a folder appears complete or not at all)."""
    folder.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}-", dir=folder.parent))
    try:
        mujoco.mj_saveModel(world.model, str(tmp / "model.mjb"), None)
        arrays = {name: getattr(world, name) for name in _ARRAYS}
        arrays.update({f"height_{idx}": hm.z for idx, hm in world.height_maps.items()})
        np.savez_compressed(tmp / "index.npz", **arrays)
        meta = {
            "trunk_body": world.trunk_body,
            "camera_id": world.camera_id,
            "n_stones": world.n_stones,
            "height_maps": {str(i): [hm.x0, hm.y0, hm.res] for i, hm in world.height_maps.items()},
        }
        (tmp / "world.json").write_text(json.dumps(meta, sort_keys=True))
        os.rename(tmp, folder)  # atomic; another process that won the race keeps its copy
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
        if not folder.exists():
            raise


def load_world(folder: Path, cfg: WorldConfig) -> World:
    """A world saved by :func:`save_world` for ``cfg``.

    Raises:
        OSError, ValueError, KeyError: the folder is missing or incomplete.
    """
    meta = json.loads((folder / "world.json").read_text())
    model = mujoco.MjModel.from_binary_path(str(folder / "model.mjb"))
    with np.load(folder / "index.npz", allow_pickle=False) as data:
        arrays = {name: data[name] for name in _ARRAYS}
        heights = {
            int(i): HeightMap(x0=float(x0), y0=float(y0), res=float(res), z=data[f"height_{i}"])
            for i, (x0, y0, res) in meta["height_maps"].items()
        }
    return World(
        model=model,
        config=cfg,
        course=get_course(cfg.course),
        height_maps=heights,
        trunk_body=int(meta["trunk_body"]),
        camera_id=int(meta["camera_id"]),
        n_stones={str(k): int(v) for k, v in meta["n_stones"].items()},
        **arrays,
    )
