"""The model methods' training inside the report directory: teleop bags → dataset → tokens → runs."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

from panos.config import atomic_write_text
from panos.eval.config import EvaluateConfig
from panos.eval.executors import Executor, Progress
from panos.eval.jobs import CollectJob, TrainJob, execute_collect, execute_train, train_config_for


def model_run_dir(root: Path, training: str) -> Path:
    """Where a model method's trained run lives in the report directory."""
    return root / "train" / "models" / training


def is_trained(run: Path) -> bool:
    """A finished training run (final weights and config present)."""
    return (run / "model.safetensors").is_file() and (run / "config.json").is_file()


def collect_jobs(config: EvaluateConfig, root: Path) -> list[CollectJob]:
    """The teleop bags of the training data (bag k of the plan uses seed ``collect.seed + k``)."""
    c = config.collect
    jobs = []
    k = 0
    for course in c.courses:
        for payload in c.payloads_kg:
            for b in range(c.bags_per_payload):
                jobs.append(
                    CollectJob(
                        bag_dir=str(root / "train" / "bags" / f"teleop-{course}-{payload:g}kg-{b}"),
                        course=course,
                        payload_kg=payload,
                        seed=c.seed + k,
                        duration_s=c.duration_s,
                        speed_range_mps=c.speed_range_mps,
                        operator=c.operator,
                        operator_options=dict(c.operator_options),
                    )
                )
                k += 1
    return jobs


def ensure_models(
    config: EvaluateConfig, root: Path, trainings: Iterable[str], pool: Executor, progress: Progress | None
) -> dict[str, Path]:
    """Trained run directory per training key, producing the missing ones."""
    runs = {t: model_run_dir(root, t) for t in sorted(set(trainings))}
    missing = [t for t, run in runs.items() if not is_trained(run)]
    if not missing:
        return runs
    data_dir = root / "train"
    bags = pool.map(execute_collect, collect_jobs(config, root), "collect bags", progress)
    dataset = data_dir / "dataset"
    ingested = data_dir / "dataset.done"
    if not ingested.exists():
        from panos.data.ingest import ingest
        from panos.data.presets import get_preset

        if progress:
            progress("ingest", 0, 1)
        report = ingest(sorted(bags), get_preset("sim"), dataset)
        errors = [b.error for b in report.bags if b.error and "already in" not in b.error]
        if errors:
            raise RuntimeError("ingest failed:\n" + "\n".join(errors))
        atomic_write_text(ingested, "ok\n")
        if progress:
            progress("ingest", 1, 1)
    from panos.features.backbones import load_backbone
    from panos.features.cache import ensure_tokens

    if progress:
        progress("tokens", 0, 1)
    backbone = load_backbone(config.train.backbone, image_size=config.train.backbone_image_size)
    ensure_tokens(dataset, backbone)
    if progress:
        progress("tokens", 1, 1)
    threads = max(1, pool.jobs // max(1, len(missing)))
    train_jobs = [
        TrainJob(
            t,
            str(dataset),
            str(runs[t]),
            train_config_for(t, config.train, config.fall_budget_per_course),
            threads,
        )
        for t in missing
    ]
    pool.map(execute_train, train_jobs, "train models", progress)
    return runs


def trained_payloads(run: Path) -> tuple[float, ...]:
    """Payloads of a trained run's data (empty when unknown)."""
    try:
        data = json.loads((run / "config.json").read_text(encoding="utf-8")).get("data") or {}
        return tuple(float(p) for p in data.get("trained_payloads_kg", []))
    except (OSError, ValueError):
        return ()
