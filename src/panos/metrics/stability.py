"""The paper's stability metrics (README.md, "Metrics"), used by every evaluation in the project.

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


class JerkAccumulator:
    """:func:`imu_jerk` over a stream of samples fed in blocks, in constant memory.

    The sample closing one block and opening the next is carried over, so feeding a series in any
    split gives exactly :func:`imu_jerk` of the whole series. Intervals longer than ``max_dt_s`` are
    gaps: they are counted and left out (a derivative is never taken across missing data).

    Args:
        max_dt_s: longest interval still treated as consecutive samples (``inf``: no gap rule).
    """

    def __init__(self, max_dt_s: float = float("inf")) -> None:
        self.max_dt_s = max_dt_s
        self.sum_da = 0.0
        """Sum of ``‖Δa‖`` over the valid intervals (m/s²)."""
        self.sum_dt = 0.0
        """Sum of their lengths (s)."""
        self.samples = 0
        self.gaps: list[tuple[float, float]] = []
        """``(start_s, length_s)`` of every interval longer than ``max_dt_s``."""
        self._last: tuple[float, np.ndarray] | None = None

    def add(self, t_s: ArrayLike, acc_xyz: ArrayLike) -> None:
        """Feed samples (in time order); a block may be of any length."""
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        if not len(t):
            return
        acc = np.asarray(acc_xyz, dtype=np.float64).reshape(len(t), -1)
        self.samples += len(t)
        if self._last is not None:
            t = np.concatenate([[self._last[0]], t])
            acc = np.concatenate([self._last[1][None, :], acc])
        self._last = (float(t[-1]), acc[-1].copy())
        t_mid, dt, da = _intervals(t, acc)
        gap = dt > self.max_dt_s
        for mid, length in zip(t_mid[gap], dt[gap], strict=True):
            self.gaps.append((float(mid - length / 2), float(length)))
        self.sum_da += float(da[~gap].sum())
        self.sum_dt += float(dt[~gap].sum())

    @property
    def value(self) -> float:
        """Time-averaged jerk magnitude (m/s³) so far; NaN without a valid interval."""
        return self.sum_da / self.sum_dt if self.sum_dt > 0 else float("nan")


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


class VibrationAccumulator:
    """:func:`vibration_cost_cm` over joint positions fed in blocks, in constant memory.

    Keeps, per leg, the count, mean and sum of squared deviations of the leg extension (Chan et al.'s
    pairwise update), so the result equals :func:`vibration_cost_cm` of the whole series.

    Args:
        robot: key of :data:`LEG_LENGTHS_M`.
    """

    def __init__(self, robot: str = "go2") -> None:
        self.robot = robot
        self.n = 0
        self.mean: np.ndarray | None = None
        self.m2: np.ndarray | None = None

    def add(self, joint_positions: ArrayLike) -> None:
        """Feed (T, n_legs, 3) joint positions; rows with a non-finite extension are skipped."""
        ext = leg_extension_m(joint_positions, self.robot)
        ext = ext[np.isfinite(ext).all(axis=1)]
        if not len(ext):
            return
        n_b = len(ext)
        mean_b = ext.mean(axis=0)
        m2_b = ((ext - mean_b) ** 2).sum(axis=0)
        if self.mean is None or self.m2 is None:
            self.n, self.mean, self.m2 = n_b, mean_b, m2_b
            return
        n = self.n + n_b
        delta = mean_b - self.mean
        self.mean = self.mean + delta * n_b / n
        self.m2 = self.m2 + m2_b + delta**2 * self.n * n_b / n
        self.n = n

    @property
    def value(self) -> float:
        """Vibration cost (cm) so far; NaN with fewer than two usable samples."""
        if self.n < 2 or self.m2 is None:
            return float("nan")
        return float(100.0 * np.sqrt(self.m2 / self.n).mean())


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
