"""Ingest at scale: frames decoded on worker processes, ``--jobs``, no heavy imports."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from panos.cli import app
from panos.data import ingest as ingest_module
from panos.data.ingest import ingest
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
    result = runner.invoke(
        app,
        [
            "ingest",
            str(a.path),
            str(b.path),
            "--preset",
            "spot_ros1",
            "--out",
            str(tmp_path / "jobs"),
            "--jobs",
            "2",
        ],
    )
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
    again = runner.invoke(
        app,
        [
            "ingest",
            str(a.path),
            str(b.path),
            "--preset",
            "spot_ros1",
            "--out",
            str(tmp_path / "jobs"),
            "--jobs",
            "2",
        ],
    )
    assert (
        again.exit_code == 0 and again.output.count("skipped") >= 2 and len(Dataset(tmp_path / "jobs")) == 52
    )


def test_auto_decode_uses_processes_for_long_bags(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[str] = []
    original = ingest_module._Decoder.__init__

    def spy(self: object, size: int, mode: str, workers: int = 1, max_in_flight: int = 16) -> None:
        seen.append(mode)
        original(self, size, mode, workers, max_in_flight)  # type: ignore[arg-type]

    monkeypatch.setattr(ingest_module._Decoder, "__init__", spy)
    monkeypatch.setattr(ingest_module, "PROCESS_DECODE_FRAMES", 10)
    monkeypatch.setattr(ingest_module, "_image_workers", lambda: 2)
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
        "m._image_workers = lambda: 2\n"
        f"r = m.ingest([{str(bag)!r}], get_preset('spot_ros1'), {str(tmp_path / 'ds')!r},\n"
        "             decode='processes')\n"
        "print(r.bags[0].sequences, r.bags[0].error)\n"
    )
    out = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, check=True, timeout=120
    )
    assert out.stdout.split() == ["15", "None"]
    assert not marker.exists()
