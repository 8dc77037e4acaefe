"""Go2 through the Unitree SDK (unitree_sdk2py over Cyclone DDS) against a fake Go2 on loopback."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("unitree_sdk2py")

from panos.runtime.factory import make_model_controller
from panos.runtime.go2 import Go2Link
from panos.runtime.loop import run_robot
from panos.runtime.safety import SafetyLimits

LIM = SafetyLimits()
EPS = 1e-6


def test_go2_over_the_unitree_sdk(
    run_factory: Callable[[str], Path], domain_id: int, loopback_env: dict[str, str], tmp_path: Path
) -> None:
    log = tmp_path / "fake_go2.json"
    run_s = 4.0
    fake = subprocess.Popen(
        [sys.executable, "-m", "tests.runtime.fake_go2", str(domain_id), str(run_s + 4.0), str(log)],
        env={**loopback_env, "PYTHONPATH": loopback_env["PYTHONPATH"] + ":" + str(Path(__file__).parents[2])},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        controller = make_model_controller(run_factory("go2"), caution=0.0, async_encode=True)
        link = Go2Link(controller, domain_id, "lo")
        t_start = time.time()
        summary = run_robot(link, controller, duration_s=run_s, install_signals=False, startup_timeout_s=15.0)
        _, err = fake.communicate(timeout=30)
    finally:
        if fake.poll() is None:
            fake.kill()
    assert fake.returncode == 0, err
    got = json.loads(log.read_text())
    moves = np.array(got["moves"])
    assert moves.shape[0] > 0
    t, vx = moves[:, 0], moves[:, 1]
    assert np.all(moves[:, 2:] == 0.0)  # forward only
    assert got["stops"] and got["stops"][-1] >= t[-1]  # StopMove at exit, after the last Move
    assert got["frames"] > 5 and summary["frames_encoded"] > 5  # camera frames from the video client
    rate = (len(t) - 1) / (t[-1] - t[0])
    assert 45.0 <= rate <= 55.0
    assert vx.min() >= LIM.v_min_mps - EPS and vx.max() <= LIM.v_max_mps + EPS
    d = np.diff(vx)
    assert d.max() <= LIM.accel_step_mps + EPS
    assert np.all(vx[1:][d < -(LIM.decel_step_mps + EPS)] <= LIM.fallback_mps + EPS)
    assert vx.max() > 0.5  # the model's ~0.8 m/s came through
    assert t[0] >= t_start
    # The go2 preset's features were built from the SDK's LowState_ / SportModeState_ samples.
    sensors = controller.sensors
    joints = sensors.streams["joints"]
    named = dict(zip(joints.extractor.names, joints.buffer.newest().tolist(), strict=True))
    assert named["joint_effort/RL_calf_joint"] == pytest.approx(12.0)
    assert named["joint_vel/FL_hip_joint"] == pytest.approx(0.06)
    feet = sensors.streams["feet"]
    fnamed = dict(zip(feet.extractor.names, feet.buffer.newest().tolist(), strict=True))
    assert fnamed["slip"] == pytest.approx(0.05, abs=1e-6)  # |v_body + ṙ| of feet in contact
    assert summary["by_reason"]["nonfinite"] == 0
