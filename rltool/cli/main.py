"""The ``rltool`` command: one typer app, one module per command group, errors turned into one line."""

from __future__ import annotations

import sys
from typing import Any

import typer
from typer.core import TyperGroup

from rltool.errors import RltoolError


class RltoolGroup(TyperGroup):
    """Converts rltool errors into one line on stderr and an exit code (2 bad input, 1 failure, 130 Ctrl-C)."""

    def invoke(self, ctx: typer.Context) -> Any:
        """Run the subcommand; never let a known error print a traceback."""
        try:
            return super().invoke(ctx)
        except RltoolError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(exc.exit_code) from None
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            raise typer.Exit(130) from None


app = typer.Typer(
    cls=RltoolGroup,
    name="rltool",
    help="Run reinforcement-learning experiments from plugins and analyse them from the experiment database.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="markdown",
)


def _register() -> None:
    import importlib
    import importlib.util

    for name in ("run", "runs", "plugins", "eval", "analyze", "compare", "export", "plot"):
        if importlib.util.find_spec(f"rltool.cli.{name}") is not None:
            importlib.import_module(f"rltool.cli.{name}").register(app)


_register()


def main() -> None:
    """Console-script entry point."""
    sys.exit(app())
