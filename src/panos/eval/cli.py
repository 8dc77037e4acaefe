"""`panos` sub-commands of the eval package."""

from __future__ import annotations

from pathlib import Path

import typer


def evaluate_command(
    out: Path = typer.Option(..., "--out", help="Report directory (created; a rerun resumes it)."),
    config: Path | None = typer.Option(
        None, "--config", help="Benchmark config (YAML/JSON); default: the shipped full benchmark."
    ),
    demo: bool = typer.Option(False, "--demo", help="Use the shipped small demo config."),
    jobs: int | None = typer.Option(None, "--jobs", min=1, help="Worker processes (default: every core)."),
) -> None:
    """Run every method on the same courses, payloads and seeds, and write the report.

    Trains the model methods first when their runs are missing (sim collect → ingest → features →
    train, inside OUT). Finished runs are never redone.
    """
    from rich.console import Console
    from rich.markdown import Markdown
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TaskID,
        TextColumn,
        TimeElapsedColumn,
    )

    from panos.eval.evaluate import load_evaluate_config, run_evaluation
    from panos.eval.report import headline_table, targets_markdown

    console = Console(stderr=True)
    if config is not None and demo:
        console.print("[red]error:[/red] give --config or --demo, not both")
        raise typer.Exit(2)
    try:
        cfg = load_evaluate_config(config, demo=demo)
    except (OSError, ValueError) as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(2) from exc
    bar = Progress(
        TextColumn("{task.description:<22}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
    )
    tasks: dict[str, TaskID] = {}

    def progress(label: str, done: int, total: int) -> None:
        if label not in tasks:
            tasks[label] = bar.add_task(label, total=total)
        bar.update(tasks[label], completed=done, total=total)

    with bar:
        result = run_evaluation(cfg, out, jobs=jobs, progress=progress)
    out_console = Console()
    out_console.print(Markdown(headline_table(result.data)))
    out_console.print(Markdown(targets_markdown(result.data)))
    out_console.print(
        f"report: {result.out_dir / 'report.md'} ({len(result.rows)} runs, {result.seconds / 60:.1f} min)"
    )
    if result.failures:
        console.print(
            f"[red]{len(result.failures)} run(s) failed[/red] (see {result.out_dir / 'failures.json'}); "
            "run the same command again to redo them"
        )
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    """Add this package's sub-commands to the main `panos` app."""
    app.command("evaluate")(evaluate_command)
