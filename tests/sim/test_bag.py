"""The bag writer's packed bytes against rosbags' generic serializer and writer."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer

from panos.sim.bag import BagSink
from panos.sim.cdr import FixedLayout, LayoutError, TickPacker
from panos.sim.messages import TOPIC_TYPES, MessageFactory
from panos.sim.session import SessionConfig, SimSession
from panos.sim.world import WorldConfig


@pytest.fixture(scope="module")
def ticks() -> list:
    """40 ticks of a loaded robot walking onto rough ground (contacts change, feet lift off)."""
    world = WorldConfig(course="test", payload_kg=3.0, seed=2)
    session = SimSession(SessionConfig(world=world, messages=True))
    session.reset(-0.5, 0.02, 0.01, np.random.default_rng(2))
    out = [session.tick(0.3 + 0.01 * k, 0.0, session.steering()) for k in range(40)]
    session.close()
    return out


def test_packed_bytes_equal_the_generic_serializer(ticks: list) -> None:
    factory = MessageFactory()
    packer = TickPacker(factory)
    store = factory.typestore
    n = 0
    for tick in ticks:
        objects = tick.messages
        packed = tick.record.emit(packer)
        assert [(t, ns) for t, _, ns in packed] == [(t, ns) for t, _, ns in objects]
        for (_, data, _), (_, msg, _) in zip(packed, objects, strict=True):
            assert data == bytes(store.serialize_cdr(msg, msg.__msgtype__))
            n += 1
    assert n == 40 * 24  # command, 4 samples of 5 accelerometers, joints, feet, odometry


def test_bag_file_is_the_one_rosbags_writes(ticks: list, tmp_path: Path) -> None:
    factory = MessageFactory()
    fast_dir, ref_dir = tmp_path / "fast", tmp_path / "ref"
    fast_dir.mkdir()
    ref_dir.mkdir()
    sink = BagSink(fast_dir / "bag", factory)
    sink.open({"k": "v"}, camera=False)
    ref = Writer(ref_dir / "bag", version=9, storage_plugin=StoragePlugin.MCAP)
    ref.set_custom_data("k", "v")
    ref.open()
    conns = {
        t: ref.add_connection(t, mt, typestore=factory.typestore)
        for t, mt in TOPIC_TYPES.items()
        if not t.endswith("compressed")
    }
    # enough ticks to close several 1 MiB chunks
    for _ in range(60):
        for tick in ticks:
            sink.write_tick(tick)
            for topic, msg, ns in tick.messages:
                ref.write(conns[topic], ns, bytes(factory.typestore.serialize_cdr(msg, msg.__msgtype__)))
    sink.close()
    ref.close()
    fast = (fast_dir / "bag" / "bag.mcap").read_bytes()
    assert len(fast) > 3 * 2**20
    assert fast == (ref_dir / "bag" / "bag.mcap").read_bytes()
    assert (fast_dir / "bag" / "metadata.yaml").read_text() == (ref_dir / "bag" / "metadata.yaml").read_text()


def test_a_template_that_disagrees_with_the_serializer_is_refused(ticks: list) -> None:
    factory = MessageFactory()
    packer = TickPacker(factory)
    packer._odom._body[-1] += 1.0  # a covariance entry the generic serializer writes as 0
    with pytest.raises(LayoutError, match="odometry"):
        ticks[0].record.emit(packer)


def test_layout_finds_each_number_or_refuses() -> None:
    factory = MessageFactory()
    store = factory.typestore

    def serialize(msg):  # type: ignore[no-untyped-def]
        return bytes(store.serialize_cdr(msg, msg.__msgtype__))

    def twist(v, _f, _b):  # type: ignore[no-untyped-def]
        return factory.command(v[0], v[1], v[2], 0)[1]

    layout = FixedLayout(serialize, twist, 3, stamped=False)
    values = np.array([0.25, -1.5, 3.0])
    assert layout.pack(values) == serialize(factory.command(*values, 0)[1])
    with pytest.raises(LayoutError):  # the builder drops a number: its marker is nowhere
        FixedLayout(serialize, lambda v, _f, _b: factory.command(v[0], v[1], 0.0, 0)[1], 3, stamped=False)
