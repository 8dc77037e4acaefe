"""The payload estimate over a pick-up: in the simulator and over DDS it traces the same curve.

A simulator bag in which the robot picks up 3 kg is fed to the same run twice: in process, message
by message at its stamps (what ``sim run`` does), and as ``panos replay --dds`` into ``panos run
--robot ros2`` (a child process over loopback DDS). Both log the estimate once per second of sensor
time; the traces agree within the noise of the transport and both rise after the pick-up.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("cyclonedds")

from panos.data.bagio import BagSource
from panos.data.online import OnlineSensors
from panos.model.payload import PayloadEstimator
from panos.runtime.dds import DdsNode, DdsTypes, sensor_qos
from panos.runtime.factory import make_model_controller
from panos.runtime.protocols import LiveObservation
from panos.runtime.replay import replay

#: The simulated Go2's knees carry ~0.4 N·m more per kg (docs/course.md): a rough estimator (its
#: offset does not matter here, only that both paths compute the same numbers).
KG_PER_KNEE_NM = 2.5
KNEE_NM_UNLOADED = 9.2


@pytest.fixture(scope="module")
def pickup_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from panos.sim.collect import collect

    bag = tmp_path_factory.mktemp("pickup") / "bag"
    collect("test", 0.0, 9.0, 4, bag, speed_range=(0.5, 0.5), progress=False, payload_schedule=[(0.2, 3.0)])
    return bag


@pytest.fixture(scope="module")
def payload_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from tests.runtime.conftest import make_run

    names = OnlineSensors("sim").feature_names
    knees = [n.startswith("joint_effort/") and n.endswith("calf_joint") for n in names]
    estimator = PayloadEstimator(
        w_lin=[0.0] * len(names),
        w_abs=[KG_PER_KNEE_NM / 4 if k else 0.0 for k in knees],
        bias=-KG_PER_KNEE_NM * KNEE_NM_UNLOADED,
    )
    return make_run(tmp_path_factory.mktemp("payload-run"), "sim", payload_estimator=estimator)


def _in_process_trace(run: Path, bag: Path) -> tuple[list[list[float]], np.ndarray, list[float]]:
    """The bag's messages into the run's controller at their stamps, 50 Hz ticks: its per-second
    trace, every frame's (stamp s, 1-s window kg, level kg), and the changes it found (stamps s)."""
    ctrl = make_model_controller(run, caution=0.0, head="torch")
    ctrl.reset(None)
    tracker = ctrl.payload_tracker
    assert tracker is not None
    frames: list[tuple[float, float, float]] = []
    update = tracker.update

    def recording(stamp_ns: int, proprio: np.ndarray) -> float:
        level = update(stamp_ns, proprio)
        if not frames or frames[-1][0] != stamp_ns / 1e9:
            frames.append((stamp_ns / 1e9, tracker.window_kg, level))
        return level

    tracker.update = recording  # type: ignore[method-assign]
    with BagSource(bag) as source:
        msgs = list(source.messages(list(source.topics)))
    t0 = msgs[0][1]
    tick, pending, i = 20_000_000, [], 0
    now = t0
    while i < len(msgs):
        now += tick
        while i < len(msgs) and msgs[i][1] <= now:
            topic, log_ns, msg = msgs[i]
            pending.append((topic, msg, log_ns))
            i += 1
        ctrl.command(LiveObservation((now - t0) / 1e9, now, pending))
        pending = []
    changes = [ns / 1e9 for ns in tracker.level.changes_ns]
    return [[t, kg] for t, kg in ctrl.summary()["payload_estimate_trace"]], np.array(frames), changes


def test_estimate_trace_is_the_same_in_process_and_over_dds(
    payload_run: Path, pickup_bag: Path, domain_id: int, loopback_env: dict[str, str], tmp_path: Path
) -> None:
    local, frames, changes = _in_process_trace(payload_run, pickup_bag)
    assert len(changes) == 1  # the pick-up, found once
    assert len(local) >= 7
    kg = np.array([k for _, k in local])
    assert kg[-3:].mean() > kg[:2].mean() + 1.5  # the estimate follows the pick-up

    with BagSource(pickup_bag) as source:
        types = DdsTypes(source.typestore)
    node = DdsNode(domain_id, "lo", types)
    joints = node.writer("/sim/joint_states", "sensor_msgs/msg/JointState", sensor_qos())
    log = tmp_path / "run.json"
    cmd = [
        sys.executable, "-m", "panos.cli", "run", str(payload_run), "--robot", "ros2", "--interface", "lo",
        "--domain-id", str(domain_id), "--no-view", "--wait", "30", "--caution", "0", "--head", "torch",
        "--duration", "12", "--link-timeout", "15", "--log", str(log),
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, env=loopback_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 30
        while not joints.get_matched_subscriptions() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert joints.get_matched_subscriptions(), "panos run never subscribed"
        played = replay(pickup_bag, node=node)
        _out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        node.close()
    assert proc.returncode == 0, err
    assert "payload estimate" in err  # logged once a second
    true = played["payload_trace"]
    assert true[0][1] == 0.0 and true[-1][1] == 3.0  # replay logs the load the bag says it carried
    logged = json.loads(log.read_text())
    remote = np.array(logged["payload_estimate_trace"])
    remote_window = np.array(logged["payload_window_trace"])
    assert len(remote) >= len(local) - 2 and len(remote_window) == len(remote)
    # the same seconds of sensor time: replayed stamps minus the replay's shift are bag stamps
    shift_s = played["stamp_shift_ns"] / 1e9
    t_bag = remote[:, 0] - shift_s
    settled = t_bag > frames[0, 0] + 1.5  # past the first window after the robot was set down
    assert settled.sum() >= 5
    # each logged second is a camera frame: the in-process frame with the same bag stamp
    nearest = np.abs(t_bag[:, None] - frames[None, :, 0]).argmin(axis=1)
    assert np.abs(frames[nearest, 0] - t_bag).max() < 0.005
    # the 1-s windows the robot computed are the in-process ones, within the transport's noise: a
    # frame waits for its joint samples (over DDS on a busy machine they arrive after the image), so
    # the seconds agree to the digit; a camera frame lost or late on the way (its window then spans
    # two frame intervals) sets a second apart: up to two of them on a machine running other jobs
    # (a wrong joint order or estimator would set every second apart)
    window_diff = np.abs(remote_window[settled, 1] - frames[nearest[settled], 1])
    detail = (remote_window[settled, 1], frames[nearest[settled], 1])
    assert np.median(window_diff) < 0.01 and int((window_diff >= 0.3).sum()) <= 2, detail
    # the level built from them finds the same change at the same time, and the same loads either
    # side of it (a frame's difference in when a change is found moves the new level's first
    # samples, so levels are compared before the change and at the end)
    remote_changes = [t - shift_s for t in logged["payload_changes_s"]]
    assert len(remote_changes) == 1 and abs(remote_changes[0] - changes[0]) < 1.0
    level = frames[nearest, 2]
    before = settled & (t_bag < min(changes[0], remote_changes[0]) - 0.5)
    assert before.any() and np.abs(remote[before, 1] - level[before]).max() < 0.5
    # the end level is the mean of the windows since the change: a window lost on the way (allowed
    # above) moves it by its own difference over their number, and no more
    after = settled & (t_bag > max(changes[0], remote_changes[0]))
    lost = float(np.abs(remote_window[after, 1] - frames[nearest[after], 1]).mean()) if after.any() else 0.0
    assert abs(remote[-1, 1] - level[-1]) < 0.5 + lost, (remote[after, 1], level[after], lost)
