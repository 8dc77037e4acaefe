"""One bag of ``panos ingest``: read in log order through the online sensors, frames aligned, rows
written in shards (into the dataset, or into shard files a ``--jobs`` parent lists afterwards)."""

from __future__ import annotations

import math
from collections import Counter, deque
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from panos.data.bag_streams import read_events, resolve_streams
from panos.data.bagfiles import BagError
from panos.data.bagio import BagSource
from panos.data.extractors import sample_stamp_ns
from panos.data.frame_decode import MAX_DECODE_WORKERS, FrameDecoder, close_pools
from panos.data.images import ImageDecodeError
from panos.data.ingest_report import BagResult, IngestError
from panos.data.online import FrameRow, OnlineSensors
from panos.data.presets import Preset
from panos.data.store import COLUMNS, BagRecord, DatasetError, ShardRecord
from panos.data.writer import DatasetWriter, write_shard_file

_NS = 1_000_000_000


@dataclass
class Cursor:
    """Where the bag's kept frames are: segment number, last kept stamp, events already seen."""

    segment: int = 0
    last: int | None = None
    events_seen: int = 0
    gaps: int = 0


class ShardRows:
    """Rows of the shard being filled."""

    def __init__(self) -> None:
        self.cols: dict[str, list[Any]] = {k: [] for k in COLUMNS if k != "bag"}

    def __len__(self) -> int:
        return len(self.cols["stamp_ns"])

    def add(
        self, segment: int, stamp: int, jpeg: Future[bytes], row: FrameRow, payload: float, ttf: float
    ) -> None:
        c = self.cols
        c["segment"].append(segment)
        c["stamp_ns"].append(stamp)
        c["image"].append(jpeg)
        c["proprio"].append(row.proprio)
        c["v_applied"].append(row.v_applied)
        c["v_command"].append(row.v_command)
        c["slip"].append(row.slip)
        c["effort_std"].append(row.effort_std)
        c["payload_kg"].append(payload)
        c["time_to_fall_s"].append(ttf)

    def columns(self, width: int, dropped: Counter[str]) -> dict[str, Any]:
        """The shard's columns, once every frame's JPEG is ready; undecodable frames are dropped."""
        images: list[bytes | None] = []
        for future in self.cols["image"]:
            try:
                images.append(future.result())
            except ImageDecodeError:
                images.append(None)
                dropped["bad_image"] += 1
        keep = [i for i, img in enumerate(images) if img is not None]
        out: dict[str, Any] = {
            k: np.asarray(v)[keep] for k, v in self.cols.items() if k not in ("image", "proprio")
        }
        out["image"] = [images[i] for i in keep]
        out["proprio"] = (
            np.stack([self.cols["proprio"][i] for i in keep]) if keep else np.zeros((0, width), np.float32)
        )
        return out


#: Bags with at least this many camera frames are decoded on worker processes (below it, starting
#: them costs more than it saves).
PROCESS_DECODE_FRAMES = 300


@dataclass
class BagPlan:
    """A bag to ingest: where it goes in the dataset, decided before any reading."""

    path: Path
    result: BagResult
    name: str
    replaces: str | None = None


@dataclass
class BagOutcome:
    """What reading one bag produced (returned by a ``--jobs`` worker to the parent)."""

    result: BagResult
    record: BagRecord | None = None
    shards: list[ShardRecord] = field(default_factory=list)
    final: dict[str, Any] = field(default_factory=dict)


class Sink:
    """Where a bag's record and shards go: straight into the dataset, or (``--jobs``) into shard
    files the parent lists in the schema afterwards."""

    def __init__(self, root: Path, arrow: Any, writer: DatasetWriter | None) -> None:
        self.root = root
        self.arrow = arrow
        self.writer = writer
        self.outcome: BagOutcome | None = None

    def begin(self, record: BagRecord, outcome: BagOutcome) -> None:
        self.outcome = outcome
        outcome.record = record
        if self.writer is not None:
            self.writer.begin_bag(record)

    def write_shard(self, bag: str, rows: dict[str, Any]) -> int:
        assert self.outcome is not None and self.outcome.record is not None
        if self.writer is not None:
            return self.writer.write_shard(bag, rows)
        shard = write_shard_file(
            self.root, self.arrow, bag, len(self.outcome.shards), rows, self.outcome.record.payload_kg
        )
        if shard is None:
            return 0
        self.outcome.shards.append(shard)
        return shard.rows

    def finish(self, bag: str, **fields: Any) -> None:
        assert self.outcome is not None
        self.outcome.final = fields
        if self.writer is not None:
            self.writer.finish_bag(bag, **fields)


def bag_worker(
    plan: BagPlan,
    preset: Preset,
    root: Path,
    arrow: Any,
    payload_kg: float | None,
    shard_rows: int,
    decode: str,
    cores: int,
) -> BagOutcome:
    """One bag of a parallel ingest, in a worker process: shards written, nothing listed."""
    sink = Sink(root, arrow, None)
    try:
        return run_plan(plan, preset, sink, payload_kg, shard_rows, decode, cores)
    finally:
        close_pools()  # this bag's own decode workers, if it had cores for them


def run_plan(
    plan: BagPlan,
    preset: Preset,
    sink: Sink,
    payload_kg: float | None,
    shard_rows: int,
    decode: str,
    cores: int,
) -> BagOutcome:
    result = plan.result
    outcome = BagOutcome(result=result)
    try:
        ingest_bag(plan, preset, sink, payload_kg, shard_rows, outcome, decode, cores)
    except (BagError, IngestError, DatasetError) as exc:
        result.error = str(exc)
    except Exception as exc:  # unforeseen damage in one bag must not stop the others
        result.error = f"{plan.path}: unreadable ({type(exc).__name__}: {exc})"
    return outcome


def ingest_bag(
    plan: BagPlan,
    preset: Preset,
    sink: Sink,
    payload_arg: float | None,
    shard_rows: int,
    outcome: BagOutcome,
    decode: str,
    cores: int,
) -> None:
    path, result, name = plan.path, plan.result, plan.name
    with BagSource(path, preset.spot_flavour) as source:
        resolved, notes = resolve_streams(preset, source)
        result.warnings += [f"{source.name}: {n}" for n in notes]
        events = read_events(source, resolved)
        payload = payload_arg
        meta_payload = events.metadata.get("payload_kg")
        if payload is None and isinstance(meta_payload, (int, float)):
            if math.isfinite(meta_payload) and meta_payload >= 0:
                payload = float(meta_payload)
            else:
                result.warnings.append(
                    f"{source.name}: metadata payload_kg {meta_payload!r} ignored (not >= 0)"
                )
        camera_topic = resolved.streams["camera"].topic
        summary = source.topics.get(camera_topic)
        # The index (or summary) says how many frames there are; a scan only counts what it read.
        result.frames_expected = summary.count if summary is not None and source.indexed else None
        record = BagRecord(
            name=name,
            path=str(path),
            preset=preset.name,
            robot=preset.robot,
            payload_kg=payload,
            topics={n: s.topic for n, s in resolved.streams.items()},
            fingerprint=result.fingerprint,
        )
        sink.begin(record, outcome)
        frames_hint = summary.count if summary is not None else 0
        if decode == "auto":
            if cores < 2:
                decode = "inline"
            else:
                decode = "processes" if frames_hint >= PROCESS_DECODE_FRAMES else "threads"
        decoder = FrameDecoder(resolved.image_size, decode, workers=max(1, min(cores, MAX_DECODE_WORKERS)))
        payload_value = math.nan if payload is None else payload
        sensors = OnlineSensors(resolved)
        camera = resolved.streams["camera"]
        latency_ns = int(resolved.max_latency_s * _NS)
        gap_ns = int(resolved.gap_s * _NS)
        width = len(sensors.feature_names)
        dropped: Counter[str] = Counter()
        shard = ShardRows()
        pending: deque[tuple[int, Any]] = deque()
        state = Cursor()
        first_t: list[int] = []
        last_t = 0
        uninterpretable: dict[str, tuple[int, str]] = {}

        def flush() -> None:
            nonlocal shard
            decoder.flush()  # the shard's last frames may still wait for a full batch
            if len(shard):
                result.sequences += sink.write_shard(record.name, shard.columns(width, dropped))
                shard = ShardRows()

        def frame(stamp: int, msg: Any) -> None:
            if events.fallen(stamp):
                dropped["fallen"] += 1
                return
            row = sensors.row(stamp)
            if isinstance(row, str):
                dropped[row] += 1
                return
            # Decoding, resizing and re-encoding the frame is most of ingest's work: it runs on the
            # other cores (worker processes for long bags) while this thread reads and aligns.
            jpeg = decoder.submit(msg)
            last = state.last
            if last is not None:
                jumped = len(sensors.clock_events) != state.events_seen
                if stamp - last > gap_ns:
                    state.gaps += 1
                if jumped or stamp <= last or stamp - last > gap_ns or events.resets_between(last, stamp):
                    state.segment += 1
            state.events_seen = len(sensors.clock_events)
            state.last = stamp
            shard.add(state.segment, stamp, jpeg, row, payload_value, events.time_to_fall(stamp))
            if len(shard) >= shard_rows:
                flush()

        try:
            for topic, t, msg in source.messages(sensors.topics):
                if not first_t:
                    first_t.append(t)
                last_t = t
                try:
                    sensors.push(topic, msg, t)
                except (AttributeError, TypeError, ValueError, IndexError, KeyError) as exc:
                    # A message that deserialised but does not have the fields its type should (a
                    # damaged embedded definition): the bag is not read completely.
                    count, reason = uninterpretable.get(topic, (0, f"{type(exc).__name__}: {exc}"))
                    uninterpretable[topic] = (count + 1, reason)
                    continue
                if topic == camera.topic:
                    result.frames_read += 1
                    pending.append((sample_stamp_ns(msg, camera, t), msg))
                while pending and pending[0][0] + latency_ns <= t:
                    frame(*pending.popleft())
            while pending:
                frame(*pending.popleft())
            flush()
        finally:
            decoder.close()

        result.segments = state.segment + 1 if result.sequences else 0
        for ev in sensors.clock_events:
            result.warnings.append(
                f"{source.name}: clock jump of {ev.jump_s:+.3f} s on stream {ev.stream!r} "
                f"at log time {ev.log_ns / _NS:.3f} s (new segment, no alignment across it)"
            )
        if state.gaps:
            result.warnings.append(
                f"{source.name}: {state.gaps} gap(s) longer than {resolved.gap_s} s between frames"
            )
        counts = sensors.stream_counts()
        for name, count in counts.items():
            if count == 0:
                result.warnings.append(f"{source.name}: stream {name!r} has no readable message")
        result.warnings = [*source.warnings, *result.warnings]
        result.dropped = dict(sorted(dropped.items()))
        if not result.sequences and not any(counts.values()):
            result.warnings.append(f"{source.name}: nothing readable")
        if result.frames_expected is not None:
            result.frames_lost = max(0, result.frames_expected - result.frames_read)
        problems = list(dict.fromkeys(source.damage))
        for topic, (count, reason) in uninterpretable.items():
            problems.append(f"{count} message(s) on {topic} could not be interpreted ({reason})")
        if result.frames_lost:
            problems.append(
                f"{result.frames_lost} of {result.frames_expected} camera frames in the index not read"
            )
        # Complete means every message was read; a damaged bag may be ingested again once repaired
        # (its record and rows are then replaced).
        result.complete = bool(first_t) and not problems
        error = "; ".join(problems) if problems else None
        sink.finish(
            record.name,
            dropped=result.dropped,
            warnings=result.warnings,
            duration_s=(last_t - first_t[0]) / _NS if first_t else None,
            complete=result.complete,
            frames_expected=result.frames_expected,
            frames_read=result.frames_read,
            frames_lost=result.frames_lost,
            error=error,
        )
        if not first_t:
            raise BagError(f"{path}: no message could be read")
        if error:
            result.warnings.append(
                f"{source.name}: read only in part ({error}); recorded as incomplete with "
                f"{result.sequences} sequence(s) kept; ingest it again (repaired or not) to replace it"
            )
