"""`panos metrics` sub-commands."""

from __future__ import annotations

import typer


def register(app: typer.Typer) -> None:
    """Add the ``metrics`` sub-group to the main `panos` app."""
    from panos.metrics.compare import compare_command

    metrics = typer.Typer(help="Stability metrics (DESIGN §3).", no_args_is_help=True)
    metrics.command("compare")(compare_command)
    app.add_typer(metrics, name="metrics")
