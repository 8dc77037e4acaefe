"""Near misses: a trunk dip that is not a fall is counted once per dip and recorded as an event."""

from __future__ import annotations

import json

import numpy as np

from panos.data.topics import TOPIC_EVENTS
from panos.sim.courses import get_course
from panos.sim.falls import FallConfig
from panos.sim.session import SessionConfig, SimSession
from panos.sim.world import WorldConfig


def _walk(falls: FallConfig, ticks: int = 100) -> tuple[SimSession, list[dict[str, object]]]:
    crs = get_course("test")
    session = SimSession(SessionConfig(world=WorldConfig(course="test", seed=3), falls=falls))
    rng = np.random.default_rng(3)
    session.reset(crs.start_x_m, 0.0, 0.0, rng)
    events = []
    try:
        for _ in range(ticks):
            out = session.tick(0.4, 0.0, session.steering())
            events += [json.loads(msg.data) for topic, msg, _ in out.messages if topic == TOPIC_EVENTS]
    finally:
        session.close()
    return session, events


def test_a_walk_on_flat_ground_has_no_near_miss() -> None:
    session, events = _walk(FallConfig())
    assert session.near_misses == 0 and not [e for e in events if e["event"] == "near_miss"]


def test_a_dip_is_counted_once_until_the_trunk_is_back_up() -> None:
    # every height is "low" and none high enough to re-arm: one near miss for the whole walk
    session, events = _walk(FallConfig(min_height_m=0.0, near_miss_height_m=0.9, near_miss_rearm_m=1.0))
    dips = [e for e in events if e["event"] == "near_miss"]
    assert session.near_misses == 1 and len(dips) == 1
    assert dips[0]["kind"] == "trunk_dip" and float(dips[0]["height_m"]) < 0.9  # type: ignore[arg-type]
