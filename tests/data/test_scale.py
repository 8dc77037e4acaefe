"""Ingest at scale: frames decoded on worker processes, ``--jobs``, no heavy imports."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from panos.cli import app
from panos.data import frame_decode, ingest_worker
from panos.data import ingest as ingest_module
from panos.data.ingest import ingest
from panos.data.ingest_report import IngestError
from panos.data.presets import get_preset
from panos.data.store import Dataset

from .bagfactory import write_bag

runner = CliRunner()


def _rows(root: Path) -> dict[str, np.ndarray]:
    return Dataset(root).arrays(["bag", "stamp_ns", "v_applied"])


def test_process_decode_and_jobs_give_the_rows_of_a_serial_ingest(tmp_path: Path) -> None:
    a = write_bag(tmp_path / "a.bag", "spot_ros1", 2.0, compressed=True, textured_images=True)
    b = write_bag(tmp_path / "b.bag", "spot_ros1", 1.5, compressed=True, image_wh=(64, 48))
    preset = get_preset("spot_ros1")
    serial = ingest([a.path, b.path], preset, tmp_path / "serial", decode="threads")
    procs = ingest([a.path, b.path], preset, tmp_path / "procs", decode="processes")
    jobs_args = [
        "ingest",
        str(a.path),
        str(b.path),
        "--preset",
        "spot_ros1",
        "--out",
        str(tmp_path / "jobs"),
        "--jobs",
        "2",
    ]
    result = runner.invoke(app, jobs_args)
    assert result.exit_code == 0, result.output
    assert serial.sequences == procs.sequences == 30 + 22
    want = _rows(tmp_path / "serial")
    for other in ("procs", "jobs"):
        got = _rows(tmp_path / other)
        assert list(got["bag"]) == list(want["bag"])  # bag order as given, whatever finished first
        np.testing.assert_array_equal(got["stamp_ns"], want["stamp_ns"])
        np.testing.assert_array_equal(got["v_applied"], want["v_applied"])
    ds = Dataset(tmp_path / "jobs")
    assert ds.bag_names() == ["a", "b"] and ds.schema.complete
    img_serial = next(Dataset(tmp_path / "serial").iter_images())[1][0]
    img_jobs = next(ds.iter_images())[1][0]
    assert img_serial == img_jobs  # the same decoder wherever it runs
    again = runner.invoke(app, jobs_args)
    assert (
        again.exit_code == 0 and again.output.count("skipped") >= 2 and len(Dataset(tmp_path / "jobs")) == 52
    )


def test_auto_decode_uses_processes_for_long_bags(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[str] = []
    original = frame_decode.FrameDecoder.__init__

    def spy(self: object, size: int, mode: str, workers: int = 1, max_in_flight: int = 16) -> None:
        seen.append(mode)
        original(self, size, mode, workers, max_in_flight)  # type: ignore[arg-type]

    monkeypatch.setattr(frame_decode.FrameDecoder, "__init__", spy)
    monkeypatch.setattr(ingest_worker, "PROCESS_DECODE_FRAMES", 10)
    monkeypatch.setattr(ingest_module, "available_cores", lambda: 2)
    bag = write_bag(tmp_path / "a.bag", "spot_ros1", 1.0, compressed=True)
    assert ingest([bag.path], get_preset("spot_ros1"), tmp_path / "ds").sequences == 15
    assert seen == ["processes"]


def test_the_ingest_path_imports_nothing_heavy() -> None:
    code = (
        "import sys; import panos.data.ingest, panos.data.inspect, panos.data.coverage, "
        "panos.metrics.trial, panos.data.cli; "
        "print(sorted(m for m in ('torch', 'transformers', 'matplotlib') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_decode_workers_do_not_import_the_callers_main_module(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "a.bag", "spot_ros1", 1.0, compressed=True).path
    marker = tmp_path / "imported"
    script = tmp_path / "unguarded.py"  # no `if __name__ == "__main__"`: a child importing it re-runs it
    script.write_text(
        "import panos.data.ingest as m\n"
        "from panos.data.presets import get_preset\n"
        f"if __name__ != '__main__':\n    open({str(marker)!r}, 'a').write(__name__)\n"
        "m.PROCESS_DECODE_FRAMES = 1\n"
        f"r = m.ingest([{str(bag)!r}], get_preset('spot_ros1'), {str(tmp_path / 'ds')!r},\n"
        "             decode='processes', jobs=2)\n"
        "print(r.bags[0].sequences, r.bags[0].error)\n"
    )
    out = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.split() == ["15", "None"]
    assert not marker.exists()


def _everything(root: Path) -> tuple[dict[str, np.ndarray], list[bytes], list[tuple[str, int]]]:
    ds = Dataset(root)
    arrays = ds.arrays(["bag", "segment", "stamp_ns", "v_applied", "proprio", "slip"])
    images = [img for _, batch in ds.iter_images() for img in batch]
    shards = [(s.bag, s.rows) for s in ds.schema.shards]
    return arrays, images, shards


def test_every_jobs_setting_writes_the_dataset_of_a_one_process_ingest(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    bags = [
        write_bag(tmp_path / "a.bag", "spot_ros1", 2.0, compressed=True, textured_images=True).path,
        write_bag(tmp_path / "b.bag", "spot_ros1", 1.0, compressed=True, image_wh=(64, 48)).path,
        write_bag(tmp_path / "c.bag", "spot_ros1", 1.5, compressed=True).path,
    ]
    preset = get_preset("spot_ros1")

    def no_processes(*_args: object, **_kwargs: object) -> None:
        raise AssertionError("--jobs 1 started a process")

    with monkeypatch.context() as patch:  # --jobs 1: one process, frames decoded inline
        patch.setattr(ingest_module, "ProcessPoolExecutor", no_processes)
        patch.setattr(frame_decode, "ProcessPoolExecutor", no_processes)
        patch.setattr(frame_decode, "process_pool", no_processes)
        patch.setattr(frame_decode, "ThreadPoolExecutor", no_processes)
        serial = ingest(bags, preset, tmp_path / "jobs1", shard_rows=8, jobs=1)
    assert serial.sequences == 30 + 15 + 22
    want_arrays, want_images, want_shards = _everything(tmp_path / "jobs1")
    assert len(want_shards) > 3  # several shards per bag: their order is checked too
    for jobs in (2, 3, 4):  # fewer cores than bags, as many, more (then the bags decode on threads)
        report = ingest(bags, preset, tmp_path / f"jobs{jobs}", shard_rows=8, jobs=jobs)
        assert [b.sequences for b in report.bags] == [b.sequences for b in serial.bags]
        got_arrays, got_images, got_shards = _everything(tmp_path / f"jobs{jobs}")
        assert got_shards == want_shards
        assert got_images == want_images
        for key, want in want_arrays.items():
            np.testing.assert_array_equal(got_arrays[key], want, err_msg=f"{key} with jobs={jobs}")
        assert Dataset(tmp_path / f"jobs{jobs}").bag_names() == ["a", "b", "c"]


@pytest.mark.parametrize(
    ("jobs", "bags", "layout"),
    [
        (1, 3, (1, 1)),
        (2, 1, (1, 2)),
        (2, 2, (2, 1)),
        (2, 5, (2, 1)),
        (3, 2, (2, 1)),
        (4, 2, (2, 2)),
        (8, 1, (1, 8)),
    ],
)
def test_core_layout_spreads_the_cores_over_the_bags(jobs: int, bags: int, layout: tuple[int, int]) -> None:
    assert ingest_module.core_layout(jobs, bags) == layout


def test_jobs_below_one_is_refused(tmp_path: Path) -> None:
    bag = write_bag(tmp_path / "a.bag", "spot_ros1", 0.5, compressed=True).path
    with pytest.raises(IngestError, match="--jobs 0"):
        ingest([bag], get_preset("spot_ros1"), tmp_path / "ds", jobs=0)
    with pytest.raises(IngestError, match="--jobs 0"):
        ingest_module.core_layout(0, 2)


def _camera_messages(bag: Path, count: int) -> list[object]:
    from panos.data.bagio import BagSource

    preset = get_preset("spot_ros1")
    topic = preset.streams["camera"].topic + "/compressed"
    with BagSource(bag, preset.spot_flavour) as source:
        return [msg for _, _, msg in source.messages([topic])][:count]


def test_frames_decoded_while_the_workers_start_are_the_workers_bytes(tmp_path: Path) -> None:
    from panos.data.images import frame_to_jpeg

    bag = write_bag(tmp_path / "a.bag", "spot_ros1", 2.0, compressed=True, textured_images=True).path
    msgs = _camera_messages(bag, 30)
    decoder = frame_decode.FrameDecoder(32, "processes", workers=1)
    try:
        futures = [decoder.submit(m) for m in msgs]  # the first ones before the worker is up
        decoder._ready.wait(60)
        futures += [decoder.submit(m) for m in msgs]  # these on the worker, BATCH_FRAMES a task
        decoder.flush()  # the last, partial batch
        assert decoder.mode == "processes" and decoder._pool is not None
        got = [f.result(timeout=60) for f in futures]
    finally:
        decoder.close()
        frame_decode.close_pools()
    want = [frame_to_jpeg(m, 32) for m in msgs]
    assert got == want + want


def test_a_bad_frame_fails_alone_in_its_batch(tmp_path: Path) -> None:
    from types import SimpleNamespace

    from panos.data.images import ImageDecodeError, frame_to_jpeg

    bag = write_bag(tmp_path / "a.bag", "spot_ros1", 1.0, compressed=True).path
    good = _camera_messages(bag, 3)
    bad = SimpleNamespace(format="jpeg", data=np.frombuffer(b"not a jpeg", np.uint8))
    msgs = [good[0], bad, good[1], good[2]]
    assert len(msgs) == frame_decode.BATCH_FRAMES  # one batch: the bad frame shares it
    decoder = frame_decode.FrameDecoder(32, "processes", workers=1)
    try:
        decoder._ready.wait(60)
        futures = [decoder.submit(m) for m in msgs]
        decoder.flush()
        with pytest.raises(ImageDecodeError, match="cannot decode"):
            futures[1].result(timeout=60)
        got = [futures[i].result(timeout=60) for i in (0, 2, 3)]
    finally:
        decoder.close()
        frame_decode.close_pools()
    assert got == [frame_to_jpeg(m, 32) for m in good]


def test_decoding_falls_back_to_threads_when_no_process_starts(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from panos.data.images import frame_to_jpeg

    def refuse(_workers: int) -> None:
        raise OSError("no processes here")

    monkeypatch.setattr(frame_decode, "process_pool", refuse)
    bag = write_bag(tmp_path / "a.bag", "spot_ros1", 1.0, compressed=True).path
    msgs = _camera_messages(bag, 5)
    decoder = frame_decode.FrameDecoder(32, "processes", workers=2)
    try:
        decoder._ready.wait(60)
        got = [decoder.submit(m).result() for m in msgs]
        assert decoder.mode == "threads"
    finally:
        decoder.close()
    assert got == [frame_to_jpeg(m, 32) for m in msgs]


def test_ingest_without_jobs_uses_the_available_cores(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seen: list[tuple[str, int]] = []
    original = frame_decode.FrameDecoder.__init__

    def spy(self: object, size: int, mode: str, workers: int = 1, max_in_flight: int = 16) -> None:
        seen.append((mode, workers))
        original(self, size, mode, workers, max_in_flight)  # type: ignore[arg-type]

    monkeypatch.setattr(frame_decode.FrameDecoder, "__init__", spy)
    bag = write_bag(tmp_path / "a.bag", "spot_ros1", 1.0, compressed=True).path
    # a short bag: threads, not processes; never more than MAX_DECODE_WORKERS for one bag
    for cores, want in ((1, ("inline", 1)), (3, ("threads", 3)), (16, ("threads", 4))):
        monkeypatch.setattr(ingest_module, "available_cores", lambda cores=cores: cores)
        seen.clear()
        out = tmp_path / f"ds{cores}"
        result = runner.invoke(app, ["ingest", str(bag), "--preset", "spot_ros1", "--out", str(out)])
        assert result.exit_code == 0, result.output
        assert seen == [want] and len(Dataset(out)) == 15
    help_text = runner.invoke(app, ["ingest", "--help"], env={"COLUMNS": "200"}).output
    words = " ".join(help_text.replace("│", " ").split())  # rich draws the help in a box
    assert "Default: the cores available to this process." in words
