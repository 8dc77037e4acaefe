"""The Go2 stepping loop: policy at 50 Hz, PD torque with a first-order actuator lag at 400 Hz.

One :meth:`Go2.step` is one control tick: the policy sees the state, its joint targets are held for
``substeps`` physics steps, and the five accelerometers are sampled every other step (200 Hz).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from panos.sim.assets import go2_assets
from panos.sim.policy import DEFAULT_POSE, LocomotionPolicy
from panos.sim.world import World


@dataclass(frozen=True)
class ActuatorConfig:
    """PD and actuator model of the Go2, lag fitted by the measurement prototype.

    See ``docs/course.md``, "What the measurement prototype established".
    """

    kp: float = 20.0
    kd: float = 0.5
    torque_lag_s: float = 0.0151
    substeps: int = 8  # 8 × 2.5 ms = 20 ms: the 50 Hz policy period
    imu_every: int = 2  # accelerometers every 2 physics steps: 200 Hz


@dataclass(frozen=True)
class ImuBlock:
    """Accelerometer samples of one tick: times (n,) s and accelerations (n, 5, 3) m/s², plus x (n,)."""

    t_s: np.ndarray
    acc: np.ndarray
    x_m: np.ndarray


def yaw_of(quat_wxyz: np.ndarray) -> float:
    """Heading (rad) of a w, x, y, z quaternion."""
    w, x, y, z = quat_wxyz
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class Go2:
    """The simulated robot in one world.

    Args:
        world: a compiled world.
        actuator: PD/actuator settings.
        policy: a locomotion policy (one is loaded from the shipped ONNX file if None).
    """

    def __init__(
        self, world: World, actuator: ActuatorConfig | None = None, policy: LocomotionPolicy | None = None
    ) -> None:
        self.world = world
        self.model = world.model
        self.data = mujoco.MjData(self.model)
        self.act_cfg = actuator or ActuatorConfig()
        self.policy = policy or LocomotionPolicy(go2_assets().policy)
        self.last_action = np.zeros(12)
        self.applied = np.zeros(12)
        self._alpha = self.model.opt.timestep / (self.act_cfg.torque_lag_s + self.model.opt.timestep)
        n = self.act_cfg.substeps // self.act_cfg.imu_every
        self._imu_t = np.zeros(n)
        self._imu_acc = np.zeros((n, len(world.imu_adr), 3))
        self._imu_x = np.zeros(n)
        self._imu_idx = (world.imu_adr[:, None] + np.arange(3)[None, :]).reshape(-1)
        # The PD loop runs in the model's joint order, where joints, dofs and actuators are
        # contiguous: slices are views (no gather per substep), and elementwise arithmetic gives
        # the same bits in any order. ``applied`` stays in the policy's order for the messages.
        order = np.argsort(world.qpos_adr, kind="stable")
        self._to_model = order
        self._qpos = _span(world.qpos_adr[order])
        self._qvel = _span(world.dof_adr[order])
        self._ctrl = _span(world.actuators[order])
        self._lim_m = world.torque_limit[order].copy()
        self._neg_lim_m = -self._lim_m
        self._applied_m = np.zeros(12)
        self._err = np.zeros(12)
        self._damp = np.zeros(12)
        sensors_off = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        # Sensors (the accelerometers) are only read every ``imu_every`` steps; their stage
        # changes no state, so it is skipped in between: same physics, same samples.
        self._flags_read = int(self.model.opt.disableflags)
        self._flags_skip = self._flags_read | sensors_off
        self._only_imu_sensors = self.model.nsensor == len(world.imu_adr)

    @property
    def control_dt(self) -> float:
        """Control period (s)."""
        return self.act_cfg.substeps * self.model.opt.timestep

    @property
    def time_s(self) -> float:
        """Simulation time (s)."""
        return float(self.data.time)

    def reset(self, x: float, y: float, yaw: float, rng: np.random.Generator) -> None:
        """Stand the robot at (x, y) with heading ``yaw`` in the default pose, feet on the ground.

        The joint angles get a small seeded perturbation (so seeds differ even on flat ground). The
        simulation clock keeps running across resets (bag stamps stay monotonic).
        """
        t = self.data.time
        mujoco.mj_resetData(self.model, self.data)
        self.data.time = t
        d = self.data
        d.qpos[0:3] = [x, y, 0.5]
        d.qpos[3:7] = [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]
        d.qpos[self.world.qpos_adr] = DEFAULT_POSE + rng.uniform(-0.03, 0.03, 12)
        mujoco.mj_forward(self.model, d)
        feet = self.world.feet_geoms
        ground = max(
            self.world.ground_height(float(d.geom_xpos[g, 0]), float(d.geom_xpos[g, 1])) for g in feet
        )
        low = min(float(d.geom_xpos[g, 2] - self.model.geom_size[g, 0]) for g in feet)
        d.qpos[2] -= low - ground - 0.001
        mujoco.mj_forward(self.model, d)
        self.last_action[:] = 0.0
        self.applied[:] = 0.0
        self._applied_m[:] = 0.0

    # --- state in the policy's joint order -------------------------------------------------
    def joint_pos(self) -> np.ndarray:
        """Joint angles (12,) rad."""
        return self.data.qpos[self.world.qpos_adr]

    def joint_vel(self) -> np.ndarray:
        """Joint velocities (12,) rad/s."""
        return self.data.qvel[self.world.dof_adr]

    def base_pos(self) -> np.ndarray:
        """Trunk position (3,) in the world (= odom) frame."""
        return self.data.qpos[0:3]

    def base_quat(self) -> np.ndarray:
        """Trunk orientation, w, x, y, z."""
        return self.data.qpos[3:7]

    def base_rotation(self) -> np.ndarray:
        """Trunk rotation matrix (3, 3), body to world."""
        return self.data.xmat[self.world.trunk_body].reshape(3, 3)

    def lin_vel_body(self) -> np.ndarray:
        """Trunk linear velocity (3,) in the body frame (free-joint qvel is world-frame)."""
        return self.base_rotation().T @ self.data.qvel[0:3]

    def ang_vel_body(self) -> np.ndarray:
        """Trunk angular velocity (3,) in the body frame (free-joint qvel[3:6] is body-frame)."""
        return self.data.qvel[3:6]

    def step(self, vx: float, vy: float, wz: float) -> ImuBlock:
        """Run one control tick at command (vx, vy, wz) and return its accelerometer samples."""
        m, d, cfg = self.model, self.data, self.act_cfg
        obs = self.policy.observation(
            self.ang_vel_body(),
            self.base_quat(),
            (vx, vy, wz),
            self.joint_pos(),
            self.joint_vel(),
            self.last_action,
        )
        self.last_action = self.policy.act(obs)
        target = self.policy.targets(self.last_action)[self._to_model]
        # views into the state (a model whose joints are not contiguous would need a gather here)
        qpos, qvel, ctrl = d.qpos[self._qpos], d.qvel[self._qvel], d.ctrl[self._ctrl]
        lim, neg_lim, applied, err, damp = (
            self._lim_m,
            self._neg_lim_m,
            self._applied_m,
            self._err,
            self._damp,
        )
        kp, kd, alpha, every = cfg.kp, cfg.kd, self._alpha, cfg.imu_every
        skip = self._only_imu_sensors and every > 1
        opt, step = m.opt, mujoco.mj_step
        k = 0
        for s in range(cfg.substeps):
            # torque = clip(kp (target - q) - kd qd, ±lim); applied += alpha (torque - applied)
            np.subtract(target, qpos, out=err)
            np.multiply(kp, err, out=err)
            np.multiply(kd, qvel, out=damp)
            np.subtract(err, damp, out=err)
            np.maximum(err, neg_lim, out=err)
            np.minimum(err, lim, out=err)
            np.subtract(err, applied, out=err)
            np.multiply(alpha, err, out=err)
            np.add(applied, err, out=applied)
            ctrl[:] = applied
            read = (s + 1) % every == 0
            if skip:
                opt.disableflags = self._flags_read if read else self._flags_skip
            step(m, d)
            if read:
                self._imu_t[k] = d.time
                self._imu_acc[k] = d.sensordata[self._imu_idx].reshape(-1, 3)
                self._imu_x[k] = d.qpos[0]
                k += 1
        if skip:
            opt.disableflags = self._flags_read
        self.applied[self._to_model] = applied
        return ImuBlock(t_s=self._imu_t.copy(), acc=self._imu_acc.copy(), x_m=self._imu_x.copy())


def _span(index: np.ndarray) -> slice:
    """``index`` as a slice (a view, not a gather); the Go2's joints are contiguous in the model."""
    lo = int(index[0])
    if not np.array_equal(index, np.arange(lo, lo + len(index))):
        raise ValueError(f"joint addresses are not contiguous in the model: {index.tolist()}")
    return slice(lo, lo + len(index))
