"""The stones as the camera sees them: their above-ground caps, one mesh per metre of a patch.

The colliding stones are whole spheres buried in the ground; drawing them whole cost llvmpipe
most of a frame. A visual world draws these meshes instead (:mod:`panos.sim.camera` hides the
spheres and culls far meshes); they are appended after every colliding geom, so the physics of a
visual world is that of one without them.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from panos.sim.courses import Course
from panos.sim.terrain import Stones

#: Visual worlds draw the stones of each stretch of this length as one mesh of caps.
CAP_CHUNK_M = 1.0
#: Tessellation of a cap: (slices, stacks) for caps under / over :data:`_LOW_CAP_M` high.
_LOW_CAP_M = 0.015
_CAP_TESSELLATION = {True: (6, 1), False: (8, 2)}


def cap_mesh(stones: Stones, idx: np.ndarray) -> tuple[list[float], list[int]]:
    """Vertices and faces of the above-ground caps of ``stones[idx]`` (an open, outward surface).

    Why: the stone spheres were drawn whole (the buried part too: a 0.5 cm grass cap is a 40 cm
    sphere), and llvmpipe's cost grows with the triangles it rasterises. A cap is drawn from its
    top down to the ground circle only, 8 slices × 2 stacks (6 × 1 for the low grass caps), with
    no bottom (it sits on the ground), in one mesh per metre.
    """
    verts: list[float] = []
    faces: list[int] = []
    for j in idx:
        cx, cy, h, big_r = float(stones.x[j]), float(stones.y[j]), float(stones.h[j]), float(stones.r[j])
        n, stacks = _CAP_TESSELLATION[h < _LOW_CAP_M]
        phi = 2.0 * math.pi * np.arange(n) / n
        cz = h - big_r
        theta_max = math.acos(float(np.clip((big_r - h) / big_r, -1.0, 1.0)))
        base = len(verts) // 3
        verts += [cx, cy, h]
        for k in range(1, stacks + 1):
            th = theta_max * k / stacks
            rho = big_r * math.sin(th)
            z = 0.0 if k == stacks else cz + big_r * math.cos(th)
            for ph in phi:
                verts += [cx + rho * math.cos(ph), cy + rho * math.sin(ph), z]
        for m in range(n):
            m1 = (m + 1) % n
            faces += [base, base + 1 + m, base + 1 + m1]
            for k in range(stacks - 1):
                up, lo = base + 1 + k * n, base + 1 + (k + 1) * n
                faces += [up + m, lo + m, lo + m1, up + m, lo + m1, up + m1]
    return verts, faces


def add_cap_meshes(
    spec: mujoco.MjSpec, course: Course, patch_stones: dict[int, Stones]
) -> list[tuple[str, float, float]]:
    """One visual (non-colliding) mesh geom per :data:`CAP_CHUNK_M` of each stony patch."""
    out = []
    for i, stones in patch_stones.items():
        patch = course.patches[i]
        rgba = list(patch.spec.look.stone_rgba)
        n_chunks = max(1, math.ceil(patch.length_m / CAP_CHUNK_M - 1e-9))
        chunk = np.clip(((stones.x - patch.x_start) / CAP_CHUNK_M).astype(int), 0, n_chunks - 1)
        for c in range(n_chunks):
            idx = np.nonzero(chunk == c)[0]
            if not len(idx):
                continue
            verts, faces = cap_mesh(stones, idx)
            name = f"caps_{i}_{c}"
            mesh = spec.add_mesh(name=f"mesh_{name}", uservert=verts, userface=faces)
            mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
            spec.worldbody.add_geom(
                name=name,
                type=mujoco.mjtGeom.mjGEOM_MESH,
                meshname=f"mesh_{name}",
                contype=0,
                conaffinity=0,
                group=0,
                rgba=rgba,
                mass=0.0,
            )
            x0 = patch.x_start + c * CAP_CHUNK_M
            out.append((name, x0 - 0.1, min(patch.x_end, x0 + CAP_CHUNK_M) + 0.1))
    return out
