"""`panos export RUN --bundle DIR` and `panos run DIR`: the whole model path on onnxruntime, no torch.

Parity is checked on tiny runs whose heads are random but not flattened (speeds vary with the
inputs), with a payload estimator, for the ``patchstats`` backbone and a tiny randomly initialised
DINOv2 saved locally (nothing is downloaded).
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from tests.runtime.conftest import make_payload_run
from typer.testing import CliRunner

from panos.cli import app
from panos.features.backbones import PATCHSTATS_DIM, BackboneConfig
from panos.model.predictor import SpeedPredictor
from panos.runtime.bundle import BACKBONE_FILE, HEAD_FILE, MANIFEST_FILE, PARITY_FILE, Bundle, BundleError
from panos.runtime.export import export_bundle


def _check_parity(run: Path, bundle_dir: Path) -> None:
    report = export_bundle(run, bundle_dir, frames=12)
    assert report["passed"] and report["payload_estimator"]
    assert report["max_abs_speed_mps"] <= 1e-4 and report["max_abs_payload_kg"] <= 1e-3
    assert json.loads((bundle_dir / PARITY_FILE).read_text()) == report
    # Independently of the report: the torch path and the bundle on fresh frames and proprio.
    torch_path = SpeedPredictor.from_run(run)
    bundle = Bundle(bundle_dir)
    rng = np.random.default_rng(7)
    side = bundle.config.image_size
    images = rng.integers(0, 256, (6, side, side, 3), dtype=np.uint8)
    mean = torch_path.head.model.proprio_mean.numpy()
    std = torch_path.head.model.proprio_std.numpy()
    proprio = (mean + std * rng.normal(size=(6, len(mean)))).astype(np.float32)
    want_tokens = torch_path.encode_images(images)
    got_tokens = bundle.encode_images(images)
    assert got_tokens.shape == want_tokens.shape == (6, bundle.config.n_tokens, bundle.config.token_dim)
    assert np.abs(got_tokens - want_tokens).max() <= 1e-3
    for payload in (None, np.array([0.5, 1.0, 2.0, 3.0, 4.0, 5.0], np.float32)):
        s_want, c_want = torch_path.predict(want_tokens, proprio, payload_kg=payload)
        s_got, c_got = bundle.predict(got_tokens, proprio, payload_kg=payload)
        assert np.abs(s_want - s_got).max() <= 1e-4 and np.abs(c_want - c_got).max() <= 1e-4
        assert np.std(s_want) > 1e-3  # the head reacts to its inputs: the comparison can fail
        assert torch_path.payload_estimate_kg == pytest.approx(bundle.payload_estimate_kg, abs=1e-3)


def test_patchstats_bundle_matches_the_torch_path(tmp_path: Path) -> None:
    backbone = BackboneConfig(name="patchstats", image_size=32, grid=4)
    run = make_payload_run(tmp_path, "go2", backbone, 16, PATCHSTATS_DIM)
    bundle_dir = tmp_path / "bundle"
    _check_parity(run, bundle_dir)
    manifest = json.loads((bundle_dir / MANIFEST_FILE).read_text())
    assert {BACKBONE_FILE, HEAD_FILE, PARITY_FILE, "bundle.json"} <= set(manifest["files"])
    assert manifest["source"]["weights_sha256"]


def test_tiny_dinov2_bundle_matches_the_torch_path(tmp_path: Path) -> None:
    transformers = pytest.importorskip("transformers")
    config = transformers.Dinov2Config(
        hidden_size=24, num_hidden_layers=1, num_attention_heads=2, intermediate_size=48,
        patch_size=8, image_size=32,
    )  # fmt: skip
    torch.manual_seed(0)
    weights = tmp_path / "tiny-dinov2"
    transformers.Dinov2Model(config).save_pretrained(weights)
    backbone = BackboneConfig(name="dinov2", model_path=str(weights), image_size=32, token_pool=2)
    run = make_payload_run(tmp_path, "go2", backbone, 4, 24)  # 32 px / (8 px × pool 2) = 2 × 2 tokens
    _check_parity(run, tmp_path / "bundle")


def test_a_damaged_bundle_is_refused_by_name(tmp_path: Path) -> None:
    run = make_payload_run(tmp_path, "sim")
    from tests.data.bagfactory import write_bag

    bag = tmp_path / "bag"
    write_bag(bag, "sim", 2.0)
    bundle_dir = tmp_path / "bundle"
    args = ["export", str(run), "--bundle", str(bundle_dir), "--frames", "4", "--parity-bag", str(bag)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "max |Δ speed|" in result.output
    parity = json.loads((bundle_dir / PARITY_FILE).read_text())
    assert parity["inputs"] == f"bag {bag}" and parity["frames"] == 4 and parity["passed"]
    head = bundle_dir / HEAD_FILE
    blob = bytearray(head.read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    head.write_bytes(bytes(blob))
    with pytest.raises(BundleError, match=r"head\.onnx"):
        Bundle(bundle_dir)
    result = CliRunner().invoke(app, ["run", str(bundle_dir), "--robot", "ros2", "--no-view"])
    text = result.output + (result.stderr if result.stderr_bytes is not None else "")
    assert result.exit_code == 1 and "head.onnx" in text and "this is a bug" not in text


#: Run as ``python -c BOOT ARGS…``: `panos ARGS…` with torch and the rest of the training stack made
#: unimportable; a forbidden import fails loudly, and whatever got loaded is listed at exit.
BOOT = textwrap.dedent(
    """
    import atexit, importlib.abc, sys
    FORBIDDEN = ("torch", "transformers", "matplotlib", "tensorboard")
    tried = []
    class Block(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in FORBIDDEN:
                tried.append(name)
                raise ImportError(f"forbidden on the robot path: {name}")
            return None
    sys.meta_path.insert(0, Block())
    atexit.register(lambda: print("IMPORTED-FORBIDDEN:", sorted(set(tried) | {m for m in sys.modules
        if m.split(".")[0] in FORBIDDEN}), file=sys.stderr))
    sys.argv = ["panos", *sys.argv[1:]]
    from panos.cli import app
    app()
    """
)


def test_run_and_replay_from_a_bundle_never_import_torch(
    tmp_path: Path, domain_id: int, loopback_env: dict[str, str]
) -> None:
    pytest.importorskip("cyclonedds")
    from tests.data.bagfactory import write_bag

    run = make_payload_run(tmp_path, "sim")
    bundle_dir = tmp_path / "bundle"
    export_bundle(run, bundle_dir, frames=4)
    bag = tmp_path / "bag"
    write_bag(bag, "sim", 4.0)
    common = ["--interface", "lo", "--domain-id", str(domain_id)]
    runner = subprocess.Popen(
        [sys.executable, "-c", BOOT, "run", str(bundle_dir), "--robot", "ros2", *common, "--no-view",
         "--wait", "60", "--duration", "2", "--caution", "0"],
        env=loopback_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    from panos.data.bagio import BagSource
    from panos.runtime.dds import DdsNode, DdsTypes, sensor_qos

    with BagSource(bag) as source:
        probe = DdsNode(domain_id, "lo", DdsTypes(source.typestore))
    joints = probe.writer("/sim/joint_states", "sensor_msgs/msg/JointState", sensor_qos())
    try:
        deadline = time.monotonic() + 90
        while not joints.get_matched_subscriptions() and time.monotonic() < deadline:
            time.sleep(0.05)  # replay once `panos run` listens
        assert joints.get_matched_subscriptions(), "panos run never subscribed"
        replayer = subprocess.run(
            [sys.executable, "-c", BOOT, "replay", str(bag), "--dds", *common],
            env=loopback_env, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        out, err = runner.communicate(timeout=120)
    finally:
        if runner.poll() is None:
            runner.kill()
        probe.close()
    assert replayer.returncode == 0, replayer.stderr
    assert "IMPORTED-FORBIDDEN: []" in replayer.stderr
    assert runner.returncode == 0, err
    assert "IMPORTED-FORBIDDEN: []" in err
    summary = json.loads(out)
    assert summary["link"] == "ros2-dds" and summary["steps"] > 20  # it drove from the replayed bag
