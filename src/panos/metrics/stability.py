"""The paper's stability metrics (DESIGN §3), used by every evaluation in the project.

Jerk: per IMU ``J_i(t) = ‖d a_i / dt‖`` by finite differences over that IMU's own timestamps, so
uneven sampling and dropped samples do not bias it; the run's figure is the time-weighted mean.

Vibration cost (the paper leaves it undefined; this definition is fixed for the project): from the
joint positions, the vertical hip-to-foot extension of each leg by planar forward kinematics,
``h(t) = L_thigh·cos(q_thigh) + L_calf·cos(q_thigh + q_calf)``; the cost is the mean over legs of
the standard deviation of ``h`` over the run, in centimetres. A leg that is jolted by the ground or
buckles under load moves its foot up and down relative to the body more, which raises it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike

#: IMU names in the paper's table order: four trunk corners, then the front centre.
IMU_NAMES: tuple[str, ...] = ("FR", "FL", "HR", "HL", "HC")

#: Thigh and calf lengths (m) of the robots the presets know, for the vibration cost.
LEG_LENGTHS_M: dict[str, tuple[float, float]] = {
    "go2": (0.213, 0.213),
    "spot": (0.3205, 0.37),
}


def _intervals(t_s: ArrayLike, acc_xyz: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Valid sampling intervals of one IMU: (t_mid, dt, ‖Δa‖), dropping duplicated or
    out-of-order stamps (they carry no derivative) and non-finite samples."""
    t = np.asarray(t_s, dtype=np.float64).reshape(-1)
    acc = np.asarray(acc_xyz, dtype=np.float64).reshape(len(t), -1)
    if len(t) < 2:
        return np.empty(0), np.empty(0), np.empty(0)
    dt = np.diff(t)
    da = np.diff(acc, axis=0)
    keep = (dt > 0) & np.isfinite(da).all(axis=1)
    t_mid = (t[1:] + t[:-1])[keep] / 2
    return t_mid, dt[keep], np.linalg.norm(da[keep], axis=1)


def jerk_series(t_s: ArrayLike, acc_xyz: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    """Jerk magnitude between consecutive samples of one IMU.

    Args:
        t_s: (N,) sample times in seconds.
        acc_xyz: (N, 3) linear acceleration in m/s².

    Returns:
        ``(t_mid, jerk)``: interval midpoints and ``‖Δa/Δt‖`` in m/s³ for each valid interval.
    """
    t_mid, dt, da = _intervals(t_s, acc_xyz)
    return t_mid, da / dt if len(dt) else dt


def imu_jerk(t_s: ArrayLike, acc_xyz: ArrayLike) -> float:
    """Time-averaged jerk magnitude (m/s³) of one IMU over a run; NaN without a valid interval.

    ``Σ‖Δa‖ / ΣΔt`` is the time average of ``‖da/dt‖`` with a piecewise-constant derivative per
    interval, which stays right when the IMU's sampling is uneven.
    """
    _, dt, da = _intervals(t_s, acc_xyz)
    return float(da.sum() / dt.sum()) if len(dt) else float("nan")


def five_imu_jerk(samples: Mapping[str, tuple[ArrayLike, ArrayLike]]) -> dict[str, float]:
    """Per-IMU mean jerk for every IMU in ``samples`` (name -> (t_s, acc_xyz))."""
    return {name: imu_jerk(t, acc) for name, (t, acc) in samples.items()}


def mean_jerk(per_imu: Mapping[str, float]) -> float:
    """``J̄ = (1/n) Σ_i J_i``, the mean over the IMUs (the paper's five)."""
    values = [v for v in per_imu.values() if np.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")


def leg_extension_m(joint_positions: ArrayLike, robot: str = "go2") -> np.ndarray:
    """Vertical hip-to-foot extension of each leg by planar forward kinematics.

    Args:
        joint_positions: (T, n_legs, 3) hip, thigh and calf angles in radians (go2/Spot
            convention: thigh angle from the vertical, calf relative to the thigh).
        robot: key of :data:`LEG_LENGTHS_M`.

    Returns:
        (T, n_legs) extension in metres.
    """
    q = np.asarray(joint_positions, dtype=np.float64)
    if q.ndim != 3 or q.shape[2] != 3:
        raise ValueError(f"joint_positions must be (T, legs, 3), got {q.shape}")
    if robot not in LEG_LENGTHS_M:
        raise ValueError(f"unknown robot {robot!r} for leg lengths; known: {sorted(LEG_LENGTHS_M)}")
    thigh_len, calf_len = LEG_LENGTHS_M[robot]
    thigh, calf = q[..., 1], q[..., 2]
    return np.asarray(thigh_len * np.cos(thigh) + calf_len * np.cos(thigh + calf))


def vibration_cost_cm(joint_positions: ArrayLike, robot: str = "go2") -> float:
    """Vibration cost in cm: mean over legs of std over time of the leg extension (module doc)."""
    ext = leg_extension_m(joint_positions, robot)
    if ext.shape[0] < 2:
        return float("nan")
    ext = ext[np.isfinite(ext).all(axis=1)]
    return float(100.0 * ext.std(axis=0).mean()) if len(ext) >= 2 else float("nan")


def improvement(baseline: float, method: float) -> float:
    """``(baseline − method) / baseline``: the fraction by which ``method`` lowers a cost."""
    if not np.isfinite(baseline) or baseline == 0 or not np.isfinite(method):
        return float("nan")
    return float((baseline - method) / baseline)


def mean_of(values: Sequence[float]) -> float:
    """Mean of the finite values, NaN if none."""
    arr = np.asarray([v for v in values if v is not None], dtype=np.float64)
    arr = arr[np.isfinite(arr)]
    return float(arr.mean()) if arr.size else float("nan")
