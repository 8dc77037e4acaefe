"""Run bookkeeping and scoring: the trace of a run, its metrics, ``timeseries.csv`` and ``run.png``.

Jerk and vibration cost come from :mod:`panos.metrics.stability` (the project's fixed definitions):
jerk per IMU over its own timestamps, averaged over the run window, and vibration cost from the
joint positions. The run window is from crossing x = 0 to crossing the course end (or the fall).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from panos.config import atomic_write_bytes, atomic_write_text
from panos.metrics.stability import IMU_NAMES, imu_jerk, mean_jerk, vibration_cost_cm
from panos.sim.courses import Course
from panos.sim.world import IMU_SITES

if TYPE_CHECKING:
    from panos.sim.session import TickOutput

assert tuple(IMU_SITES) == IMU_NAMES, "IMU order must match the paper's table order"


@dataclass
class RunTrace:
    """Per-tick (50 Hz) and per-IMU-sample (200 Hz) records of one run."""

    t: list[float] = field(default_factory=list)
    x: list[float] = field(default_factory=list)
    y: list[float] = field(default_factory=list)
    cmd: list[float] = field(default_factory=list)
    target: list[float] = field(default_factory=list)
    speed: list[float] = field(default_factory=list)
    slip: list[float] = field(default_factory=list)
    jerk: list[float] = field(default_factory=list)
    payload: list[float] = field(default_factory=list)  # the true load (kg)
    payload_estimate: list[float] = field(default_factory=list)  # the controller's (NaN: none)
    joint_pos: list[np.ndarray] = field(default_factory=list)
    imu_t: list[np.ndarray] = field(default_factory=list)
    imu_acc: list[np.ndarray] = field(default_factory=list)
    _prev: tuple[float, np.ndarray] | None = None

    @classmethod
    def empty(cls) -> RunTrace:
        """A new, empty trace."""
        return cls()

    def add(self, out: TickOutput, target: float, payload_estimate_kg: float | None = None) -> None:
        """Record one tick (and the controller's payload estimate at it, if it has one)."""
        self.t.append(out.t_s)
        self.payload.append(out.payload_kg)
        self.payload_estimate.append(
            float("nan") if payload_estimate_kg is None else float(payload_estimate_kg)
        )
        self.x.append(float(out.position[0]))
        self.y.append(float(out.position[1]))
        self.cmd.append(float(out.command[0]))
        self.target.append(float(target))
        self.speed.append(float(out.v_body[0]))
        self.slip.append(out.feet.mean_slip_speed())
        self.joint_pos.append(out.joint_pos)
        ts, acc = out.imu.t_s, out.imu.acc
        if self._prev is not None:
            ts_all = np.concatenate([[self._prev[0]], ts])
            acc_all = np.concatenate([self._prev[1][None], acc])
        else:
            ts_all, acc_all = ts, acc
        da = np.linalg.norm(np.diff(acc_all, axis=0), axis=2)  # (n-1, 5)
        self.jerk.append(float((da / np.diff(ts_all)[:, None]).mean()))
        self._prev = (float(ts[-1]), acc[-1].copy())
        self.imu_t.append(ts)
        self.imu_acc.append(acc)

    def arrays(self) -> dict[str, np.ndarray]:
        """Per-tick series as arrays."""
        return {
            "t": np.asarray(self.t),
            "x": np.asarray(self.x),
            "y": np.asarray(self.y),
            "cmd": np.asarray(self.cmd),
            "target": np.asarray(self.target),
            "speed": np.asarray(self.speed),
            "slip": np.asarray(self.slip),
            "jerk": np.asarray(self.jerk),
            "payload": np.asarray(self.payload),
            "payload_estimate": np.asarray(self.payload_estimate),
        }


def _first_crossing(t: np.ndarray, x: np.ndarray, xb: float) -> float | None:
    idx = np.nonzero(x >= xb)[0]
    return float(t[idx[0]]) if len(idx) else None


def _window_stats(
    trace: RunTrace, arr: dict[str, np.ndarray], imu_t: np.ndarray, imu_acc: np.ndarray, t0: float, t1: float
) -> dict[str, Any]:
    sel = (arr["t"] >= t0) & (arr["t"] <= t1)
    isel = (imu_t >= t0) & (imu_t <= t1)
    per_imu = {name: imu_jerk(imu_t[isel], imu_acc[isel, i]) for i, name in enumerate(IMU_NAMES)}
    joints = np.asarray(trace.joint_pos)[sel] if sel.any() else np.zeros((0, 12))
    return {
        "jerk": per_imu,
        "jerk_mean": mean_jerk(per_imu),
        "mean_slip": float(arr["slip"][sel].mean()) if sel.any() else float("nan"),
        "vibration_cost_cm": vibration_cost_cm(joints.reshape(-1, 4, 3))
        if len(joints) >= 2
        else float("nan"),
    }


def compute_metrics(trace: RunTrace, course: Course, fall: str | None, wall_time_s: float) -> dict[str, Any]:
    """Score a run.

    Keys: ``fell``, ``fall_reason``, ``fall_x_m``, ``fall_patch``, ``completion_time_s`` (crossing
    x = 0 to crossing the end; None if it fell), ``distance_m`` (progress from x = 0),
    ``mean_speed_mps`` (progress / time over the window), ``jerk`` (per IMU, m/s³), ``jerk_mean``,
    ``vibration_cost_cm``, ``mean_slip`` (m/s), ``sim_time_s``, ``wall_time_s``,
    ``real_time_factor``, ``per_patch`` (name, terrain, x_start, x_end, crossed, time_s,
    jerk_mean, mean_slip, mean_speed, mean_command_mps: the mean of the slewed forward command sent
    to the robot while on the patch). A fallen run's figures cover the time until the fall.
    """
    arr = trace.arrays()
    t, x = arr["t"], arr["x"]
    imu_t = np.concatenate(trace.imu_t) if trace.imu_t else np.zeros(0)
    imu_acc = np.concatenate(trace.imu_acc) if trace.imu_acc else np.zeros((0, 5, 3))
    fell = fall is not None
    t_last = float(t[-1]) if len(t) else 0.0
    t0 = _first_crossing(t, x, 0.0)
    t_end = None if fell else _first_crossing(t, x, course.length_m)
    window_end = t_end if t_end is not None else t_last
    x_final = float(x[-1]) if len(x) else 0.0
    distance = float(np.clip(x_final, 0.0, course.length_m))
    if t0 is not None and window_end > t0:
        stats = _window_stats(trace, arr, imu_t, imu_acc, t0, window_end)
        mean_speed = distance / (window_end - t0)
    else:
        stats = {
            "jerk": dict.fromkeys(IMU_NAMES, float("nan")),
            "jerk_mean": float("nan"),
            "mean_slip": float("nan"),
            "vibration_cost_cm": float("nan"),
        }
        mean_speed = float("nan")
    per_patch = []
    for patch in course.patches:
        t_in = _first_crossing(t, x, patch.x_start)
        t_out = _first_crossing(t, x, patch.x_end)
        crossed = t_out is not None and (not fell or t_out <= t_last)
        entry: dict[str, Any] = {
            "name": patch.name,
            "terrain": patch.terrain,
            "x_start": patch.x_start,
            "x_end": patch.x_end,
            "crossed": bool(crossed),
            "time_s": (t_out - t_in) if (crossed and t_in is not None and t_out is not None) else None,
            "jerk_mean": None,
            "mean_slip": None,
            "mean_speed": None,
            "mean_command_mps": None,
        }
        if t_in is not None:
            t1 = t_out if t_out is not None else t_last
            if t1 > t_in:
                ws = _window_stats(trace, arr, imu_t, imu_acc, t_in, t1)
                progress = min(x_final, patch.x_end) - patch.x_start if t_out is None else patch.length_m
                on_patch = (t >= t_in) & (t <= t1)
                entry.update(
                    jerk_mean=ws["jerk_mean"],
                    mean_slip=ws["mean_slip"],
                    mean_speed=progress / (t1 - t_in),
                    mean_command_mps=float(arr["cmd"][on_patch].mean()),
                )
        per_patch.append(entry)
    fall_x = x_final if fell else None
    sim_time = float(t_last - (t[0] - (t[1] - t[0] if len(t) > 1 else 0.0))) if len(t) else 0.0
    return {
        "fell": fell,
        "fall_reason": fall,
        "fall_x_m": fall_x,
        "fall_patch": course.patch_at(fall_x).name if fall_x is not None else None,
        "completion_time_s": (t_end - t0) if (t_end is not None and t0 is not None) else None,
        "distance_m": distance,
        "mean_speed_mps": mean_speed,
        "jerk": stats["jerk"],
        "jerk_mean": stats["jerk_mean"],
        "vibration_cost_cm": stats["vibration_cost_cm"],
        "mean_slip": stats["mean_slip"],
        "sim_time_s": sim_time,
        "wall_time_s": wall_time_s,
        "real_time_factor": sim_time / wall_time_s if wall_time_s > 0 else None,
        "per_patch": per_patch,
    }


TIMESERIES_COLUMNS = (
    "t_s",
    "x_m",
    "y_m",
    "target_mps",
    "cmd_mps",
    "speed_mps",
    "slip_mps",
    "jerk_mps3",
    "payload_kg",
    "payload_estimate_kg",
)


def write_timeseries(trace: RunTrace, path: str | Path) -> None:
    """Per-tick series as CSV (t, x, y, speed target and slewed command, measured speed, slip, jerk,
    the true load and the controller's estimate of it, empty where it has none)."""
    import io

    arr = trace.arrays()
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(TIMESERIES_COLUMNS)
    keys = ("t", "x", "y", "target", "cmd", "speed", "slip", "jerk", "payload", "payload_estimate")
    cols = [arr[k] for k in keys]
    for row in zip(*cols, strict=True):
        writer.writerow(["" if np.isnan(v) else f"{v:.6g}" for v in row])
    atomic_write_text(path, buf.getvalue())


def write_plot(trace: RunTrace, course: Course, metrics: dict[str, Any], path: str | Path) -> None:
    """``run.png``: speed command and measured speed, slip and jerk along the course, patches shaded."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    arr = trace.arrays()
    fig, axes = plt.subplots(3, 1, figsize=(10, 7), sharex=True)
    for ax in axes:
        for patch in course.patches:
            ax.axvspan(patch.x_start, patch.x_end, color=patch.spec.look.rgb1, alpha=0.25, lw=0)
    axes[0].plot(arr["x"], arr["cmd"], label="command", color="k", lw=1)
    axes[0].plot(arr["x"], arr["speed"], label="measured", color="tab:blue", lw=0.8, alpha=0.8)
    axes[0].set_ylabel("speed (m/s)")
    axes[0].legend(loc="upper right", fontsize=8)
    axes[1].plot(arr["x"], arr["slip"], color="tab:orange", lw=0.8)
    axes[1].set_ylabel("mean foot slip (m/s)")
    axes[2].plot(arr["x"], arr["jerk"], color="tab:red", lw=0.6)
    axes[2].set_ylabel("jerk, 5-IMU mean (m/s³)")
    axes[2].set_xlabel("x along the course (m)")
    for patch in course.patches:
        axes[0].text(
            (patch.x_start + patch.x_end) / 2,
            0.02,
            patch.name,
            ha="center",
            va="bottom",
            fontsize=8,
            transform=axes[0].get_xaxis_transform(),
        )
    status = (
        f"FELL ({metrics['fall_reason']}) at x={metrics['fall_x_m']:.1f} m"
        if metrics["fell"]
        else (f"completed in {metrics['completion_time_s']:.1f} s")
    )
    fig.suptitle(
        f"{metrics.get('course', course.name)}  payload {metrics.get('payload_kg', 0):g} kg  "
        f"{metrics.get('controller', '')}  seed {metrics.get('seed', '')}: {status}",
        fontsize=10,
    )
    axes[0].set_xlim(min(arr["x"].min(initial=0.0), course.start_x_m), course.length_m + 0.5)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


#: An estimate within this many kg of the true load has followed it.
FOLLOW_TOLERANCE_KG = 0.5


def payload_follow_s(
    trace: RunTrace, change_t_s: float, new_kg: float, until_t_s: float | None = None
) -> float | None:
    """Seconds after a load change at ``change_t_s`` until the controller's estimate stays within
    :data:`FOLLOW_TOLERANCE_KG` of ``new_kg`` up to ``until_t_s`` (the next change; None: the end
    of the run). None when it never does, or the run has no estimate."""
    arr = trace.arrays()
    t, est = arr["t"], arr["payload_estimate"]
    after = (t >= change_t_s) & (t < (np.inf if until_t_s is None else until_t_s))
    if not after.any() or np.isnan(est[after]).all():
        return None
    ok = np.abs(est[after] - new_kg) <= FOLLOW_TOLERANCE_KG  # NaN compares False: not followed
    if not ok[-1]:
        return None
    bad = np.nonzero(~ok)[0]
    first = 0 if len(bad) == 0 else int(bad[-1]) + 1
    return float(t[after][first] - change_t_s)
