"""The robot control loop with an in-process link: refusal, stop flag, malformed input, rate."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from tests.data.bagfactory import write_bag

from panos.data.bagio import BagSource
from panos.runtime.controller import SensorMismatchError
from panos.runtime.factory import make_model_controller
from panos.runtime.loop import StopFlag, run_robot
from panos.runtime.safety import SafetyLimits

LIM = SafetyLimits()


class BagLink:
    """Plays a bag's messages in real time (restamped to now); records what is sent."""

    name = "bag"

    def __init__(
        self, bag: Path, drop_topics: tuple[str, ...] = (), corrupt_after_s: float | None = None
    ) -> None:
        with BagSource(bag) as src:
            self.msgs = [(t, s, m) for t, s, m in src.messages(list(src.topics)) if t not in drop_topics]
        self.corrupt_after_s = corrupt_after_s
        self.sent: list[float] = []
        self.stopped = 0
        self.closed = 0

    def open(self) -> None:
        self.t0 = time.time_ns()
        self.origin = self.msgs[0][1]
        self.k = 0

    def poll(self) -> list[tuple[str, Any, int]]:
        now = time.time_ns()
        out = []
        while self.k < len(self.msgs) and self.msgs[self.k][1] - self.origin <= now - self.t0:
            topic, log_ns, msg = self.msgs[self.k]
            self.k += 1
            stamp = self.t0 + (log_ns - self.origin)
            header = getattr(msg, "header", None)
            if header is not None:
                header.stamp.sec, header.stamp.nanosec = stamp // 1_000_000_000, stamp % 1_000_000_000
            late = self.corrupt_after_s is not None and (now - self.t0) / 1e9 > self.corrupt_after_s
            if late and topic == "/sim/joint_states":
                msg = SimpleNamespace(header=header, name=msg.name, position=None, velocity=[], effort=[])
            out.append((topic, msg, now))
        return out

    def send(self, v: float) -> None:
        self.sent.append(v)

    def stop(self) -> None:
        self.stopped += 1

    def close(self) -> None:
        self.closed += 1


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("loop") / "bag"
    write_bag(path, "sim", 3.0)
    return path


def test_refuses_before_any_command(run_factory: Callable[[str], Path], bag: Path) -> None:
    link = BagLink(bag, drop_topics=("/sim/status/feet",))
    ctrl = make_model_controller(run_factory("sim"), async_encode=True)
    with pytest.raises(SensorMismatchError, match="/sim/status/feet"):
        run_robot(link, ctrl, duration_s=1.0, startup_timeout_s=0.5, install_signals=False)
    assert link.sent == [] and link.stopped == 0 and link.closed == 1


def test_stop_flag_and_malformed_messages(run_factory: Callable[[str], Path], bag: Path) -> None:
    link = BagLink(bag, corrupt_after_s=1.5)
    ctrl = make_model_controller(run_factory("sim"), async_encode=True, caution=0.0)
    flag = StopFlag()
    threading.Timer(2.5, flag.event.set).start()
    summary = run_robot(link, ctrl, duration_s=10.0, stop=flag, install_signals=False)
    assert link.stopped == 1 and link.closed == 1 and summary["stop_sent"]
    assert summary["step_errors"] > 5  # the broken JointStates did not stop the loop
    x = np.array(link.sent)
    assert 45 <= summary["rate_hz"] <= 55
    assert x.min() >= LIM.v_min_mps - 1e-9 and x.max() <= LIM.v_max_mps + 1e-9
    assert np.diff(x).max() <= LIM.accel_step_mps + 1e-9
    assert np.all(x[-20:] <= LIM.fallback_mps + 1e-9)  # after the breakage: fallback
