"""``rltool run ... --seeds 0-4 [--jobs N]``: one run per seed, as one sweep, in separate processes.

Each seed runs in a child process (``python -m rltool.cli.sweep``, the spec on stdin, its summary as JSON on
stdout), so ``--jobs`` runs side by side on as many cores and one seed's crash leaves the others alone.
Ctrl-C (or SIGTERM) is passed on to the running seeds, which store what they have and end ``interrupted``;
seeds not started yet are not started.
"""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from typing import Any

from rltool.errors import UsageError

EXIT_INTERRUPTED = 130


def parse_seeds(text: str) -> list[int]:
    """``0-4``, ``1,3,7`` or ``0-2,10`` → the seeds in order, each once; anything else is a usage error."""
    from rltool.runner import MAX_SEED

    seeds: list[int] = []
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
        seeds += [s for s in range(first, last + 1) if s not in seeds]
    return seeds


def seed_spec(spec: Any, seed: int) -> Any:
    """The spec of one seed of a sweep: its seed, and ``NAME-sSEED`` when the sweep is named."""
    return dataclasses.replace(spec, seed=seed, name=f"{spec.name}-s{seed}" if spec.name else None,
                               tags=list(spec.tags))  # fmt: skip


def run_seeds(store: Any, spec: Any, seeds: list[int], *, jobs: int, quiet: bool, as_json: bool) -> int:
    """Run ``spec`` once per seed (``jobs`` at a time); print a line per finished seed and a table; the exit code
    is 0 when every seed completed, 130 after Ctrl-C, 1 when a seed failed."""
    from rltool import runner
    from rltool.cli.common import console

    if jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {jobs}")
    if not spec.sweep_id:
        spec.sweep_id = f"{spec.env}-{spec.algo}-{time.strftime('%Y%m%d-%H%M%S')}"
    runner.prepare(store, seed_spec(spec, seeds[0]))  # bad input: one line, before any process starts
    out = console()
    live: dict[int, subprocess.Popen] = {}
    stopping = threading.Event()
    results: dict[int, dict[str, Any]] = {}

    def one(seed: int) -> dict[str, Any]:
        if stopping.is_set():
            return {"seed": seed, "status": "not started"}
        payload = json.dumps({"db": store.url, "spec": dataclasses.asdict(seed_spec(spec, seed))})
        proc = subprocess.Popen([sys.executable, "-m", "rltool.cli.sweep"], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
        live[seed] = proc
        try:
            stdout, stderr = proc.communicate(payload)
        finally:
            live.pop(seed, None)
        try:
            summary = json.loads(stdout[stdout.index("{"):])
        except ValueError:
            error = (stderr.strip().splitlines() or [f"exit code {proc.returncode}"])[-1]
            return {"seed": seed, "status": "failed to start", "error": error, "code": proc.returncode}
        summary["code"] = proc.returncode
        if proc.returncode not in (0, EXIT_INTERRUPTED) and stderr.strip():
            summary["error"] = stderr.strip().splitlines()[-1]
        return summary

    def stop(*_: Any) -> None:
        stopping.set()
        for proc in list(live.values()):
            proc.send_signal(signal.SIGINT)

    if not quiet and not as_json:
        out.print(f"sweep [bold]{spec.sweep_id}[/]: {len(seeds)} seeds of {spec.env} × {spec.algo}, "
                  f"{min(jobs, len(seeds))} at a time", soft_wrap=True)  # fmt: skip
    in_main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop()) if in_main else None
    pool = ThreadPoolExecutor(max_workers=jobs)
    bar = None if quiet or as_json else _bar(out)
    task = bar.add_task("seeds", total=len(seeds)) if bar else None
    try:
        if bar:
            bar.start()
        futures = {pool.submit(one, s): s for s in seeds}
        pending = set(futures)
        while pending:
            try:
                for fut in as_completed(pending):
                    pending.discard(fut)
                    res = fut.result()
                    results[futures[fut]] = res
                    if bar and res["status"] != "not started":
                        bar.console.print(_line(res), soft_wrap=True)
                        bar.advance(task)
            except KeyboardInterrupt:
                if not stopping.is_set() and bar:
                    bar.console.print("stopping: the running seeds store what they have; no new seed starts")
                stop()
    finally:
        pool.shutdown(wait=True)
        if bar:
            bar.stop()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    ordered = [results[s] for s in seeds]
    if as_json:
        print(json.dumps({"sweep": spec.sweep_id, "runs": ordered}, indent=2, default=str, allow_nan=False))
    elif not quiet:
        _table(out, spec.sweep_id, ordered)
    if stopping.is_set() or any(r.get("code") == EXIT_INTERRUPTED for r in ordered):
        return EXIT_INTERRUPTED
    return 0 if all(r.get("status") == "completed" for r in ordered) else 1


def _bar(out: Any) -> Any:
    """Seeds done of all, with the time the sweep has taken."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=out, transient=True)  # fmt: skip


def _line(res: dict[str, Any]) -> str:
    if "run_id" not in res:
        return f"seed {res['seed']}: {res['status']}: {res.get('error', '')}"
    ret = res.get("return_last100")
    text = f"seed {res['seed']}: run {res['run_id']} {res['status']}, {res['episodes']} episodes"
    text += f", mean return (last {res['window']}) {ret:.3f}" if ret is not None else ""
    return text + (f": {res['error']}" if res.get("error") else "")


def _table(out: Any, sweep: str, rows: list[dict[str, Any]]) -> None:
    from rich.table import Table

    from rltool.cli.common import print_table

    table = Table(title=f"sweep {sweep}")
    for col in ("seed", "run", "status", "episodes", "steps", "return (last 100)", "wall s"):
        table.add_column(col, justify="left" if col == "status" else "right")
    for r in rows:
        ret = r.get("return_last100")
        table.add_row(str(r["seed"]), str(r.get("run_id", "-")), r["status"], str(r.get("episodes", "-")),
                      str(r.get("steps", "-")), f"{ret:.3f}" if ret is not None else "-",
                      f"{r['wall_s']:.1f}" if "wall_s" in r else "-")  # fmt: skip
    print_table(out, table)
    done = [r for r in rows if "run_id" in r]
    if len(done) > 1:
        out.print(f"compare them: rltool compare --sweep {sweep}", soft_wrap=True)


def _child() -> int:
    """One seed of a sweep: the spec on stdin; the run's summary as JSON on stdout (once its row exists, however
    it ended), an error as one line on stderr; the exit code of ``rltool run``."""
    from rltool.cli.run import _summary
    from rltool.errors import RltoolError
    from rltool.runner import RunSpec, execute
    from rltool.store.db import open_store

    job = json.loads(sys.stdin.read())
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # as Ctrl-C: store what is buffered, end interrupted
    started: list[int] = []
    t0 = time.perf_counter()
    store = None
    try:
        store = open_store(job["db"])
        execute(store, RunSpec(**job["spec"]), on_start=lambda run_id, _res: started.append(run_id))
        code = 0
    except RltoolError as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = exc.exit_code
    except KeyboardInterrupt:  # before the run's own handler was in place
        code = EXIT_INTERRUPTED
    if started and store is not None:
        print(json.dumps(_summary(store, started[0], time.perf_counter() - t0), default=str))
    return code


if __name__ == "__main__":
    sys.exit(_child())
