"""Refit a robot prior (falls per near miss, by speed) on teaching data: ``python -m panos.train.prior_fit``.

The prior itself, and how training reads it, live in :mod:`panos.hazard.prior`; fitting it loads
datasets the way training does, hence its place here.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from panos.hazard.prior import RobotPrior, fit_fall_ratio, prior_path


def fit_robot_prior(datasets: Sequence[str | Path], seed: int = 0) -> RobotPrior:
    """Fit a robot prior on every row of ``datasets`` (teaching data with falls, tokens extracted).

    The contexts, thresholds and near-miss stages are fitted exactly as in training
    (:func:`panos.hazard.fit.fit_payload_hazard` with the default settings, prior off), on all rows.
    """
    from panos.features.backbones import backbone_from_config
    from panos.hazard.fit import fit_payload_hazard
    from panos.train.config import TrainConfig
    from panos.train.data import load_sequences

    config = TrainConfig()
    hazard_config = config.hazard.model_copy(update={"robot_prior": "off", "labels": "near-miss"})
    data = load_sequences(
        datasets, backbone_from_config(config.backbone, device="cpu"), config.max_ram_tokens_gb, extract=False
    )
    rows = np.flatnonzero(data.valid)
    fit = fit_payload_hazard(data, rows, hazard_config, ridge=config.payload_ridge, seed=seed)
    model = fit.models.get("near-miss")
    if model is None or fit.thresholds is None or fit.inputs is None:
        raise ValueError("too few rows to fit the contexts and near misses of a robot prior")
    r0, sd, rv = fit_fall_ratio(fit.inputs, model)
    bags = sorted({str(b) for b in data.arrays["bag"][rows]})
    return RobotPrior(
        preset=data.preset,
        robot=data.robot,
        thresholds=fit.thresholds,
        log_falls_per_near_miss=r0,
        log_falls_per_near_miss_sd=sd,
        speed_slope=rv,
        payload_speed_scaled=model.payload_speed_scaled,
        rate_speed_shape="piecewise" if model.speed_knots else "linear",
        context_lag_m=fit.context_lag_m,
        fitted_on={
            "datasets": [str(d) for d in data.datasets],
            "bags": bags,
            "rows": len(rows),
            "falls": float(fit.inputs.falls.sum()),
            "near_misses": float(fit.inputs.near_miss.sum()),
            "trunk_dips": None if fit.inputs.trunk_dip is None else float(fit.inputs.trunk_dip.sum()),
            "metres": float(fit.inputs.exposure_m.sum()),
        },
    )


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m panos.train.prior_fit DATASET … --out FILE``: refit a robot prior."""
    ap = argparse.ArgumentParser(description="Fit a robot prior (falls per near miss) on teaching datasets.")
    ap.add_argument("datasets", nargs="+", type=Path, help="datasets with falls (`panos features` done)")
    ap.add_argument("--out", type=Path, help="file to write (default: the shipped prior of the data's robot)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    prior = fit_robot_prior(args.datasets, seed=args.seed)
    out = args.out or prior_path(prior.preset, prior.robot)
    out.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(prior.model_dump(mode="json"), indent=1)
    out.write_text(text + "\n", encoding="utf-8")
    f = prior.fitted_on
    print(
        f"{out}: log falls per near miss {prior.log_falls_per_near_miss:.2f} ± "
        f"{prior.log_falls_per_near_miss_sd:.2f} + {prior.speed_slope:.2f}·v, from {f['falls']:.0f} falls, "
        f"{f['near_misses']:.0f} near misses in {f['metres']:.0f} m ({len(f['bags'])} bags)",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
