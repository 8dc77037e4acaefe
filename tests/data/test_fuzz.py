"""Byte-flip fuzz: damaged ROS 1 and MCAP bags never crash, hang or pass as complete.

Random bytes of tiny bags are flipped (1–8 bytes, anywhere in the file, seeded) and every damaged bag
is ingested. Asserted for each: no exception other than the project's own (ingest reports per-bag
errors; nothing escapes), a bounded time, and a bag recorded ``complete`` only when every camera
frame of the intact bag was read.
"""

from __future__ import annotations

import random
import shutil
import signal
import time
from collections import Counter
from pathlib import Path
from types import FrameType

import pytest

from panos.data.ingest import ingest
from panos.data.presets import get_preset

from .bagfactory import mcap_file, write_bag

#: Damaged bags per format (500 in all).
N_ROS1 = 260
N_MCAP = 240
#: Seconds one damaged bag may take before it counts as a hang.
PER_BAG_S = 5


class _Hang(Exception):
    pass


def _alarm(_signum: int, _frame: FrameType | None) -> None:
    raise _Hang


def _flip(data: bytes, rng: random.Random) -> bytes:
    out = bytearray(data)
    for _ in range(rng.randint(1, 8)):
        i = rng.randrange(len(out))
        out[i] ^= 1 << rng.randrange(8) if rng.random() < 0.7 else rng.randrange(1, 256)
    return bytes(out)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # flipped floats overflow float32: expected
@pytest.mark.parametrize(("fmt", "count"), [("ros1", N_ROS1), ("mcap", N_MCAP)])
def test_byte_flips_never_crash_hang_or_pass_as_complete(
    tmp_path: Path, fmt: str, count: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Durability is not under test here, and 2000 fsyncs are most of the wall time on a busy disk.
    monkeypatch.setattr("os.fsync", lambda _fd: None)
    kw = {"image_wh": (8, 6), "joint_hz": 20.0, "feet_hz": 20.0, "odom_hz": 20.0, "command": False}
    if fmt == "ros1":
        preset = "spot_ros1"
        truth = write_bag(tmp_path / "intact.bag", preset, 0.6, chunk_bytes=1024, **kw)  # type: ignore[arg-type]
        intact = truth.path
    else:
        preset = "sim"
        # Uncompressed: one flipped byte in a zstd chunk only ever loses the whole (tiny) bag.
        truth = write_bag(tmp_path / "intact", preset, 0.6, compress=False, **kw)  # type: ignore[arg-type]
        intact = tmp_path / "intact.mcap"
        shutil.copy(mcap_file(truth.path), intact)
    frames = len(truth.camera_stamps_ns)
    base = ingest([intact], get_preset(preset), tmp_path / "base").bags[0]
    assert base.complete and base.frames_read == frames and base.sequences > 0

    rng = random.Random(1234 if fmt == "ros1" else 4321)
    data = intact.read_bytes()
    outcomes: Counter[str] = Counter()
    kinds: Counter[str] = Counter()
    worst = 0.0
    previous = signal.signal(signal.SIGALRM, _alarm)
    try:
        for k in range(count):
            bag = tmp_path / f"d{k}{intact.suffix}"
            bag.write_bytes(_flip(data, rng))
            out = tmp_path / f"ds{k}"
            start = time.perf_counter()
            signal.alarm(PER_BAG_S)
            try:
                report = ingest([bag], get_preset(preset), out)
            except _Hang:
                pytest.fail(f"{fmt} bag {k}: no result after {PER_BAG_S} s (hang)")
            finally:
                signal.alarm(0)
            worst = max(worst, time.perf_counter() - start)
            result = report.bags[0]
            if result.error:
                outcomes["error"] += 1
                assert "Traceback" not in result.error
                kinds[result.error.split(":")[1].strip()[:40] if ":" in result.error else result.error] += 1
            elif result.complete:
                outcomes["complete"] += 1
                assert result.frames_read == frames, (
                    f"{fmt} bag {k} recorded complete with {result.frames_read}/{frames} frames read"
                )
            else:
                outcomes["partial"] += 1
            bag.unlink()
            shutil.rmtree(out, ignore_errors=True)
    finally:
        signal.signal(signal.SIGALRM, previous)
    assert sum(outcomes.values()) == count
    print(f"{fmt}: {dict(outcomes)}, slowest bag {worst:.2f} s; errors: {kinds.most_common(8)}")
