"""``rltool analyze RUN``: change points scored against the env's true changes, switch and rule behaviour."""

from __future__ import annotations

import json
from typing import Annotated, Any

import typer

from rltool.cli.common import DbOption, JsonOption, open_db, print_table
from rltool.cli.compare import fmt_number, wide_console

#: ``--penalty`` and ``--detector-opt`` as analyze, ``export changes`` and ``plot curves`` read them.
PENALTY_HELP = ("Penalty per change (offline; default BIC-style on a robust noise estimate) or alarm threshold "
                "(online).")  # fmt: skip
DETECTOR_OPT_HELP = ("KEY=VALUE for another parameter of the detector (repeatable; e.g. min_size=10, drift=1, "
                     "lag=20; 'rltool plugins show DETECTOR' lists them).")  # fmt: skip


def detector_settings(
    detector: str, *, penalty: float | None = None, n_changes: int | None = None, detector_opt: list[str] | None = None
) -> dict[str, Any]:
    """The ``--detector-opt`` values checked against ``detector`` and typed; the detector is built once with them and
    ``--penalty``/``--n-changes``, so a bad value is one ``error:`` line before any run is read."""
    from rltool.analysis.changepoints import detector_options, make_detector, parse_detector_opts

    options = detector_options(detector, parse_detector_opts(detector_opt))
    make_detector(detector, penalty=penalty, n_changes=n_changes, options=options)
    return options


def analyze(
    run: Annotated[str, typer.Argument(help="Run id, name or 'latest'.")] = "latest",
    series: Annotated[
        str | None,
        typer.Option(help="Per-episode column(s) to segment, comma-separated for a joint series.  [default: td_std; "
                     "td_mean where no episode records td_std (one-step episodes)]", show_default=False),
    ] = None,
    detector: Annotated[
        str, typer.Option(help="pelt | pelt-l2 | binseg | kernel (offline), cusum | page-hinkley | bocpd (online).")
    ] = "pelt",
    penalty: Annotated[float | None, typer.Option(help=PENALTY_HELP)] = None,
    n_changes: Annotated[
        int | None, typer.Option(help="Exact number of changes (offline detectors), instead of --penalty.")
    ] = None,
    tolerance: Annotated[
        int, typer.Option(help="Episodes after a true change in which a detection counts.")
    ] = 50,
    detector_opt: Annotated[list[str] | None, typer.Option("--detector-opt", help=DETECTOR_OPT_HELP)] = None,
    as_json: JsonOption = False,
    db: DbOption = None,
) -> None:
    """Report one run per agent and mode: trends, detected vs true changes, learning switch, rules.

    Offline detectors segment the whole series (long series are averaged into at most 2000 bins
    first) and may place a change a few episodes early; online detectors report the episode at
    which they signal, so the delay is a true detection delay.  Precision, recall and F1 match
    detections one-to-one to the env's change events within the tolerance window.
    """
    from rltool.analysis.report import parse_series, run_report
    from rltool.analysis.tables import jsonable

    if series is not None:
        parse_series(series)
    options = detector_settings(detector, penalty=penalty, n_changes=n_changes, detector_opt=detector_opt)
    report = run_report(
        open_db(db, create=False),
        run,
        series=series,
        detector=detector,
        penalty=penalty,
        n_changes=n_changes,
        tolerance=tolerance,
        detector_opts=options,
    )
    if as_json:
        typer.echo(json.dumps(jsonable(report), indent=2))
        return
    render(report)


def render(report: dict[str, Any]) -> None:
    """Print the report with rich: one block per (agent, mode)."""
    from rich.table import Table

    out = wide_console()
    r = report["run"]
    out.print(
        f"[bold]run {r['id']}[/] {r.get('name') or ''}  {r['env']} · {r['algo']} · seed {r['seed']} · "
        f"{r['status']}" + (f" · {report['switch_events']} switch events" if report["switch_events"] else "")
    )
    if not report["sections"]:
        out.print("no episodes stored for this run")
        return
    for sec in report["sections"]:
        first, last = sec["episodes"]
        n = sec["n_episodes"]
        out.rule(f"{sec['agent']} · {sec['mode']} · {n} episode{'' if n == 1 else 's'} ({first}–{last})")
        trends = Table(show_header=True, box=None, pad_edge=False)
        for c in ("series", "trend", "first 10%", "last 10%"):
            trends.add_column(c, justify="right" if "%" in c else "left", overflow="fold")
        for name, t in sec["trends"].items():
            if t["spark"]:
                label = f"{name} ({rolling(t['window'], n)})" if "window" in t else name
                trends.add_row(label, t["spark"], fmt_number(t["first"]), fmt_number(t["last"]))
        print_table(out, trends)
        _render_changes(out, sec["changes"])
        if "switch" in sec:
            _render_switch(out, sec["switch"])
        if "rules" in sec:
            _render_rules(out, sec["rules"])


def rolling(window: int, n: int) -> str:
    """What a rolling rate's window is: ``rolling 100``, or ``rolling over all 40`` for a section no longer."""
    return f"rolling over all {n}" if window >= n else f"rolling {window}"


def _render_changes(out: Any, ch: dict[str, Any]) -> None:
    from rich.markup import escape
    from rich.table import Table

    kind = "online: episode of the signal" if ch["online"] else "offline"
    res = f", resolution {ch['resolution']} episodes" if ch["resolution"] > 1 else ""
    if ch.get("n_changes") is not None:
        setting = f"n_changes {ch['n_changes']}"
    else:
        setting = f"{'threshold' if ch['online'] else 'penalty'} {fmt_number(ch['penalty'], 2)}"
    opts = "".join(f"; {k}={v}" for k, v in (ch.get("detector_opts") or {}).items())
    out.print(
        f"\n[bold]changes[/] in {'+'.join(ch['series'])} by {ch['detector']} ({kind}; "
        f"{setting}{opts}{res}; {ch['n_used']} episodes with data)",
        highlight=False,
    )
    if 0 < ch["n_used"] < 10:
        out.print("  too few episodes with this series to segment")
    elif ch["n_used"]:  # none: a note says the series is not recorded
        out.print(f"  detected: {', '.join(map(str, ch['detected'])) or 'none'}")
    left = any(str(n).startswith("true change") for n in ch.get("notes", []))
    none = "none scored (left out: see the note)" if left else "no change events stored"
    out.print(f"  true:     {', '.join(map(str, ch['true'])) or none}")
    for note in ch.get("notes", []):
        out.print(f"  [yellow]note[/]: {escape(note)}", highlight=False)
    score = ch["score"]
    if score is None:
        return
    table = Table(box=None, pad_edge=False)
    for c in ("true change", "detected", "delay"):
        table.add_column(c, justify="right", overflow="fold")
    for m in score["matches"]:
        table.add_row(str(m["true"]), fmt_number(m["detected"]), fmt_number(m["delay"]))
    print_table(out, table)
    out.print(
        f"  precision {fmt_number(score['precision'])}  recall {fmt_number(score['recall'])}  "
        f"F1 {fmt_number(score['f1'])}  "
        f"mean delay {fmt_number(score['mean_delay'], 1)} episodes  (tolerance {score['tolerance']}"
        f"{', early ' + str(score['early']) if score['early'] else ''})"
    )
    if score.get("set_aside"):
        aside = score["set_aside"]
        out.print(f"  not scored: detection{'s' if len(aside) > 1 else ''} {', '.join(map(str, aside))}, at a true "
                  "change left out (see the note)")  # fmt: skip


def _render_switch(out: Any, sw: dict[str, Any]) -> None:
    from rich.table import Table

    if sw["learning_episodes"] in (0, sw["episodes"]):
        # Learning the same in every episode (never switched, or no switch): false-alarm counts would mislead,
        # but how success fared after each change is still a result.
        state = "off" if sw["learning_episodes"] == 0 else "on"
        why = "" if state == "off" else " (never switched off: no alarms to count)"
        out.print(f"\n[bold]learning[/] {state} in all {sw['episodes']} episodes{why}")
    else:
        out.print(
            f"\n[bold]learning switch[/] {sw['learning_spark']}  {sw['learning_episodes']} learning episodes; "
            f"{sw['false_alarms']} in stationary stretches (false alarms) of {sw['stationary_episodes']}; "
            f"{sw['learning_before_first_change']} before the first change"
        )
    if not sw["changes"]:
        return
    table = Table(box=None, pad_edge=False)
    # Learning on throughout has no late learning to count (None): the false-alarm column is left out.
    late = sw.get("false_alarms") is not None
    cols = (
        "change",
        "until",
        "first learning after",
        "learning episodes",
        "success before",
        "min success",
        "recovered after",
        *(("late learning",) if late else ()),
    )
    for c in cols:
        table.add_column(c, justify="right", overflow="fold")
    for c in sw["changes"]:
        table.add_row(
            str(c["change"]),
            str(c["until"]),
            "never" if c["first_learning_delay"] is None else str(c["first_learning_delay"]),
            fmt_number(c.get("learning_episodes")),
            fmt_number(c.get("pre_success"), 2),
            fmt_number(c.get("min_success"), 2),
            fmt_number(c.get("recovery_episodes")),
            *((fmt_number(c.get("late_learning")),) if late else ()),
        )
    print_table(out, table)


def _render_rules(out: Any, rules: dict[str, Any]) -> None:
    from rich.table import Table

    top = ", ".join(f"{r['rule']} ({r['n_fired']})" for r in rules["top"])
    out.print(f"\n[bold]rules[/] fired most (steps): {top}")
    for around in rules["around_changes"]:
        if not around["shifts"]:
            continue
        out.print(
            f"rules changing most around episode {around['change']} "
            f"(firing steps per episode, episodes {_span(around['before'], around['n_before'])} vs "
            f"{_span(around['after'], around['n_after'])}):"
        )
        table = Table(box=None, pad_edge=False)
        for c in ("rule", "before", "after", "change"):
            table.add_column(c, justify="right", overflow="fold")
        for s in around["shifts"]:
            table.add_row(s["rule"], fmt_number(s["before"], 2), fmt_number(s["after"], 2), f"{s['delta']:+.2f}")
        print_table(out, table)


def _span(first_last: list[int], n: int) -> str:
    """``1–30``: the episodes a side of a rule shift used, with their count when some are missing."""
    first, last = first_last
    return f"{first}–{last}" + (f" ({n} played)" if n != last - first + 1 else "")


def register(app: typer.Typer) -> None:
    """Add ``analyze`` to the rltool app."""
    app.command("analyze")(analyze)
