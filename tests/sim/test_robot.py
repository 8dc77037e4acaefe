"""The Go2 loads, stands and walks; runs are reproducible and terrain/payload matter."""

from __future__ import annotations

import json

import numpy as np
import pytest

from panos.sim.robot import Go2
from panos.sim.runner import run_course
from panos.sim.session import course_keeping_yaw_rate
from panos.sim.world import WorldConfig, build_world


@pytest.fixture(scope="module")
def flat_robot() -> Go2:
    return Go2(build_world(WorldConfig(course="flat", seed=0)))


def test_stands_at_zero_command(flat_robot: Go2) -> None:
    r = flat_robot
    r.reset(0.0, 0.0, 0.0, np.random.default_rng(0))
    heights = []
    for _ in range(150):  # 3 s
        r.step(0.0, 0.0, 0.0)
        heights.append(r.base_pos()[2])
    assert min(heights[25:]) > 0.25
    assert abs(r.base_pos()[0]) < 0.15 and abs(r.base_pos()[1]) < 0.15


def test_short_walk_moves_forward(flat_robot: Go2) -> None:
    r = flat_robot
    r.reset(0.0, 0.0, 0.0, np.random.default_rng(1))
    cmd = 0.0
    for _ in range(200):  # 4 s at 1.0 m/s (slewed)
        cmd = min(1.0, cmd + 0.05)
        pos = r.base_pos()
        r.step(cmd, 0.0, course_keeping_yaw_rate(float(pos[1]), 0.0))
    assert r.base_pos()[0] > 2.8
    assert r.lin_vel_body()[0] > 0.5
    assert r.base_pos()[2] > 0.25


def _stable(m: dict) -> str:
    return json.dumps(
        {k: v for k, v in m.items() if k not in ("wall_time_s", "real_time_factor")}, sort_keys=True
    )


def test_same_seed_same_metrics(tmp_path) -> None:
    a = run_course("test", 1.0, "constant:0.8", seed=5, out_dir=tmp_path / "a")
    b = run_course("test", 1.0, "constant:0.8", seed=5)
    assert _stable(a) == _stable(b)
    for name in ("metrics.json", "timeseries.csv", "run.png"):
        assert (tmp_path / "a" / name).stat().st_size > 0
    saved = json.loads((tmp_path / "a" / "metrics.json").read_text())
    for key in (
        "fell",
        "fall_reason",
        "fall_x_m",
        "completion_time_s",
        "distance_m",
        "mean_speed_mps",
        "jerk",
        "jerk_mean",
        "vibration_cost_cm",
        "mean_slip",
        "sim_time_s",
        "wall_time_s",
        "per_patch",
        "course",
        "payload_kg",
        "seed",
        "controller",
        "camera",
    ):
        assert key in saved
    assert set(saved["jerk"]) == {"FR", "FL", "HR", "HL", "HC"}
    assert [p["terrain"] for p in saved["per_patch"]] == ["concrete", "grass", "gravel", "pebble"]
    if not saved["fell"]:
        assert saved["completion_time_s"] > 0 and all(p["crossed"] for p in saved["per_patch"])
    entered = [p for p in saved["per_patch"] if p["mean_command_mps"] is not None]
    assert entered and all(p["mean_command_mps"] == pytest.approx(0.8, abs=0.01) for p in entered)
    header = (tmp_path / "a" / "timeseries.csv").read_text().splitlines()[0]
    assert header.startswith("t_s,x_m")


def test_heavy_fast_is_worse_than_slow_on_mixed() -> None:
    # 4 kg: inside the tuned payload range (0.45 m/s never fell there in the course sweep)
    fast = run_course("mixed", 4.0, "constant:1.2", seed=1)
    slow = run_course("mixed", 4.0, "constant:0.45", seed=1)
    assert not slow["fell"]
    assert fast["fell"] or fast["jerk_mean"] > 1.3 * slow["jerk_mean"]
    if fast["fell"]:
        assert fast["fall_patch"] in ("gravel", "pebble") and fast["completion_time_s"] is None
