"""``panos replay BAG --dds``: a bag's messages as ROS 2 DDS samples, at the recorded rate.

Every message of the bag (or of the chosen topics) is read with ``rosbags`` (through
:class:`panos.data.bagio.BagSource`: ROS 1, ROS 2 sqlite3 or MCAP), turned into the DDS sample of
its ROS 2 type (:mod:`panos.runtime.dds`) and published on ``rt/<topic>`` when its log time comes,
scaled by ``rate``. Header stamps are moved onto the wall clock by the same offset (so a runtime
judges their age as it would a live robot's); ``keep_stamps`` publishes them as recorded.
``drop`` discards that fraction of messages at random (to test a lossy link).
"""

from __future__ import annotations

import json
import logging
import random
import threading
import time
from collections import Counter
from collections.abc import Collection
from pathlib import Path
from typing import Any

from panos.data.topics import TOPIC_EVENTS, TOPIC_METADATA
from panos.runtime.dds import DdsNode, DdsTypes, sensor_qos

_NS = 1_000_000_000
log = logging.getLogger("panos.replay")


def _restamp(sample: Any, shift_ns: int, origin_ns: int, rate: float) -> None:
    header = getattr(sample, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return
    t = int(stamp.sec) * _NS + int(stamp.nanosec)
    if t <= 0:
        return
    new = shift_ns + origin_ns + round((t - origin_ns) / rate)
    stamp.sec, stamp.nanosec = int(new // _NS), int(new % _NS)


def replay(
    bag: str | Path,
    *,
    domain_id: int = 0,
    interface: str | None = None,
    rate: float = 1.0,
    drop: float = 0.0,
    topics: Collection[str] | None = None,
    keep_stamps: bool = False,
    seed: int = 0,
    stop: threading.Event | None = None,
    node: DdsNode | None = None,
) -> dict[str, Any]:
    """Publish ``bag`` over DDS; returns per-topic counts of published and dropped messages.

    Args:
        bag: a ROS 1 ``.bag``, a ROS 2 bag directory, ``.mcap`` or ``.db3``.
        domain_id: DDS domain (``ROS_DOMAIN_ID``).
        interface: network interface to pin (``lo``: loopback only).
        rate: playback speed factor (2.0: twice as fast).
        drop: fraction of messages to discard at random, in [0, 1).
        topics: only these topics (default: every topic with a known type).
        keep_stamps: publish header stamps as recorded instead of moving them to now.
        seed: randomness of ``drop``.
        stop: set it to end the replay early.
        node: an existing node to publish from (else one is created).

    Raises:
        ValueError: bad ``rate``/``drop`` or no topic to publish.
    """
    from panos.data.bagio import BagSource

    if not rate > 0 or rate != rate or rate == float("inf"):
        raise ValueError(f"--rate must be a positive finite factor, got {rate}")
    if not 0.0 <= drop < 1.0:
        raise ValueError(f"--drop must be a fraction in [0, 1), got {drop}")
    rng = random.Random(seed)
    published: Counter[str] = Counter()
    dropped: Counter[str] = Counter()
    with BagSource(Path(bag)) as source:
        types = DdsTypes(source.typestore)
        own = node is None
        pub = node or DdsNode(domain_id, interface, types)
        wanted = {t: s.msgtype for t, s in source.topics.items() if topics is None or t in topics}
        writers = {}
        for topic, msgtype in wanted.items():
            try:
                writers[topic] = pub.writer(topic, msgtype, sensor_qos())
            except KeyError:
                continue  # no definition: cannot be published (listed in the result)
        if not writers:
            raise ValueError(f"{bag}: no topic to publish (asked for {sorted(topics or [])})")
        origin: int | None = None
        wall0 = 0
        shift = 0
        load = _TrueLoad()
        for topic, log_ns, msg in source.messages(writers):
            load.see(topic, log_ns, msg)
            if stop is not None and stop.is_set():
                break
            if origin is None:
                origin, wall0 = log_ns, time.time_ns()
                shift = wall0 - origin
            due = wall0 + (log_ns - origin) / rate
            delay = (due - time.time_ns()) / _NS
            if delay > 0:
                time.sleep(delay)
            if drop and rng.random() < drop:
                dropped[topic] += 1
                continue
            sample = pub.types.to_dds(msg, wanted[topic])
            if not keep_stamps:
                _restamp(sample, shift, origin, rate)
            writers[topic].write(sample)
            published[topic] += 1
        if own:
            pub.close()
    out: dict[str, Any] = {
        "bag": str(bag),
        "published": dict(published),
        "dropped": dict(dropped),
        "skipped_topics": sorted(set(wanted) - set(writers)),
        # what was added to every header stamp (0 with keep_stamps): replayed stamp - shift = bag time
        "stamp_shift_ns": 0 if keep_stamps else shift,
    }
    if load.trace:
        out["payload_trace"] = [[round(t, 3), kg] for t, kg in load.trace]
    return out


class _TrueLoad:
    """The load a simulator bag says the robot carried (its metadata and ``payload_change``
    events), once per second of bag time: what the run's estimate should follow."""

    def __init__(self) -> None:
        self.kg: float | None = None
        self.trace: list[tuple[float, float]] = []

    def see(self, topic: str, log_ns: int, msg: Any) -> None:
        if topic in (TOPIC_METADATA, TOPIC_EVENTS):
            try:
                data = json.loads(getattr(msg, "data", ""))
            except ValueError:
                return
            if topic == TOPIC_METADATA and "payload_kg" in data:
                self.kg = float(data["payload_kg"])
            elif data.get("event") == "payload_change":
                self.kg = float(data["to_kg"])
                log.info("replay: the load becomes %.2f kg at x = %.2f m", self.kg, float(data.get("x_m", 0)))
        t = log_ns / _NS
        if self.kg is not None and (not self.trace or t - self.trace[-1][0] >= 1.0):
            self.trace.append((t, self.kg))
            log.info("replay: true payload %.2f kg", self.kg)
