"""A synthetic teleop dataset whose right speed depends on both the image and the payload.

It mirrors the measured facts of the simulator (docs/model.md, "The stability signal") in miniature,
for the tests (features, training, the CLI): four terrains with distinct textures (concrete, grass,
gravel, pebble), payloads in kg, random commanded speeds, and a fall hazard that rises when the speed
exceeds a terrain × payload safe speed. Slip rises with speed (more on rough ground) and *drops* a
little with payload (×0.89 at 4 kg); tracking error and effort variance rise with payload; joint
velocities reveal the current speed (as real proprioception does); joint efforts reveal the payload.

Written through :class:`panos.data.writer.DatasetWriter`, so it is an ordinary dataset.
"""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from panos.config import atomic_write_json
from panos.data.store import BagRecord, DatasetSchema
from panos.data.writer import DatasetWriter

TERRAINS: tuple[str, ...] = ("concrete", "grass", "gravel", "pebble")
#: Roughness per terrain (0 smooth … 1 rough).
ROUGHNESS: dict[str, float] = {"concrete": 0.0, "grass": 0.2, "gravel": 0.6, "pebble": 1.0}
PROPRIO_FEATURES: tuple[str, ...] = (
    *(f"{leg}_thigh_joint.velocity" for leg in ("FR", "FL", "RR", "RL")),
    *(f"{leg}_calf_joint.effort" for leg in ("FR", "FL", "RR", "RL")),
    "FR_foot.slip_velocity",
    "FR_hip_joint.position",
)
TRUTH_FILE = "synthetic_truth.json"
PROPRIO_UNITS: tuple[str, ...] = ("rad/s",) * 4 + ("N*m",) * 4 + ("m/s", "rad")


#: A row falls with this probability times its hazard (a logistic step at the safe speed).
FALL_PROBABILITY_AT_FULL_HAZARD = 0.6
#: So this world calls a speed "safe" at this per-row fall probability (hazard 0.5): the budget a
#: learner must use to recover :func:`safe_speed` from its falls.
SAFE_FALL_PROBABILITY = 0.5 * FALL_PROBABILITY_AT_FULL_HAZARD


def safe_speed(terrain: str, payload_kg: float) -> float:
    """Ground-truth fastest safe speed of a terrain × payload cell, m/s."""
    return float(np.clip(1.3 - 0.35 * ROUGHNESS[terrain] * (1.0 + payload_kg / 2.0), 0.2, 1.3))


def terrain_image(terrain: str, size: int, rng: np.random.Generator) -> np.ndarray:
    """A (size, size, 3) uint8 texture of ``terrain``."""
    base = {
        "concrete": (0.62, 0.62, 0.6),
        "grass": (0.25, 0.5, 0.2),
        "gravel": (0.5, 0.5, 0.48),
        "pebble": (0.55, 0.42, 0.3),
    }[terrain]
    img = np.broadcast_to(np.asarray(base), (size, size, 3)).copy()
    match terrain:
        case "concrete":
            img += rng.normal(0.0, 0.015, (size, size, 1))
        case "grass":
            img += rng.normal(0.0, 0.06, (size, size, 1)) * np.asarray([0.5, 1.0, 0.5])
        case "gravel":
            img += rng.normal(0.0, 0.22, (size, size, 1))
        case "pebble":
            coarse = rng.normal(0.0, 0.3, (size // 4 + 1, size // 4 + 1, 1))
            img += np.kron(coarse, np.ones((4, 4, 1)))[:size, :size]
    return (np.clip(img, 0.0, 1.0) * 255).astype(np.uint8)


def _jpeg(image: np.ndarray) -> bytes:
    from PIL import Image

    sink = io.BytesIO()
    Image.fromarray(image).save(sink, format="JPEG", quality=90)
    return sink.getvalue()


def make_synthetic_dataset(
    root: str | Path,
    payloads_kg: Sequence[float] = (0.0, 2.0, 4.0),
    bags_per_payload: int = 2,
    sequences_per_bag: int = 200,
    image_size: int = 32,
    terrains: Sequence[str] = TERRAINS,
    seed: int = 0,
    proprio_features: Sequence[str] = PROPRIO_FEATURES,
    nan_rows: int = 0,
) -> Path:
    """Write a synthetic dataset at ``root`` (one bag per payload repeat).

    Args:
        root: dataset directory.
        payloads_kg: payload of each group of bags.
        bags_per_payload: bags per payload.
        sequences_per_bag: rows per bag.
        image_size: stored image size.
        terrains: terrains drawn uniformly per row.
        seed: randomness.
        proprio_features: names to write (must have len(PROPRIO_FEATURES) entries).
        nan_rows: this many rows of the first bag get a NaN proprio value (bad-input tests).

    Returns:
        ``root``.
    """
    if len(proprio_features) != len(PROPRIO_FEATURES):
        raise ValueError(f"need {len(PROPRIO_FEATURES)} proprio feature names")
    rng = np.random.default_rng(seed)
    schema = DatasetSchema(
        proprio_features=list(proprio_features),
        proprio_units=list(PROPRIO_UNITS),
        image_size=image_size,
        preset="synthetic",
        robot="go2",
    )
    writer = DatasetWriter(root, schema)
    bag_index = 0
    truth: dict[str, list[object]] = {"terrain": [], "safe_speed": []}
    for payload in payloads_kg:
        for _ in range(bags_per_payload):
            name = f"synthetic-{bag_index:02d}-{payload:g}kg"
            writer.begin_bag(
                BagRecord(
                    name=name,
                    path=f"/synthetic/{name}",
                    preset="synthetic",
                    robot="go2",
                    payload_kg=float(payload),
                )
            )
            rows = _bag_rows(rng, payload, sequences_per_bag, image_size, terrains, bag_index)
            truth["terrain"] += list(rows.pop("_terrain"))
            truth["safe_speed"] += [float(v) for v in rows.pop("_safe_speed")]
            if nan_rows and bag_index == 0:
                rows["proprio"][:nan_rows, 0] = np.nan
            writer.write_shard(name, rows)
            writer.finish_bag(name, duration_s=sequences_per_bag / 10.0)
            bag_index += 1
    atomic_write_json(Path(root) / TRUTH_FILE, truth)
    return Path(root)


def _bag_rows(
    rng: np.random.Generator, payload: float, n: int, size: int, terrains: Sequence[str], bag_index: int
) -> dict[str, Any]:
    terrain = [terrains[i] for i in rng.integers(0, len(terrains), n)]
    rough = np.asarray([ROUGHNESS[t] for t in terrain])
    v_safe = np.asarray([safe_speed(t, payload) for t in terrain])
    v_cmd = rng.uniform(0.2, 1.2, n)
    hazard = 1.0 / (1.0 + np.exp(-(v_cmd - v_safe) / 0.06))
    track = 0.02 + 0.04 * payload * v_cmd + 0.25 * hazard * v_cmd + rng.normal(0.0, 0.01, n)
    v_applied = np.maximum(v_cmd - track, 0.0)
    slip = np.maximum((0.03 + (0.26 + 0.35 * rough) * v_applied) * (1 - 0.0275 * payload), 0.0)
    slip = np.maximum(slip + rng.normal(0.0, 0.015, n), 0.0)
    effort_std = 2.0 + 0.6 * payload + 1.0 * v_applied + 2.0 * hazard + rng.normal(0.0, 0.1, n)
    falls = rng.random(n) < FALL_PROBABILITY_AT_FULL_HAZARD * hazard
    ttf = np.where(falls, rng.uniform(0.0, 2.0, n), np.inf)
    joint_vel = v_applied[:, None] * rng.normal(6.0, 0.3, (n, 4))
    effort = (6.0 + 2.0 * payload + 0.5 * v_applied)[:, None] + rng.normal(0.0, 0.4, (n, 4))
    proprio = np.concatenate(
        [joint_vel, effort, (slip + rng.normal(0.0, 0.01, n))[:, None], rng.normal(0.0, 0.05, (n, 1))], axis=1
    )
    return {
        "segment": np.zeros(n, np.int32),
        "stamp_ns": (np.arange(n, dtype=np.int64) + bag_index * 10_000) * 100_000_000,
        "image": [_jpeg(terrain_image(t, size, rng)) for t in terrain],
        "proprio": proprio.astype(np.float32),
        "v_applied": v_applied,
        "v_command": v_cmd,
        "slip": slip,
        "effort_std": effort_std,
        "payload_kg": np.full(n, payload),
        "time_to_fall_s": ttf,
        "_terrain": terrain,
        "_safe_speed": v_safe,
    }


def load_truth(root: str | Path) -> dict[str, np.ndarray]:
    """Per-row ground truth of a synthetic dataset: ``terrain`` and ``safe_speed`` (evaluation only)."""
    raw = json.loads((Path(root) / TRUTH_FILE).read_text(encoding="utf-8"))
    return {"terrain": np.asarray(raw["terrain"]), "safe_speed": np.asarray(raw["safe_speed"], np.float64)}
