"""``rltool plugins``: what is installed (from metadata alone), checked or shown on request."""

from __future__ import annotations

import difflib
import json
from typing import Annotated, Any, NoReturn

import typer

from rltool.cli.common import JsonOption, console, print_table

plugins_app = typer.Typer(help="List, check and show plugins.", invoke_without_command=True, no_args_is_help=False)


@plugins_app.callback(invoke_without_command=True)
def plugins(
    ctx: typer.Context,
    check: Annotated[
        bool, typer.Option("--check", help="Import each plugin; show its description or error (exit 1: one is broken).")
    ] = False,
    kind: Annotated[str | None, typer.Option(help="env | algo | detector")] = None,
    as_json: JsonOption = False,
) -> None:
    """List plugins: name, kind, package and version (reads entry-point metadata only); a name that two entry points
    register is listed once per package and marked 'clash' (rltool uses neither), as ``--check`` marks an env plugin
    named like a gymnasium id."""
    if ctx.invoked_subcommand is not None:
        return
    from rltool import registry
    from rltool.errors import PluginBroken, UsageError

    if kind is not None and kind not in registry.GROUPS:
        raise UsageError(registry.not_found_message("kind", kind, list(registry.GROUPS)))
    infos = [i for i in registry.discover_all() if kind is None or i.kind == kind]
    if check:  # the listing itself imports no env library, so only --check looks the gymnasium ids up
        registry.mark_gym_clashes([i for i in infos if not i.clashes], set(registry.gym_ids()))
    rows = []
    for info in infos:
        row = {"name": info.name, "kind": info.kind, "package": info.package, "version": info.version}
        if info.clashes:
            others = ", ".join(f"{i.package} {i.version} ({i.value})" for i in info.clashes)
            row["status"], row["description"] = "clash", f"{info.value}; also registered by {others}"
        elif info.gym_clash:
            row["status"], row["description"] = "clash", f"{info.value}; also a registered gymnasium id"
        elif check:
            try:
                row["status"], row["description"] = "ok", info.description()
            except PluginBroken:
                row["status"], row["description"] = "broken", info.error or ""
        rows.append(row)
    broken = [f"{r['kind']} {r['name']}" for r in rows if r.get("status") == "broken"]
    clashes = list({(i.kind, i.name): i.clash_message() for i in infos if i.clashes}.values())
    clashes += [i.gym_clash_message() for i in infos if i.gym_clash]
    if as_json:
        typer.echo(json.dumps(rows, indent=2))
        _report(broken, clashes, check)
        return
    from rich.markup import escape
    from rich.table import Table

    table = Table(title=f"{len(rows)} plugins" + ("" if check else " (any gymnasium id also works as an env)"))
    cols = ["name", "kind", "package", "version"] + (["status", "description"] if check else ["status"] if clashes
                                                      else [])  # fmt: skip
    for c in cols:
        table.add_column(c)
    for row in rows:
        cells = [escape(str(row.get(c, ""))) for c in cols]
        if row.get("status") in ("broken", "clash"):
            cells[4] = f"[red]{row['status']}[/]"
        table.add_row(*cells)
    print_table(console(), table)
    _report(broken, clashes, check)


def _report(broken: list[str], clashes: list[str], check: bool) -> None:
    """Say which names two entry points (or a plugin and gymnasium) register (a note; with ``--check`` an error) and,
    for ``--check``, which plugins do not load; ``--check`` then fails (exit 1), so that it can gate a CI job. Which
    plugins ``RLTOOL_DISABLE_PLUGINS`` hides, and which of its entries match no plugin (a typo there hides nothing)."""
    from rltool import registry

    hidden = sorted(registry.disabled() - {n for n, _ in registry.disabled_unknown()})
    if hidden:
        typer.echo(f"note: not listed, disabled by RLTOOL_DISABLE_PLUGINS: {', '.join(hidden)}", err=True)
    for name, hint in registry.disabled_unknown():
        typer.echo(f"note: RLTOOL_DISABLE_PLUGINS names '{name}', which no installed plugin has{hint}", err=True)
    for message in clashes:
        typer.echo(f"{'error' if check else 'note'}: {message}", err=True)
    if check and broken:
        typer.echo(f"error: {len(broken)} plugin{'s' if len(broken) > 1 else ''} broken: {', '.join(broken)} "
                   "(rltool plugins show NAME for the error)", err=True)  # fmt: skip
    if check and (broken or clashes):
        raise typer.Exit(1)


@plugins_app.command("show")
def show(
    name: Annotated[str, typer.Argument(help="Plugin name (or a gymnasium id).")],
    kind: Annotated[str | None, typer.Option(help="env | algo | detector, when a name is used by several.")] = None,
    show_traceback: Annotated[
        bool, typer.Option("--traceback", help="For a broken plugin: the whole traceback of its import error.")
    ] = False,
    as_json: JsonOption = False,
) -> None:
    """A plugin's description and parameters: types, defaults and docs; for a broken plugin its error and where in
    the plugin's own code it happened."""
    from rltool import registry
    from rltool.errors import PluginBroken, PluginNotFound

    info = None
    kinds = [kind] if kind else ["algo", "env", "detector"]
    for k in kinds:
        if name in registry.discover(k):
            info = registry.get(k, name)
            break
    if info is None:
        if kind == "env":
            info = registry.get("env", name)  # gymnasium id, or a did-you-mean error
        elif kind is None:
            try:
                info = registry.get("env", name)  # a gymnasium id
            except PluginNotFound:
                hidden = registry.disabled_message(name)
                if hidden:
                    raise PluginNotFound(hidden) from None
                names = [n for k in ("algo", "env", "detector") for n in registry.discover(k)] + registry.gym_ids()
                close = difflib.get_close_matches(name, names, n=1) or difflib.get_close_matches(
                    name.lower(), [n.lower() for n in names], n=1
                )
                hint = f"; did you mean '{close[0]}'?" if close else ""
                raise PluginNotFound(
                    f"unknown plugin '{name}'{hint} (plugins: see 'rltool plugins'; envs may also be gymnasium ids)"
                ) from None
        else:
            registry.get(kind, name)  # raises: disabled, or a did-you-mean error
    try:
        plugin = info.instance()
    except PluginBroken as exc:
        _broken(info, exc, show_traceback)
    params_cls = getattr(plugin, "Params", None)
    fields = params_cls.describe() if params_cls is not None and hasattr(params_cls, "describe") else []
    if info.kind == "detector" and not fields:
        fields = _detector_fields(info.load())
    if as_json:
        typer.echo(json.dumps({"name": info.name, "kind": info.kind, "package": info.package,
                               "version": info.version, "description": info.description(), "params": fields},
                              indent=2, default=str))  # fmt: skip
        return
    from rich.markup import escape
    from rich.table import Table

    con = console()
    con.print(f"[bold]{escape(info.name)}[/] ({info.kind}, {info.package} {info.version}): "
              f"{escape(info.description())}")  # fmt: skip
    sup = getattr(plugin, "supports", None)
    if sup is not None:
        con.print(f"supports: action spaces {', '.join(sup.action_spaces)}; single-agent {sup.single_agent}; "
                  f"multi-agent {sup.multi_agent}")  # fmt: skip
    for name, what in (getattr(plugin, "tables", None) or {}).items():
        con.print(f"export table: {name} — {what} (rltool export {name} RUN)", markup=False)
    table = Table(title="parameters")
    for c in ("name", "type", "default", "doc"):
        table.add_column(c, overflow="fold")
    for f in fields:
        doc = f["doc"]
        if f.get("choices"):
            doc += f" (one of {', '.join(map(str, f['choices']))})"
        if f.get("range"):
            from rltool.api import range_text

            doc += f" ({range_text(f['range'], exclusive_lo=bool(f.get('exclusive_lo')))})"
        # Docs hold [lo, hi] and {m: ...}: text, not rich markup.
        table.add_row(escape(f["name"]), escape(f["type"]), escape(json.dumps(f["default"], default=str)), escape(doc))
    if fields:
        con.print(table)
    else:
        con.print("parameters: none")


def _broken(info: Any, exc: Exception, show_traceback: bool) -> NoReturn:
    """The error line of a broken plugin, then where it happened (the innermost line in the plugin's own package, or
    its entry point when the error is in naming it) or the whole traceback; exit 2, as for any error."""
    typer.echo(f"error: {exc}", err=True)
    if show_traceback and info.error_detail:
        typer.echo(info.error_detail.rstrip(), err=True)
    elif info.error_where:
        typer.echo(f"  at {info.error_where}", err=True)
    elif info.error is not None and info.entry_point is not None:
        typer.echo(f"  entry point: {info.name} = {info.value} (in {info.package}'s entry points, group "
                   f"{info.entry_point.group})", err=True)  # fmt: skip
    if info.error_detail and not show_traceback:
        typer.echo(f"  (rltool plugins show {info.name} --traceback for the whole traceback)", err=True)
    raise typer.Exit(2)


#: Which command-line option sets a detector's keyword parameter (the others: --detector-opt KEY=VALUE).
_DETECTOR_OPTIONS = {"penalty": "--penalty", "threshold": "--penalty", "n_changes": "--n-changes"}


def _detector_fields(cls: type) -> list[dict[str, Any]]:
    """A detector's keyword parameters (its constructor's) in the shape of ``Params.describe()``."""
    import inspect

    out = []
    for p in inspect.signature(cls).parameters.values():
        if p.kind is not inspect.Parameter.KEYWORD_ONLY:
            continue
        option = _DETECTOR_OPTIONS.get(p.name)
        doc = f"set with {option}" if option else f"set with --detector-opt {p.name}=VALUE"
        annotation = p.annotation if isinstance(p.annotation, str) else getattr(p.annotation, "__name__", "")
        out.append({"name": p.name, "type": annotation, "default": p.default, "doc": doc})
    return out


def register(app: typer.Typer) -> None:
    """Add the ``plugins`` group to the app."""
    app.add_typer(plugins_app, name="plugins")
