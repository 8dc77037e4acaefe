"""Build the MuJoCo world: the Go2 with its fitted dynamics, sensors, payload, camera and a course.

Everything is built with ``mujoco.MjSpec`` from the shipped MJCF; nothing is global, so any number
of worlds (different courses, payloads, seeds) coexist in one process.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from panos.sim.assets import go2_assets
from panos.sim.capmesh import add_cap_meshes
from panos.sim.courses import Course, get_course
from panos.sim.payload import PAYLOAD_BODY, add_payload, schedule_of
from panos.sim.terrain import (
    FOOT_ROLLING_FRICTION,
    FOOT_SOLIMP,
    FOOT_TORSIONAL_FRICTION,
    GROUND_CONDIM,
    GROUND_PRIORITY,
    HeightMap,
    Stones,
    Terrain,
    get_terrain,
    height_map,
    make_stones,
)

#: Legs in the policy's order, and the 12 joints (leg × hip, thigh, calf) in that order.
LEGS: tuple[str, ...] = ("FR", "FL", "RR", "RL")
JOINT_NAMES: tuple[str, ...] = tuple(
    f"{leg}_{part}_joint" for leg in LEGS for part in ("hip", "thigh", "calf")
)
#: Accelerometers on the trunk's top plate (collision box half-size 0.1881 × 0.04675 × 0.057 m).
IMU_SITES: dict[str, tuple[float, float, float]] = {
    "FR": (0.18, -0.045, 0.057),
    "FL": (0.18, 0.045, 0.057),
    "HR": (-0.18, -0.045, 0.057),
    "HL": (-0.18, 0.045, 0.057),
    "HC": (0.19, 0.0, 0.057),
}


@dataclass(frozen=True)
class FittedDynamics:
    """Dynamics parameters fitted to the real Go2 by the measurement prototype (docs/course.md)."""

    armature: float = 0.00712
    damping: float = 0.2850
    frictionloss: float = 0.3650
    trunk_mass_scale: float = 0.9412
    trunk_inertia_scale: float = 0.8601
    trunk_com_x: float = -0.006845
    leg_mass_scale: float = 1.616


@dataclass(frozen=True)
class CameraConfig:
    """Front RGB camera on the trunk, tilted down to see the ground ahead."""

    width: int = 224
    height: int = 224
    rate_hz: float = 10.0
    fovy_deg: float = 70.0
    pitch_down_deg: float = 30.0
    pos: tuple[float, float, float] = (0.34, 0.0, 0.05)


@dataclass(frozen=True)
class WorldConfig:
    """What to build.

    Attributes:
        course: course name (see :mod:`panos.sim.courses`).
        payload_kg: mass of the box fixed on the trunk's top plate (0 = none), 0 to 5 kg.
        payload_xy_m: payload centre on the top plate, trunk frame (x forward, y left).
        payload_half_size_m: half extents of the payload box.
        payload_schedule: changes of the load along the walk, ``((x_m, kg), …)``: from x on the
            load is kg (ramped; :mod:`panos.sim.payload`). Empty: ``payload_kg`` throughout.
        seed: draws the stones (same seed, same world).
        visual: keep the visual meshes and add textures and the camera (needed to render).
        camera: the camera's settings.
        dynamics: the fitted dynamics.
        timestep_s: physics step (400 Hz, the PD rate).
    """

    course: str = "mixed"
    payload_kg: float = 0.0
    payload_xy_m: tuple[float, float] = (0.0, 0.0)
    payload_half_size_m: tuple[float, float, float] = (0.08, 0.06, 0.025)
    payload_schedule: tuple[tuple[float, float], ...] = ()
    seed: int = 0
    visual: bool = False
    camera: CameraConfig = field(default_factory=CameraConfig)
    dynamics: FittedDynamics = field(default_factory=FittedDynamics)
    timestep_s: float = 0.0025


def world_for_run(
    world: WorldConfig | None,
    course: str,
    payload_kg: float,
    seed: int,
    payload_schedule: Sequence[Sequence[float]] = (),
) -> WorldConfig:
    """The world of one walk (a run or a teaching bag): ``world``'s settings with the walk's course,
    start load and seed; the walk's load changes, or else the ones ``world`` already carries.

    Raises:
        ValueError: a change outside the payload range (:func:`panos.sim.payload.schedule_of`).
    """
    base = world or WorldConfig()
    return replace(
        base,
        course=course,
        payload_kg=float(payload_kg),
        seed=int(seed),
        payload_schedule=schedule_of(payload_schedule) or base.payload_schedule,
    )


@dataclass
class World:
    """A compiled world and the indices the stepping loop needs.

    Attributes:
        model: the compiled model.
        config: what it was built from.
        course: the course it holds.
        height_maps: per patch index, the ground height map (patches without stones: none).
        geom_is_terrain: (ngeom,) bool, true for ground boxes and stones.
        geom_patch: (ngeom,) patch index of each terrain geom (-1 elsewhere).
        feet_geoms: (4,) foot geom ids in :data:`LEGS` order.
        fall_geoms: (ngeom,) bool, trunk and payload geoms (touching terrain = fall).
        qpos_adr / dof_adr / actuators: per joint of :data:`JOINT_NAMES`.
        torque_limit: (12,) actuator torque limits.
        trunk_body: body id of the trunk.
        imu_adr: (5,) sensordata address of each accelerometer, :data:`IMU_SITES` order.
        camera_id: camera id, or -1 without visuals.
        n_stones: stones per patch name.
        stone_geoms: geom ids of all stones (collision; in a visual world drawn through
            ``cap_geoms`` instead).
        cap_geoms: visual worlds: geom ids of the cap meshes (each holds the caps of one
            :data:`CAP_CHUNK_M` stretch of a patch; the camera culls far ones); empty otherwise.
        cap_x: (len(cap_geoms), 2) x range of each cap mesh's stretch.
    """

    model: mujoco.MjModel
    config: WorldConfig
    course: Course
    height_maps: dict[int, HeightMap]
    geom_is_terrain: np.ndarray
    geom_patch: np.ndarray
    feet_geoms: np.ndarray
    fall_geoms: np.ndarray
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    actuators: np.ndarray
    torque_limit: np.ndarray
    trunk_body: int
    imu_adr: np.ndarray
    camera_id: int
    n_stones: dict[str, int]
    stone_geoms: np.ndarray
    cap_geoms: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    cap_x: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def ground_height(self, x: float, y: float) -> float:
        """Height of the ground (stone caps included) under (x, y)."""
        hm = self.height_maps.get(self.course.patch_index(x))
        return hm.at(x, y) if hm is not None else 0.0


def _apply_dynamics(spec: mujoco.MjSpec, dyn: FittedDynamics) -> None:
    for name in JOINT_NAMES:
        joint = spec.joint(name)
        joint.armature = dyn.armature
        joint.frictionloss = dyn.frictionloss
        joint.damping = [dyn.damping, 0.0, 0.0]
    trunk = spec.body("base")
    trunk.mass *= dyn.trunk_mass_scale
    trunk.inertia = np.asarray(trunk.inertia) * dyn.trunk_inertia_scale
    trunk.ipos = np.asarray(trunk.ipos) + np.array([dyn.trunk_com_x, 0.0, 0.0])
    for leg in LEGS:
        for part in ("thigh", "calf"):
            body = spec.body(f"{leg}_{part}")
            body.mass *= dyn.leg_mass_scale
            body.inertia = np.asarray(body.inertia) * dyn.leg_mass_scale


def _no_self_collision(spec: mujoco.MjSpec) -> None:
    """Robot geoms collide with the terrain but not with each other.

    The policy was trained (robot_lab / Isaac Lab Go2) without self-collisions; with them, a leg
    that swings close to its own hip on flat ground caught on it and tripped the robot. Robot
    geoms get contype 1, conaffinity 0; terrain geoms (added later) contype 0, conaffinity 1.
    """
    for geom in spec.geoms:
        if geom.contype or geom.conaffinity:
            geom.contype, geom.conaffinity = 1, 0


def _add_sensors(spec: mujoco.MjSpec) -> None:
    trunk = spec.body("base")
    for name, pos in IMU_SITES.items():
        trunk.add_site(name=f"imu_{name}", pos=list(pos), size=[0.005, 0.0, 0.0])
        spec.add_sensor(
            name=f"acc_{name}",
            type=mujoco.mjtSensor.mjSENS_ACCELEROMETER,
            objtype=mujoco.mjtObj.mjOBJ_SITE,
            objname=f"imu_{name}",
        )


def _add_camera(spec: mujoco.MjSpec, cam: CameraConfig) -> None:
    # MuJoCo cameras look along their -z axis with +y up: x = body -y (image right),
    # y = (sin θ, 0, cos θ), so -z = (cos θ, 0, -sin θ) points forward and down by θ.
    th = math.radians(cam.pitch_down_deg)
    xaxis = np.array([0.0, -1.0, 0.0])
    yaxis = np.array([math.sin(th), 0.0, math.cos(th)])
    zaxis = np.cross(xaxis, yaxis)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.stack([xaxis, yaxis, zaxis], axis=1).reshape(-1))
    spec.body("base").add_camera(name="front", pos=list(cam.pos), quat=quat.tolist(), fovy=cam.fovy_deg)


def _terrain_material(spec: mujoco.MjSpec, terrain: Terrain, key: str, size_x: float, size_y: float) -> str:
    look = terrain.look
    tex = spec.add_texture(
        name=f"tex_{key}",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        width=128,
        height=128,
        rgb1=list(look.rgb1),
        rgb2=list(look.rgb2),
        mark=mujoco.mjtMark.mjMARK_RANDOM,
        random=look.mark_fraction,
        markrgb=list(look.mark_rgb),
    )
    del tex
    mat = spec.add_material(name=f"mat_{key}")
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"tex_{key}"
    # texrepeat over the whole box face: tiles per metre × extent
    mat.texrepeat = [look.texrepeat_per_m * size_x, look.texrepeat_per_m * size_y]
    mat.texuniform = False
    mat.specular = 0.0
    mat.shininess = 0.0
    mat.reflectance = 0.0
    return f"mat_{key}"


#: Ground prism depth and the run of its sloped ends per metre of depth (see _prism_vertices).
_PRISM_DEPTH_M = 0.3
_PRISM_SLOPE_RUN = 10.0


def _prism_vertices(x0: float, x1: float, half_w: float) -> list[float]:
    """Vertices of one patch's ground: a convex prism, top [x0, x1] at z = 0, ends sloping 1:10.

    Why not boxes: the fitted feet are soft (solimp width 22 mm) and sink 1-3 cm; a foot whose
    centre sinks near the vertical end faces of two abutting (or overlapping) boxes is pushed
    sideways by them: it was wedged in the crack (a stall) or launched (a somersault on flat
    ground). Neighbouring prisms overlap below the surface along shallow end faces, so every face
    a foot can touch near a border has a near-vertical normal.
    """
    run = _PRISM_DEPTH_M * _PRISM_SLOPE_RUN
    verts = []
    for x, z in ((x0, 0.0), (x1, 0.0), (x0 - run, -_PRISM_DEPTH_M), (x1 + run, -_PRISM_DEPTH_M)):
        for y in (-half_w, half_w):
            verts += [x, y, z]
    return verts


def _ground_geom_params(geom: mujoco.MjsGeom, terrain: Terrain) -> None:
    geom.contype, geom.conaffinity = 0, 1  # touched by the robot, never by other terrain
    geom.priority = GROUND_PRIORITY
    geom.condim = GROUND_CONDIM
    geom.friction = [terrain.friction, FOOT_TORSIONAL_FRICTION, FOOT_ROLLING_FRICTION]
    geom.solref = list(terrain.solref)
    geom.solimp = list(FOOT_SOLIMP)


#: Stone geoms of a visual world are moved to this (hidden) group: their cap meshes are drawn.
STONE_COLLISION_GROUP = 3


def _add_course(
    spec: mujoco.MjSpec, course: Course, rng: np.random.Generator, visual: bool
) -> tuple[dict[int, HeightMap], dict[str, int], list[tuple[str, int]], list[tuple[str, float, float]]]:
    """Ground boxes (one per patch, plus concrete run-up and run-out) and stones.

    Returns height maps, stone counts, (geom name prefix, patch index) to map geoms back and, in
    a visual world, the cap meshes (name, x range) that draw the stones.
    """
    wb = spec.worldbody
    half_w = course.ground_half_width_m
    segments: list[tuple[int, float, float]] = [(0, course.start_x_m - 3.0, 0.0)]
    segments += [(i, p.x_start, p.x_end) for i, p in enumerate(course.patches)]
    last = len(course.patches) - 1
    segments.append((last, course.length_m, course.length_m + course.run_out_m + 2.0))
    tags: list[tuple[str, int]] = []
    for k, (i, x0, x1) in enumerate(segments):
        # run-up and run-out are concrete whatever the first/last patch is
        terrain = course.patches[i].spec if 0 < k < len(segments) - 1 else get_terrain("concrete")
        name = f"ground_{k}"
        spec.add_mesh(name=f"mesh_{name}", uservert=_prism_vertices(x0, x1, half_w))
        geom = wb.add_geom(
            name=name,
            type=mujoco.mjtGeom.mjGEOM_MESH,
            meshname=f"mesh_{name}",
            group=3,  # collision only; a flat box shows the patch in the camera
            rgba=[*terrain.look.rgb1, 1.0],
        )
        _ground_geom_params(geom, terrain)
        if visual:
            look = wb.add_geom(
                name=f"look_{k}",
                type=mujoco.mjtGeom.mjGEOM_BOX,
                size=[(x1 - x0) / 2, half_w, 0.0005],
                pos=[(x0 + x1) / 2, 0.0, 0.0],
                contype=0,
                conaffinity=0,
                group=0,
            )
            look.material = _terrain_material(spec, terrain, name, x1 - x0, 2 * half_w)
        patch_idx = i if 0 < k < len(segments) - 1 else (-2 if k == 0 else -3)
        tags.append((name, patch_idx))
    heights: dict[int, HeightMap] = {}
    counts: dict[str, int] = {}
    patch_stones: dict[int, Stones] = {}
    hw = course.stone_half_width_m
    for i, patch in enumerate(course.patches):
        terrain = patch.spec
        if terrain.stones is None:
            continue
        stones = make_stones(terrain.stones, patch.x_start, patch.x_end, hw, rng)
        counts[patch.name] = len(stones)
        patch_stones[i] = stones
        heights[i] = height_map(stones, patch.x_start, patch.x_end, hw)
        # Stones are geoms of the world body: MuJoCo's midphase then tests a robot body against
        # them through the world body's static BVH. (Static bodies of 1 m of stones each were twice
        # as slow per step: every body's bounds are recomputed every step.)
        for j in range(len(stones)):
            geom = wb.add_geom(
                name=f"stone_{i}_{j}",
                type=mujoco.mjtGeom.mjGEOM_SPHERE,
                size=[float(stones.r[j]), 0.0, 0.0],
                pos=[float(stones.x[j]), float(stones.y[j]), float(stones.h[j] - stones.r[j])],
                rgba=list(terrain.look.stone_rgba),
                group=STONE_COLLISION_GROUP if visual else 0,
            )
            _ground_geom_params(geom, terrain)
    # Appended after every colliding geom, so their ids (and the physics) are those of a world
    # without the meshes.
    caps = add_cap_meshes(spec, course, patch_stones) if visual else []
    return heights, counts, tags, caps


def build_world(cfg: WorldConfig) -> World:
    """Compile the world described by ``cfg`` (deterministic in ``cfg.seed``)."""
    assets = go2_assets()
    course = get_course(cfg.course)
    rng = np.random.default_rng(1000 + cfg.seed)
    spec = mujoco.MjSpec.from_file(str(assets.mjcf))
    spec.meshdir = str(assets.meshdir)
    for key in list(spec.keys):
        spec.delete(key)
    if not cfg.visual:  # visual meshes do not collide (contype 0): drop them and their meshes
        for geom in list(spec.geoms):
            if geom.classname.name == "visual":
                spec.delete(geom)
        for mesh in list(spec.meshes):
            spec.delete(mesh)
    spec.option.timestep = cfg.timestep_s
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 100.0
    _apply_dynamics(spec, cfg.dynamics)
    _no_self_collision(spec)
    _add_sensors(spec)
    add_payload(spec, cfg)
    if cfg.visual:
        _add_camera(spec, cfg.camera)
        spec.visual.quality.offsamples = 0  # no multisampling: ~35 ms per frame on llvmpipe
        spec.visual.quality.shadowsize = 0
        # Coarse spheres (8 × 4): only a few-cm cap of each large, buried stone sphere shows, and
        # the default 28 × 16 tessellation of ~1800 stones dominated the frame time (4× slower).
        spec.visual.quality.numslices = 8
        spec.visual.quality.numstacks = 4
        # znear is relative to the model extent (~20 m here): the default clipped the ground in the
        # lower part of the frame and showed the buried stone spheres through it.
        spec.visual.map.znear = 0.002
        spec.visual.headlight.ambient = [0.5, 0.5, 0.5]
        spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
        spec.visual.global_.offwidth = max(cfg.camera.width, 64)
        spec.visual.global_.offheight = max(cfg.camera.height, 64)
    heights, counts, tags, caps = _add_course(spec, course, rng, cfg.visual)
    model = spec.compile()
    return _index(model, cfg, course, heights, counts, tags, caps)


def _index(
    model: mujoco.MjModel,
    cfg: WorldConfig,
    course: Course,
    heights: dict[int, HeightMap],
    counts: dict[str, int],
    tags: list[tuple[str, int]],
    caps: list[tuple[str, float, float]],
) -> World:
    ngeom = model.ngeom
    geom_patch = np.full(ngeom, -1, dtype=np.int64)
    is_terrain = np.zeros(ngeom, dtype=bool)
    for name, patch_idx in tags:
        gid = model.geom(name).id
        is_terrain[gid] = True
        geom_patch[gid] = max(patch_idx, 0) if patch_idx != -3 else len(course.patches) - 1
    stone_ids = []
    for gid in range(ngeom):
        name = model.geom(gid).name
        if name.startswith("stone_"):
            is_terrain[gid] = True
            geom_patch[gid] = int(name.split("_")[1])
            stone_ids.append(gid)
    trunk = model.body("base").id
    fall_geoms = (model.geom_bodyid == trunk) & (model.geom_contype > 0)
    if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, PAYLOAD_BODY) >= 0:
        # the box, also while a schedule has it massless (and not colliding) for now
        fall_geoms |= model.geom_bodyid == model.body(PAYLOAD_BODY).id
    jids = [model.joint(n).id for n in JOINT_NAMES]
    act_of = {int(model.actuator_trnid[a, 0]): a for a in range(model.nu)}
    actuators = np.array([act_of[j] for j in jids])
    imu_adr = np.array([model.sensor_adr[model.sensor(f"acc_{n}").id] for n in IMU_SITES])
    camera_id = model.camera("front").id if cfg.visual else -1
    return World(
        model=model,
        config=cfg,
        course=course,
        height_maps=heights,
        geom_is_terrain=is_terrain,
        geom_patch=geom_patch,
        feet_geoms=np.array([model.geom(leg).id for leg in LEGS]),
        fall_geoms=fall_geoms,
        qpos_adr=model.jnt_qposadr[jids].copy(),
        dof_adr=model.jnt_dofadr[jids].copy(),
        actuators=actuators,
        torque_limit=model.actuator_ctrlrange[actuators, 1].copy(),
        trunk_body=trunk,
        imu_adr=imu_adr,
        camera_id=camera_id,
        n_stones=counts,
        stone_geoms=np.array(stone_ids, dtype=np.int64),
        cap_geoms=np.array([model.geom(name).id for name, _, _ in caps], dtype=np.int64),
        cap_x=np.array([[x0, x1] for _, x0, x1 in caps], dtype=float).reshape(-1, 2),
    )
