"""Terrain types: contact parameters, roughness (buried-sphere "stones") and looks.

Rough ground is built from primitive geoms, never a heightfield: with the Go2's small soft feet,
MuJoCo 4.0.1 heightfield prisms swallow the landing foot and the robot stalls even on a flat
heightfield (cf. google-deepmind/mujoco#2883). A stone is a static sphere of radius
``R = (a² + h²) / 2h`` buried so that only a spherical cap of height ``h`` and footprint radius
``a`` sticks out of the patch's ground box.

Contact parameters live on the ground geoms (ground box and stones of each patch) with a geom
``priority`` above the feet's (the Go2 MJCF gives its feet priority 1). MuJoCo then takes
``condim``, ``friction``, ``solref`` and ``solimp`` of a foot contact from the ground geom alone
(``mj_collideGeoms``: different priorities -> the higher one's parameters; equal -> max/mix), so
each patch's friction and softness hold without touching the robot's geoms at run time. The
torsional/rolling friction and ``solimp`` that the fitted feet carried are copied onto the ground
geoms so that concrete behaves exactly like the fitted foot-on-plane contact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Priority of every ground geom: above the Go2 feet (1), so ground parameters govern contacts.
GROUND_PRIORITY = 2
#: The fitted foot contact (from the measurement prototype): torsional and rolling friction, solimp.
FOOT_TORSIONAL_FRICTION = 0.006134
FOOT_ROLLING_FRICTION = 0.01
FOOT_SOLIMP = (0.015, 1.0, 0.022, 0.5, 2.0)
#: condim 6 (sliding, torsional and rolling friction), as the Go2 feet declare.
GROUND_CONDIM = 6
#: Name of the terrain tuning below; benchmark caches tag their runs with it (docs/course.md).
TUNING = "r4"


@dataclass(frozen=True)
class StoneSpec:
    """Random spherical caps strewn over a patch.

    Attributes:
        height_m: (min, max) cap height, uniform.
        radius_m: (min, max) footprint radius, uniform.
        density_per_m2: mean number of caps per square metre (Poisson).
        max_height_ratio: if set, a cap's height is clipped to this multiple of its footprint
            radius (``h <= ratio * a``): a cap taller than its footprint is more than a hemisphere,
            an overhanging ball that wedges a slow foot. Clipping draws nothing extra, so the
            random layout of every other cap stays the same.
    """

    height_m: tuple[float, float]
    radius_m: tuple[float, float]
    density_per_m2: float
    max_height_ratio: float | None = None


@dataclass(frozen=True)
class TerrainLook:
    """How a terrain looks in the camera: a MuJoCo builtin texture and the stones' colour."""

    rgb1: tuple[float, float, float]
    rgb2: tuple[float, float, float]
    mark_rgb: tuple[float, float, float]
    mark_fraction: float
    builtin: str = "checker"
    texrepeat_per_m: float = 4.0
    stone_rgba: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 1.0)


@dataclass(frozen=True)
class Terrain:
    """One terrain type.

    Attributes:
        name: key in :data:`TERRAINS`.
        friction: sliding friction coefficient of the ground (and of its stones).
        solref: (timeconst, dampratio) of the ground contact; a larger time constant is softer.
        stones: roughness, or None for flat ground.
        look: texture and colours.
    """

    name: str
    friction: float
    solref: tuple[float, float]
    stones: StoneSpec | None
    look: TerrainLook


# Numbers from the measurement prototype (docs/course.md, tuning "r2": gravel caps 3-5 cm at μ 0.5, pebble
# 5-8 cm at μ 0.4), retuned for this world (issue #3): on "r2" 0.45 m/s still fell (2 of 36 runs in
# the prototype; here a gravel stall and a pebble fall in 8 runs at 2.5 kg), so the caps are lower
# (gravel 2.8-4.4 cm, pebble 4.8-7 cm) and the friction lower (gravel 0.4, pebble 0.3): slip grows
# with speed, so low friction hurts fast walking far more than slow walking. Measured before the
# sweep: 1.0 m/s fell 5/8 with 2.5 kg and 5/8 with 4 kg; lower caps alone (μ 0.45/0.35) kept 0.45
# m/s safe (0/32) but 1.0 m/s fell only 2-4/8. benchmarks/course.py holds the full sweep.
# Tuning "r4" (issue #10, docs/course.md): on "r3" even 0.3-0.45 m/s fell on pebble (2 of 112
# crossings; on the short tune-pebble course 0.45 m/s at 4.5 kg fell 2/6). A pebble cap with a height
# above its footprint radius is more than a hemisphere, an overhanging ball that wedges a slow foot;
# the caps are now at most 0.8 x their footprint radius high (same draws, clipped), which kept 0.3-0.6
# m/s clean on tune-pebble while 1.0 m/s still fell 5-8/12.
TERRAINS: dict[str, Terrain] = {
    "concrete": Terrain(
        name="concrete",
        friction=1.0,
        solref=(0.02, 1.0),
        stones=None,
        look=TerrainLook(
            rgb1=(0.62, 0.62, 0.60),
            rgb2=(0.56, 0.56, 0.55),
            mark_rgb=(0.45, 0.45, 0.45),
            mark_fraction=0.05,
            texrepeat_per_m=1.0,
        ),
    ),
    "grass": Terrain(
        name="grass",
        friction=0.7,
        solref=(0.04, 1.0),  # softer: turf gives under the foot
        stones=StoneSpec(height_m=(0.003, 0.010), radius_m=(0.05, 0.08), density_per_m2=40.0),
        look=TerrainLook(
            rgb1=(0.22, 0.50, 0.18),
            rgb2=(0.30, 0.58, 0.22),
            mark_rgb=(0.45, 0.70, 0.25),
            mark_fraction=0.25,
            texrepeat_per_m=3.0,
            stone_rgba=(0.25, 0.55, 0.20, 1.0),
        ),
    ),
    "gravel": Terrain(
        name="gravel",
        friction=0.4,
        solref=(0.02, 1.0),
        stones=StoneSpec(height_m=(0.028, 0.044), radius_m=(0.03, 0.05), density_per_m2=110.0),
        look=TerrainLook(
            rgb1=(0.58, 0.53, 0.46),
            rgb2=(0.48, 0.44, 0.38),
            mark_rgb=(0.30, 0.28, 0.25),
            mark_fraction=0.35,
            texrepeat_per_m=8.0,
            stone_rgba=(0.60, 0.56, 0.50, 1.0),
        ),
    ),
    "pebble": Terrain(
        name="pebble",
        friction=0.3,
        solref=(0.02, 1.0),
        stones=StoneSpec(
            height_m=(0.048, 0.070), radius_m=(0.05, 0.09), density_per_m2=60.0, max_height_ratio=0.8
        ),
        look=TerrainLook(
            rgb1=(0.40, 0.36, 0.33),
            rgb2=(0.33, 0.30, 0.28),
            mark_rgb=(0.70, 0.66, 0.60),
            mark_fraction=0.15,
            texrepeat_per_m=2.0,
            stone_rgba=(0.52, 0.47, 0.42, 1.0),
        ),
    ),
}


def get_terrain(name: str) -> Terrain:
    """Look up a terrain by name.

    Raises:
        KeyError: unknown terrain (the message lists the known ones).
    """
    try:
        return TERRAINS[name]
    except KeyError:
        raise KeyError(f"unknown terrain {name!r}; known: {sorted(TERRAINS)}") from None


@dataclass(frozen=True)
class Stones:
    """Caps of one patch as arrays: centre x, y, cap height h, footprint a, sphere radius R."""

    x: np.ndarray
    y: np.ndarray
    h: np.ndarray
    a: np.ndarray
    r: np.ndarray

    def __len__(self) -> int:
        return len(self.x)


def make_stones(
    spec: StoneSpec, x_start: float, x_end: float, half_width: float, rng: np.random.Generator
) -> Stones:
    """Draw one patch's caps, every footprint inside the patch in x (patch borders stay clean)."""
    length = x_end - x_start
    n = int(rng.poisson(spec.density_per_m2 * length * 2.0 * half_width))
    a = rng.uniform(*spec.radius_m, n)
    h = rng.uniform(*spec.height_m, n)
    if spec.max_height_ratio is not None:
        h = np.minimum(h, spec.max_height_ratio * a)
    x = x_start + a + rng.uniform(0.0, 1.0, n) * (length - 2.0 * a)
    y = rng.uniform(-half_width, half_width, n)
    r = (a * a + h * h) / (2.0 * h)
    return Stones(x=x, y=y, h=h, a=a, r=r)


@dataclass(frozen=True)
class HeightMap:
    """Ground height (union of caps) on a regular grid over one patch; 0 outside it."""

    x0: float
    y0: float
    res: float
    z: np.ndarray  # (ny, nx)

    def at(self, x: float, y: float) -> float:
        """Height at (x, y), nearest grid cell; 0 off the grid."""
        c = round((x - self.x0) / self.res)
        r = round((y - self.y0) / self.res)
        ny, nx = self.z.shape
        if 0 <= c < nx and 0 <= r < ny:
            return float(self.z[r, c])
        return 0.0


def height_map(
    stones: Stones, x_start: float, x_end: float, half_width: float, res: float = 0.01
) -> HeightMap:
    """Rasterise the caps of a patch (for fall detection: trunk height above the local ground)."""
    nx = round((x_end - x_start) / res) + 1
    ny = round(2.0 * half_width / res) + 1
    xs = x_start + np.arange(nx) * res
    ys = -half_width + np.arange(ny) * res
    z = np.zeros((ny, nx))
    for cx, cy, h, a, big_r in zip(stones.x, stones.y, stones.h, stones.a, stones.r, strict=True):
        i0, i1 = max(0, int((cx - a - x_start) / res)), min(nx, int((cx + a - x_start) / res) + 2)
        j0, j1 = max(0, int((cy - a + half_width) / res)), min(ny, int((cy + a + half_width) / res) + 2)
        dx = xs[i0:i1][None, :] - cx
        dy = ys[j0:j1][:, None] - cy
        r2 = dx * dx + dy * dy
        cap = np.where(r2 < big_r * big_r, np.sqrt(np.clip(big_r * big_r - r2, 0, None)) - (big_r - h), 0.0)
        np.maximum(z[j0:j1, i0:i1], np.clip(cap, 0, None), out=z[j0:j1, i0:i1])
    return HeightMap(x0=x_start, y0=-half_width, res=res, z=z)
