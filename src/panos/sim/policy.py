"""The Go2 velocity-tracking locomotion policy (robot_lab, ONNX) and its observation layout.

Interface (docs/course.md, "What the measurement prototype established"): 50 Hz; obs (45) = [base
angular velocity × 0.25, projected gravity, command (vx, vy, wz), joint pos − default, joint vel ×
0.05, last action]; joint targets = default + action × [0.125, 0.25, 0.25] × 4; joints FR, FL, RR,
RL × hip, thigh, calf.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort

DEFAULT_POSE = np.array([0.0, 0.8, -1.5] * 4)
ACTION_SCALE = np.array([0.125, 0.25, 0.25] * 4)
ANG_VEL_SCALE = 0.25
JOINT_VEL_SCALE = 0.05
OBS_CLIP = 100.0


def projected_gravity(quat_wxyz: np.ndarray) -> np.ndarray:
    """Gravity direction (unit, pointing down) in the body frame for a w, x, y, z quaternion."""
    w, x, y, z = quat_wxyz
    return np.array([-2 * (x * z - w * y), -2 * (y * z + w * x), -(1 - 2 * (x * x + y * y))])


class LocomotionPolicy:
    """ONNX policy on one CPU thread (deterministic, and one core per simulation process)."""

    def __init__(self, path: str | Path) -> None:
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = 1
        opts.inter_op_num_threads = 1
        self._session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        inp, out = self._session.get_inputs()[0], self._session.get_outputs()[0]
        if inp.name != "obs" or list(inp.shape) != [1, 45] or list(out.shape) != [1, 12]:
            raise RuntimeError(f"unexpected policy interface: {inp.name}{inp.shape} -> {out.name}{out.shape}")
        self._out = out.name
        self._buf = np.zeros((1, 45), dtype=np.float32)

    def observation(
        self,
        ang_vel_body: np.ndarray,
        quat_wxyz: np.ndarray,
        command: tuple[float, float, float],
        joint_pos: np.ndarray,
        joint_vel: np.ndarray,
        last_action: np.ndarray,
    ) -> np.ndarray:
        """Assemble the 45-vector (policy joint order) into the session's input buffer."""
        b = self._buf[0]
        b[0:3] = ang_vel_body * ANG_VEL_SCALE
        b[3:6] = projected_gravity(quat_wxyz)
        b[6:9] = command
        b[9:21] = joint_pos - DEFAULT_POSE
        b[21:33] = joint_vel * JOINT_VEL_SCALE
        b[33:45] = last_action
        np.clip(self._buf, -OBS_CLIP, OBS_CLIP, out=self._buf)
        return self._buf

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Action (12,) for an observation from :meth:`observation`."""
        out = self._session.run([self._out], {"obs": obs})[0][0]
        return np.clip(out.astype(np.float64), -OBS_CLIP, OBS_CLIP)

    @staticmethod
    def targets(action: np.ndarray) -> np.ndarray:
        """Joint position targets for an action."""
        return DEFAULT_POSE + action * ACTION_SCALE
