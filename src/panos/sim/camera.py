"""Offscreen front-camera rendering (``mujoco.Renderer``; headless with ``MUJOCO_GL=egl``).

Shadows, reflections, skybox, haze and multisampling are off, stones are coarsely tessellated and
the robot's own meshes are not drawn: a 224 × 224 frame then costs a few tens of ms on Mesa
llvmpipe (~35 ms in the measurement prototype, docs/course.md), which keeps a 10 Hz camera above 2× real time.
"""

from __future__ import annotations

import io
import os

import mujoco
import numpy as np

from panos.sim.world import STONE_COLLISION_GROUP, World

_HIDDEN_GROUP = 5
_CULL_BEHIND_M = 1.0
_CULL_AHEAD_M = 10.0


def _default_gl() -> None:
    # Headless by default; a user's explicit choice (osmesa, glfw) wins.
    os.environ.setdefault("MUJOCO_GL", "egl")
    # Mesa's software rasteriser (llvmpipe, what EGL gives without a GPU) starts a thread per core
    # for a 10 Hz frame: on a busy machine their hand-offs cost more than they save (6 % of a
    # camera run's CPU time measured on 2 cores), and the pixels are the same with one thread.
    os.environ.setdefault("LP_NUM_THREADS", "1")


class FrontCamera:
    """Renders the world's ``front`` camera into RGB frames and JPEG bytes."""

    def __init__(self, world: World, jpeg_quality: int = 90) -> None:
        if world.camera_id < 0:
            raise ValueError("world was built without visuals (WorldConfig.visual=False): no camera")
        _default_gl()
        cam = world.config.camera
        self.renderer = mujoco.Renderer(world.model, height=cam.height, width=cam.width)
        self.camera_id = world.camera_id
        self.jpeg_quality = jpeg_quality
        self._opt = mujoco.MjvOption()
        # The robot's own visual meshes (group 2) are out of view of a camera at the front of the
        # head, yet drawing them cost ~40% of a frame on llvmpipe: leave them out.
        self._opt.geomgroup[2] = 0
        # The stones are drawn as one cap mesh per metre (world.cap_geoms; the colliding spheres
        # sit in a hidden group). Meshes outside [x - behind, x + ahead] of the robot are moved to
        # a hidden group before each frame (geom_group is only read by the renderer): beyond
        # ~10 m a stone is sub-pixel. A world without cap meshes culls its stone spheres instead.
        self._opt.geomgroup[_HIDDEN_GROUP] = 0
        self._opt.geomgroup[STONE_COLLISION_GROUP] = 0
        if len(world.cap_geoms):
            self._stones = world.cap_geoms
            self._x0 = world.cap_x[:, 0].copy()
            self._x1 = world.cap_x[:, 1].copy()
        else:
            self._stones = world.stone_geoms
            self._x0 = world.model.geom_pos[self._stones, 0].copy()
            self._x1 = self._x0
        self._stone_group = world.model.geom_group[self._stones].copy()
        self._model = world.model
        self._trunk = world.trunk_body
        flags = self.renderer.scene.flags
        for flag in (
            mujoco.mjtRndFlag.mjRND_SHADOW,
            mujoco.mjtRndFlag.mjRND_REFLECTION,
            mujoco.mjtRndFlag.mjRND_SKYBOX,
            mujoco.mjtRndFlag.mjRND_FOG,
            mujoco.mjtRndFlag.mjRND_HAZE,
        ):
            flags[flag] = 0

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """(H, W, 3) uint8 frame of the current state."""
        if len(self._stones):
            x = float(data.xpos[self._trunk, 0])
            near = (self._x1 > x - _CULL_BEHIND_M) & (self._x0 < x + _CULL_AHEAD_M)
            self._model.geom_group[self._stones] = np.where(near, self._stone_group, _HIDDEN_GROUP)
        self.renderer.update_scene(data, camera=self.camera_id, scene_option=self._opt)
        return self.renderer.render()

    def encode(self, frame: np.ndarray) -> bytes:
        """JPEG bytes of a frame (Pillow)."""
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(frame).save(buf, format="JPEG", quality=self.jpeg_quality)
        return buf.getvalue()

    def close(self) -> None:
        """Release the GL context."""
        self.renderer.close()
