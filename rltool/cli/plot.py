"""``rltool plot KIND RUN... -o FILE.png|.pdf|.svg``: learning curves, rule heatmap, performance profile, metrics."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rltool.cli.analyze import DETECTOR_OPT_HELP, PENALTY_HELP
from rltool.cli.common import DbOption, episode_modes, open_db, selected_runs


def plot(
    kind: Annotated[str, typer.Argument(help="curves | rules | profile | metrics.")],
    runs: Annotated[
        list[str] | None, typer.Argument(help="Run ids or names (or select them with --env/--algo/--sweep/--tag).")
    ] = None,
    output: Annotated[Path | None, typer.Option("--output", "-o", help="File to write: .png, .pdf or .svg.")] = None,
    env: Annotated[str | None, typer.Option(help="Only runs of this env (all of them when none are named).")] = None,
    algo: Annotated[str | None, typer.Option(help="Only runs of this algo (all of them when none are named).")] = None,
    sweep: Annotated[str | None, typer.Option(help="Only runs of this sweep (all of it when none are named).")] = None,
    tag: Annotated[str | None, typer.Option(help="Only runs with this tag (all of them when none are named).")] = None,
    by: Annotated[
        str | None,
        typer.Option(help="curves, profile, metrics: group by algo, env, name, seed, sweep_id, status, grid or "
                     "config.KEY / algo_params.KEY / env_params.KEY; several: algo,env.  [default: algo]",
                     show_default=False),
    ] = None,
    series: Annotated[
        str | None, typer.Option(help="curves: series drawn below and segmented.  [default: td_std]",
                                 show_default=False)
    ] = None,
    detector: Annotated[
        str | None, typer.Option(help="curves: detector for the change markers ('none' for none).  "
                                      "[default: pelt]", show_default=False)
    ] = None,
    penalty: Annotated[float | None, typer.Option(help=f"curves: {PENALTY_HELP}")] = None,
    detector_opt: Annotated[
        list[str] | None, typer.Option("--detector-opt", help=f"curves: {DETECTOR_OPT_HELP}")
    ] = None,
    x: Annotated[
        str | None, typer.Option(help="curves: x axis, episode or step.  [default: episode]", show_default=False)
    ] = None,
    window: Annotated[
        int | None, typer.Option(help="profile: last K training episodes per seed.  [default: 100]",
                                 show_default=False)
    ] = None,
    mode: Annotated[
        str | None, typer.Option(help="profile: train | deterministic | stochastic | both.  [default: train]",
                                 show_default=False)
    ] = None,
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
    """Draw a figure (PNG, or PDF/SVG by the file's suffix): curves, rules, profile or metrics.

    curves: mean over seeds with a ±1 SD band (one run: its smoothed curve), true changes dashed, detections
    as markers, learning-on shaded; rules: firing heatmap (rules x episode bins); profile: fraction of seeds
    above each score with a 95% bootstrap band (none for one seed); metrics: one logged metric (--key) against
    steps, mean ± SD per group.  Curves are cut to the runs' common range; a note names a run that cuts it
    short, and one names a true change too close to the end to draw.  Each kind reads only its own options
    (curves: --by, --series, --detector, --penalty, --detector-opt (as analyze reads them), --x, --agent; rules:
    --agent; profile: --by, --window, --mode, --include-incomplete, --agent; metrics: --by, --key); another one is
    an error."""
    from rltool.analysis.figures import plot as draw
    from rltool.cli.analyze import detector_settings
    from rltool.errors import UsageError

    given = {
        "--by": by, "--series": series, "--detector": detector, "--penalty": penalty, "--detector-opt": detector_opt,
        "--x": x, "--window": window, "--mode": mode, "--include-incomplete": include_incomplete or None,
        "--agent": agent, "--key": key,
    }  # fmt: skip
    check_options(kind, [k for k, v in given.items() if v is not None])
    detector = "pelt" if detector is None else None if detector == "none" else detector
    if detector is None and (penalty is not None or detector_opt):
        option = "--penalty" if penalty is not None else "--detector-opt"
        raise UsageError(f"{option} sets the detector, and --detector none draws no change markers; drop one")
    detector_opts = detector_settings(detector, penalty=penalty, detector_opt=detector_opt) if detector else None
    if window is not None:
        from rltool.analysis.comparison import scored_episodes

        scored_episodes(window, None)  # a window below 1 is refused as compare refuses it
    if output is None:
        raise UsageError("say where to write the figure: -o FILE.png (or .pdf, .svg)")
    modes = episode_modes("train" if mode is None else mode)
    notes: list[str] = []
    store = open_db(db, create=False)
    path = draw(
        store,
        kind,
        selected_runs(store, runs or [], env=env, algo=algo, sweep=sweep, tag=tag),
        output,
        by="algo" if by is None else by,
        series=series,  # None: td_std (a series asked for that no episode records is noted)
        detector=detector,
        penalty=penalty,
        detector_opts=detector_opts,
        x="episode" if x is None else x,
        window=100 if window is None else window,
        modes=modes,
        notes=notes,
        agent=agent,
        key=key,
        include_incomplete=include_incomplete,
    )
    for note in notes:
        typer.echo(f"note: {note}")
    typer.echo(f"wrote {path}")


#: The options each plot kind reads (besides -o, --env, --algo, --sweep, --tag and --db, which all of them take).
KIND_OPTIONS = {
    "curves": ("--by", "--series", "--detector", "--penalty", "--detector-opt", "--x", "--agent"),
    "rules": ("--agent",),
    "profile": ("--by", "--window", "--mode", "--include-incomplete", "--agent"),
    "metrics": ("--by", "--key"),
}


def check_options(kind: str, given: list[str]) -> None:
    """Refuse an option that plot ``kind`` does not read (it would be silently ignored), naming the kinds that
    read it; an unknown kind is left to the plot's own error."""
    from rltool.errors import UsageError

    for option in given if kind in KIND_OPTIONS else []:
        if option not in KIND_OPTIONS[kind]:
            users = [k for k, opts in KIND_OPTIONS.items() if option in opts]
            raise UsageError(f"{option} does not apply to the {kind} plot; it is for {', '.join(users)}")


def register(app: typer.Typer) -> None:
    """Add ``plot`` to the rltool app."""
    app.command("plot")(plot)
