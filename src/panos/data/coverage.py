"""``panos inspect DATASET --coverage``: where the teleop data is thin, and what to drive next.

Every sequence falls in a **cell** = terrain context × commanded-speed bin × payload:

- **terrain context**: k-means clusters (``clusters``, k-means++ seeded, so reruns agree; the one
  k-means of :mod:`panos.data.contexts`) of each sequence's pooled visual tokens (mean and std over
  its tokens, standardised), read from the token cache beside the dataset (:mod:`panos.features.cache`,
  the first complete one). Without a cache, the clusters are of a cheap image statistic instead
  (per-channel mean and std and the mean gradient magnitude of the frame decoded at 1/8 scale) and
  the report says so. Each cluster gets an example frame: the sequence nearest its centre.
- **speed bin**: the commanded speed (``v_command``; the applied speed where no command was
  recorded) in bins ``speed_bin`` wide (0.1 m/s, the safe-speed targets' default).
- **payload**: the bag's payload tag rounded to 0.5 kg (``unknown`` when untagged).

Per cell: ``sequences``; ``passes`` (maximal runs of consecutive sequences of one bag and segment
in that cell: one crossing of that ground at that speed); ``falls`` (recorded falls, each counted in
the cell of the last sequence before it); ``near_misses``: runs of at least ``burst_rows``
consecutive sequences of one pass with a slip burst (slip above ``slip_quantile`` of the whole
dataset) or a high tracking error (``|v_command - v_applied|`` above ``tracking_error_mps``) that
are *not* followed by a fall within 2 s (those count as falls).

The safe-speed targets (:mod:`panos.model.targets`) are set per context by the fastest speed bin
whose bin and every slower bin held safely. So the evidence that matters is around that speed: for
each context × payload, the **target bin** is the fastest bin with at least ``min_passes`` passes
(and ``min_sequences`` sequences) and no fall in it or any slower bin; the **hazardous band** is
the target bin and the next ``band`` bins above it (where the target would move to, or where falls
began). A cell of the band with fewer than ``min_passes`` passes (or ``min_sequences`` sequences,
the targets' evidence rule) is *thin*; thin cells are listed fewest crossings first, as what the
next collection should drive. A context with no target bin needs its slowest bins first.

Outputs (``--out DIR``): ``coverage.json``, ``coverage.png`` (passes per context × speed bin, one
panel per payload, falls and near misses marked) and ``cluster_<k>.jpg`` example frames.
"""

from __future__ import annotations

import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from panos.data.contexts import kmeans, pool_tokens
from panos.data.store import TOKEN_DIR, Dataset, DatasetError

#: A near miss followed by a fall within this many seconds is the fall, not a miss.
FALL_WINDOW_S = 2.0


@dataclass
class CoverageConfig:
    """Settings of the coverage report (documented in the module doc)."""

    clusters: int = 6
    speed_bin: float = 0.1
    payload_round_kg: float = 0.5
    min_passes: int = 5
    min_sequences: int = 12
    band: int = 2
    slip_quantile: float = 0.95
    tracking_error_mps: float = 0.3
    burst_rows: int = 3
    seed: int = 0
    max_listed: int = 12
    notes: list[str] = field(default_factory=list)


def _contexts(x: np.ndarray, k: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`panos.data.contexts.kmeans` of the rows, clusters ordered by size (largest first) so
    that names are stable across reruns; returns (labels, centres)."""
    labels, c = kmeans(x, k, seed)
    order = np.argsort(-np.bincount(labels, minlength=len(c)), kind="stable")
    remap = np.empty_like(order)
    remap[order] = np.arange(len(order))
    return remap[labels], c[order]


def _token_features(root: Path, rows: int) -> tuple[np.ndarray, str] | None:
    """Pooled tokens (:func:`~panos.data.contexts.pool_tokens`) from the first complete cache, or None."""
    base = root / TOKEN_DIR
    if not base.is_dir():
        return None
    for meta_path in sorted(base.glob("*/meta.json")):
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            continue
        if meta.get("rows") != rows or meta.get("rows_done", 0) < rows:
            continue
        tokens = np.load(meta_path.parent / "tokens.npy", mmap_mode="r")
        out = np.empty((rows, 2 * tokens.shape[2]), np.float32)
        for lo in range(0, rows, 4096):  # bounded memory for large caches
            block = pool_tokens(tokens[lo : lo + 4096])
            out[lo : lo + len(block)] = block
        return out, f"visual tokens ({meta.get('key', meta_path.parent.name)})"
    return None


def _image_features(ds: Dataset) -> np.ndarray:
    """Cheap per-frame statistic: channel means and stds and mean gradient magnitude at 1/8 scale."""
    from PIL import Image

    feats = []
    for _, blobs in ds.iter_images(batch_size=256):
        for blob in blobs:
            with Image.open(io.BytesIO(blob)) as im:
                im.draft("RGB", (max(8, im.size[0] // 8), max(8, im.size[1] // 8)))  # type: ignore[attr-defined]
                a = np.asarray(im.convert("RGB"), np.float32) / 255.0
            grey = a.mean(axis=2)
            grad = np.abs(np.diff(grey, axis=0)).mean() + np.abs(np.diff(grey, axis=1)).mean()
            feats.append([*a.mean(axis=(0, 1)), *a.std(axis=(0, 1)), grad])
    return np.asarray(feats, np.float32).reshape(-1, 7)


def _runs(keys: np.ndarray, cont: np.ndarray) -> np.ndarray:
    """Run id of every row: a new run wherever the key changes or ``cont`` is False."""
    new = np.ones(len(keys), bool)
    if len(keys) > 1:
        new[1:] = (keys[1:] != keys[:-1]) | ~cont[1:]
    return np.cumsum(new) - 1


def coverage(root: str | Path, config: CoverageConfig | None = None) -> dict[str, Any]:
    """The coverage report of the dataset at ``root`` (see the module doc); JSON-ready."""
    cfg = config or CoverageConfig()
    ds = Dataset(root)
    n = len(ds)
    if n == 0:
        raise DatasetError(f"{root}: the dataset has no sequences; ingest bags into it first")
    a = ds.arrays(
        ["bag", "segment", "stamp_ns", "v_command", "v_applied", "slip", "payload_kg", "time_to_fall_s"]
    )
    notes = list(cfg.notes)
    got = _token_features(Path(root), n)
    if got is None:
        feats, source = _image_features(ds), "image statistic (channel mean/std, gradient at 1/8 scale)"
        notes.append(
            "no complete token cache beside the dataset: contexts are clusters of a cheap image statistic; "
            "run `panos features` for clusters of the visual tokens"
        )
    else:
        feats, source = got
    x = np.nan_to_num(np.asarray(feats, np.float64))
    x = (x - x.mean(axis=0)) / np.maximum(x.std(axis=0), 1e-6)
    labels, centres = _contexts(x, cfg.clusters, cfg.seed)
    k = len(centres)
    examples = [
        int(np.argmin(np.where(labels == j, ((x - centres[j]) ** 2).sum(axis=1), np.inf))) for j in range(k)
    ]

    v_cmd = np.asarray(a["v_command"], np.float64)
    v_app = np.asarray(a["v_applied"], np.float64)
    speed = np.where(np.isfinite(v_cmd), v_cmd, v_app)
    if not np.isfinite(v_cmd).any():
        notes.append("no commanded speed recorded: speed bins are of the applied speed")
    speed_bin = np.where(np.isfinite(speed), np.floor(np.maximum(speed, 0.0) / cfg.speed_bin), -1).astype(
        np.int64
    )
    payload = np.asarray(a["payload_kg"], np.float64)
    pay_key = np.where(
        np.isfinite(payload), np.round(payload / cfg.payload_round_kg) * cfg.payload_round_kg, np.nan
    )
    payloads = sorted({float(p) for p in pay_key[np.isfinite(pay_key)]})
    pay_idx = np.array(
        [payloads.index(float(p)) if np.isfinite(p) else len(payloads) for p in pay_key], np.int64
    )
    pay_names = [f"{p:g}" for p in payloads] + (["unknown"] if (~np.isfinite(pay_key)).any() else [])

    # Rows in time order within each bag and segment: passes are runs of one cell.
    bag_codes = np.unique(a["bag"], return_inverse=True)[1]
    order = np.lexsort((a["stamp_ns"], a["segment"], bag_codes))
    cell_key = (labels * 100_000 + np.maximum(speed_bin, 0) * 100 + pay_idx)[order]
    same_seq = np.ones(n, bool)
    same_seq[1:] = (bag_codes[order][1:] == bag_codes[order][:-1]) & (
        a["segment"][order][1:] == a["segment"][order][:-1]
    )
    run = _runs(cell_key, same_seq)

    # Falls: each distinct fall time per bag, in the cell of the last row before it.
    ttf = np.asarray(a["time_to_fall_s"], np.float64)[order]
    stamp_s = a["stamp_ns"][order].astype(np.float64) / 1e9
    falls_recorded = bool(np.isfinite(ttf).any() or np.isinf(ttf).any())
    fall_rows: list[int] = []
    for b in np.unique(bag_codes):
        rows = np.flatnonzero(bag_codes[order] == b)
        finite = rows[np.isfinite(ttf[rows])]
        if not len(finite):
            continue
        fall_at = np.round(stamp_s[finite] + ttf[finite], 2)
        for t in np.unique(fall_at):
            before = finite[(fall_at == t) & (stamp_s[finite] <= t)]
            if len(before):
                fall_rows.append(int(before[np.argmax(stamp_s[before])]))
    # Near misses: bursts of slip or tracking error inside a pass, not followed by a fall.
    slip = np.asarray(a["slip"], np.float64)[order]
    slip_cut = float(np.nanquantile(slip, cfg.slip_quantile)) if np.isfinite(slip).any() else math.inf
    err = np.abs(v_cmd - v_app)[order]
    flagged = (np.nan_to_num(slip, nan=-np.inf) > slip_cut) | (
        np.nan_to_num(err, nan=0.0) > cfg.tracking_error_mps
    )
    flagged &= ~(np.isfinite(ttf) & (ttf <= FALL_WINDOW_S))
    burst = _runs(np.where(flagged, run, -1), np.ones(n, bool))
    miss_rows = []
    for rid in np.unique(burst[flagged]):
        rows = np.flatnonzero((burst == rid) & flagged)
        if len(rows) >= cfg.burst_rows:
            miss_rows.append(int(rows[0]))

    # Bins from the slowest driven one up (bin b of the grid is speed bin b + b0).
    b0 = int(speed_bin[speed_bin >= 0].min()) if (speed_bin >= 0).any() else 0
    speed_bin = np.where(speed_bin >= 0, speed_bin - b0, -1)
    nb = int(speed_bin.max()) + 1 if (speed_bin >= 0).any() else 0
    shape = (k, max(nb, 1), len(pay_names))
    seqs = np.zeros(shape, np.int64)
    passes = np.zeros(shape, np.int64)
    falls = np.zeros(shape, np.int64)
    misses = np.zeros(shape, np.int64)
    lab_o, bin_o, pay_o = labels[order], speed_bin[order], pay_idx[order]
    valid = bin_o >= 0
    np.add.at(seqs, (lab_o[valid], bin_o[valid], pay_o[valid]), 1)
    starts = np.flatnonzero(np.r_[True, run[1:] != run[:-1]] & valid)
    np.add.at(passes, (lab_o[starts], bin_o[starts], pay_o[starts]), 1)
    for r in fall_rows:
        if valid[r]:
            falls[lab_o[r], bin_o[r], pay_o[r]] += 1
    for r in miss_rows:
        if valid[r]:
            misses[lab_o[r], bin_o[r], pay_o[r]] += 1

    def speed_range(b: int) -> list[float]:
        return [round((b + b0) * cfg.speed_bin, 3), round((b + b0 + 1) * cfg.speed_bin, 3)]

    cells = []
    for c in range(k):
        for b in range(shape[1]):
            for p in range(shape[2]):
                if seqs[c, b, p]:
                    cells.append(
                        {
                            "context": c,
                            "speed_bin": b,
                            "speed_mps": speed_range(b),
                            "payload": pay_names[p],
                            "sequences": int(seqs[c, b, p]),
                            "passes": int(passes[c, b, p]),
                            "falls": int(falls[c, b, p]),
                            "near_misses": int(misses[c, b, p]),
                        }
                    )
    collect: list[dict[str, Any]] = []
    driven_anywhere = seqs.sum(axis=(0, 2)) > 0
    targets = []
    for c in range(k):
        for p in range(shape[2]):
            if not seqs[c, :, p].any():
                continue
            target = None
            for b in range(shape[1]):
                enough = passes[c, b, p] >= cfg.min_passes and seqs[c, b, p] >= cfg.min_sequences
                if enough and not falls[c, : b + 1, p].any():
                    target = b
                elif passes[c, b, p] and falls[c, b, p]:
                    break
            band = list(range(target, target + cfg.band + 1)) if target is not None else []
            if target is None:  # no bin held safely with enough evidence: its slowest driven bins first
                driven = np.flatnonzero(seqs[c, :, p])
                band = [int(b) for b in driven[: cfg.band + 1]]
            targets.append(
                {
                    "context": c,
                    "payload": pay_names[p],
                    "target_bin": target,
                    "target_speed_mps": speed_range(target) if target is not None else None,
                    "band_bins": band,
                }
            )
            for b in band:
                # A bin no context was ever driven at lies outside the operator's (and the robot's
                # commanded) range: asking for it would be asking for speeds the platform never gets.
                if b >= shape[1] or not driven_anywhere[b]:
                    continue
                n_pass, n_seq = (int(passes[c, b, p]), int(seqs[c, b, p])) if b < shape[1] else (0, 0)
                n_fall, n_miss = (int(falls[c, b, p]), int(misses[c, b, p])) if b < shape[1] else (0, 0)
                if n_pass < cfg.min_passes or n_seq < cfg.min_sequences:
                    reasons = [
                        "never driven"
                        if not n_seq
                        else f"< {cfg.min_passes} passes or {cfg.min_sequences} seq",
                        *(["above the target"] if target is not None and b > target else []),
                        *(["target bin"] if target is not None and b == target else []),
                        *(["no safe speed yet"] if target is None else []),
                    ]
                    why = "; ".join(reasons)
                    collect.append(
                        {
                            "context": c,
                            "speed_bin": b,
                            "speed_mps": speed_range(b),
                            "payload": pay_names[p],
                            "passes": n_pass,
                            "sequences": n_seq,
                            "falls": n_fall,
                            "near_misses": n_miss,
                            "why": why,
                        }
                    )
    collect.sort(key=lambda r: (r["passes"], -r["falls"] - r["near_misses"], r["context"], r["speed_bin"]))
    return {
        "dataset": str(root),
        "sequences": n,
        "context_source": source,
        "contexts": [
            {"context": j, "sequences": int((labels == j).sum()), "example_row": examples[j]}
            for j in range(k)
        ],
        "speed_bin_mps": cfg.speed_bin,
        "first_speed_mps": round(b0 * cfg.speed_bin, 3),
        "payloads": pay_names,
        "falls_recorded": falls_recorded,
        "near_miss_rule": (
            f">= {cfg.burst_rows} consecutive sequences of one pass with slip > {slip_cut:.3f} m/s "
            f"(the {cfg.slip_quantile:.0%} quantile) or |v_command - v_applied| > "
            f"{cfg.tracking_error_mps} m/s, "
            f"not followed by a fall within {FALL_WINDOW_S:g} s"
        ),
        "min_passes": cfg.min_passes,
        "cells": cells,
        "targets": targets,
        "collect_next": collect[: cfg.max_listed],
        "thin_cells": len(collect),
        "notes": notes,
        "_grid": {"passes": passes, "falls": falls, "near_misses": misses, "sequences": seqs},
    }


def write_coverage(report: dict[str, Any], out: str | Path) -> dict[str, str]:
    """Write ``coverage.json``, ``coverage.png`` and the example frames into ``out``; returns paths."""
    from panos.config import atomic_write_bytes, atomic_write_json, json_safe

    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    grid = report["_grid"]
    ds = Dataset(report["dataset"])
    frames: dict[int, bytes] = {}
    wanted = {c["example_row"]: c["context"] for c in report["contexts"]}
    for idx, blobs in ds.iter_images(batch_size=512):
        for i, blob in zip(idx, blobs, strict=True):
            if int(i) in wanted:
                frames[wanted[int(i)]] = blob
        if len(frames) == len(wanted):
            break
    paths: dict[str, str] = {}
    for c, blob in frames.items():
        paths[f"cluster_{c}"] = str(atomic_write_bytes(root / f"cluster_{c}.jpg", blob))
    paths["png"] = str(_heatmap(report, grid, frames, root / "coverage.png"))
    public = {k: v for k, v in report.items() if not k.startswith("_")}
    public["files"] = {k: Path(v).name for k, v in paths.items()}
    paths["json"] = str(atomic_write_json(root / "coverage.json", json_safe(public)))
    return paths


def _heatmap(
    report: dict[str, Any], grid: dict[str, np.ndarray], frames: dict[int, bytes], path: Path
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    from panos.config import atomic_write_bytes

    passes, falls, misses = grid["passes"], grid["falls"], grid["near_misses"]
    k, nb, npay = passes.shape
    thin = {(c["context"], c["speed_bin"], c["payload"]) for c in report["collect_next"]}
    height = 1.2 + 0.75 * k
    fig = plt.figure(figsize=(1.6 + 0.55 * nb * npay + 0.6 * npay, height), dpi=110)
    width = [0.9] + [nb] * npay
    gs = fig.add_gridspec(k, 1 + npay, width_ratios=width, wspace=0.25, hspace=0.08)
    for c in range(k):
        ax = fig.add_subplot(gs[c, 0])
        ax.axis("off")
        if c in frames:
            with Image.open(io.BytesIO(frames[c])) as frame:
                ax.imshow(np.asarray(frame.convert("RGB")))
        ax.set_title(f"ctx {c}", fontsize=8, pad=1)
    vmax = max(int(passes.max()), 1)
    for p in range(npay):
        ax = fig.add_subplot(gs[:, 1 + p])
        mappable = ax.imshow(passes[:, :, p], cmap="viridis", vmin=0, vmax=vmax, aspect="auto")
        for c in range(k):
            for b in range(nb):
                n = int(passes[c, b, p])
                if (c, b, report["payloads"][p]) in thin:
                    ax.add_patch(
                        plt.Rectangle((b - 0.5, c - 0.5), 1, 1, fill=False, edgecolor="red", linewidth=1.8)
                    )
                if not n and not falls[c, b, p]:
                    continue
                text = str(n) + (f"\n{falls[c, b, p]}F" if falls[c, b, p] else "")
                text += f" {misses[c, b, p]}m" if misses[c, b, p] else ""
                colour = "white" if n < 0.6 * vmax else "black"
                ax.text(b, c, text, ha="center", va="center", fontsize=7, color=colour)
        step = report["speed_bin_mps"]
        ax.set_xticks(range(nb))
        first = report["first_speed_mps"]
        ax.set_xticklabels([f"{first + b * step:.1f}" for b in range(nb)], fontsize=7, rotation=90)
        ax.set_yticks(range(k))
        ax.set_yticklabels([f"ctx {c}" for c in range(k)], fontsize=7)
        ax.set_xlabel("commanded speed bin start (m/s)", fontsize=8)
        ax.set_title(f"payload {report['payloads'][p]} kg: passes (F falls, m near misses)", fontsize=8)
    fig.colorbar(mappable, ax=fig.axes, shrink=0.6, label="passes")
    fig.suptitle(
        f"coverage of {Path(report['dataset']).name}: contexts from "
        f"{report['context_source'].split(' (')[0]}; red boxes: collect next",
        fontsize=9,
        y=1.0 + 0.45 / height,
    )
    sink = io.BytesIO()
    fig.savefig(sink, format="png", bbox_inches="tight")
    plt.close(fig)
    return atomic_write_bytes(path, sink.getvalue())


def render_coverage(report: dict[str, Any], console: Any) -> None:
    """Print the cells to collect next (and the notes) as a table."""
    from rich.markup import escape
    from rich.table import Table

    console.print(
        f"{escape(report['dataset'])}: {report['sequences']} sequences, {len(report['contexts'])} contexts "
        f"({escape(report['context_source'])}), {len(report['cells'])} cells with data, "
        f"{report['thin_cells']} thin cell(s) near the safe-speed targets"
    )
    table = Table(title="collect next (fewest crossings first)")
    for col in ("ctx", "speed m/s", "kg", "passes", "seq", "falls", "misses", "why"):
        table.add_column(col, overflow="fold")
    for r in report["collect_next"]:
        lo, hi = r["speed_mps"]
        table.add_row(
            str(r["context"]),
            f"{lo:.1f}-{hi:.1f}",
            escape(str(r["payload"])),
            str(r["passes"]),
            str(r["sequences"]),
            str(r["falls"]),
            str(r["near_misses"]),
            escape(r["why"]),
        )
    console.print(table)
    for note in report["notes"]:
        console.print(f"note: {escape(note)}")
