"""``rltool run ... --seeds 0-4 [--grid KEY=V1,V2] [--jobs N]``: one run per seed (and grid combination), as one
sweep, in separate processes.

Each seed runs in a child process (``python -m rltool.cli.sweep``, the spec on stdin, its summary as JSON on
stdout), so ``--jobs`` runs side by side on as many cores and one seed's crash leaves the others alone.
Ctrl-C (or SIGTERM) is passed on to the running seeds, which store what they have and end ``interrupted``;
seeds not started yet are not started. The seeds die with the sweep: should it be killed outright, each gets a
notice (``PR_SET_PDEATHSIG`` on Linux, elsewhere a watch on the parent's pid) and stops as on one Ctrl-C.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable
from concurrent.futures import Future, ThreadPoolExecutor, as_completed
from typing import Any

from rltool.errors import UsageError

EXIT_INTERRUPTED = 130
#: How a stopped seed ends: its run's Ctrl-C exit code, or killed by SIGINT while it was still starting.
STOPPED = (EXIT_INTERRUPTED, -signal.SIGINT)
#: The signal a seed gets when its sweep dies. Not SIGTERM: Linux sends ``PR_SET_PDEATHSIG``'s signal when the
#: *thread* that started the seed exits, and again each time the seed passes on to another of the dying sweep's
#: threads, so one ``kill -9`` of the sweep can deliver it two or three times, spread out enough for the seed to
#: handle each. SIGTERM's second arrival would count as a second Ctrl-C and stop the run at once, in the middle of
#: its final checkpoint. A signal of its own only ever asks the run to stop (``runner.execute``'s ``stop_notice``),
#: however often it comes, while SIGINT and SIGTERM keep their meaning (a second one still stops at once).
PARENT_GONE = signal.SIGUSR1


def parse_seeds(text: str) -> list[int]:
    """``0-4``, ``1,3,7`` or ``0-2,10`` → the seeds in order, each once; anything else is a usage error."""
    from rltool.runner import MAX_SEED

    seeds: list[int] = []
    again: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        lo, dash, hi = part.partition("-")
        try:
            first, last = int(lo), int(hi) if dash else int(lo)
        except ValueError:
            raise UsageError(f"--seeds {text!r}: give seeds as 0-4, 1,3,7 or 0-2,10") from None
        if first > last:
            raise UsageError(f"--seeds {text!r}: range {part} runs backwards")
        if first < 0 or last > MAX_SEED:
            raise UsageError(f"--seeds {text!r}: seeds must lie in [0, {MAX_SEED}]")
        if last - first >= 10_000:
            raise UsageError(f"--seeds {text!r}: more than 10,000 seeds in {part}")
        new = range(first, last + 1)
        taken = set(seeds)
        again += [s for s in new if s in taken and s not in again]
        seeds += [s for s in new if s not in taken]
    if again:
        _note(f"--seeds {text!r} gives {_seed_list(again)} more than once; each seed runs once")
    return seeds


def _seed_list(seeds: list[int]) -> str:
    """``seed 1`` or ``seeds 1, 3``: the first ten, then how many in all."""
    shown = ", ".join(map(str, seeds[:10])) + (f", … ({len(seeds)} in all)" if len(seeds) > 10 else "")
    return f"seed{'s' if len(seeds) > 1 else ''} {shown}"


def _note(text: str) -> None:
    """A note on stderr (also with --quiet and --json: stdout stays the sweep's table or JSON)."""
    print(f"note: {text}", file=sys.stderr, flush=True)


def parse_grid(items: list[str]) -> list[tuple[str, list[str]]]:
    """``KEY=V1,V2`` items → (key, values) in the order given; the values are typed later, like ``--set``'s."""
    grid: list[tuple[str, list[str]]] = []
    for item in items:
        key, eq, values = item.partition("=")
        key = key.strip()
        vals = [v.strip() for v in split_top(values)]
        if not eq or not key or not all(vals):
            raise UsageError(f"--grid {item!r}: give KEY=V1,V2,... (values without commas)")
        if key in (k for k, _ in grid):
            raise UsageError(f"--grid {key} is given twice; list all its values in one --grid {key}=V1,V2")
        again = list(dict.fromkeys(v for i, v in enumerate(vals) if v in vals[:i]))
        if again:
            _note(f"--grid {item!r} gives {key}={', '.join(again)} more than once; each value runs once")
        grid.append((key, list(dict.fromkeys(vals))))
    return grid


def split_top(text: str) -> list[str]:
    """``text`` cut at its top-level commas only: one inside ``[]``, ``{}``, ``()`` or quotes belongs to its value,
    so that JSON values (``{"net_arch":[64,64]}``) and tuples (``[4,"step"]``) can be grid values."""
    parts: list[str] = []
    depth, quote, start, escaped = 0, "", 0, False
    for i, c in enumerate(text):
        if quote:
            escaped, quote = (not escaped and c == "\\"), ("" if c == quote and not escaped else quote)
        elif c in "\"'":
            quote = c
        elif c in "[{(":
            depth += 1
        elif c in "]})":
            depth = max(depth - 1, 0)
        elif c == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    return [*parts, text[start:]]


def default_sweep_id(env: str, algo: str) -> str:
    """``ENV-ALGO-YYYYmmdd-HHMMSS-xxxx``: the start time in UTC, as every stored time is, and four random hex
    digits, so that two sweeps started in the same second (a script's ``&``) get ids of their own."""
    import datetime
    import secrets

    now = datetime.datetime.now(datetime.UTC)
    return f"{env}-{algo}-{now:%Y%m%d-%H%M%S}-{secrets.token_hex(2)}"


@dataclasses.dataclass(frozen=True)
class Job:
    """One run of a sweep: a seed and the grid values it takes."""

    seed: int
    values: tuple[tuple[str, str], ...] = ()

    def spec(self, spec: Any) -> Any:
        """The sweep's spec for this job: its seed, its grid values as overrides, ``NAME[-KEY=V...]-sSEED``."""
        label = "".join(f"-{k}={v}" for k, v in self.values)
        return dataclasses.replace(spec, seed=self.seed, overrides={**spec.overrides, **dict(self.values)},
                                   name=f"{spec.name}{label}-s{self.seed}" if spec.name else None,
                                   tags=list(spec.tags))  # fmt: skip


def jobs_of(seeds: list[int], grid: list[tuple[str, list[str]]]) -> list[Job]:
    """Every combination of the grid's values (first key outermost), each with every seed."""
    import itertools

    combos = itertools.product(*[[(k, v) for v in vals] for k, vals in grid]) if grid else [()]
    return [Job(seed, tuple(combo)) for combo in combos for seed in seeds]


def check_jobs(spec: Any, seeds: list[int], grid: list[tuple[str, list[str]]], set_keys: Iterable[str],
               check: Callable[[Any], Any]) -> None:
    """Check each grid combination's spec with ``check`` (``runner.resolve`` before the database exists,
    ``runner.prepare`` with it): bad input is one line before any seed starts; combinations that type to the same
    parameters, and a grid key also given with --set, are refused."""
    seen: dict[str, Job] = {}
    for job in dict.fromkeys(Job(seeds[0], j.values) for j in jobs_of(seeds, grid)):
        res = check(job.spec(spec))
        same = json.dumps([res.env_params.to_dict(), res.algo_params.to_dict()], sort_keys=True, default=str)
        if same in seen:
            a, b = (", ".join(f"{k}={v}" for k, v in j.values) for j in (seen[same], job))
            raise UsageError(f"--grid: {a} and {b} are the same parameters once typed; list each value once")
        seen[same] = job
        _refuse_set_and_grid(res, spec, job.values, set_keys)  # once typed: --set algo.x meets --grid x


def run_sweep(store: Any, spec: Any, seeds: list[int], *, jobs: int, quiet: bool, as_json: bool,
              grid: list[tuple[str, list[str]]] | None = None, set_keys: Iterable[str] = (),
              checked: bool = False) -> int:  # fmt: skip
    """Run ``spec`` once per seed and grid combination (``jobs`` at a time); print a line per finished run and a
    table; the exit code is 0 when every run completed, 130 after Ctrl-C, 1 when one failed. ``set_keys``: the
    keys given with ``--set``, which a grid key may not repeat (a config file's values are defaults it overrides).
    ``checked``: :func:`check_jobs` with ``runner.prepare`` was just made on this store (it is not made again)."""
    from rltool import runner
    from rltool.cli.common import console

    if jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {jobs}")
    grid = grid or []
    work = jobs_of(seeds, grid)
    if not spec.sweep_id:
        spec.sweep_id = default_sweep_id(spec.env, spec.algo)
    if not checked:
        check_jobs(spec, seeds, grid, set_keys, lambda s: runner.prepare(store, s))
    out = console()
    live: dict[Job, subprocess.Popen] = {}
    told: set[Job] = set()  # the seeds the sweep has passed a stop on to
    lock = threading.Lock()  # a seed being started and a stop being passed on: each running seed gets one SIGINT
    stopping = threading.Event()
    results: dict[Job, dict[str, Any]] = {}

    def one(job: Job) -> dict[str, Any]:
        results[job] = res = attempt(job)
        return res

    def attempt(job: Job) -> dict[str, Any]:
        base = {"seed": job.seed, **dict(job.values)}
        if stopping.is_set():
            return {**base, "status": "not started"}
        payload = json.dumps({"db": store.url, "spec": dataclasses.asdict(job.spec(spec)), "grid": dict(job.values),
                              "parent": os.getpid()})  # fmt: skip
        # Its own session: a Ctrl-C at the terminal reaches the sweep only, which passes on what it decides (one
        # stop per seed; a seed then saves its final checkpoint whatever comes next).
        try:
            proc = subprocess.Popen([sys.executable, "-m", "rltool.cli.sweep"], stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                    start_new_session=True)  # fmt: skip
        except OSError as exc:
            return {**base, "status": "failed to start", "error": str(exc), "code": 1}
        with lock:
            live[job] = proc
            late = stopping.is_set()  # the stop came while this one was being started
            if late:
                told.add(job)
        if late:
            proc.send_signal(signal.SIGINT)
        try:
            stdout, stderr = proc.communicate(payload)
        finally:
            live.pop(job, None)
        summary, run_id = _read_child(stdout)
        error = (stderr.strip().splitlines() or [f"exit code {proc.returncode}"])[-1]
        if summary is None and run_id is not None:  # killed before it could say how it ended: ask the store
            from rltool.cli.run import run_summary

            summary = {k: v for k, v in run_summary(store, run_id, 0.0).items() if k != "wall_s"}
        if summary is None and (job in told or proc.returncode in STOPPED):
            # Stopped before its run existed: still importing (a KeyboardInterrupt traceback, exit 1 when it
            # came during the interpreter's own start) or not yet past the checks. Nothing ran, nothing failed.
            return {**base, "status": "not started", "code": EXIT_INTERRUPTED}
        if summary is None:
            return {**base, "status": "failed to start", "error": error, "code": proc.returncode}
        summary = {**summary, **base, "code": proc.returncode}
        if proc.returncode != 0 and proc.returncode not in STOPPED and stderr.strip():
            summary["error"] = error
        notes = [ln[len("note: "):] for ln in stderr.splitlines() if ln.startswith("note: ")]
        return {**summary, "notes": notes} if notes else summary

    def stop() -> None:
        with lock:
            stopping.set()
            running = list(live.items())
            told.update(job for job, _ in running)
        for _, proc in running:
            proc.send_signal(signal.SIGINT)

    def interrupted() -> None:
        while True:
            try:
                if not stopping.is_set() and bar:
                    bar.console.print("stopping: the running seeds store what they have; no new seed starts")
                stop()
                return
            except KeyboardInterrupt:  # another one, at once: passed on again (each seed still saves its checkpoint)
                continue

    held = held_note(store, spec)
    if held and held[0]:  # runs of another env or algo: said also with --quiet and --json
        _note(held[1])
    if not quiet and not as_json:
        from rich.markup import escape

        if held and not held[0]:
            out.print(f"note: {held[1]}", soft_wrap=True, markup=False)
        what = f"{len(seeds)} seed{'s' if len(seeds) != 1 else ''}"
        if grid:
            what = " × ".join([f"{len(v)} {k}" for k, v in grid] + [what]) + f" = {len(work)} runs"
        out.print(f"sweep [bold]{escape(spec.sweep_id)}[/]: {escape(what)} of {escape(spec.env)} × "
                  f"{escape(spec.algo)}, "
                  f"{min(jobs, len(work))} at a time", soft_wrap=True)  # fmt: skip
    in_main = threading.current_thread() is threading.main_thread()
    bar = None if quiet or as_json else _bar(out)
    task = bar.add_task("runs", total=len(work)) if bar else None
    # SIGTERM as Ctrl-C: either one, wherever it lands from here on, stops the seeds (below).
    previous = signal.signal(signal.SIGTERM, signal.default_int_handler) if in_main else None
    # ... and SIGINT even where the shell started the sweep with it ignored (a background job of a script), as a
    # single run honours it.
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler) if in_main else None
    pool: ThreadPoolExecutor | None = None
    futures: dict[Future, Job] = {}
    shown: set[Future] = set()
    try:
        while True:
            # A Ctrl-C anywhere in here (while the bar starts, between two submits, while waiting) stops the
            # running seeds and lets no queued one start; the seeds that were running are then waited for.
            try:
                if pool is None:
                    pool = ThreadPoolExecutor(max_workers=jobs)
                    if bar:
                        bar.start()
                    for job in work:
                        futures[pool.submit(one, job)] = job
                    _hold()
                for fut in as_completed([f for f in futures if f not in shown]):
                    shown.add(fut)
                    res = fut.result()
                    for note in res.get("notes", []):  # the seed's own notes (what a --from stage goes on from, ...)
                        print(f"note: seed {res['seed']}: {note}", file=sys.stderr)
                    if bar and res["status"] != "not started":
                        bar.console.print(_line(res, [k for k, _ in grid]), soft_wrap=True, markup=False)
                        bar.advance(task)
                break
            except KeyboardInterrupt:
                interrupted()
    finally:
        while pool is not None:
            try:
                pool.shutdown(wait=True, cancel_futures=True)  # a seed still queued never starts
                break
            except KeyboardInterrupt:
                interrupted()
        if bar:
            bar.stop()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if previous_int is not None:
            signal.signal(signal.SIGINT, previous_int)
    ordered = [results.get(job) or {"seed": job.seed, **dict(job.values), "status": "not started"} for job in work]
    if as_json:
        from rltool.analysis.tables import jsonable

        print(json.dumps(jsonable({"sweep": spec.sweep_id, "runs": ordered}), indent=2, default=str, allow_nan=False))
    elif not quiet:
        _table(out, spec.sweep_id, ordered, [k for k, _ in grid])
    if stopping.is_set() or any(r.get("code") in STOPPED for r in ordered):
        return EXIT_INTERRUPTED
    return 0 if all(r.get("status") == "completed" for r in ordered) else 1


def held_note(store: Any, spec: Any, *, single: bool = False) -> tuple[bool, str] | None:
    """What the sweep already holds, when it holds runs: (whether some are of another env or algo, the note);
    ``single``: said of one run joining it (``rltool run --sweep ID`` without --seeds or --grid)."""
    from rltool.store import read

    held = read.runs(store, sweep=spec.sweep_id)
    if held.empty:
        return None
    n = len(held)
    pairs = list(dict.fromkeys(zip(held["env"], held["algo"], strict=True)))
    mixed = any(pair != (spec.env, spec.algo) for pair in pairs)
    runs = f"{n} run{'s' if n > 1 else ''}"
    these, it = ("this", "it") if single else ("these", "these")
    if not mixed:
        return False, (f"sweep {spec.sweep_id} already holds {runs}; {'this run joins' if single else 'these join'} "
                       "them (compare --sweep takes all)")
    what = (f"{runs} of {pairs[0][0]} × {pairs[0][1]}" if len(pairs) == 1 else f"{runs} (" + "; ".join(
        f"{sum((held['env'] == e) & (held['algo'] == a))} of {e} × {a}" for e, a in pairs) + ")")  # fmt: skip
    return True, (f"sweep {spec.sweep_id} already holds {what}; {these} {spec.env} × {spec.algo} "
                  f"run{'' if single else 's'} join{'s' if single else ''} them, and compare --sweep takes all "
                  f"(--sweep ID gives {it} a sweep of {'its' if single else 'their'} own)")


def _refuse_set_and_grid(res: Any, spec: Any, values: tuple[tuple[str, str], ...], set_keys: Iterable[str]) -> None:
    """A parameter given by ``--set`` and by ``--grid`` is refused: the grid's values would silently replace it.
    Keys are compared once routed to the env or the algo, so ``--set algo.alpha`` meets ``--grid alpha``."""
    from rltool.runner import split_overrides

    def param(key: str) -> tuple[str, ...]:
        env, algo = split_overrides({key: None}, res.env_plugin.Params, res.algo_plugin.Params, spec.env, spec.algo)
        return ("env", *env) if env else ("algo", *algo)

    given = {param(key): key for key in set_keys}
    for key, _ in values:
        other = given.get(param(key))
        if other == key:
            raise UsageError(f"{key} is set by both --set and --grid; give it in one of them")
        if other is not None:
            raise UsageError(f"--set {other} and --grid {key} set the same parameter; give it in one of them")


def _hold() -> None:
    """For tests (``_RLTOOL_SWEEP_HOLD_S``): wait between starting the seeds and watching them, where a Ctrl-C
    once went unnoticed and every queued seed ran to its end."""
    hold = os.environ.get("_RLTOOL_SWEEP_HOLD_S")
    if hold:
        print("sweep: holding", file=sys.stderr, flush=True)
        time.sleep(float(hold))


def _read_child(stdout: str) -> tuple[dict[str, Any] | None, int | None]:
    """The child's summary (its last line, once the run ended) and the run id it announced when it started."""
    summary, run_id = None, None
    for line in stdout.splitlines():
        try:
            data = json.loads(line)
        except ValueError:  # a plugin's own print
            continue
        if isinstance(data, dict) and "started" in data:
            run_id = int(data["started"])
        elif isinstance(data, dict) and "status" in data:
            summary = data
    return summary, run_id


def _bar(out: Any) -> Any:
    """Seeds done of all, with the time the sweep has taken."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=out, transient=True)  # fmt: skip


def _line(res: dict[str, Any], keys: list[str]) -> str:
    who = ", ".join([f"{k}={res[k]}" for k in keys] + [f"seed {res['seed']}"])
    if "id" not in res:
        return f"{who}: {res['status']}: {res.get('error', '')}"
    text = f"{who}: run {res['id']} {res['status']}, {res['n_episodes']} episodes"
    if res.get("return_last") is not None:
        label = f"mean return (last {res['window']})" if res["window"] > 1 else "return"
        text += f", {label} {_returns(res)}"
    return text + (f": {res['error']}" if res.get("error") else "")


def _returns(res: dict[str, Any]) -> str:
    """The run's mean return over its last episodes: one per agent where there are several, as run prints it."""
    per_agent = res.get("return_last_by_agent")
    if per_agent:
        return ", ".join(f"{agent} {value:.3f}" for agent, value in per_agent.items())
    return f"{res['return_last']:.3f}"


def _table(out: Any, sweep: str, rows: list[dict[str, Any]], keys: list[str]) -> None:
    from rich.markup import escape
    from rich.table import Table

    from rltool.cli.common import print_table

    table = Table(title=f"sweep {escape(sweep)}")
    windows = sorted({int(r["window"]) for r in rows if r.get("return_last") is not None and r.get("window")})
    ret_col = ("return" if windows in ([], [1]) else f"return (last {windows[0]})" if len(windows) == 1
               else f"return (last ≤ {windows[-1]})")  # the runs' own windows, as their lines say
    for col in [*keys, "seed", "run", "status", "episodes", "steps", ret_col, "wall s"]:
        table.add_column(col, justify="left" if col == "status" or col in keys else "right")
    for r in rows:
        ret = _returns(r) if r.get("return_last") is not None else "-"
        table.add_row(*[escape(str(r[k])) for k in keys], str(r["seed"]), str(r.get("id", "-")), r["status"],
                      str(r.get("n_episodes", "-")), str(r.get("n_steps", "-")), escape(ret),
                      f"{r['wall_s']:.1f}" if "wall_s" in r else "-")  # fmt: skip
    print_table(out, table)
    done = [r for r in rows if r.get("status") == "completed"]
    if len(done) > 1:
        group = " --by grid" if keys else ""
        out.print(f"compare them: rltool compare --sweep {sweep}{group}", soft_wrap=True, markup=False)


def _announce(started: list[int], run_id: int) -> None:
    """Say the run id at once: should this process be killed, the sweep still finds its run."""
    started.append(run_id)
    _say(json.dumps({"started": run_id}))


def _say(text: str, stream: Any = None) -> None:
    """Print a line for the sweep; once the sweep is gone (a broken pipe) the line is dropped, not the run."""
    try:
        print(text, file=stream or sys.stdout, flush=True)
    except OSError:
        _output_to_devnull()


def _output_to_devnull() -> None:
    """Point stdout and stderr at the null device: nobody reads them any more, and a write must not fail."""
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, 1)
    os.dup2(null, 2)
    os.close(null)


def _signal_on_parent_death() -> bool:
    """Ask Linux to send this process :data:`PARENT_GONE` when the sweep that started it dies
    (``PR_SET_PDEATHSIG``); False where that is not available."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(1, PARENT_GONE, 0, 0, 0) == 0  # 1: PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return False


def _watch_parent(parent: int, *, stop_self: bool) -> None:
    """Once the sweep is gone (this process's parent pid changes): send the output to the null device, and
    without ``PR_SET_PDEATHSIG`` stop the run as a Ctrl-C would (it then ends interrupted, episodes kept)."""

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.25)
        _output_to_devnull()
        if stop_self:
            os.kill(os.getpid(), PARENT_GONE)

    threading.Thread(target=watch, name="rltool-sweep-parent", daemon=True).start()


def _gone_while_starting(signum: int, frame: Any) -> None:
    """The sweep died while this seed's run had not started (or had ended): stop as a Ctrl-C would (nothing to
    save); the notice's repeats are ignored, so that they cannot cut short what the first one unwinds."""
    signal.signal(PARENT_GONE, signal.SIG_IGN)
    raise KeyboardInterrupt


def _child() -> int:
    """One seed of a sweep: the spec on stdin; the run's summary as JSON on stdout (once its row exists, however
    it ended), an error as one line on stderr; the exit code of ``rltool run``. It ends with the sweep."""
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # as Ctrl-C: store what is buffered, end interrupted
    signal.signal(PARENT_GONE, _gone_while_starting)  # while the run goes on, execute's stop_notice
    told = _signal_on_parent_death()
    try:
        from rltool.cli.common import MODES
        from rltool.cli.run import _notes_printed, run_summary, start_notes
        from rltool.errors import RltoolError
        from rltool.runner import RunSpec, execute
        from rltool.store.db import open_store

        job = json.loads(sys.stdin.read())
    except ValueError:  # no spec: the sweep died before sending it
        return EXIT_INTERRUPTED
    parent = job.get("parent", os.getppid())
    if os.getppid() != parent:  # the sweep died before PR_SET_PDEATHSIG was in place
        return EXIT_INTERRUPTED
    _watch_parent(parent, stop_self=not told)
    started: list[int] = []
    t0 = time.perf_counter()
    store = None
    try:
        store = open_store(job["db"])
        grid = {"grid": job["grid"]} if job.get("grid") else None  # the values as given: `compare --by grid`
        spec = RunSpec(**job["spec"])
        modes = set(MODES.get(spec.eval_mode, (spec.eval_mode,))) if spec.eval_episodes else set()

        def on_start(run_id: int, res: Any) -> None:  # the notes a single run prints, as "note: ..." lines
            for note in start_notes(res, algo=spec.algo, eval_modes=modes):
                _say(f"note: {note}", sys.stderr)
            _announce(started, run_id)

        with _notes_printed():  # ctx.note: what a --from stage goes on from, ...
            execute(store, spec, on_start=on_start, extra_config=grid, stop_notice=PARENT_GONE)
        code = 0
    except RltoolError as exc:
        _say(f"error: {exc}", sys.stderr)
        code = exc.exit_code
    except KeyboardInterrupt:  # before the run's own handler was in place
        code = EXIT_INTERRUPTED
    if started and store is not None:
        _say(json.dumps(run_summary(store, started[0], time.perf_counter() - t0), default=str))
    return code


if __name__ == "__main__":
    try:
        sys.exit(_child())
    except KeyboardInterrupt:  # stopped while still starting (importing): no run, no traceback
        sys.exit(EXIT_INTERRUPTED)
