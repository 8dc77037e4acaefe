"""The model methods' training inside the report directory: teleop bags → dataset → tokens → runs."""

from __future__ import annotations

import json
import shutil
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from panos.config import atomic_write_text
from panos.eval.config import EvaluateConfig
from panos.eval.executors import Executor, Progress

if TYPE_CHECKING:
    from panos.sim.plan import CollectPlan

from panos.eval.jobs import CollectJob, TrainJob, execute_collect, execute_train, train_config_for


def model_run_dir(root: Path, training: str) -> Path:
    """Where a model method's trained run lives in the report directory."""
    return root / "train" / "models" / training


def dataset_done_marker(root: Path) -> Path:
    """Marks the report directory's teaching dataset as ingested: the models train on it from then on
    and the collection is not recorded again (delete it to record and ingest anew)."""
    return root / "train" / "dataset.done"


def is_trained(run: Path) -> bool:
    """A finished training run (final weights and config present)."""
    return (run / "model.safetensors").is_file() and (run / "config.json").is_file()


def stored_settings_differ(run: Path, wanted: dict[str, Any]) -> bool:
    """The run's saved config was made with other training settings than ``wanted``.

    Both sides are validated by today's ``TrainConfig`` (defaults resolved) and compared without what
    training fills in (``FILLED_BY_TRAINING``: the fitted ``data``, a derived ``fall_cost_s``), so a
    changed default (say the hazard's ``clusters``) counts as a change,
    and a run without a saved config does not (a checkpointed run checks its own settings on resume).
    """
    from panos.train.config import FILLED_BY_TRAINING, TrainConfig

    path = run / "config.json"
    if not path.is_file():
        return False
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
        stored = TrainConfig.model_validate(raw)
    except ValueError:
        return True
    want = TrainConfig.model_validate(wanted)
    # what training filled in (the fitted data, a price derived from the budget) is not a setting:
    # comparing it set every finished run with a derived price aside on the next resume
    skip = set(FILLED_BY_TRAINING)
    wanted_dump = want.model_dump(mode="json", exclude=skip)
    # a setting newer than the run: its saved config reads with today's default, which is not what
    # the run was trained with (it predates the setting), so it is a change too
    return bool(stored.model_dump(mode="json", exclude=skip) != wanted_dump or _lacks_a_key(raw, wanted_dump))


def _lacks_a_key(stored: object, wanted: dict[str, Any]) -> bool:
    """``stored`` (a saved config, raw JSON) lacks a key of ``wanted`` at any depth of nested settings."""
    if not isinstance(stored, dict):
        return False
    for key, value in wanted.items():
        if key not in stored:
            return True
        if isinstance(value, dict) and _lacks_a_key(stored[key], value):
            return True
    return False


def set_aside(run: Path) -> Path:
    """Move a stale run out of the way (kept, never deleted) and return where it went."""
    target = run.with_name(f"{run.name}.stale-{time.strftime('%Y%m%d-%H%M%S')}")
    run.rename(target)
    return target


def collect_plans(config: EvaluateConfig) -> list[CollectPlan]:
    """One simulator collection plan per training course (``panos.sim.plan``: bag names, seeds, order).

    The first course's bags take seeds from ``collect.seed``; each further course continues where the
    previous one's seeds end, so no two bags share a seed.
    """
    from panos.sim.plan import CollectPlan

    c = config.collect
    plans = []
    seed = c.seed
    for course in c.courses:
        plans.append(
            CollectPlan(
                course=course,
                payloads_kg=list(c.payloads_kg),
                bags_per_payload=c.bags_per_payload,
                duration_s=c.duration_s,
                operator=c.operator,
                operator_options=dict(c.operator_options),
                speed_range_mps=c.speed_range_mps,
                seed=seed,
                stall_recovery=config.sim.get("stall_recovery", True) is not False,
            )
        )
        seed += c.bags_per_payload * len(c.payloads_kg)
    return plans


def collect_jobs(config: EvaluateConfig) -> list[CollectJob]:
    """The teleop bags of the training data, as the simulator's plan lists them.

    Bags live in the content-addressed collection cache (:func:`panos.sim.plan.collection_dir`),
    so every report that asks for the same plan on the same simulator reuses them (the report
    records where its bags came from, ``train/bags.txt``).
    """
    from panos.sim.plan import collection_dir, plan_bags

    return [
        CollectJob(bag_dir=str(collection_dir(plan) / spec.name), spec=spec.model_dump(mode="json"))
        for plan in collect_plans(config)
        for spec in plan_bags(plan)
    ]


def ensure_models(
    config: EvaluateConfig, root: Path, trainings: Iterable[str], pool: Executor, progress: Progress | None
) -> dict[str, Path]:
    """Trained run directory per training key, producing the missing ones."""
    runs = {t: model_run_dir(root, t) for t in sorted(set(trainings))}
    wanted = {t: train_config_for(t, config.train, config.fall_budget) for t in runs}
    for t, run in runs.items():
        if stored_settings_differ(run, wanted[t]):
            # trained (or started) with other settings: its model and its runs are not this config's
            set_aside(run)
    missing = [t for t, run in runs.items() if not is_trained(run)]
    if not missing:
        return runs
    data_dir = root / "train"
    dataset = data_dir / "dataset"
    ingested = dataset_done_marker(root)
    if ingested.exists():
        # The models train on the ingested dataset, never on the bags again: recording them anew
        # (the collection cache's key moves with the recorder's code) would cost the collection's
        # hours and change nothing that is trained.
        print(
            f"training on the ingested dataset {dataset} (its bags: {data_dir / 'bags.txt'}); "
            f"delete {ingested} to record and ingest the collection again",
            file=sys.stderr,
        )
    else:
        from panos.data.ingest import ingest
        from panos.data.presets import get_preset
        from panos.sim.plan import collection_dir, plan_report, prepare_plan_folder

        plans = collect_plans(config)
        for plan in plans:  # refuses a cache folder of another plan or simulator before recording
            prepare_plan_folder(plan, collection_dir(plan))
        bags = pool.map(execute_collect, collect_jobs(config), "collect bags", progress)
        data_dir.mkdir(parents=True, exist_ok=True)
        sources = []
        for plan in plans:  # cells x crossings x falls of what was recorded, copied beside the model
            folder = collection_dir(plan)
            plan_report(plan, folder)
            for name in ("plan.md", "plan.json"):
                if (folder / name).exists():
                    shutil.copyfile(folder / name, data_dir / f"{plan.course}-{name}")
            sources.append(str(folder))
        atomic_write_text(data_dir / "bags.txt", "".join(f"{s}\n" for s in sources))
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
            wanted[t],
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
