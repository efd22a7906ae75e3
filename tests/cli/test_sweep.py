"""``rltool run ... --seeds``: one run per seed in child processes, grouped as one sweep."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rltool.cli.sweep import parse_seeds
from rltool.errors import UsageError
from rltool.store import read
from rltool.store.db import open_store


def test_seed_lists_and_ranges() -> None:
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("3, 1,7") == [3, 1, 7]
    assert parse_seeds("0-2,1,10") == [0, 1, 2, 10]  # each seed once, in the order given
    for bad, message in (("2-1", "runs backwards"), ("a", "give seeds as"), ("-3", "give seeds as"),
                         (f"{2**32}", "must lie in"), ("0-20000", "more than 10,000")):  # fmt: skip
        with pytest.raises(UsageError, match=message):
            parse_seeds(bad)


def test_a_sweep_runs_each_seed_once_under_one_sweep_id(cli, db_path) -> None:
    res = cli("run", "CartPole-v1", "random", "--episodes", "4", "--seeds", "5-7", "--jobs", "2", "--name", "r",
              "--sweep", "base", "--json")  # fmt: skip
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["sweep"] == "base" and [r["seed"] for r in out["runs"]] == [5, 6, 7]
    assert {r["status"] for r in out["runs"]} == {"completed"} and {r["n_episodes"] for r in out["runs"]} == {4}
    runs = read.runs(open_store(str(db_path)), sweep="base").sort_values("seed")
    assert runs["seed"].tolist() == [5, 6, 7] and runs["name"].tolist() == ["r-s5", "r-s6", "r-s7"]
    listed = [ln.split() for ln in cli("runs").stdout.splitlines() if ln.strip()]
    assert listed[1][-1] == "sweep" and [row[-1] for row in listed[3:6]] == ["base"] * 3
    # The same seed gives the same episodes whether run alone or in a sweep.
    assert cli("run", "CartPole-v1", "random", "--episodes", "4", "--seed", "6", "-q").exit_code == 0
    store = open_store(str(db_path))
    alone = read.episodes(store, read.resolve_run(store, "latest"))["return"].tolist()
    assert alone == read.episodes(store, read.resolve_run(store, "r-s6"))["return"].tolist()


def test_bad_input_is_refused_before_any_seed_runs(cli, db_path) -> None:
    res = cli("run", "CartPole-v1", "random", "--episodes", "2", "--seeds", "0-1", "--set", "nosuch=1")
    assert res.exit_code == 2 and res.output.startswith("error: ")
    assert cli("run", "CartPole-v1", "random", "--seeds", "0-1", "--seed", "3").exit_code == 2
    assert cli("run", "CartPole-v1", "random", "--jobs", "2").exit_code == 2
    assert read.runs(open_store(str(db_path))).empty


def test_ctrl_c_stops_the_running_seeds_and_starts_no_more(tmp_path: Path) -> None:
    db = tmp_path / "s.db"
    proc = _sweep(db, "--episodes", "100000000", "--seeds", "0-3", "--jobs", "2")
    _wait_for_episodes(proc, db, n_runs=2)
    proc.send_signal(signal.SIGINT)  # to the sweep only: it passes the stop on to its seeds
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    runs = read.runs(open_store(str(db))).sort_values("seed")
    assert runs["seed"].tolist() == [0, 1] and set(runs["status"]) == {"interrupted"}
    assert (runs["n_episodes"] >= 20).all()
    assert "not started" in out and "stopping: the running seeds store what they have" in out


def test_a_sweep_started_with_sigint_ignored_still_stops_on_it(tmp_path: Path) -> None:
    """A background job of a script starts with SIGINT ignored; 'kill -INT' stopped a single run but not a sweep."""
    db = tmp_path / "s.db"
    proc = _sweep(db, "--episodes", "100000000", "--seeds", "0-1", "--jobs", "2", sigint_ignored=True)
    _wait_for_episodes(proc, db, n_runs=2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert set(read.runs(open_store(str(db)))["status"]) == {"interrupted"}


def test_grid_items_and_the_runs_they_make() -> None:
    from rltool.cli.sweep import Job, jobs_of, parse_grid

    grid = parse_grid(["lr=1e-3,3e-4,1e-3", "env.size=4,6"])
    assert grid == [("lr", ["1e-3", "3e-4"]), ("env.size", ["4", "6"])]
    work = jobs_of([0, 1], grid)
    assert len(work) == 8 and work[0] == Job(0, (("lr", "1e-3"), ("env.size", "4")))
    assert work[1] == Job(1, (("lr", "1e-3"), ("env.size", "4"))) and work[-1].values == (("lr", "3e-4"),
                                                                                           ("env.size", "6"))
    for bad, message in ((["lr"], "give KEY=V1,V2"), (["lr=1,,2"], "give KEY=V1,V2"),
                         (["lr=1", "lr=2"], "is given twice")):  # fmt: skip
        with pytest.raises(UsageError, match=message):
            parse_grid(bad)


def test_a_grid_sweep_runs_every_combination_with_every_seed(cli, db_path) -> None:
    res = cli("run", "CartPole-v1", "random", "--episodes", "3", "--grid", "max_episode_steps=5,9", "--seeds", "0-1",
              "--name", "g", "--jobs", "2")  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "2 max_episode_steps × 2 seeds = 4 runs of CartPole-v1 × random" in res.stdout
    assert res.stdout.rstrip().endswith("--by grid")
    runs = read.runs(open_store(str(db_path))).sort_values("id")
    got = sorted((r["env_params"]["max_episode_steps"], r["seed"], r["name"]) for _, r in runs.iterrows())
    assert got == [(5, 0, "g-max_episode_steps=5-s0"), (5, 1, "g-max_episode_steps=5-s1"),
                   (9, 0, "g-max_episode_steps=9-s0"), (9, 1, "g-max_episode_steps=9-s1")]  # fmt: skip
    assert runs["sweep_id"].nunique() == 1
    assert sorted(r["config"]["grid"]["max_episode_steps"] for _, r in runs.iterrows()) == ["5", "5", "9", "9"]
    plain = json.loads(cli("compare", "--sweep", runs["sweep_id"].iloc[0], "--json").stdout)
    assert "these runs come from a --grid sweep: --by grid compares its combinations" in plain["notes"]
    compared = json.loads(cli("compare", "--sweep", runs["sweep_id"].iloc[0], "--by", "grid", "--json").stdout)
    assert not any("--grid sweep" in n for n in compared["notes"])
    assert [(g["group"], g["n_seeds"]) for g in compared["groups"]] == [("max_episode_steps=5", 2),
                                                                       ("max_episode_steps=9", 2)]  # fmt: skip
    episodes = read.episodes(open_store(str(db_path)), runs["id"].tolist())
    lengths = episodes.merge(runs[["id", "env_params"]], left_on="run_id", right_on="id")
    assert all(row["length"] <= row["env_params"]["max_episode_steps"] for _, row in lengths.iterrows())
    assert "grid max_episode_steps=9" in cli("show", "g-max_episode_steps=9-s1").stdout
    again = cli("run", "CartPole-v1", "random", "--episodes", "1", "--seeds", "3", "--sweep",
                runs["sweep_id"].iloc[0])  # fmt: skip
    assert "already holds 4 runs; these join them" in again.stdout
    # Without --seeds every combination plays the one seed given.
    res = cli("run", "CartPole-v1", "random", "--episodes", "2", "--grid", "max_episode_steps=5,9", "--seed", "4",
              "--json")  # fmt: skip
    assert [(r["seed"], r["max_episode_steps"]) for r in json.loads(res.stdout)["runs"]] == [(4, "5"), (4, "9")]


def test_a_seed_killed_outright_is_reported_from_the_store_as_crashed(tmp_path: Path) -> None:
    db = tmp_path / "k.db"
    args = ["run", "CartPole-v1", "random", "--episodes", "100000000", "--seeds", "0-1", "--jobs", "2", "--db", str(db)]
    proc = subprocess.Popen([sys.executable, "-m", "rltool", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        time.sleep(0.3)
        try:
            with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as conn:
                n_runs = conn.execute("SELECT count(DISTINCT run_id) FROM episodes").fetchone()[0]
        except sqlite3.OperationalError:
            continue
        if n_runs == 2:
            break
    children = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
    assert len(children) == 2
    for pid in children:
        os.kill(int(pid), signal.SIGKILL)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    runs = read.runs(open_store(str(db)))
    assert set(runs["status"]) == {"crashed"} and (runs["n_episodes"] > 0).all()
    assert out.count(" crashed, ") == 2  # the sweep's lines, from the store: the children could not say


def test_grid_values_equal_once_typed_are_refused(cli, db_path) -> None:
    res = cli("run", "CartPole-v1", "random", "--episodes", "1", "--grid", "max_episode_steps=5,5.0,7", "--seeds", "0")
    assert res.exit_code == 2 and "max_episode_steps=5 and max_episode_steps=5.0 are the same parameters" in res.output
    assert read.runs(open_store(str(db_path))).empty


def _sweep(db: Path, *args: str, env: dict[str, str] | None = None, sigint_ignored: bool = False) -> subprocess.Popen:
    """``rltool run CartPole-v1 random --seeds ...`` as its own process (so that it can be signalled or killed);
    ``sigint_ignored`` starts it as a shell without job control starts a background job: SIGINT ignored."""
    cmd = [sys.executable, "-m", "rltool", "run", "CartPole-v1", "random", "--db", str(db), *args]
    ignore = (lambda: signal.signal(signal.SIGINT, signal.SIG_IGN)) if sigint_ignored else None
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, **(env or {})}, preexec_fn=ignore)  # fmt: skip


def _wait_for_episodes(proc: subprocess.Popen, db: Path, n_runs: int, at_least: int = 20) -> None:
    """Until ``n_runs`` runs have stored ``at_least`` episodes each (the seeds are past starting, training)."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        time.sleep(0.3)
        assert proc.poll() is None, proc.communicate()
        try:
            with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as conn:
                per_run = conn.execute("SELECT run_id, count(*) FROM episodes GROUP BY run_id").fetchall()
        except sqlite3.OperationalError:
            continue
        if len(per_run) == n_runs and min(n for _, n in per_run) >= at_least:
            return
    raise AssertionError(f"{n_runs} runs with {at_least} episodes each did not appear")


def test_a_ctrl_c_before_the_sweep_watches_its_seeds_still_stops_them(tmp_path: Path) -> None:
    # The sweep holds between starting its seeds and waiting on them: the moment a Ctrl-C once went unnoticed
    # there, and every queued seed then ran to its end with no table at all.
    db = tmp_path / "h.db"
    proc = _sweep(db, "--episodes", "20000", "--seeds", "0-3", "--jobs", "2", "--sweep", "held",
                  env={"_RLTOOL_SWEEP_HOLD_S": "300"})  # fmt: skip
    assert proc.stderr is not None
    while (line := proc.stderr.readline()) != "sweep: holding\n":
        assert line, proc.communicate()
    _wait_for_episodes(proc, db, n_runs=2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "stopping: the running seeds store what they have" in out and "sweep held" in out  # the table
    rows = {int(ln.split("│")[1]): ln.split("│")[3].strip() for ln in out.splitlines() if ln.count("│") == 8}
    assert rows == {0: "interrupted", 1: "interrupted", 2: "not started", 3: "not started"}
    runs = read.runs(open_store(str(db))).sort_values("seed")
    assert runs["seed"].tolist() == [0, 1] and set(runs["status"]) == {"interrupted"}
    assert (runs["n_episodes"] < 20000).all()


def _state(pid: int) -> str:
    """``ps``'s state letter for ``pid`` ('' once gone; 'Z' for a zombie, dead but not yet reaped)."""
    return subprocess.run(["ps", "-o", "stat=", "-p", str(pid)], capture_output=True, text=True).stdout.strip()[:1]


def test_seeds_die_with_a_killed_sweep_and_end_interrupted(tmp_path: Path) -> None:
    db = tmp_path / "k9.db"
    proc = _sweep(db, "--episodes", "100000000", "--seeds", "0-1", "--jobs", "2", "-q")
    _wait_for_episodes(proc, db, n_runs=2)
    children = [int(p) for p in subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True,
                                               text=True).stdout.split()]  # fmt: skip
    assert len(children) == 2
    try:
        proc.kill()  # SIGKILL: the sweep cannot pass anything on
        proc.wait(timeout=10)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and any(_state(pid) not in ("", "Z") for pid in children):
            time.sleep(0.2)
        assert [_state(pid) for pid in children] == [s for s in map(_state, children) if s in ("", "Z")]
    finally:
        for pid in children:
            if _state(pid) not in ("", "Z"):
                os.kill(pid, signal.SIGKILL)
    runs = read.runs(open_store(str(db)))
    assert set(runs["status"]) == {"interrupted"} and (runs["n_episodes"] >= 20).all()


SLOW_START = """
import os, time
if os.environ.get("SLOW_START") == "seed":  # a seed: mark that it is starting, then start slowly
    open(os.path.join(os.environ["SLOW_START_DIR"], str(os.getpid())), "w").close()
    time.sleep(120)
elif os.environ.get("SLOW_START") == "sweep":
    os.environ["SLOW_START"] = "seed"
"""


def test_seeds_stopped_while_their_interpreter_starts_are_not_started_not_failed(tmp_path: Path) -> None:
    # A Ctrl-C that reaches a seed while Python itself is still starting ends it with exit 1 and a
    # KeyboardInterrupt traceback; the sweep stopped it, so it did not fail: it never started.
    site, marks = tmp_path / "site", tmp_path / "marks"
    site.mkdir(), marks.mkdir()
    (site / "sitecustomize.py").write_text(SLOW_START)
    path = os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH")) if p)
    db = tmp_path / "slow.db"
    proc = _sweep(db, "--episodes", "5", "--seeds", "0-3", "--jobs", "2",
                  env={"PYTHONPATH": path, "SLOW_START": "sweep", "SLOW_START_DIR": str(marks)})  # fmt: skip
    deadline = time.monotonic() + 60
    while len(list(marks.iterdir())) < 2 and time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "failed" not in out and "KeyboardInterrupt" not in out + err
    rows = [ln.split("│")[3].strip() for ln in out.splitlines() if ln.count("│") == 8]
    assert rows == ["not started"] * 4
    assert not db.exists() or read.runs(open_store(str(db))).empty


def test_a_key_in_both_set_and_grid_is_refused(cli, db_path, tmp_path: Path) -> None:
    res = cli("run", "CartPole-v1", "random", "--episodes", "1", "--grid", "max_episode_steps=5,9", "--set",
              "max_episode_steps=7")  # fmt: skip
    assert res.exit_code == 2
    assert res.output == "error: max_episode_steps is set by both --set and --grid; give it in one of them\n"
    res = cli("run", "CartPole-v1", "random", "--episodes", "1", "--grid", "max_episode_steps=5,9", "--set",
              "env.max_episode_steps=7", "--seeds", "0-1")  # fmt: skip
    assert res.exit_code == 2
    assert "--set env.max_episode_steps and --grid max_episode_steps set the same parameter" in res.output
    assert read.runs(open_store(str(db_path))).empty
    # A config file's value is a default, which the grid's values replace.
    config = tmp_path / "c.toml"
    config.write_text("[params.env]\nmax_episode_steps = 7\n")
    res = cli("run", "CartPole-v1", "random", "--episodes", "1", "--grid", "max_episode_steps=5,9", "--config",
              str(config), "--seed", "0", "-q")  # fmt: skip
    assert res.exit_code == 0, res.output
    runs = read.runs(open_store(str(db_path)))
    assert sorted(r["max_episode_steps"] for r in runs["env_params"]) == [5, 9]


def _header(output: str) -> list[str]:
    """The column names of the sweep table."""
    line = next(ln for ln in output.splitlines() if "┃" in ln and "seed" in ln)
    return [c.strip() for c in line.split("┃")[1:-1]]


def test_the_sweep_table_says_the_window_its_returns_are_over(cli) -> None:
    res = cli("run", "CartPole-v1", "random", "--episodes", "5", "--seeds", "0-1", "--jobs", "2")
    assert res.exit_code == 0 and "mean return (last 5)" in res.stdout, res.output
    assert "return (last 5)" in _header(res.stdout), res.output
    # Runs of different lengths: the header gives the longest window (the lines say each run's own).
    res = cli("run", "CartPole-v1", "random", "--steps", "40", "--grid", "max_episode_steps=5,20", "--seed", "0")
    assert res.exit_code == 0 and "mean return (last 8)" in res.stdout, res.output
    assert "return (last ≤ 8)" in _header(res.stdout), res.output


def test_a_sweep_shows_names_that_look_like_markup_as_typed(cli) -> None:
    res = cli("run", "CartPole-v1", "random", "--episodes", "2", "--seeds", "0-1", "--jobs", "2", "--sweep", "[s]w")
    assert res.exit_code == 0, res.output
    lines = [ln.strip() for ln in res.stdout.splitlines()]
    assert "sweep [s]w: 2 seeds of CartPole-v1 × random, 2 at a time" in lines, res.output
    assert "sweep [s]w" in lines and "compare them: rltool compare --sweep [s]w" in lines, res.output


def test_each_seed_passes_on_its_notes(cli) -> None:  # noqa: ANN001
    """A seed's stderr was read only for its error: what a --from stage goes on from, and start notes, were lost."""
    assert cli("run", "hallway", "facl", "--episodes", "3", "-q").exit_code == 0
    res = cli("run", "--from", "1", "--episodes", "2", "--seeds", "0-1", "--jobs", "2", "-q",
              "--set", 'schedule={"9": {"m": 0.5}}')  # fmt: skip
    assert res.exit_code == 0, res.output
    for seed in (0, 1):
        assert (f"note: seed {seed}: this run continues from run 1's final consequents (set init_from to start "
                "from another policy)") in res.stderr  # fmt: skip
        assert f"note: seed {seed}: schedule change at episode 9 lies beyond the budget of 2 episodes" in res.stderr


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["CartPole-v1", "ppo", "--jobs", "2"], "--jobs runs several seeds side by side: give --seeds or --grid too"),
        (["CartPole-v1", "ppo", "--seed", "1", "--seeds", "0-1"], "give --seed or --seeds, not both"),
        (["CartPole-v1", "ppo", "--seeds", "3-1"], "--seeds '3-1': range 3-1 runs backwards"),
        (["CartPole-v1", "ppo", "--seeds", "0-1", "--jobs", "0"], "--jobs must be >= 1, got 0"),
        (["CartPole-v1", "ppo", "--grid", "foo"], "--grid 'foo': give KEY=V1,V2,... (values without commas)"),
        (["hallway", "facl", "--grid", "beta=0.1,abc"], "beta='abc' for facl: expected float or None"),
        (["hallway", "facl", "--grid", "beta=0.1,0.2", "--set", "beta=0.3"],
         "beta is set by both --set and --grid; give it in one of them"),
    ],
)
def test_refused_sweep_options_leave_no_database_file(tmp_path: Path, args: list[str], message: str) -> None:
    from typer.testing import CliRunner

    from rltool.cli.main import app

    db = tmp_path / "n.db"
    res = CliRunner().invoke(app, ["run", *args, "--episodes", "2", "--db", str(db)])
    assert res.exit_code == 2 and res.output.strip() == f"error: {message}", res.output
    assert not db.exists()
