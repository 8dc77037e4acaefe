"""Carry a part-finished ``panos evaluate`` to another machine without its teaching bags.

A full benchmark needs more than one session on 2 cores, and a session's cache (the teaching bags,
the dataset) may not be there for the next one. What resuming needs is small: the trained models
(weights, config, hazard, report, the sweep calibration's terrain mix) and each finished run's
(``runs/``, ``calibration/``, ``scenarios/``) ``metrics.json`` (with its identity),
``profile.json`` and ``controller.json``. With them in place
``panos evaluate`` finds every model trained, skips the collection and the training, keeps every
finished run and runs the rest.

    python -m benchmarks.resume_kit pack OUT_DIR KIT.tar.gz     # what a stopped run has done
    python -m benchmarks.resume_kit unpack KIT.tar.gz OUT_DIR   # on the next machine, then resume

Left out: checkpoints, TensorBoard logs, plots and per-run ``timeseries.csv`` (the scenario plots of
a resumed report draw only the runs made after the unpack) and everything under ``train/dataset``.
"""

from __future__ import annotations

import argparse
import tarfile
from collections.abc import Iterator
from pathlib import Path

#: Files a trained model keeps in the kit (``model.onnx`` and ``head_payload.onnx`` are exported
#: again on first use).
MODEL_FILES = ("config.json", "model.safetensors", "hazard.json", "report.json", "terrain_mix.json")
#: Files a finished run keeps.
RUN_FILES = ("metrics.json", "profile.json", "controller.json")
#: Files of the report directory and of ``train/`` kept as they are.
TOP_FILES = ("config.json", "session-config.yaml")


def kit_members(out_dir: Path) -> Iterator[Path]:
    """The files of ``out_dir`` (an evaluate report directory) that resuming needs, relative to it."""
    for name in TOP_FILES:
        if (out_dir / name).is_file():
            yield Path(name)
    train = out_dir / "train"
    if train.is_dir():
        for path in sorted(train.iterdir()):
            # bags.txt and the collection plan's tables; not dataset.done, whose dataset stays here
            if path.is_file() and path.name != "dataset.done":
                yield path.relative_to(out_dir)
        models = train / "models"
        for model in sorted(models.iterdir()) if models.is_dir() else []:
            if model.is_dir() and ".stale-" not in model.name and (model / "model.safetensors").is_file():
                for name in MODEL_FILES:
                    if (model / name).is_file():
                        yield (model / name).relative_to(out_dir)
    # every run folder (runs/, calibration/, scenarios/): where a metrics.json carries a run identity
    for top in sorted(p for p in out_dir.iterdir() if p.is_dir() and p.name != "train"):
        for metrics in sorted(top.rglob("metrics.json")):
            run = metrics.parent
            if ".stale-" in str(run) or run.name == "sim":
                continue  # the run's own sim/ folder is its raw output; the run dir holds the row
            for name in RUN_FILES:
                if (run / name).is_file():
                    yield (run / name).relative_to(out_dir)


def pack(out_dir: Path, kit: Path) -> int:
    """Write ``kit`` (a .tar.gz) from ``out_dir``; returns the number of files."""
    members = list(kit_members(out_dir))
    kit.parent.mkdir(parents=True, exist_ok=True)
    tmp = kit.with_name(kit.name + ".tmp")
    with tarfile.open(tmp, "w:gz") as tar:
        for rel in members:
            tar.add(out_dir / rel, arcname=str(rel))
    tmp.replace(kit)
    return len(members)


def unpack(kit: Path, out_dir: Path) -> int:
    """Extract ``kit`` into ``out_dir`` (files already there are kept); returns the files written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = 0
    with tarfile.open(kit, "r:gz") as tar:
        for member in tar.getmembers():
            if not member.isfile() or (out_dir / member.name).exists():
                continue
            tar.extract(member, out_dir, filter="data")  # no links, no paths outside out_dir
            written += 1
    return written


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("pack")
    p.add_argument("out_dir", type=Path)
    p.add_argument("kit", type=Path)
    u = sub.add_parser("unpack")
    u.add_argument("kit", type=Path)
    u.add_argument("out_dir", type=Path)
    args = ap.parse_args()
    if args.cmd == "pack":
        n = pack(args.out_dir, args.kit)
        print(f"{args.kit}: {n} files, {args.kit.stat().st_size / 1e6:.1f} MB")
    else:
        n = unpack(args.kit, args.out_dir)
        print(f"{args.out_dir}: {n} files written")


if __name__ == "__main__":
    main()
