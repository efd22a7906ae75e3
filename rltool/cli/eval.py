"""``rltool eval``: play a stored run's final or best checkpoint for N games per mode, stored as a new run."""

from __future__ import annotations

import json
import re
from typing import Annotated, Any

import typer

from rltool.cli.common import DbOption, JsonOption, open_db
from rltool.errors import UsageError

CHECKPOINTS = ("final", "best")


def eval_run(
    run: Annotated[str, typer.Argument(help="Run id, name or 'latest'.")] = "latest",
    checkpoint: Annotated[str, typer.Option(help="final | best | step-N (saved with save_freq)")] = "final",
    episodes: Annotated[int, typer.Option("--episodes", "-e", help="Games (episodes) per mode.")] = 10,
    mode: Annotated[str, typer.Option(help="deterministic | stochastic | both")] = "both",
    seed: Annotated[int | None, typer.Option(help="Seed of the games (default: the run's own).")] = None,
    as_json: JsonOption = False,
    db: DbOption = None,
) -> None:
    """Evaluate RUN's checkpoint; the games are stored as a child run with their mode."""
    from rltool import runner
    from rltool.store import read

    if checkpoint not in CHECKPOINTS and not re.fullmatch(r"step-\d+", checkpoint):
        raise UsageError(f"--checkpoint '{checkpoint}' is not valid; choose {', '.join(CHECKPOINTS)} or step-N")
    if episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {episodes}")
    if mode not in runner.EVAL_MODES:
        raise UsageError(f"--mode '{mode}' is not valid; choose {', '.join(runner.EVAL_MODES)}")
    store = open_db(db)
    parent = read.resolve_run(store, run)  # before the child run exists ('latest' would name it)
    result = runner.evaluate_run(store, str(parent), checkpoint=checkpoint, episodes=episodes, mode=mode, seed=seed)
    rows = summarise(read.episodes(store, result.run_id))
    if as_json:
        typer.echo(json.dumps({"run_id": result.run_id, "modes": rows}, indent=2))
        return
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
