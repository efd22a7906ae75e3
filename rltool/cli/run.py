"""``rltool run``: one job from plugins, recorded in the experiment database."""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from rltool.cli.common import MODES, DbOption, name_holder, open_db, parse_sets, whole_number
from rltool.errors import Interrupted, RltoolError, UsageError, did_you_mean


def load_config(path: str) -> dict[str, Any]:
    """Read a run config (TOML): env, algo, budget, seed, name, tags, sweep, eval, [params.*] and [set] tables."""
    import tomllib

    p = Path(path)
    if p.is_dir():
        raise UsageError(f"config file '{path}' is a directory; give a TOML file (e.g. experiments/fuzzy/demo.toml)")
    if not p.is_file():
        raise UsageError(f"config file '{path}' does not exist")
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))  # TOML is UTF-8 by definition, whatever the locale
    except UnicodeDecodeError as exc:
        line = p.read_bytes()[: exc.start].count(b"\n") + 1
        raise UsageError(f"config file '{path}' is not UTF-8 text (TOML is UTF-8): byte 0x{exc.object[exc.start]:02x} "
                         f"on line {line} cannot be read; save it as UTF-8") from None  # fmt: skip
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"config file '{path}' is not valid TOML: {exc}") from None
    unknown = sorted(set(data) - set(CONFIG_KEYS))
    if unknown:
        raise UsageError(
            f"config file '{path}': unknown key{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; valid: "
            f"{', '.join(sorted(CONFIG_KEYS))}{did_you_mean(unknown[0], CONFIG_KEYS)}"
        )
    for key in ("episodes", "steps", "eval_episodes"):  # steps = 1e5 reads as a float in TOML
        if isinstance(data.get(key), float) and data[key].is_integer():
            data[key] = int(data[key])
    for key, (kind, what) in CONFIG_KEYS.items():
        value = data.get(key)
        ok = value is None or (
            isinstance(value, kind) and not isinstance(value, bool)
            and (key != "tags" or all(isinstance(t, str) for t in value))
        )  # fmt: skip
        if not ok:
            raise UsageError(f"config file '{path}': {key} = {value!r} should be {what}")
    for t in data.get("tags") or []:  # the runner's --tag checks, named here by the file's own key
        if "," in t:
            parts = ", ".join(f'"{p.strip()}"' for p in t.split(",") if p.strip())
            raise UsageError(f"config file '{path}': tags holds {t!r}, which contains a comma (listings use it between "
                             f"tags); give each tag as its own string: tags = [{parts}]")
        if not t.strip() or t != t.strip():
            raise UsageError(f"config file '{path}': tags holds {t!r}; give a word without surrounding spaces (it is "
                             "matched exactly)")
    modes = ("deterministic", "stochastic", "both")  # runner.EVAL_MODES, named here by the file's own key
    if data.get("eval_mode") is not None and data["eval_mode"] not in modes:
        raise UsageError(f"config file '{path}': eval_mode = {data['eval_mode']!r} is not valid; choose "
                         f"{', '.join(modes)}")
    params = data.get("params", {})
    bad = set(params) - {"env", "algo"}
    if bad or not all(isinstance(v, dict) for v in params.values()):
        raise UsageError(
            f"config file '{path}': [params] holds only the tables [params.env] and [params.algo]"
            + (f"; found {', '.join(sorted(bad))}" if bad else "")
        )
    return data


CONFIG_KEYS: dict[str, tuple[type | tuple[type, ...], str]] = {
    "env": (str, "a string"), "algo": (str, "a string"), "episodes": (int, "an integer"),
    "steps": (int, "an integer"), "seed": (int, "an integer"), "name": (str, "a string"),
    "tags": (list, "a list of strings, e.g. [\"a\", \"b\"]"), "eval_episodes": (int, "an integer"),
    "eval_mode": (str, "a string"), "sweep": (str, "a string"), "set": (dict, "a table"),
    "params": (dict, "a table"),
}  # fmt: skip


def config_to_overrides(cfg: dict[str, Any]) -> dict[str, Any]:
    """Parameter values of a config: ``[params.env]``/``[params.algo]`` tables and a ``set`` table."""
    out: dict[str, Any] = {}
    params = cfg.get("params", {})
    for key, value in params.get("env", {}).items():
        out[f"env.{key}"] = value
    for key, value in params.get("algo", {}).items():
        out[f"algo.{key}"] = value
    for key, value in cfg.get("set", {}).items():
        if key in ("env", "algo") and isinstance(value, dict):  # TOML reads `env.dt = 0.05` as a table env
            out.update({f"{key}.{k}": v for k, v in value.items()})
        else:
            out[key] = value
    return out


def run(
    env: Annotated[str | None, typer.Argument(help="Env plugin or gymnasium id (e.g. CartPole-v1, hallway).")] = None,
    algo: Annotated[str | None, typer.Argument(help="Algo plugin (e.g. ppo, td3, facl-adaptive).")] = None,
    episodes: Annotated[
        int | None,
        typer.Option("--episodes", "-e", parser=whole_number, metavar="<int>",
                     help="Training budget in episodes (1000, 1_000 or 1e3)."),
    ] = None,
    steps: Annotated[
        int | None,
        typer.Option("--steps", "-n", parser=whole_number, metavar="<int>",
                     help="Training budget in env steps (agent-steps for shared-policy PPO/A2C; 1e5 is 100000)."),
    ] = None,
    seed: Annotated[
        int | None,
        typer.Option(parser=whole_number, metavar="<int>", help="Seed (default: drawn at random and recorded)."),
    ] = None,
    set_: Annotated[
        list[str] | None,
        typer.Option("--set", "-s", help="Parameter key=value (repeatable); env./algo. prefix when ambiguous."),
    ] = None,
    config: Annotated[str | None, typer.Option("--config", "-c", help="TOML file with the run's settings.")] = None,
    name: Annotated[str | None, typer.Option(help="A name to find the run by.")] = None,
    tag: Annotated[list[str] | None, typer.Option("--tag", "-t", help="Tag (repeatable).")] = None,
    eval_episodes: Annotated[
        int | None, typer.Option("--eval-episodes", parser=whole_number, metavar="<int>",
                                 help="Evaluate the final policy for N episodes [default: 0].")
    ] = None,
    eval_mode: Annotated[
        str | None, typer.Option("--eval-mode", help="deterministic | stochastic | both [default: deterministic]")
    ] = None,
    from_run: Annotated[
        str | None, typer.Option("--from", help="Repeat a stored run (id, name or latest: the newest training run), "
                                              "with --set overrides.")
    ] = None,
    checkpoint: Annotated[
        str | None, typer.Option("--checkpoint", help="With --from: the parent's checkpoint the stage starts from, "
                                 "final | best (kept with eval_freq) | step-N (saved with save_freq) [default: "
                                 "final, or a fresh stage when the parent kept none]")
    ] = None,
    quiet: Annotated[
        bool, typer.Option("--quiet", "-q", help="No progress bar and no summary (the exit code tells the status).")
    ] = False,
    as_json: Annotated[bool, typer.Option("--json", help="Print the finished run's summary as JSON.")] = False,
    seeds: Annotated[
        str | None,
        typer.Option("--seeds", help="One run per seed (e.g. 0-4 or 1,3,7), as one sweep, each in its own process."),
    ] = None,
    grid: Annotated[
        list[str] | None,
        typer.Option("--grid", help="KEY=V1,V2: one run per value (repeatable: every combination), as one sweep; "
                     "a comma inside [], {}, () or quotes stays in its value (KEY=[4,\"step\"],[1,\"episode\"])."),
    ] = None,
    jobs: Annotated[
        int, typer.Option("--jobs", "-j", parser=whole_number, metavar="<int>",
                          help="With --seeds/--grid: how many runs at a time.")
    ] = 1,
    sweep: Annotated[
        str | None, typer.Option("--sweep", help="Sweep id grouping runs (default for --seeds: "
                                              "ENV-ALGO-YYYYmmdd-HHMMSS-xxxx, UTC).")
    ] = None,
    db: DbOption = None,
) -> None:
    """Train ALGO on ENV and record every episode (returns, TD-error statistics, rule firings)."""
    from rltool import runner

    store = None
    if checkpoint is not None:
        _check_checkpoint(checkpoint, from_run)
    overrides: dict[str, Any] = {}
    cfg: dict[str, Any] = load_config(config) if config else {}
    overrides.update(config_to_overrides(cfg))
    sets = parse_sets(set_)  # once: a key given twice is noted once
    overrides.update(sets)
    if from_run:
        store = open_db(db, create=False)  # the run to repeat is stored in it
        spec = runner.spec_from_run(store, from_run, overrides)
        env, algo = env or cfg.get("env"), algo or cfg.get("algo")
        if env and env != spec.env or algo and algo != spec.algo:
            raise UsageError(f"--from {from_run} repeats {spec.env} {spec.algo}; leave ENV and ALGO out or match them")
        spec.from_checkpoint = checkpoint
        if checkpoint is not None:  # a checkpoint the parent lacks is refused before any note (prepare checks again)
            runner.parent_checkpoint(store, spec.parent_id, checkpoint)
        for note in runner.dropped_notes(spec):  # once, before a sweep's seeds resolve the spec each
            typer.echo(f"note: {note}", err=True)
        if checkpoint is None:
            _note_fresh_weights(store, spec)
    else:
        env = env or cfg.get("env")
        algo = algo or cfg.get("algo")
        if not env or not algo:
            if config:  # the file was given: say what it lacks
                lacks = [k for k, v in (("env", env), ("algo", algo)) if not v]
                add = " and ".join(f'{k} = "..."' for k in lacks)
                raise UsageError(f"{config} gives no {' and '.join(lacks)}: add {add} to it, or give ENV ALGO on the "
                                 "command line")  # fmt: skip
            raise UsageError("give ENV and ALGO (e.g. 'rltool run CartPole-v1 ppo'), or --config FILE, or --from RUN")
        spec = runner.RunSpec(env=env, algo=algo, overrides=overrides)
    # The file's settings over the repeated run's (with --from) or the defaults; the command line over both.
    if "episodes" in cfg or "steps" in cfg:
        spec.episodes, spec.steps = cfg.get("episodes"), cfg.get("steps")
    for key, field in (("seed", "seed"), ("name", "name"), ("eval_mode", "eval_mode"), ("sweep", "sweep_id")):
        if key in cfg:
            setattr(spec, field, cfg[key])
    if "tags" in cfg:
        spec.tags = list(dict.fromkeys([*spec.tags, *cfg["tags"]]))
    if "eval_episodes" in cfg:
        spec.eval_episodes = int(cfg["eval_episodes"])
    # a refused value names the file it came from; one the command line replaces, the flag
    spec.origins = {k: str(config) for k in ("episodes", "steps", "seed", "name", "eval_mode", "sweep",
                                             "eval_episodes") if k in cfg}  # fmt: skip
    if episodes is not None or steps is not None:
        spec.episodes, spec.steps = episodes, steps
        spec.origins.pop("episodes", None), spec.origins.pop("steps", None)
    for key, value in (("seed", seed), ("name", name), ("eval_episodes", eval_episodes), ("eval_mode", eval_mode),
                       ("sweep", sweep)):  # fmt: skip
        if value is not None:
            spec.origins.pop(key, None)
    if seed is not None:
        spec.seed = seed
    if name is not None:
        spec.name = name
    if tag:
        spec.tags = list(dict.fromkeys(spec.tags + list(tag)))
    if eval_episodes is not None:
        spec.eval_episodes = eval_episodes
    if eval_mode is not None:
        spec.eval_mode = eval_mode
    if spec.eval_episodes < 0:
        raise UsageError(f"{spec.given('eval_episodes', '--eval-episodes')} must be >= 0, got {spec.eval_episodes}")
    if eval_mode is not None and not spec.eval_episodes and eval_mode in ("deterministic", "stochastic", "both"):
        raise UsageError("--eval-mode says how the final evaluation plays, but there is none: give --eval-episodes N "
                         "too")  # a config file may list eval_mode beside eval_episodes = 0, as a default
    if sweep is not None:
        spec.sweep_id = sweep
    sweep_args = None
    if seeds is not None or grid:  # checked before a database file is made, as a run's settings are
        import random

        from rltool.cli.sweep import check_jobs, parse_grid, parse_seeds

        if seeds is not None and seed is not None:
            raise UsageError("give --seed or --seeds, not both")
        if seeds is not None:  # they replace a config file's seed, as a grid's values replace its params
            spec.seed = None
            spec.origins.pop("seed", None)
        if jobs < 1:
            raise UsageError(f"--jobs must be >= 1, got {jobs}")
        # A grid without --seeds: every combination plays the same seed (--seed, or one drawn for all).
        chosen = parse_seeds(seeds) if seeds is not None else [
            spec.seed if spec.seed is not None else random.SystemRandom().randrange(2**31)]
        sweep_args = (chosen, parse_grid(grid or []), sets)
        if store is None:
            check_jobs(spec, chosen, sweep_args[1], sweep_args[2], runner.resolve)
    elif jobs != 1:
        raise UsageError("--jobs runs several seeds side by side: give --seeds or --grid too")
    prepared, swept = None, False  # prepare's checks, once made here: execute and run_sweep do not make them again
    if store is None:
        runner.resolve(spec)  # plugins, params, budget, name: a typo is refused before a database file is made
        made = _files_a_new_store_makes(db)
        store = open_db(db, create=True)
        if made:  # the checks that need the store (pairing, spaces, sources, artifacts folder): refused, the new
            # file goes again
            from rltool.cli.sweep import check_jobs

            try:
                if sweep_args is not None:
                    check_jobs(spec, sweep_args[0], sweep_args[1], sweep_args[2], lambda s: runner.prepare(store, s))
                    swept = True
                else:
                    prepared = runner.prepare(store, spec)
            except UsageError:
                _remove_new_store(store, made)
                raise
    if sweep_args is not None:
        from rltool.cli.sweep import run_sweep

        chosen, grid_items, set_keys = sweep_args
        raise typer.Exit(run_sweep(store, spec, chosen, jobs=jobs, quiet=quiet, as_json=as_json, grid=grid_items,
                                   set_keys=set_keys, checked=swept))  # fmt: skip

    holder = name_holder(store, spec.name) if spec.name else None  # said once the run passed its checks
    held = None
    if spec.sweep_id:  # what the sweep holds before this run joins it, said as a --seeds sweep says it
        from rltool.cli.sweep import held_note

        held = held_note(store, spec, single=True)
    final_modes = set(MODES.get(spec.eval_mode, (spec.eval_mode,)))
    progress = None if (quiet or as_json) else _Progress(eval_total=spec.eval_episodes or None,
                                                         eval_modes=final_modes if spec.eval_episodes else set())
    t0 = time.perf_counter()
    started: list[int] = []

    def on_start(run_id: int, res: Any) -> None:
        started.append(run_id)
        if holder is not None:
            typer.echo(f"note: run {holder} is also named '{spec.name}'; '{spec.name}' will mean this new run (the "
                       "newest)", err=True)  # fmt: skip
        if held and (held[0] or not (quiet or as_json)):  # another env or algo: said also with --quiet and --json
            typer.echo(f"note: {held[1]}", err=True)
        if progress:
            progress.start(run_id, res, algo=spec.algo)
        else:  # --quiet or --json: the notes still go to stderr
            for note in start_notes(res, algo=spec.algo, eval_modes=final_modes if spec.eval_episodes else set()):
                typer.echo(f"note: {note}", err=True)

    try:
        with _notes_printed():
            result = runner.execute(
                store, spec,
                on_start=on_start,
                on_episode=progress.episode if progress else None,
                prepared=prepared,
            )  # fmt: skip
        if progress:
            progress.finish(store, result.run_id)
    except RltoolError as exc:  # interrupted (also during the final evaluation) or failed: the bar ends at its count
        if progress and progress.run_id is not None:
            try:
                progress.finish(store, progress.run_id)
            except Exception:  # noqa: BLE001, S110 - the bar is cosmetic; the error above is what matters
                pass
        if as_json and started and isinstance(exc, Interrupted):  # a script still gets the summary (status etc.)
            with contextlib.suppress(Exception):
                typer.echo(json.dumps(run_summary(store, started[0], time.perf_counter() - t0), indent=2, default=str))
        raise
    finally:
        if progress:
            progress.stop()
    wall = time.perf_counter() - t0
    summary = run_summary(store, result.run_id, wall)
    if as_json:
        typer.echo(json.dumps(summary, indent=2, default=str))
    elif not quiet:
        from rich.markup import escape

        from rltool.cli.common import console

        out = console()
        per_agent = summary.get("return_last_by_agent")
        returns = (", ".join(f"{escape(a)} {_fmt(v)}" for a, v in per_agent.items()) if per_agent
                   else _fmt(summary["return_last"]))  # fmt: skip
        first = summary.get("stopped_by")
        other = {"episodes": "steps", "steps": "episodes"}.get(first or "")
        why = (f" (the {first[:-1]} budget, {summary['budget'][first]}, ran out before the {other[:-1]} budget, "
               f"{summary['budget'][other]})" if first and other else "")  # fmt: skip
        step_budget = (summary.get("budget") or {}).get("steps")
        if step_budget and summary["n_steps"] > step_budget and result.status == "completed":
            if why:
                why = f"{why[:-1]}, at the end of the episode or rollout that reached it)"
            else:
                why = f" (a step budget of {step_budget} ends with the episode or rollout that reaches it)"
        mean = f"mean return (last {summary['window']}) {returns}; " if summary["window"] else ""  # none finished
        out.print(
            f"run [bold]{result.run_id}[/] {result.status}: {_count(summary['n_episodes'], 'episode')}, "
            f"{_count(summary['n_steps'], 'step')} in {wall:.1f} s{why}; {mean}see 'rltool show {result.run_id}'",
            soft_wrap=True,
        )
        for mode in ("deterministic", "stochastic"):
            ev = summary.get(f"eval_{mode}")
            if ev:
                spread = f" ± {ev['std_return']:.3f} (SD)" if ev["std_return"] is not None else ""
                agents = ev.get("mean_return_by_agent")
                value = (", ".join(f"{escape(a)} {v:.3f}" for a, v in agents.items()) if agents
                         else f"{ev['mean_return']:.3f}{spread}")  # fmt: skip
                out.print(f"eval {mode}: {_count(ev['episodes'], 'game')}, mean return {value}", soft_wrap=True)


@contextlib.contextmanager
def _notes_printed() -> Any:
    """Print what a plugin tells the user about the run (``ctx.note``: a RunNote warning) as ``note: ...`` on stderr,
    as the stage notes are; other warnings go on to the handler that was set."""
    import warnings

    from rltool.context import RunNote

    shown = warnings.showwarning

    def show(message: Any, category: type[Warning], *args: Any, **kwargs: Any) -> None:
        if issubclass(category, RunNote):
            typer.echo(f"note: {message}", err=True)
        else:
            shown(message, category, *args, **kwargs)

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = shown


def start_notes(res: Any, *, algo: str, eval_modes: set[str]) -> list[str]:
    """What a run says when it starts (with or without the bar): SB3's whole rollouts overrunning a step budget,
    and the plugins' notes on settings that will not do what they seem to."""
    b = res.budget
    notes = []
    rollout = res.algo_plugin.rollout_steps(res.algo_params)
    if b.episodes is None and b.steps and rollout and -(-b.steps // rollout) * rollout > 1.1 * b.steps:
        notes.append(f"{algo} learns in whole rollouts of {res.algo_plugin.rollout_text(res.algo_params)}, so "
                     f"--steps {b.steps} runs to the end of a rollout")  # fmt: skip
    return [*notes, *res.algo_plugin.run_notes(res.algo_params, eval_modes),
            *res.env_plugin.run_notes(res.env_params, b)]


def _check_checkpoint(checkpoint: str, from_run: str | None) -> None:
    """Refuse a ``--checkpoint`` that is not one ``rltool eval`` takes (final, best, step-N), or one without
    ``--from`` (it names the parent's checkpoint a stage starts from)."""
    import re

    from rltool.cli.eval import CHECKPOINTS
    from rltool.errors import choose

    if checkpoint not in CHECKPOINTS and not re.fullmatch(r"step-\d+", checkpoint):
        raise choose("--checkpoint", checkpoint, CHECKPOINTS, more="or step-N")
    if not from_run:
        raise UsageError(f"--checkpoint {checkpoint} names the checkpoint of a --from run that a stage starts from, "
                         "but there is no --from: give --from RUN too, or leave --checkpoint out")


def _note_fresh_weights(store: Any, spec: Any) -> None:
    """A ``--from`` stage whose parent kept no final checkpoint starts from fresh weights (lineage kind "fresh"):
    say so, for every algorithm, and why (the algorithm saves none, or what kept the parent from saving one)."""
    from rltool import registry
    from rltool.api import AlgoPlugin
    from rltool.runner import why_no_checkpoint
    from rltool.store import read

    names = {read.checkpoint_name(p) for p in read.artifacts(store, spec.parent_id, kind="checkpoint")["path"]}
    if "final" in names:
        return
    try:
        plugin = registry.get("algo", spec.algo).load()
    except Exception:  # noqa: BLE001 - resolving the run reports a broken plugin properly
        return
    if getattr(plugin, "load", AlgoPlugin.load) is AlgoPlugin.load:
        typer.echo(f"note: {spec.algo} saves no checkpoints, so this run repeats run {spec.parent_id}'s config from "
                   "scratch (a fresh stage), not from its learned state", err=True)  # fmt: skip
        return
    why = why_no_checkpoint(read.run(store, spec.parent_id))
    typer.echo(f"note: run {spec.parent_id} kept no final checkpoint: {why}; this run repeats its config from "
               "scratch (a fresh stage)", err=True)  # fmt: skip


def _count(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def run_summary(store: Any, run_id: int, wall: float) -> dict[str, Any]:
    from rltool.store import read

    row = read.run(store, run_id)
    eps = read.episodes(store, run_id)
    train = eps[eps["mode"] == "train"]
    out: dict[str, Any] = {
        "id": run_id, "name": row["name"] if isinstance(row["name"], str) else None,
        "env": row["env"], "algo": row["algo"], "seed": row["seed"],
        "status": row["status"], "n_episodes": int(row["n_episodes"]), "n_steps": int(row["n_steps"]),
        "wall_s": round(wall, 3),
    }  # fmt: skip
    budget = (row["config"] or {}).get("budget") or {}
    if budget.get("episodes") is not None or budget.get("steps") is not None:
        out["budget"] = {"episodes": budget.get("episodes"), "steps": budget.get("steps")}
    if budget.get("episodes") is not None and budget.get("steps") is not None:  # both: whichever runs out first
        out["stopped_by"] = ("steps" if out["n_steps"] >= budget["steps"] else "episodes"
                             if out["n_episodes"] >= budget["episodes"] else None)  # fmt: skip
    # The last 100 episodes of each agent (a multi-agent run's rows come sorted by agent, not by time).
    last = train.sort_values(["agent", "episode"]).groupby("agent", sort=True).tail(100)
    by_agent = last.groupby("agent", sort=True)["return"].mean()
    out["window"] = int(last.groupby("agent").size().max()) if len(last) else 0
    out["return_last"] = float(by_agent.mean()) if len(by_agent) else None  # mean over agents
    if len(by_agent) > 1:
        out["return_last_by_agent"] = {str(k): float(v) for k, v in by_agent.items()}
    out["td_std_last"] = float(last["td_std"].mean()) if len(last) and last["td_std"].notna().any() else None
    for mode in ("deterministic", "stochastic"):
        ev = eps[eps["mode"] == mode]
        if len(ev):
            by_agent = ev.groupby("agent", sort=True)["return"]
            several = by_agent.ngroups > 1  # a spread over different players' returns means nothing
            summary: dict[str, Any] = {"episodes": int(by_agent.size().max()),  # games, not agent rows
                                       "mean_return": float(by_agent.mean().mean()),
                                       "std_return": float(ev["return"].std(ddof=1)) if len(ev) > 1 and not several
                                       else None}
            if several:
                summary["mean_return_by_agent"] = {str(a): float(v) for a, v in by_agent.mean().items()}
            out[f"eval_{mode}"] = summary  # fmt: skip
    return out


def _files_a_new_store_makes(db: str | None) -> list[Path]:
    """The SQLite file (with its -wal/-shm and artifacts folder) that opening ``db`` will create, when it is not
    there yet; empty for an existing file or another backend."""
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    from rltool.store.db import default_url, normalise_url

    try:
        url = make_url(normalise_url(db or default_url()))
    except ArgumentError:
        return []
    path = url.database if url.get_backend_name() == "sqlite" else None
    if not path or path == ":memory:" or url.query or Path(path).exists():
        return []
    file = Path(path)
    return [file, file.with_name(file.name + "-wal"), file.with_name(file.name + "-shm")]


def _remove_new_store(store: Any, files: list[Path]) -> None:
    """Undo the creation of a database file whose first run was refused: the file, its -wal/-shm and its artifacts
    folder if still empty (a refused run leaves nothing behind, as a typo does)."""
    from rltool.store.db import close_store

    root = store.artifacts_root
    close_store(store)
    for f in files:
        with contextlib.suppress(OSError):
            f.unlink()
    with contextlib.suppress(OSError):
        root.rmdir()  # only when empty


def _time_column() -> Any:
    """Time left while a bar runs; once its run has ended (completed, interrupted, failed, or stopped by the other
    budget), the time it took, never a time left that will not come."""
    from rich.progress import TimeRemainingColumn
    from rich.text import Text

    class TimeColumn(TimeRemainingColumn):
        def render(self, task: Any) -> Text:
            if not task.fields.get("ended"):
                return super().render(task)
            elapsed = task.finished_time if task.finished else task.elapsed
            if elapsed is None:
                return Text("-:--:--", style="progress.elapsed")
            minutes, seconds = divmod(int(elapsed), 60)
            hours, minutes = divmod(minutes, 60)
            return Text(f"{hours:d}:{minutes:02d}:{seconds:02d}", style="progress.elapsed")

    from rich.table import Column

    return TimeColumn(elapsed_when_finished=True, table_column=Column(min_width=7, no_wrap=True))  # never cut


class _Progress:
    """Rich progress bar: episodes or steps, last return, TD std, time left (the time taken once done). Fits an
    80-column terminal: the bar takes what the text leaves."""

    def __init__(self, eval_total: int | None = None, eval_modes: set[str] | None = None) -> None:
        from rich.progress import BarColumn, Progress, TextColumn

        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(bar_width=None),
            TextColumn("{task.completed:.0f}/{task.total:.0f} {task.fields[unit]}"),
            TextColumn("return {task.fields[ret]} td_std {task.fields[td]}"),
            _time_column(),
            transient=False,
            refresh_per_second=5,
        )
        self.task: Any = None
        self.by_steps = False
        self.last = 0.0
        self.latest: Any = None
        self.eval_task: Any = None
        self.eval_mode = ""
        self.eval_done = 0
        self.eval_total = eval_total
        self.eval_modes = eval_modes or set()
        self.agent: str | None = None
        self.run_id: int | None = None

    def start(self, run_id: int, res: Any, *, algo: str) -> None:
        """Open the bar once the run row exists; say when SB3's whole rollouts will overrun a step budget."""
        b = res.budget
        self.run_id = run_id
        self.by_steps = b.episodes is None
        total = b.steps if self.by_steps else b.episodes
        rollout = res.algo_plugin.rollout_steps(res.algo_params)
        if self.by_steps and b.steps and rollout:
            total = -(-b.steps // rollout) * rollout  # whole rollouts
        for note in start_notes(res, algo=algo, eval_modes=self.eval_modes):  # plugin text ('[0, 1]'): no markup
            self.progress.console.print(f"note: {note}", soft_wrap=True, markup=False)
        self.progress.start()
        self.task = self.progress.add_task(
            f"run {run_id}", total=total, unit="steps" if self.by_steps else "eps", ret="-", td="-"
        )

    def episode(self, s: Any) -> None:
        """Advance on each finished episode (at most every 0.1 s; the last one is shown by :meth:`stop`). A
        multi-agent run shows one agent's return, the first one's, named in the bar."""
        if self.task is None:
            return
        if self.agent is None:
            self.agent = s.agent
        if s.agent != self.agent:
            return
        self.latest = s
        now = time.perf_counter()
        if s.mode == "train" and now - self.last < 0.1:
            return
        self.last = now
        self._show(s)

    def _show(self, s: Any) -> None:
        td = "-" if s.td.std is None else f"{s.td.std:.3g}"
        ret = f"{s.ret:.3g}" if s.agent in ("agent", "team") else f"{s.ret:.3g} ({s.agent})"
        if s.mode != "train":  # the final evaluation: its own bar, counted in games
            if self.eval_task is None or self.eval_mode != s.mode:
                self.eval_mode = s.mode
                self.eval_task = self.progress.add_task(
                    f"eval {s.mode}", total=self.eval_total, unit="games", ret="-", td="-"
                )
                self.eval_done = 0
            self.eval_done = max(self.eval_done, s.episode)
            self.progress.update(self.eval_task, completed=self.eval_done, ret=ret, td=td)
            return
        done = s.step if self.by_steps else s.episode
        task = self.progress.tasks[self.task]
        if task.total is not None and done > task.total:  # SB3 finishing its last rollout past the budget
            self.progress.update(self.task, total=done)
        self.progress.update(self.task, completed=done, ret=ret, td=td, description="train")

    def finish(self, store: Any, run_id: int) -> None:
        """Set the training bar to the run's final count (steps past the last finished episode included)."""
        from rltool.store import read

        if self.task is None:
            return
        if self.latest is not None:
            self._show(self.latest)
        row = read.run(store, run_id)
        done = int(row["n_steps"] if self.by_steps else row["n_episodes"])
        task = self.progress.tasks[self.task]
        self.progress.update(self.task, completed=done, total=max(done, task.total or 0), description="train",
                             ended=True)
        self.progress.stop_task(self.task)
        if self.eval_task is not None:  # an evaluation cut short by Ctrl-C
            self.progress.update(self.eval_task, ended=True)
            self.progress.stop_task(self.eval_task)
        self.latest = None

    def stop(self) -> None:
        """Show the last episode, then close the bar."""
        if self.task is not None:
            if self.latest is not None:
                self._show(self.latest)
            self.progress.stop()


def register(app: typer.Typer) -> None:
    """Add ``run`` to the app."""
    app.command("run", no_args_is_help=False)(run)
