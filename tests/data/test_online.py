"""OnlineSensors: the runtime's view gives exactly the dataset's rows; staleness; clock jumps."""

from __future__ import annotations

from collections import deque
from pathlib import Path

import numpy as np
import pytest

from panos.data.bag_streams import resolve_streams
from panos.data.bagio import BagSource
from panos.data.extractors import sample_stamp_ns
from panos.data.ingest import ingest
from panos.data.online import DEFAULT_WINDOW_S, OnlineSensors, window_mean
from panos.data.presets import get_preset
from panos.data.store import Dataset

from .bagfactory import T0_NS, BagTruth, _Msgs, joint_pos
from .conftest import CASES


@pytest.mark.parametrize(("preset", "fmt"), CASES[:4])
def test_online_proprio_and_image_equal_the_ingested_rows(
    bags: dict[tuple[str, str], BagTruth], tmp_path: Path, preset: str, fmt: str
) -> None:
    truth = bags[(preset, fmt)]
    ingest([truth.path], get_preset(preset), tmp_path / "ds")
    ds = Dataset(tmp_path / "ds")
    rows = ds.arrays()
    by_stamp = {int(s): i for i, s in enumerate(rows["stamp_ns"])}
    images = [img for _, batch in ds.iter_images(64) for img in batch]

    with BagSource(truth.path, get_preset(preset).spot_flavour) as src:
        resolved, _ = resolve_streams(get_preset(preset), src)
        online = OnlineSensors(resolved)
        assert online.feature_names == ds.proprio_features
        cam = resolved.streams["camera"]
        pending: deque[int] = deque()
        latency = int(resolved.max_latency_s * 1e9)
        seen = 0

        def check(stamp: int) -> None:
            nonlocal seen
            vec, age = online.proprio(stamp)
            if stamp not in by_stamp:
                return
            i = by_stamp[stamp]
            assert vec is not None and 0 <= age <= 0.1
            np.testing.assert_array_equal(vec, rows["proprio"][i])
            img, img_age = online.image(stamp)
            assert img is not None and img_age == 0.0
            np.testing.assert_array_equal(img, ds.decode_image(images[i]))
            seen += 1

        for topic, t, msg in src.messages(online.topics):
            online.push(topic, msg, t)
            if topic == cam.topic:
                pending.append(sample_stamp_ns(msg, cam, t))
            while pending and pending[0] + latency <= t:
                check(pending.popleft())
        while pending:
            check(pending.popleft())
    assert seen == len(ds)


def test_stale_and_missing_streams_give_none() -> None:
    from panos.data.msgs import make_typestore

    m = _Msgs(make_typestore(True, "ros1"))
    online = OnlineSensors("sim")
    assert online.proprio(T0_NS) == (None, float("inf"))
    joints = tuple(n.split("/", 1)[1] for n in online.feature_names if n.startswith("joint_pos/"))
    online.push("/sim/joint_states", m.joint_state(T0_NS, joints, 0.0), T0_NS)
    assert online.proprio(T0_NS)[0] is None  # feet still missing
    feet = m.feet_terrain([True, True, True, False], [0.1, 0.1, 0.1, 1.0])
    online.push("/sim/status/feet", feet, T0_NS)
    vec, age = online.proprio(T0_NS + 20_000_000)
    assert vec is not None and vec.shape == (len(online.feature_names),) and age == pytest.approx(0.02)
    assert online.proprio(T0_NS - 1)[0] is None  # nothing at or before: no future data
    assert online.proprio(T0_NS + 60_000_000)[0] is None  # older than the 50 ms tolerance
    assert online.row(T0_NS) == "missing:odometry"
    assert online.image(T0_NS) == (None, float("inf"))


def test_clock_jump_clears_history_and_is_reported() -> None:
    from panos.data.msgs import make_typestore

    m = _Msgs(make_typestore(True, "ros1"))
    online = OnlineSensors("sim")
    joints = tuple(n.split("/", 1)[1] for n in online.feature_names if n.startswith("joint_pos/"))
    for k in range(10):
        t = T0_NS + k * 20_000_000
        online.push("/sim/joint_states", m.joint_state(t, joints, k * 0.02), t)
    jumped = T0_NS + 10 * 20_000_000
    online.push("/sim/joint_states", m.joint_state(jumped + 5_000_000_000, joints, 0.2), jumped)
    assert [e.stream for e in online.clock_events] == ["joints"]
    assert online.clock_events[0].jump_s == pytest.approx(-5.0)
    assert online.streams["joints"].buffer.at_or_before(jumped) is None  # nothing from before the jump


def test_proprio_is_the_mean_over_the_frame_interval() -> None:
    """The gait phase averages out: the vector is the mean of the samples since the previous frame."""
    from panos.data.msgs import make_typestore

    m = _Msgs(make_typestore(True, "ros1"))
    online = OnlineSensors("sim")
    joints = tuple(n.split("/", 1)[1] for n in online.feature_names if n.startswith("joint_pos/"))
    pos0 = online.feature_names.index(next(n for n in online.feature_names if n.startswith("joint_pos/")))
    feet = m.feet_terrain([True, True, True, False], [0.1, 0.1, 0.1, 1.0])
    for k in range(30):  # joints and feet at 100 Hz
        t = T0_NS + k * 10_000_000
        online.push("/sim/joint_states", m.joint_state(t, joints, k * 0.01), t)
        online.push("/sim/status/feet", feet, t)
    now = T0_NS + 290_000_000
    # before two camera frames: the default 0.1 s window, i.e. the samples at 0.20 … 0.29 s
    want = np.mean([joint_pos(0, 0.01 * k) for k in range(20, 30)])
    assert online.window_ns(now) == int(DEFAULT_WINDOW_S * 1e9)
    assert online.proprio(now)[0][pos0] == pytest.approx(want, abs=1e-5)
    # no averaging when asked: the newest sample
    raw = OnlineSensors("sim", proprio_window_s=0.0)
    for k in range(30):
        t = T0_NS + k * 10_000_000
        raw.push("/sim/joint_states", m.joint_state(t, joints, k * 0.01), t)
        raw.push("/sim/status/feet", feet, t)
    assert raw.proprio(now)[0][pos0] == pytest.approx(joint_pos(0, 0.29), abs=1e-5)


def test_window_mean_ignores_nan_entries() -> None:
    got = window_mean([np.array([1.0, np.nan]), np.array([3.0, np.nan]), np.array([np.nan, np.nan])])
    assert got[0] == pytest.approx(2.0) and np.isnan(got[1])
