"""The simulator's topic names: the ``sim`` preset reads what the simulator writes."""

from __future__ import annotations

import pytest

from panos.data import topics
from panos.data.presets import get_preset


def test_the_sim_preset_and_the_simulator_share_the_topic_names() -> None:
    pytest.importorskip("mujoco")
    from panos.sim import messages

    preset = {name: spec.topic for name, spec in get_preset("sim").streams.items()}
    assert preset == {
        "camera": topics.TOPIC_CAMERA,
        "joints": topics.TOPIC_JOINTS,
        "feet": topics.TOPIC_FEET,
        "odometry": topics.TOPIC_ODOM,
        "command": topics.TOPIC_CMD,
        "events": topics.TOPIC_EVENTS,
        "metadata": topics.TOPIC_METADATA,
    }
    written = {
        messages.TOPIC_CAMERA,
        messages.TOPIC_JOINTS,
        messages.TOPIC_FEET,
        messages.TOPIC_ODOM,
        messages.TOPIC_CMD,
        messages.TOPIC_EVENTS,
        messages.TOPIC_METADATA,
    }
    assert written == set(preset.values()) and set(messages.TOPIC_TYPES) >= written
    assert all(t.startswith(topics.TOPIC_IMU_PREFIX) for t in messages.IMU_TOPICS.values())
