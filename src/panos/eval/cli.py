"""`panos` sub-commands of the eval package."""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer


def _plain_progress(every_s: float = 10.0) -> Callable[[str, int, int], None]:
    """A progress callback printing one plain line per stage change and at most every ``every_s``."""
    last: dict[str, float] = {}

    def progress(label: str, done: int, total: int) -> None:
        now = time.monotonic()
        if label not in last or done == total or now - last[label] >= every_s:
            last[label] = now
            print(f"{label}: {done}/{total}", file=sys.stderr, flush=True)

    return progress


def evaluate_command(
    out: Path = typer.Option(..., "--out", help="Report directory (created; a rerun resumes it)."),
    config: Path | None = typer.Option(
        None, "--config", help="Benchmark config (YAML/JSON); default: the shipped full benchmark."
    ),
    demo: bool = typer.Option(False, "--demo", help="Use the shipped small demo config."),
    jobs: int | None = typer.Option(None, "--jobs", min=1, help="Worker processes (default: every core)."),
    executor: str = typer.Option("local", "--executor", help="Where runs go: local (process pool) or ray."),
    address: str | None = typer.Option(
        None, "--address", help="Ray cluster address for --executor ray (default: a local Ray instance)."
    ),
    plan: bool = typer.Option(
        False,
        "--plan",
        help="Print the run plan, its cost estimate and how much of it OUT holds; run nothing.",
    ),
    report_only: bool = typer.Option(
        False,
        "--report-only",
        help="Write the report from the runs OUT already holds (a part-finished benchmark: its title says "
        "how many); run and train nothing.",
    ),
    stall_recovery: bool = typer.Option(
        True,
        "--stall-recovery/--no-stall-recovery",
        help="The simulated robot's own stall recovery in every run and bag (off: the runs made before "
        "it existed; a config's `sim: {stall_recovery: false}` does the same).",
    ),
) -> None:
    """Run every method on the same courses, payloads and seeds, and write the report.

    Trains the model methods first when their runs are missing (sim collect → ingest → features →
    train, inside OUT). Finished runs are never redone.
    """
    from rich.console import Console

    from panos.eval.config import ConfigError, load_evaluate_config
    from panos.eval.evaluate import check_out_dir, estimate_cost

    console = Console(stderr=True)

    def fail(message: str, code: int = 1) -> typer.Exit:
        print(f"error: {' '.join(message.split())}", file=sys.stderr)  # one line, never wrapped
        return typer.Exit(code)

    if config is not None and demo:
        raise fail("give --config or --demo, not both", 2)
    if executor not in ("local", "ray"):
        raise fail(f"--executor {executor!r}: choose local or ray", 2)
    if address is not None and executor != "ray":
        raise fail("--address is for --executor ray", 2)
    if plan and report_only:
        raise fail("give --plan or --report-only, not both", 2)
    try:
        check_out_dir(out)
        cfg = load_evaluate_config(config, demo=demo)
    except (ConfigError, OSError) as exc:
        raise fail(str(exc)) from exc
    if not stall_recovery:
        cfg = cfg.model_copy(update={"sim": {**cfg.sim, "stall_recovery": False}})
    if plan:
        est = estimate_cost(cfg, cores=jobs or cfg.jobs or 2, out_dir=out)
        runs = ", ".join(f"{n} {k}" for k, n in est["runs"].items())
        stages = ", ".join(f"{k} {v / 60:.0f}" for k, v in est["core_s"].items())
        print(f"{cfg.name}: runs: {runs} (model runs among the evaluation runs)")
        print(f"core-minutes: {stages}")
        print(f"estimated wall time on {est['cores']} cores: {est['wall_min']:.0f} min")
        if out.is_dir():
            from panos.eval.evaluate import finished_rows

            _, _, done = finished_rows(cfg, out)
            trained = ", ".join(done.trained) or "none"
            print(f"{out}: {done.finished} of {done.planned} runs finished; trained: {trained}")
        return
    if report_only:
        from panos.eval.evaluate import report_finished

        try:
            _, files, done = report_finished(cfg, out)
        except FileNotFoundError as exc:
            raise fail(str(exc)) from exc
        print(f"report: {files['report.md']} ({done.finished} of {done.planned} runs finished)")
        if done.untrained:
            print(f"not trained yet (their runs are missing): {', '.join(done.untrained)}")
        return
    try:
        result = _run(cfg, out, jobs, executor, address, console)
    except RuntimeError as exc:  # a stage failed (collect, ingest, training): the text says which
        raise fail(
            f"{exc} (report directory {out}); fix it and run the same command again to resume"
        ) from exc
    from rich.markdown import Markdown

    from panos.eval.tables import headline_table, targets_markdown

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


def _run(cfg: Any, out: Path, jobs: int | None, executor: str, address: str | None, console: Any) -> Any:
    """Run the benchmark with a progress bar on a terminal, plain progress lines elsewhere."""
    from panos.eval.evaluate import run_evaluation

    if sys.stderr.isatty():
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TaskID,
            TextColumn,
            TimeElapsedColumn,
        )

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
            return run_evaluation(cfg, out, jobs=jobs, progress=progress, executor=executor, address=address)
    else:
        return run_evaluation(
            cfg, out, jobs=jobs, progress=_plain_progress(), executor=executor, address=address
        )


def register(app: typer.Typer) -> None:
    """Add this package's sub-commands to the main `panos` app."""
    app.command("evaluate")(evaluate_command)
