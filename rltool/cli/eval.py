"""``rltool eval``: play a stored run's final or best checkpoint for N games per mode, stored as a new run."""

from __future__ import annotations

import json
import re
from typing import Annotated, Any

import typer

from rltool.cli.common import DbOption, open_db, whole_number
from rltool.errors import UsageError, choose

CHECKPOINTS = ("final", "best")


def eval_run(
    run: Annotated[
        str, typer.Argument(help="Run id, name or 'latest' (the newest training run, not an evaluation).")
    ] = "latest",
    checkpoint: Annotated[str, typer.Option(help="final | best | step-N (saved with save_freq)")] = "final",
    episodes: Annotated[
        int, typer.Option("--episodes", "--eval-episodes", "-e", parser=whole_number, metavar="<int>",
                          help="Games (episodes) per mode.")
    ] = 10,
    mode: Annotated[
        str, typer.Option("--mode", "--eval-mode", help="deterministic | stochastic | both")
    ] = "both",
    seed: Annotated[
        int | None,
        typer.Option(parser=whole_number, metavar="<int>", help="Seed of the games (default: the run's own)."),
    ] = None,
    final_regime: Annotated[
        bool,
        typer.Option("--final-regime", help="Play the env params the run's training ended with (every scheduled "
                     "change applied, no schedule) instead of its params as at episode 1."),
    ] = False,
    quiet: Annotated[
        bool, typer.Option("--quiet", "-q", help="No table and no notes (the exit code tells the status).")
    ] = False,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the evaluation run's summary as JSON (also when interrupted).")
    ] = False,
    db: DbOption = None,
) -> None:
    """Evaluate RUN's checkpoint; the games are stored as a child run with their mode."""
    import time

    from rltool import runner
    from rltool.errors import Interrupted
    from rltool.store import read

    if checkpoint not in CHECKPOINTS and not re.fullmatch(r"step-\d+", checkpoint):
        raise choose("--checkpoint", checkpoint, CHECKPOINTS, more="or step-N")
    if episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {episodes}")
    if mode not in runner.EVAL_MODES:
        raise choose("--mode", mode, runner.EVAL_MODES)
    store = open_db(db, create=False)  # the run to evaluate is stored in it
    parent = read.resolve_run(store, run, training=True)  # before the child run exists ('latest' would name it)
    note = regime_note(store, parent, final_regime)
    started: list[int] = []
    notes = None if quiet else _notes(mode)

    def on_start(run_id: int, res: Any) -> None:
        started.append(run_id)
        if notes:
            notes(run_id, res)

    t0 = time.perf_counter()
    try:
        result = runner.evaluate_run(store, str(parent), checkpoint=checkpoint, episodes=episodes, mode=mode,
                                     seed=seed, final_regime=final_regime, on_start=on_start)  # fmt: skip
    except Interrupted:
        if as_json and started:  # a script still gets the summary so far (its status says interrupted)
            typer.echo(json.dumps(summary(store, started[0], time.perf_counter() - t0), indent=2, default=str))
        raise
    if note and not quiet:
        typer.echo(f"note: {note}", err=True)
    if quiet and not as_json:
        return
    if as_json:
        typer.echo(json.dumps(summary(store, result.run_id, time.perf_counter() - t0), indent=2, default=str))
        return
    rows = summarise(read.episodes(store, result.run_id))
    from rich.table import Table

    from rltool.cli.common import console, print_table

    table = Table(title=f"run {result.run_id}: {checkpoint} checkpoint of run {parent}")
    several = len({r["agent"] for r in rows}) > 1
    cols = ("mode", *(("agent",) if several else ()), "games", "mean", "std", "median", "mean length", "success")
    for c in cols:
        table.add_column(c, justify="left" if c in ("mode", "agent") else "right")
    for r in rows:
        numbers = ("-" if r[k] is None else f"{r[k]:.2f}" for k in ("mean", "std", "median", "mean_length"))
        success = "-" if r["success"] is None else f"{r['success']:.2f}"
        table.add_row(r["mode"], *((r["agent"],) if several else ()), str(r["games"]), *numbers, success)
    print_table(console(), table)


#: The keys of ``run --json``'s summary that an evaluation's summary shares (its training keys say nothing here).
_RUN_KEYS = ("id", "name", "env", "algo", "seed", "status", "n_episodes", "n_steps", "wall_s")


def summary(store: Any, run_id: int, wall: float) -> dict[str, Any]:
    """``eval --json``: the evaluation run as ``run --json`` names a run (``id``, ``status``, ``seed``,
    ``n_episodes``, ``n_steps`` ..., and ``eval_deterministic``/``eval_stochastic`` in its shape), the run it
    evaluated (``parent_id``), the checkpoint and games per mode asked for, and ``modes``, the table's rows."""
    from rltool.cli.run import run_summary
    from rltool.store import read

    row = read.run(store, run_id)
    evaluation = (row["config"] or {}).get("evaluation") or {}
    final_eval = (row["config"] or {}).get("eval") or {}
    base = run_summary(store, run_id, wall)
    out = {k: base[k] for k in _RUN_KEYS}
    parent = row["parent_id"]
    out["parent_id"] = None if parent is None or parent != parent else int(parent)
    out["checkpoint"] = evaluation.get("checkpoint")
    out["episodes_per_mode"] = final_eval.get("episodes")  # asked for; the modes' games say how many were played
    out["env_regime"] = evaluation.get("env_regime")
    out.update({k: v for k, v in base.items() if k.startswith("eval_")})
    out["modes"] = summarise(read.episodes(store, run_id))
    return out


def regime_note(store: Any, run_id: int, final_regime: bool) -> str | None:
    """Which env params the evaluation plays, when the run's env changed during training; ``--final-regime`` is
    offered only where it can rebuild the last regime (a dict param ``schedule`` and changes naming params)."""
    from rltool import runner
    from rltool.store import read

    changes = runner.training_changes(store, run_id)
    if not changes:
        return None
    final: dict[str, Any] = {}
    for _, data in changes:
        final.update(data)
    values = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in final.items())
    if final_regime:
        return f"eval plays the env params run {run_id}'s training ended with ({values}), without its schedule"
    row = read.run(store, run_id)
    start = row["env_params"] or {}
    n = len(changes)
    changed = (f"run {run_id}'s env changed during training ({n} change{'s' * (n != 1)}, the last at episode "
               f"{changes[-1][0]}")  # fmt: skip
    unknown = [k for k in final if k not in start]
    if not unknown and isinstance(start.get("schedule"), dict):  # what runner.final_env_params rebuilds
        first = ", ".join(f"{k}={start.get(k)}" for k in final)
        return (f"{changed}); eval plays its env params as at episode 1 ({first}) and the schedule restarts "
                f"with the first game, so training's changes are not replayed; --final-regime plays the last regime "
                f"({values})")  # fmt: skip
    first = ", ".join(f"{k}={start[k]}" for k in final if k in start)
    return (f"{changed}: {values}); eval plays its env params as at episode 1{f' ({first})' if first else ''}, in "
            f"a new env whose own changes start over with the first game (the last regime cannot be set: "
            + (f"its changes name {', '.join(unknown)}, not params of {row['env']})" if unknown
               else f"{row['env']} has no schedule param to turn off)"))  # fmt: skip


def summarise(episodes: Any) -> list[dict[str, Any]]:
    """Per evaluation mode and agent: games, mean/std/median return, mean length, success rate."""
    out = []
    for mode in ("deterministic", "stochastic"):
        for agent in dict.fromkeys(episodes.loc[episodes["mode"] == mode, "agent"]):
            ev = episodes[(episodes["mode"] == mode) & (episodes["agent"] == agent)]
            out.append(_summary(mode, str(agent), ev))
    return out


def _summary(mode: str, agent: str, ev: Any) -> dict[str, Any]:
    """Games, return statistics, mean length and success rate of one mode's episodes of one agent."""
    succ = ev["success"].dropna()
    return {
        "mode": mode, "agent": agent, "games": int(len(ev)), "mean": float(ev["return"].mean()),
        "std": float(ev["return"].std(ddof=1)) if len(ev) > 1 else None, "median": float(ev["return"].median()),
        "mean_length": float(ev["length"].mean()), "success": float(succ.mean()) if len(succ) else None,
    }  # fmt: skip


def register(app: typer.Typer) -> None:
    """Add ``eval`` to the app."""
    app.command("eval")(eval_run)


def _notes(mode: str) -> Any:
    """What ``run`` says of its final evaluation's modes, said here too (a deterministic actor's stochastic games,
    a random policy's deterministic ones); the games play no periodic evaluation, so none is read into it."""
    import dataclasses

    modes = {"deterministic", "stochastic"} if mode == "both" else {mode}

    def on_start(run_id: int, res: Any) -> None:
        params = res.algo_params
        if any(f.name == "eval_freq" for f in dataclasses.fields(params)):
            params = dataclasses.replace(params, eval_freq=0)
        for note in res.algo_plugin.run_notes(params, modes):
            typer.echo(f"note: {note}", err=True)

    return on_start
