"""``panos inspect``: what is in a bag, or in a dataset."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from panos.data.bagfiles import bag_files
from panos.data.bagio import BagSource
from panos.data.signals import fall_auc, stability_risk
from panos.data.store import SCHEMA_FILE, Dataset, DatasetError

#: "A fall follows within this many seconds" is the positive class of the reported AUCs.
FALL_HORIZON_S = 2.0


def _stats(values: np.ndarray) -> dict[str, float | int | None]:
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    if not v.size:
        return {"mean": None, "std": None, "min": None, "max": None, "count": 0}
    return {
        "mean": float(v.mean()),
        "std": float(v.std()),
        "min": float(v.min()),
        "max": float(v.max()),
        "count": int(v.size),
    }


def inspect_dataset(root: str | Path) -> dict[str, Any]:
    """Summary of a dataset: sequences, features, label/slip statistics, drops and fall AUCs."""
    ds = Dataset(root)
    arrays = ds.arrays()
    schema = ds.schema
    info: dict[str, Any] = {
        "kind": "dataset",
        "path": str(root),
        "preset": schema.preset,
        "robot": schema.robot,
        "sequences": len(ds),
        "complete": schema.complete,
        "image_size": schema.image_size,
        "proprio_features": list(schema.proprio_features),
        "proprio_units": list(schema.proprio_units),
        "bags": [
            {
                "name": b.name,
                "sequences": b.sequences,
                "complete": b.complete,
                "payload_kg": b.payload_kg,
                "duration_s": b.duration_s,
                "segments": len(np.unique(arrays["segment"][arrays["bag"] == b.name]))
                if len(arrays["bag"])
                else 0,
                "dropped": dict(b.dropped),
                "warnings": list(b.warnings),
                "frames_expected": b.frames_expected,
                "frames_read": b.frames_read,
                "frames_lost": b.frames_lost,
                "error": b.error,
                "fingerprint": b.fingerprint,
            }
            for b in schema.bags
        ],
        "stats": {k: _stats(arrays[k]) for k in ("v_applied", "slip", "v_command", "effort_std")},
        "dropped": schema.dropped,
    }
    ttf = np.asarray(arrays["time_to_fall_s"], np.float64)
    with_falls = ~np.isnan(ttf)
    if with_falls.any() and np.isfinite(ttf[with_falls]).any():
        # score only what is sensed: the recorded falls are the AUCs' labels
        risk = stability_risk(arrays, use_falls=False)
        info["falls"] = {
            "horizon_s": FALL_HORIZON_S,
            "positives": int((ttf[with_falls] <= FALL_HORIZON_S).sum()),
            "auc_slip": fall_auc(arrays["slip"], ttf, FALL_HORIZON_S),
            "auc_stability_risk": fall_auc(risk, ttf, FALL_HORIZON_S),
        }
    return info


def inspect_bag(path: str | Path) -> dict[str, Any]:
    """Summary of a bag: format, duration, and each topic's type, count and mean rate."""
    with BagSource(Path(path)) as source:
        starts = [t.start_ns for t in source.topics.values() if t.start_ns is not None]
        ends = [t.end_ns for t in source.topics.values() if t.end_ns is not None]
        duration = (max(ends) - min(starts)) / 1e9 if starts and ends else None
        topics = [
            {"topic": t.topic, "msgtype": t.msgtype, "count": t.count, "rate_hz": t.rate_hz}
            for t in sorted(source.topics.values(), key=lambda t: t.topic)
        ]
        return {
            "kind": "bag",
            "path": str(path),
            "format": source.kind,
            "duration_s": duration,
            "messages": sum(t["count"] for t in topics),
            "topics": topics,
            "warnings": list(source.warnings),
        }


def inspect_path(path: str | Path) -> dict[str, Any]:
    """A dataset directory (has ``schema.json``) or a bag.

    Raises:
        DatasetError: a directory that is neither a dataset nor a ROS 2 bag (the message says what
            was expected).
    """
    p = Path(path)
    if p.is_dir() and (p / SCHEMA_FILE).is_file():
        return inspect_dataset(p)
    if p.is_dir() and not (p / "metadata.yaml").is_file() and not bag_files(p):
        raise DatasetError(
            f"{p}: neither a PANOS dataset (no {SCHEMA_FILE}) nor a ROS 2 bag (no metadata.yaml, .mcap "
            "or .db3); expected a dataset directory written by `panos ingest`, or a bag"
        )
    return inspect_bag(p)


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def render(info: dict[str, Any], console: Any) -> None:
    """Print ``info`` as rich tables."""
    from rich.markup import escape
    from rich.table import Table

    if info["kind"] == "bag":
        table = Table(title=escape(f"{info['path']} ({info['format']}, {_fmt(info['duration_s'], 1)} s)"))
        for col in ("topic", "type", "count", "rate (Hz)"):
            table.add_column(col, justify="right" if col in ("count", "rate (Hz)") else "left")
        for t in info["topics"]:
            table.add_row(escape(t["topic"]), escape(t["msgtype"]), str(t["count"]), _fmt(t["rate_hz"], 1))
        console.print(table)
    else:
        console.print(
            f"[bold]{escape(info['path'])}[/bold]: {info['sequences']} sequences, preset {info['preset']} "
            f"({info['robot']}), {len(info['proprio_features'])} proprio features, images "
            f"{info['image_size']}px" + ("" if info["complete"] else " [red](incomplete)[/red]")
        )
        stats = Table(title="signals")
        for col in ("signal", "mean", "std", "min", "max"):
            stats.add_column(col, justify="left" if col == "signal" else "right")
        for name, s in info["stats"].items():
            stats.add_row(name, *(_fmt(s[k]) for k in ("mean", "std", "min", "max")))
        console.print(stats)
        bags = Table(title="bags")
        for col in ("bag", "sequences", "segments", "payload kg", "complete", "dropped"):
            bags.add_column(col)
        for b in info["bags"]:
            dropped = ", ".join(f"{k}: {v}" for k, v in b["dropped"].items()) or "-"
            complete = (
                "yes"
                if b["complete"]
                else "no" + (f" ({b['frames_lost']} frames lost)" if b.get("frames_lost") else "")
            )
            bags.add_row(
                escape(b["name"]),
                str(b["sequences"]),
                str(b["segments"]),
                _fmt(b["payload_kg"], 1),
                complete,
                escape(dropped),
            )
        console.print(bags)
        if "falls" in info:
            f = info["falls"]
            line = (
                f"falls within {f['horizon_s']} s: {f['positives']} sequences; AUC slip {_fmt(f['auc_slip'])}"
            )
            if "auc_stability_risk" in f:
                line += f", AUC stability_risk {_fmt(f['auc_stability_risk'])}"
            console.print(line)
    for warning in info.get("warnings", []):
        console.print(f"[yellow]warning:[/yellow] {escape(warning)}")
