"""`panos features`: extract a dataset's visual tokens once into its cache."""

from __future__ import annotations

from pathlib import Path

import typer


def features_command(
    dataset: Path = typer.Argument(..., help="Dataset directory (written by `panos ingest`)."),
    backbone: str = typer.Option("patchstats", "--backbone", help="patchstats (offline) or dinov2."),
    model_path: str | None = typer.Option(
        None, "--model-path", help="dinov2 weights: local save_pretrained directory or hub name."
    ),
    device: str = typer.Option("cpu", "--device", help="cpu or cuda."),
    batch_size: int = typer.Option(32, "--batch-size", min=1),
    image_size: int = typer.Option(224, "--image-size", min=8, help="Square size fed to the backbone."),
    token_pool: int = typer.Option(
        2, "--token-pool", min=1, help="dinov2: average-pool the patch-token grid by this factor per side."
    ),
) -> None:
    """Extract visual tokens into DATASET/tokens/<key>/ (resumable; a finished cache is reused)."""
    from panos.data.store import SCHEMA_FILE
    from panos.errors import PanosError, UsageError, check_device, check_model_path

    # Checked before the backbone loads (DINOv2 takes a while): a non-dataset is refused at once.
    if not dataset.is_dir():
        raise PanosError("not a dataset directory", dataset, "give a dataset written by `panos ingest`")
    if not (dataset / SCHEMA_FILE).is_file():
        raise PanosError(
            f"not a PANOS dataset (no {SCHEMA_FILE})", dataset, "give a dataset written by `panos ingest`"
        )
    check_device(device)
    check_model_path(model_path)
    from panos.features.backbones import load_backbone
    from panos.features.cache import cache_dir, extract_tokens
    from panos.progress import progress

    try:
        encoder = load_backbone(
            backbone, model_path=model_path, device=device, image_size=image_size, token_pool=token_pool
        )
    except (ValueError, OSError) as exc:  # a bad backbone name or weights path is a usage error
        raise UsageError(str(exc), "--backbone/--model-path", "see `panos features --help`") from exc
    with progress(f"tokens {encoder.key}", unit="rows") as bar:
        meta = extract_tokens(dataset, encoder, batch_size=batch_size, progress=bar.update)
    typer.echo(
        f"{cache_dir(dataset, encoder.key)}: {meta.rows_done}/{meta.rows} rows, "
        f"{meta.n_tokens}×{meta.dim} tokens, {meta.non_finite_rows} non-finite",
        err=True,
    )


def register(app: typer.Typer) -> None:
    """Add this package's sub-commands to the main `panos` app."""
    app.command("features")(features_command)
