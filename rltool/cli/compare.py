"""``rltool compare``: per-seed and per-group tables with IQM, bootstrap CIs and tests."""

from __future__ import annotations

import json
import math
from typing import Annotated, Any

import typer

from rltool.cli.common import DbOption, JsonOption, console, episode_modes, open_db, parse_sets, print_table


def wide_console() -> Any:
    """A rich console that never squeezes numbers: at least 160 columns when not on a terminal."""
    out = console()
    if not out.is_terminal:
        out.width = max(out.width, 160)
    return out


def fmt_number(value: Any, digits: int = 3) -> str:
    """A table cell: '-' for missing, small floats in significant digits, others with ``digits`` decimals."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float):
        if value != 0 and abs(value) < 10 ** (1 - digits):
            return f"{value:.{digits}g}"
        if abs(value) >= 1e9:  # 1e300 in fixed point is 301 digits
            return f"{value:.{digits + 1}g}"
        return f"{value:.{digits}f}"
    return str(value)


#: Help of the compare options ``export compare`` and ``export compare-pairs`` also take.
TARGET_HELP = "Score for the optimality gap."
POWER_HELP = "Difference in mean return to detect: seeds needed (Welch, 0.05, 0.8)."
ALIGN_HELP = "Align learning curves on 'episode' or 'step' (for the AUC)."
SEED_HELP = "Seed of every bootstrap."
ALIGNS = ("episode", "step")


def check_statistics_options(*, power: float | None = None, seed: int | None = None, align: str | None = None,
                             target: float | None = None) -> None:
    """Refuse a ``--power`` of 0 or less, a negative ``--seed``, an unknown ``--align`` or a ``--target`` that is not
    finite before any run is read."""
    from rltool.analysis.comparison import check_target
    from rltool.errors import UsageError, did_you_mean

    check_target(target)
    if power is not None and not power > 0:  # a difference of 0 or less needs no (or infinitely many) seeds
        raise UsageError(f"--power {power:g} must be > 0: the difference in mean return to detect")
    if seed is not None and seed < 0:
        raise UsageError(f"--seed {seed} must be >= 0 (the seed of the bootstrap resampling)")
    if align is not None and align not in ALIGNS:
        raise UsageError(f"unknown --align '{align}'; valid: {', '.join(ALIGNS)}{did_you_mean(align, ALIGNS)}")


def _seeds_cell(value: Any) -> str:
    """A count of seeds as a whole number (the group table holds it as a float column beside missing values)."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return str(int(value))


def compare(
    runs: Annotated[
        list[str] | None, typer.Argument(help="Run ids or names (default: all matching the filters).")
    ] = None,
    env: Annotated[str | None, typer.Option(help="Only runs of this env.")] = None,
    algo: Annotated[str | None, typer.Option(help="Only runs of this algo.")] = None,
    tag: Annotated[str | None, typer.Option(help="Only runs with this tag.")] = None,
    sweep: Annotated[str | None, typer.Option(help="Only runs of this sweep.")] = None,
    sets: Annotated[
        list[str] | None,
        typer.Option("--set", help="Only runs with this parameter value (KEY=VALUE, as in run)."),
    ] = None,
    by: Annotated[
        str, typer.Option(help="Group by algo, env, name, seed, sweep_id, status, grid (a --grid sweep's values) or "
                               "config.KEY / algo_params.KEY / env_params.KEY; several: algo,env.")
    ] = "algo",
    window: Annotated[
        int | None, typer.Option(help="Last K training episodes per seed (eval modes use all).  [default: 100]",
                                 show_default=False)
    ] = None,
    episodes: Annotated[
        str | None, typer.Option("--episodes", help="Training episodes FIRST-LAST per seed instead of the last "
                                                    "--window (e.g. 1001-1500: the 500 after a change).")
    ] = None,
    mode: Annotated[
        str, typer.Option(help="train | deterministic | stochastic | both (eval side by side).")
    ] = "train",
    target: Annotated[float | None, typer.Option(help=TARGET_HELP)] = None,
    power: Annotated[float | None, typer.Option(help=POWER_HELP)] = None,
    align: Annotated[str, typer.Option(help=ALIGN_HELP)] = "episode",
    seed: Annotated[int, typer.Option(help=SEED_HELP)] = 0,
    agent: Annotated[
        str | None, typer.Option(help="Only this agent's episodes (multi-agent runs; default: mean over agents).")
    ] = None,
    include_incomplete: Annotated[
        bool, typer.Option("--include-incomplete", help="Also count failed, interrupted, crashed and running runs.")
    ] = False,
    as_json: JsonOption = False,
    db: DbOption = None,
) -> None:
    """Compare runs grouped by algorithm or config: per-seed table, then per-group statistics.

    Per seed: mean, SD, median, p25 of the return over the window, mean length, success rate.
    Per group: mean of the seed means, SD across seeds (ddof=1), median, IQM (interquartile
    mean, scipy trim_mean 0.25) with a stratified bootstrap 95% CI (2000 resamples, fixed seed;
    Agarwal et al. 2021, "Deep RL at the edge of the statistical precipice"), optimality gap,
    normalised area under the aligned training curve.  Between groups: probability of
    improvement with its bootstrap CI, Welch's t-test and Mann-Whitney U (two-sided; Holm
    correction with more than two groups; over several envs these and the difference of means
    are taken within each env and balanced over them); --power gives the seeds needed for Welch's test at
    alpha 0.05 and power 0.8 (Colas et al. 2018, "How many random seeds?").

    Only completed runs count unless --include-incomplete; pairs of groups sharing no env are not
    tested, and notes name groups that pool several envs or configs.
    """
    from rltool.analysis.comparison import compare_from_store, scored_episodes

    window, episode_range = scored_episodes(window, episodes)
    check_statistics_options(power=power, seed=seed, align=align, target=target)
    modes = episode_modes(mode)
    result = compare_from_store(
        open_db(db, create=False),
        runs or [],
        env=env,
        algo=algo,
        tag=tag,
        sweep=sweep,
        sets=parse_sets(sets),
        by=by,
        window=window,
        modes=modes,
        target=target,
        power_diff=power,
        align=align,
        seed=seed,
        include_incomplete=include_incomplete,
        agent=agent,
        episode_range=episode_range,
    )
    if as_json:
        from rltool.analysis.tables import jsonable

        data = {k: (v.to_dict(orient="records") if hasattr(v, "to_dict") else v) for k, v in result.items()}
        typer.echo(json.dumps(jsonable(data), indent=2))
        return
    render(result)


def render(result: dict[str, Any]) -> None:
    """Print the seed, group and pair tables."""
    from rich.markup import escape
    from rich.table import Table

    out = wide_console()
    seeds, groups, pairs = result["seeds"], result["groups"], result["pairs"]
    scored = (f"training episodes {result['episodes'][0]}-{result['episodes'][1]}" if result.get("episodes")
              else f"the last {result['window']} training episodes")  # fmt: skip
    t = Table(title=f"per seed (return over {scored}, or all eval episodes)")
    cols = ("mode", "group", "run", "seed", "n", "mean", "std", "median", "p25", "mean length", "success")
    for c in cols:
        t.add_column(c, justify="left" if c in ("mode", "group") else "right", overflow="fold")
    for r in seeds.to_dict(orient="records"):
        t.add_row(
            escape(str(r["mode"])),
            escape(str(r["group"])),
            str(r["run_id"]),
            str(r["seed"]),
            str(r["n"]),
            fmt_number(r["mean"]),
            fmt_number(r["std"]),
            fmt_number(r["median"]),
            fmt_number(r["p25"]),
            fmt_number(r["mean_length"], 1),
            fmt_number(r["success_rate"], 2),
        )
    print_table(out, t)
    t = Table(title="per group (over seed means; SD ddof=1; IQM 95% CI: stratified bootstrap)")
    gcols = ["mode", "group", "seeds", "mean", "SD", "median", "IQM", "IQM 95% CI"]
    extra = [c for c in ("optimality_gap", "auc", "seeds_needed") if c in groups]
    names = {"optimality_gap": "opt. gap", "auc": "AUC (train curve)", "seeds_needed": "seeds (same SD)"}
    for c in gcols + [names[c] for c in extra]:
        t.add_column(c, justify="left" if c in ("mode", "group") else "right", overflow="fold")
    for r in groups.to_dict(orient="records"):
        cells = [
            escape(str(r["mode"])),
            escape(str(r["group"])),
            str(r["n_seeds"]),
            fmt_number(r["mean"]),
            fmt_number(r["sd"]),
            fmt_number(r["median"]),
            fmt_number(r["iqm"]),
            f"[{fmt_number(r['iqm_low'])}, {fmt_number(r['iqm_high'])}]",
        ]
        cells += [_seeds_cell(r[c]) if c == "seeds_needed" else fmt_number(r[c]) for c in extra]
        t.add_row(*cells)
    print_table(out, t)
    if not pairs.empty:
        t = Table(title="between groups (P(a > b): probability of improvement, 95% bootstrap CI)")
        holm = "welch_p_holm" in pairs
        pcols = ["mode", "a", "b", "mean a - b", "P(a > b)", "95% CI", "Welch t", "Welch p", "MWU U", "MWU p"]
        if holm:
            pcols += ["Welch p (Holm)", "MWU p (Holm)"]
        if "seeds_needed" in pairs:
            pcols.append("seeds needed")
        for c in pcols:
            t.add_column(c, justify="left" if c in ("mode", "a", "b") else "right", overflow="fold")
        for r in pairs.to_dict(orient="records"):
            cells = [
                escape(str(r["mode"])),
                escape(str(r["a"])),
                escape(str(r["b"])),
                fmt_number(r["diff"]),
                fmt_number(r["p_improve"]),
                f"[{fmt_number(r['p_improve_low'])}, {fmt_number(r['p_improve_high'])}]",
                fmt_number(r["welch_t"]),
                fmt_number(r["welch_p"], 4),
                fmt_number(r["mwu_u"], 1),
                fmt_number(r["mwu_p"], 4),
            ]
            if holm:
                cells += [fmt_number(r["welch_p_holm"], 4), fmt_number(r["mwu_p_holm"], 4)]
            if "seeds_needed" in r:
                cells.append(_seeds_cell(r["seeds_needed"]))
            t.add_row(*cells)
        print_table(out, t)
    for note in result.get("notes", []):
        out.print(f"[yellow]note[/]: {escape(note)}", highlight=False)
    out.print(f"curves: {result['alignment']}", highlight=False)
    out.print(f"method: {result['method']}; bootstrap seed {result['seed']}, {result['n_boot']} resamples")


def register(app: typer.Typer) -> None:
    """Add ``compare`` to the rltool app."""
    app.command("compare")(compare)
