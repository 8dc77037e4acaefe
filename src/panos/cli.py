"""The single ``panos`` command. Each package contributes its sub-commands through ``register``.

Sub-command modules are imported explicitly here (no registry built from globals) so a reader sees
every command's home at a glance.
"""

from __future__ import annotations

import typer

app = typer.Typer(
    name="panos",
    help="PANOS: payload-aware, terrain-aware walking speed for legged robots from camera and "
    "raw proprioception.",
    no_args_is_help=True,
    pretty_exceptions_show_locals=False,
    add_completion=False,
)


def _register_all() -> None:
    from panos.data import cli as data_cli
    from panos.eval import cli as eval_cli
    from panos.features import cli as features_cli
    from panos.metrics import cli as metrics_cli
    from panos.runtime import cli as runtime_cli
    from panos.sim import cli as sim_cli
    from panos.train import cli as train_cli

    for module in (data_cli, features_cli, train_cli, sim_cli, metrics_cli, eval_cli, runtime_cli):
        module.register(app)


_register_all()

if __name__ == "__main__":
    app()
