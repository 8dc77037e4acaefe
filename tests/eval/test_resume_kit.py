"""The resume kit carries a part-finished benchmark's models and finished runs, and nothing bulky."""

from __future__ import annotations

from pathlib import Path

from benchmarks.resume_kit import pack, unpack


def _touch(path: Path, text: str = "{}") -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def test_pack_and_unpack_keep_what_resuming_needs(tmp_path: Path) -> None:
    out = tmp_path / "report"
    model = out / "train" / "models" / "panos"
    for name in ("config.json", "model.safetensors", "hazard.json", "report.json", "terrain_mix.json"):
        _touch(model / name)
    _touch(model / "checkpoints" / "epoch-3.safetensors")
    _touch(out / "train" / "models" / "half-trained" / "config.json")  # no weights: retrained
    _touch(out / "train" / "bags.txt", "/cache/bags\n")
    _touch(out / "train" / "dataset.done", "ok\n")
    _touch(out / "train" / "dataset" / "shards" / "a.parquet")
    runs = [
        out / "runs" / "panos" / "mixed" / "0kg" / "seed0",
        out / "calibration" / "constant_0.3" / "mixed",
    ]
    for run in runs:
        for name in ("metrics.json", "profile.json", "controller.json"):
            _touch(run / name)
        _touch(run / "sim" / "metrics.json")
        _touch(run / "sim" / "timeseries.csv", "t,v\n")
    _touch(out / "runs" / "panos.stale-1" / "seed0" / "metrics.json")
    _touch(out / "config.json")

    kit = tmp_path / "kit.tar.gz"
    assert pack(out, kit) == 5 + 1 + 1 + 2 * 3
    there = tmp_path / "elsewhere"
    _touch(there / "runs" / "panos" / "mixed" / "0kg" / "seed0" / "metrics.json", '{"kept": true}')
    written = unpack(kit, there)
    got = {p.relative_to(there).as_posix() for p in there.rglob("*") if p.is_file()}
    assert "train/models/panos/model.safetensors" in got and "train/models/panos/terrain_mix.json" in got
    assert "calibration/constant_0.3/mixed/controller.json" in got and "train/bags.txt" in got
    # nothing bulky, nothing half-made, nothing stale, nothing that claims a dataset that is not there
    assert not any("checkpoints" in p or "sim/" in p or "dataset" in p or "stale" in p for p in got)
    assert not any(p.startswith("train/models/half-trained") for p in got)
    # a file already at the destination is kept, not overwritten
    assert (there / "runs/panos/mixed/0kg/seed0/metrics.json").read_text() == '{"kept": true}'
    assert written == len(got) - 1
