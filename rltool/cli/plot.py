"""``rltool plot KIND RUN... -o FILE.png``: learning curves, rule heatmap, performance profile."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rltool.cli.common import DbOption, episode_modes, open_db, selected_runs


def plot(
    kind: Annotated[str, typer.Argument(help="curves | rules | profile | metrics.")],
    runs: Annotated[
        list[str] | None, typer.Argument(help="Run ids or names (or select them with --sweep/--tag).")
    ] = None,
    output: Annotated[Path | None, typer.Option("--output", "-o", help="PNG file to write.")] = None,
    sweep: Annotated[str | None, typer.Option(help="Only runs of this sweep (all of it when none are named).")] = None,
    tag: Annotated[str | None, typer.Option(help="Only runs with this tag (all of them when none are named).")] = None,
    by: Annotated[
        str, typer.Option(help="Group by algo, env, name, grid or config.KEY / algo_params.KEY; several: algo,env.")
    ] = "algo",
    series: Annotated[str, typer.Option(help="curves: series drawn below and segmented.")] = "td_std",
    detector: Annotated[
        str, typer.Option(help="curves: detector for the change markers ('none' for none).")
    ] = "pelt",
    x: Annotated[str, typer.Option(help="curves: x axis, episode or step.")] = "episode",
    window: Annotated[int, typer.Option(help="profile: last K training episodes per seed.")] = 100,
    mode: Annotated[str, typer.Option(help="profile: train | deterministic | stochastic | both.")] = "train",
    include_incomplete: Annotated[
        bool, typer.Option("--include-incomplete", help="profile: also count runs that did not complete.")
    ] = False,
    agent: Annotated[
        str | None,
        typer.Option(help="rules: the agent whose rules to show (default: the one that fired most); curves, "
                     "profile: only this agent's returns (default: the mean over agents, with a note)."),
    ] = None,
    key: Annotated[
        str | None, typer.Option(help="metrics: the logged metric (default: the periodic evaluation's return).")
    ] = None,
    db: DbOption = None,
) -> None:
    """Draw a PNG: curves, rules, profile or metrics.

    curves: mean over seeds with a ±1 SD band (one run: its smoothed curve), true changes dashed, detections
    as markers, learning-on shaded; rules: firing heatmap (rules x episode bins); profile: fraction of seeds
    above each score with a 95% bootstrap band (none for one seed); metrics: one logged metric (--key) against
    steps, mean ± SD per group.  Curves are cut to the runs' common range; a note names a run that cuts it
    short, and one names a true change too close to the end to draw."""
    from rltool.analysis.figures import plot as draw
    from rltool.errors import UsageError

    if output is None:
        raise UsageError("say where to write the figure: -o FILE.png")
    modes = episode_modes(mode)
    notes: list[str] = []
    store = open_db(db, create=False)
    path = draw(
        store,
        kind,
        selected_runs(store, runs or [], sweep=sweep, tag=tag),
        output,
        by=by,
        series=series,
        detector=None if detector == "none" else detector,
        x=x,
        window=window,
        modes=modes,
        notes=notes,
        agent=agent,
        key=key,
        include_incomplete=include_incomplete,
    )
    for note in notes:
        typer.echo(f"note: {note}")
    typer.echo(f"wrote {path}")


def register(app: typer.Typer) -> None:
    """Add ``plot`` to the rltool app."""
    app.command("plot")(plot)
