"""``panos inspect DATASET --coverage``: cells, passes, falls, near misses and what to collect next."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
from PIL import Image
from typer.testing import CliRunner

from panos.cli import app
from panos.data.coverage import CoverageConfig, coverage
from panos.data.store import BagRecord, DatasetSchema
from panos.data.writer import DatasetWriter

runner = CliRunner()
_NS = 1_000_000_000
_COLUMNS = (
    "segment",
    "stamp_ns",
    "image",
    "proprio",
    "v_applied",
    "v_command",
    "slip",
    "payload_kg",
    "time_to_fall_s",
)


def _jpeg(colour: tuple[int, int, int], rng: np.random.Generator) -> bytes:
    img = np.clip(np.array(colour)[None, None, :] + rng.integers(-6, 6, (16, 16, 3)), 0, 255).astype(np.uint8)
    sink = io.BytesIO()
    Image.fromarray(img).save(sink, format="JPEG")
    return sink.getvalue()


def _dataset(root: Path) -> Path:
    """Two terrains (dark, bright) driven in passes of 20 rows at 10 Hz; one bag per payload.

    Dark ground: 6 passes each at 0.25, 0.45 and 0.65 m/s, then 2 passes at 0.85 m/s, the second
    ending in a fall. Bright ground: 6 passes at 0.45 m/s only, the third with a slip burst. Between
    passes, 3 rows of the other ground at 1.55 m/s, so that passes of one cell are not contiguous.
    """
    rng = np.random.default_rng(0)
    writer = DatasetWriter(
        root,
        DatasetSchema(proprio_features=["x"], proprio_units=["1"], image_size=16, preset="t", robot="go2"),
    )
    plan = [("dark", v, 6) for v in (0.25, 0.45, 0.65)] + [("dark", 0.85, 2), ("bright", 0.45, 6)]
    for payload in (0.0, 3.0):
        name = f"bag{payload:g}"
        writer.begin_bag(BagRecord(name=name, path=name, preset="t", robot="go2", payload_kg=payload))
        rows: dict[str, list[object]] = {k: [] for k in _COLUMNS}
        t = 0.0

        def add(
            colour: tuple[int, int, int],
            v: float,
            slip: float,
            ttf: float,
            rows: dict[str, list[object]] = rows,
            payload: float = payload,
        ) -> None:
            nonlocal t
            values = (0, int(t * _NS), _jpeg(colour, rng), [0.0], v, v, slip, payload, ttf)
            for key, value in zip(_COLUMNS, values, strict=True):
                rows[key].append(value)
            t += 0.1

        for terrain, v, n_passes in plan:
            here, other = (
                ((40, 40, 40), (220, 220, 220)) if terrain == "dark" else ((220, 220, 220), (40, 40, 40))
            )
            for k in range(n_passes):
                fall = terrain == "dark" and v == 0.85 and k == 1
                burst = terrain == "bright" and k == 2
                for i in range(20):
                    slip = 1.0 if burst and 5 <= i < 9 else 0.05 + 0.01 * float(rng.random())
                    add(here, v, slip, (19 - i) * 0.1 + 0.05 if fall else np.inf)
                for _ in range(3):
                    add(other, 1.55, 0.05, np.inf)
                if fall:
                    t += 5.0
        cols = {k: (np.asarray(v) if k != "image" else v) for k, v in rows.items()}
        writer.write_shard(name, cols)
        writer.finish_bag(name)
    return root


def test_cells_passes_falls_near_misses_and_collect_next(tmp_path: Path) -> None:
    root = _dataset(tmp_path / "ds")
    report = coverage(root, CoverageConfig(clusters=2, speed_bin=0.2))
    assert report["context_source"].startswith("image statistic") and report["notes"]
    cells = {(c["context"], c["speed_mps"][0], c["payload"]): c for c in report["cells"]}
    dark = next(c for c in range(2) if (c, 0.2, "0") in cells)
    bright = 1 - dark
    assert cells[(dark, 0.2, "0")]["passes"] == 6 and cells[(dark, 0.2, "0")]["sequences"] == 120
    assert cells[(dark, 0.8, "0")]["passes"] == 2 and cells[(dark, 0.8, "0")]["falls"] == 1
    assert cells[(bright, 0.4, "3")]["near_misses"] == 1 and cells[(bright, 0.4, "3")]["falls"] == 0
    assert sum(c["falls"] for c in report["cells"]) == 2  # one per payload
    target = next(t for t in report["targets"] if t["context"] == dark and t["payload"] == "0")
    assert target["target_speed_mps"] == [0.6, 0.8]
    thin = {(c["context"], c["speed_mps"][0], c["payload"]) for c in report["collect_next"]}
    assert (dark, 0.8, "0") in thin and (dark, 0.2, "0") not in thin
    # bright ground held at 0.45 and 1.55 m/s (the rows between passes): its target is the fastest;
    # nothing faster was ever driven anywhere, so no faster bin is asked for (outside the operator's range)
    bright_target = next(t for t in report["targets"] if t["context"] == bright and t["payload"] == "0")
    assert bright_target["target_speed_mps"] == [1.4, 1.6]
    assert (bright, 1.6, "0") not in thin and (bright, 0.4, "0") not in thin
    assert all(c["speed_mps"][0] < 1.6 for c in report["collect_next"])


def test_cli_writes_a_heatmap_and_json(tmp_path: Path) -> None:
    root = _dataset(tmp_path / "ds")
    out = tmp_path / "cov"
    result = runner.invoke(app, ["inspect", str(root), "--coverage", "--out", str(out), "--clusters", "2"])
    assert result.exit_code == 0, result.output
    assert "collect next" in result.output and "image statistic" in result.output
    data = json.loads((out / "coverage.json").read_text())
    assert data["collect_next"] and {"cells", "targets", "contexts", "near_miss_rule"} <= set(data)
    with Image.open(out / "coverage.png") as png:
        assert png.size[0] > 400 and png.size[1] > 150
    assert (out / "cluster_0.jpg").is_file() and (out / "cluster_1.jpg").is_file()
    bad = runner.invoke(app, ["inspect", str(tmp_path), "--coverage"])
    assert bad.exit_code == 1 and "needs a PANOS dataset" in bad.output


def test_contexts_come_from_the_token_cache_when_there_is_one(tmp_path: Path) -> None:
    from panos.data.store import Dataset

    root = _dataset(tmp_path / "ds")
    n = len(Dataset(root))
    images = Dataset(root)
    bright = np.concatenate(
        [[Dataset.decode_image(b).mean() > 128 for b in blobs] for _, blobs in images.iter_images()]
    )
    tokens = np.zeros((n, 4, 8), np.float16)
    tokens[bright, :, 0] = 3.0  # a token dimension that tells the grounds apart
    cache = root / "tokens" / "fake-key"
    cache.mkdir(parents=True)
    np.save(cache / "tokens.npy", tokens)
    meta = {"key": "fake-key", "backbone": "fake", "rows": n, "rows_done": n, "n_tokens": 4, "dim": 8}
    (cache / "meta.json").write_text(json.dumps(meta))
    report = coverage(root, CoverageConfig(clusters=2, speed_bin=0.2))
    assert report["context_source"] == "visual tokens (fake-key)" and not report["notes"]
    sizes = sorted(c["sequences"] for c in report["contexts"])
    assert sizes == sorted([int(bright.sum()), int((~bright).sum())])
