"""The single ``panos`` command. Each package contributes its sub-commands through ``register``.

Sub-command modules are imported explicitly here (no registry built from globals) so a reader sees
every command's home at a glance.

Adding commands
    A package adds commands in its own ``cli.py`` with a ``register(app)`` function, then one import
    line and one tuple entry in :func:`_command_modules` below::

        from panos.runtime import cli as runtime_cli
        return (..., runtime_cli)

    A sub-group (``panos metrics trial``) is added inside its package's ``register``, with
    ``app.add_typer``. Either way the command is wrapped by :func:`guard` and gets the one error path.

Keep ``import panos.cli`` cheap (``panos --help`` must not load torch)
    A ``cli.py`` module imports at module level only the standard library, ``typer`` and light
    ``panos`` modules (``panos.errors``); torch, transformers, mujoco, matplotlib, pydantic configs,
    rich tables and the package's own heavy modules are imported inside the command function. Typer
    needs only the function's signature to build the command line. ``tests/test_cli_errors.py``
    checks that ``import panos.cli`` loads none of them.

One error path
    Every command's callback is wrapped (:func:`guard`): an expected failure (see
    :func:`panos.errors.describe`) becomes one line on stderr ``error: <what> (<where>): <hint>`` and
    exit status 1 (2 for a :class:`panos.errors.UsageError`; click's usage errors keep their 2). An
    unexpected exception is one line too, saying it is a bug. ``panos --debug CMD …`` (or
    ``PANOS_DEBUG=1``) lets every exception through with its traceback. Commands therefore raise
    :class:`panos.errors.PanosError` (or let ``OSError``/``ValueError`` through) instead of printing
    errors themselves.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Callable
from types import ModuleType
from typing import Any

import typer

from panos.errors import EXIT_ERROR, describe

app = typer.Typer(
    name="panos",
    help="PANOS: payload-aware, terrain-aware walking speed for legged robots from camera and "
    "raw proprioception.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    pretty_exceptions_show_locals=False,
    add_completion=False,
)

_DEBUG_ENV = "PANOS_DEBUG"


@app.callback()
def _main(
    debug: bool = typer.Option(
        False,
        "--debug",
        envvar=_DEBUG_ENV,
        help="Show the full traceback of any error (also PANOS_DEBUG=1).",
    ),
) -> None:
    """Global options, read before any sub-command runs."""
    # Through the environment: seen by guard() and by worker processes. Reset when not asked for,
    # so that one `--debug` call does not leak into the next one in the same process (tests).
    if debug:
        os.environ[_DEBUG_ENV] = "1"
    else:
        os.environ.pop(_DEBUG_ENV, None)


def debug_enabled() -> bool:
    """True when ``--debug`` or ``PANOS_DEBUG`` (any value but empty/0/false) asks for tracebacks."""
    return os.environ.get(_DEBUG_ENV, "").strip().lower() not in {"", "0", "false", "no"}


def error_line(exc: BaseException, command: str) -> tuple[str, int]:
    """The one line (without a trailing newline) and exit status an exception gives in ``command``."""
    described = describe(exc)
    if described is None:
        message = str(exc).splitlines()[0] if str(exc) else ""
        return (
            f"error: unexpected {type(exc).__name__}: {message} (panos {command}): this is a bug; "
            f"rerun with `panos --debug {command} …` for the traceback and report it",
            EXIT_ERROR,
        )
    if described.where in {"input", "path", "name"}:  # generic: say which command refused it
        described.where = f"panos {command}"
    one_line = " ".join(str(described).split())
    return f"error: {one_line}", described.exit_code


def _guarded(callback: Callable[..., Any], command: str) -> Callable[..., Any]:
    @functools.wraps(callback)  # typer reads the signature through __wrapped__
    def run(*args: Any, **kwargs: Any) -> Any:
        try:
            return callback(*args, **kwargs)
        except (typer.Exit, typer.Abort, typer.TyperException):  # click's own: usage errors, exits
            raise
        except Exception as exc:
            if debug_enabled():
                raise
            line, code = error_line(exc, command)
            typer.echo(line, err=True)
            raise typer.Exit(code) from None

    setattr(run, "__panos_guarded__", True)  # noqa: B010 - marker read by guard()
    return run


def guard(typer_app: typer.Typer, prefix: str = "") -> typer.Typer:
    """Wrap every command of ``typer_app`` (and of its sub-groups) in the one error path; idempotent."""
    for info in typer_app.registered_commands:
        if info.callback is not None and not getattr(info.callback, "__panos_guarded__", False):
            name = info.name or info.callback.__name__.removesuffix("_command").replace("_", "-")
            info.callback = _guarded(info.callback, f"{prefix}{name}")
    for group in typer_app.registered_groups:
        if group.typer_instance is not None:
            guard(group.typer_instance, f"{prefix}{group.name or ''} ")
    return typer_app


def _command_modules() -> tuple[ModuleType, ...]:
    """Every package's ``cli`` module, in the order ``panos --help`` lists them."""
    from panos.data import cli as data_cli
    from panos.eval import cli as eval_cli
    from panos.features import cli as features_cli
    from panos.metrics import cli as metrics_cli
    from panos.runtime import cli as runtime_cli
    from panos.sim import cli as sim_cli
    from panos.train import cli as train_cli

    return (data_cli, features_cli, train_cli, sim_cli, metrics_cli, eval_cli, runtime_cli)


def _register_all() -> None:
    for module in _command_modules():
        module.register(app)
    names = [info.name for info in app.registered_commands]
    twice = sorted({name for name in names if names.count(name) > 1 and name is not None})
    if twice:  # one home per command: a second registration would silently replace the first
        raise RuntimeError(f"panos commands registered twice: {', '.join(twice)}")
    guard(app)


_register_all()

if __name__ == "__main__":
    app()
