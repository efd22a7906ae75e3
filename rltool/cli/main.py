"""The ``rltool`` command: one typer app, one module per command group, errors turned into one line."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path
from typing import Any, TextIO

import typer
from typer._click.exceptions import ClickException, NoArgsIsHelpError, UsageError
from typer.core import TyperGroup

from rltool.errors import RltoolError


class RltoolGroup(TyperGroup):
    """Converts rltool errors into one line on stderr and an exit code (2 bad input, 1 failure, 130 Ctrl-C)."""

    def main(self, *args: Any, standalone_mode: bool = True, **kwargs: Any) -> Any:
        """Parse and run; a usage error (unknown command or option, bad value) is one line, not a framed box."""
        _hide_flag_types(self)
        if not standalone_mode:
            return super().main(*args, standalone_mode=False, **kwargs)
        shown, warnings.showwarning = warnings.showwarning, _warning_line
        try:
            code = super().main(*args, standalone_mode=False, **kwargs)
        except NoArgsIsHelpError as exc:  # the help was printed when the error was made
            sys.exit(exc.exit_code)
        except UsageError as exc:
            message, ctx = _one_line(exc.format_message()), exc.ctx
            if ctx is not None and message.startswith("No such command") and "Did you mean" not in message:
                message += f" Valid: {', '.join(ctx.command.list_commands(ctx))}."  # type: ignore[attr-defined]
            where = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
            typer.echo(f"error: {message}{where}", err=True)
            sys.exit(exc.exit_code)
        except ClickException as exc:
            typer.echo(f"error: {_one_line(exc.format_message())}", err=True)
            sys.exit(exc.exit_code)
        except typer.Abort:
            typer.echo("aborted", err=True)
            sys.exit(1)
        finally:
            warnings.showwarning = shown
        sys.exit(code if isinstance(code, int) else 0)

    def invoke(self, ctx: typer.Context) -> Any:
        """Run the subcommand; never let a known error print a traceback."""
        try:
            return super().invoke(ctx)
        except RltoolError as exc:
            typer.echo(f"{exc.prefix}: {exc}", err=True)  # "interrupted: ..." for a Ctrl-C
            raise typer.Exit(exc.exit_code) from None
        except KeyboardInterrupt:
            typer.echo("interrupted", err=True)
            raise typer.Exit(130) from None
        except OSError as exc:
            if exc.filename is None:  # not about a path the user gave: a real failure, keep its traceback
                raise
            typer.echo(f"error: cannot use '{exc.filename}': {exc.strerror or exc}", err=True)
            raise typer.Exit(2) from None
        except Exception as exc:
            # A locked, full or vanished database: one line, not a traceback. sqlalchemy is looked up, not
            # imported, so that --help and plugins start without it.
            sa = sys.modules.get("sqlalchemy.exc")
            if sa is None or not isinstance(exc, sa.SQLAlchemyError):
                raise
            orig = getattr(exc, "orig", None)  # the driver's message; SQLAlchemy's own adds the SQL on more lines
            reason = " ".join(str(orig).split()) if orig else str(exc).strip().splitlines()[0]
            typer.echo(f"error: database error: {reason}", err=True)
            raise typer.Exit(1) from None


def _warning_line(
    message: Warning | str, category: type[Warning], filename: str, lineno: int, file: TextIO | None = None,
    line: str | None = None,
) -> None:
    """A library's warning as one line naming its package (SB3's span three lines and quote its source)."""
    parts = Path(filename).parts
    where = parts[parts.index("site-packages") + 1] if "site-packages" in parts[:-1] else Path(filename).stem
    print(f"warning: {_one_line(str(message))} [{where}]", file=file or sys.stderr)


def _hide_flag_types(command: Any) -> None:
    """Show no ``<bool>`` beside a flag in the help (it takes no value: ``--json true`` is refused), in every
    subcommand."""
    for param in getattr(command, "params", []):
        if getattr(param, "is_flag", False) and param.metavar is None:
            param.metavar = ""
    if not getattr(command, "_flag_types_hidden", False):  # --help is made anew for every context
        made = command.get_help_option

        def get_help_option(ctx: Any) -> Any:
            option = made(ctx)
            if option is not None:
                option.metavar = ""
            return option

        command.get_help_option = get_help_option
        command._flag_types_hidden = True
    for sub in getattr(command, "commands", {}).values():
        _hide_flag_types(sub)


def _one_line(message: str) -> str:
    """Join a multi-line message (click's choice lists, wrapped hints) into one line."""
    return " ".join(part.strip() for part in message.splitlines() if part.strip())


app = typer.Typer(
    cls=RltoolGroup,
    name="rltool",
    help="Run reinforcement-learning experiments from plugins and analyse them from the experiment database.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode="markdown",
)


def _version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        typer.echo(f"rltool {version('rltool')}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
    db: str | None = typer.Option(
        None, "--db", metavar="<str>",
        help="Database URL or SQLite path for every command (as RLTOOL_DB; a command's own --db wins).",
    ),  # fmt: skip
) -> None:
    """Run reinforcement-learning experiments from plugins and analyse them from the experiment database."""
    if db is not None:  # the environment variable, so that a sweep's run processes use it too
        import os

        os.environ["RLTOOL_DB"] = db


def _register() -> None:
    import importlib
    import importlib.util

    for name in ("run", "runs", "diff", "plugins", "eval", "analyze", "compare", "export", "plot"):
        if importlib.util.find_spec(f"rltool.cli.{name}") is not None:
            importlib.import_module(f"rltool.cli.{name}").register(app)


_register()


def main() -> None:
    """Console-script entry point."""
    sys.exit(app())
