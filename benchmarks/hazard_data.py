"""What a benchmark's training data says about the fall hazard, per terrain × commanded speed band.

Diagnosis only: each row's terrain comes from its bag's ``/sim/events`` patch events, which the
model never sees. For a trained run of ``panos evaluate`` it prints, per terrain and speed band,
the metres walked, the recorded falls (each spread over the ``fall_window_s`` before it, hence
fractions), falls per 100 m against the budget, and the near misses per 100 m by signal, as the
run's hazard fit defines them.

Run: ``python -m benchmarks.hazard_data REPORT_DIR [--run panos]`` (e.g. ``/work/bench/full``).
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("report", type=Path, help="a panos evaluate report directory")
    ap.add_argument("--run", default="panos", help="trained run under REPORT/train/models")
    args = ap.parse_args()

    from panos.data.signals import effort_residual, steady_command, tracking_error
    from panos.features.backbones import backbone_from_config
    from panos.hazard.fit import command_speed, fall_shares, fit_payload_hazard, row_exposure, row_groups
    from panos.model.payload import group_runs
    from panos.sim.plan import bag_crossings
    from panos.train.config import TrainConfig
    from panos.train.data import load_sequences, split_rows

    run = args.report / "train" / "models" / args.run
    dataset = args.report / "train" / "dataset"
    cfg = TrainConfig.model_validate(json.loads((run / "config.json").read_text()))
    data = load_sequences([dataset], backbone_from_config(cfg.backbone, device="cpu"), extract=False)
    split = split_rows(data.arrays["bag"], data.arrays["segment"], data.valid, cfg.val_fraction, cfg.seed)
    fit = fit_payload_hazard(data, split.train, cfg.hazard, ridge=cfg.payload_ridge, seed=cfg.seed)
    a = data.arrays
    bags = np.asarray([str(b) for b in a["bag"]])
    terrain = np.full(len(bags), "-", dtype=object)
    schema = json.loads((dataset / "schema.json").read_text())
    for record in schema["bags"]:
        rows = np.flatnonzero(bags == record["name"])
        for crossing in bag_crossings(record["path"])["crossings"]:
            t0, t1 = crossing["start_ns"], crossing["end_ns"]
            terrain[rows[(a["stamp_ns"][rows] >= t0) & (a["stamp_ns"][rows] < t1)]] = crossing["terrain"]
    group = row_groups(data.arrays)
    speed = command_speed(a)
    metres = row_exposure(a["stamp_ns"], group, a["v_applied"])
    falls = fall_shares(a["time_to_fall_s"], a["stamp_ns"], group, cfg.hazard.fall_window_s)
    valid = np.flatnonzero(data.valid)
    steady = np.zeros(len(bags), bool)
    steady[valid] = steady_command(
        speed[valid], a["stamp_ns"][valid], group_runs(group[valid], a["stamp_ns"][valid])
    )
    th = fit.thresholds
    assert th is not None
    with np.errstate(invalid="ignore"):
        signals = {
            "slip": np.asarray(a["slip"], np.float64) > th.slip,
            "tracking": (tracking_error(a) > th.tracking) & steady,
            "effort": (effort_residual(a, fit.bag_payload, th.effort_coef) > th.effort) & steady,
        }
    print(
        f"budget: {100 * cfg.hazard.budget_per_m:.3f} falls per 100 m ({cfg.hazard.fall_budget:.0%} per "
        f"{cfg.hazard.course_length_m:g} m); {len(schema['bags'])} bags"
    )
    header = "| terrain | band (m/s) | metres | falls | falls / 100 m | near misses / 100 m ({}) |"
    print(header.format(", ".join(signals)))
    print("|---|---|---:|---:|---:|---|")
    edges = [0.0, 0.375, 0.625, 0.925, 1.3]
    for name in sorted({str(t) for t in terrain[valid]} - {"-"}):
        for lo, hi in itertools.pairwise(edges):
            rows = valid[(terrain[valid] == name) & (speed[valid] >= lo) & (speed[valid] < hi)]
            m = float(metres[rows].sum())
            if m < 1.0:
                continue
            near = ", ".join(
                f"{100 * signals[k][rows].sum() / m:.1f}" for k in ("slip", "tracking", "effort")
            )
            print(
                f"| {name} | {lo:.2f}–{hi:.2f} | {m:.0f} | {falls[rows].sum():.1f} | "
                f"{100 * falls[rows].sum() / m:.2f} | {near} |"
            )


if __name__ == "__main__":
    main()
