"""`panos` sub-commands of the data package: ``ingest`` and ``inspect``.

Bad input never shows a traceback: every error is one line naming the file and the problem. The exit
status is non-zero only when nothing at all could be read (or the dataset cannot be appended to).
"""

from __future__ import annotations

import json
from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer


class PresetName(StrEnum):
    """The presets `ingest` offers (``panos.data.presets.PRESETS``)."""

    spot_ros1 = "spot_ros1"
    spot_ros2 = "spot_ros2"
    go2 = "go2"
    sim = "sim"


def ingest_command(
    bags: Annotated[list[Path], typer.Argument(help="ROS 1 .bag files and/or ROS 2 bag directories.")],
    preset: Annotated[PresetName, typer.Option(help="Robot preset: topics and message types.")],
    out: Annotated[Path, typer.Option("--out", help="Dataset directory (created, or appended to).")],
    camera_topic: Annotated[
        str | None, typer.Option(help="Camera topic (X also matches X/compressed).")
    ] = None,
    topics: Annotated[
        Path | None, typer.Option(help="YAML: stream name -> topic (or -> partial stream spec).")
    ] = None,
    payload_kg: Annotated[float | None, typer.Option(help="Payload tag of these bags, kg.")] = None,
    image_size: Annotated[int, typer.Option(help="Stored image side, pixels.")] = 224,
    jobs: Annotated[
        int | None,
        typer.Option(
            "--jobs",
            min=1,
            show_default=False,
            help="CPU cores (processes) to use in all: several bags are read in parallel, one process "
            "each; one bag's frames are decoded on that many processes (at most 4); 1: everything in one "
            "process. "
            "Rows and their order are the same whatever it is. Default: the cores available to "
            "this process.",
        ),
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the report as JSON.")] = False,
) -> None:
    """Turn robot bags into a PANOS dataset: one sequence per camera frame."""
    from panos.config import json_safe
    from panos.data.ingest import ingest
    from panos.data.ingest_report import IngestError, check_payload
    from panos.data.presets import PresetError, get_preset, load_topics_yaml, with_overrides
    from panos.data.store import DatasetError
    from panos.progress import progress

    def err(line: str) -> None:  # plain lines: a rich console would wrap paths mid-word
        typer.echo(line, err=True)

    from panos.errors import check_out_dir

    check_out_dir(out)  # before any bag is read: a file there, or an unwritable parent, is refused
    try:
        check_payload(payload_kg)
    except IngestError as exc:  # a bad option value is a usage error (exit 2), like click's own
        from panos.errors import UsageError

        raise UsageError(str(exc), "--payload-kg", "give a finite payload in kg >= 0, or none") from None
    try:
        overrides = load_topics_yaml(topics) if topics else None
        resolved = with_overrides(get_preset(preset.value), camera_topic, overrides, image_size)
        # Off a terminal a plain "still ingesting" line every ~10 s; on one, a spinner-like bar.
        with progress(f"ingest {len(bags)} bag(s)") as bar:
            report = ingest(bags, resolved, out, payload_kg=payload_kg, log=bar.log, jobs=jobs)
    except (PresetError, DatasetError, IngestError, OSError) as exc:
        err(f"error: {exc}")
        raise typer.Exit(1) from None
    if json_out:
        typer.echo(json.dumps(json_safe({"dataset": report.dataset, "bags": [vars(b) for b in report.bags]})))
    else:
        for b in report.bags:
            if b.skipped:
                typer.echo(f"{b.name}: skipped (already in the dataset)")
                continue
            status = "error" if b.error else ("ok" if b.complete else "incomplete")
            dropped = ", ".join(f"{k}: {v}" for k, v in b.dropped.items()) or "none"
            typer.echo(
                f"{b.name}: {status}, {b.sequences} sequences, {b.segments} segment(s), dropped {dropped}"
            )
        typer.echo(f"{report.sequences} sequences written to {report.dataset}")
    if not report.anything_read:
        raise typer.Exit(1)


def inspect_command(
    path: Annotated[Path, typer.Argument(help="A bag, or a dataset directory.")],
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON instead of tables.")] = False,
    coverage: Annotated[
        bool,
        typer.Option(
            "--coverage",
            help="Dataset only: cells of terrain context x commanded speed x payload, where data is thin "
            "and what to collect next (coverage.json, coverage.png).",
        ),
    ] = False,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="With --coverage: output directory (default DATASET/coverage)."),
    ] = None,
    clusters: Annotated[int, typer.Option(min=1, help="With --coverage: terrain contexts (k-means).")] = 6,
) -> None:
    """Show a bag's topics (type, count, rate) or a dataset's contents and statistics."""
    from rich.console import Console

    from panos.config import json_safe
    from panos.data.bagfiles import BagError
    from panos.data.inspect import inspect_path, render
    from panos.data.store import SCHEMA_FILE, DatasetError

    if coverage:
        from panos.data.coverage import CoverageConfig, render_coverage, write_coverage
        from panos.data.coverage import coverage as build_coverage

        try:
            if not (path / SCHEMA_FILE).is_file():
                raise DatasetError(f"{path}: --coverage needs a PANOS dataset directory (no {SCHEMA_FILE})")
            report = build_coverage(path, CoverageConfig(clusters=clusters))
            files = write_coverage(report, out or path / "coverage")
        except (DatasetError, OSError, ValueError) as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(1) from None
        if json_out:
            public = {k: v for k, v in report.items() if not k.startswith("_")}
            typer.echo(json.dumps(json_safe({**public, "files": files})))
        else:
            render_coverage(report, Console(emoji=False, highlight=False))
            typer.echo(f"wrote {files['json']} and {files['png']}")
        return
    try:
        info = inspect_path(path)
    except (BagError, DatasetError, OSError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    if json_out:
        typer.echo(json.dumps(json_safe(info)))
    else:
        # No emoji codes and no markup from the data: ``missing:feet:`` is a drop reason, not an emoji.
        render(info, Console(emoji=False, highlight=False))


def register(app: typer.Typer) -> None:
    """Add this package's sub-commands to the main `panos` app."""
    app.command("ingest")(ingest_command)
    app.command("inspect")(inspect_command)
