"""Experiment tracking: sweep ids, runs filters in and out of a lineage, eval --json, latest for eval, tag and the
stored config, show --config round trips, missing checkpoint files, repeated seeds and grid values."""

from __future__ import annotations

import datetime
import json
import os
import re
import signal
import sqlite3
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import pytest

from rltool.store import read
from rltool.store.db import open_store

PPO = ("run", "CartPole-v1", "ppo", "--steps", "64", "--set", "n_steps=32", "--set", "batch_size=32", "--set",
       "n_epochs=1", "--seed", "3", "-q")  # fmt: skip


def _ok(res):
    assert res.exit_code == 0, res.output
    return res


def _random(cli, *extra: str) -> None:
    _ok(cli("run", "CartPole-v1", "random", "--episodes", "2", "--seed", "0", "-q", *extra))


# ----------------------------------------------------------------------------------------------------- sweep ids
def test_default_sweep_ids_are_utc_and_differ_within_one_second(monkeypatch: pytest.MonkeyPatch) -> None:
    from rltool.cli.sweep import default_sweep_id

    monkeypatch.setenv("TZ", "Asia/Tokyo")  # nine hours from UTC: a local time would show
    time.tzset()
    try:
        before = datetime.datetime.now(datetime.UTC).replace(microsecond=0)
        ids = [default_sweep_id("CartPole-v1", "random") for _ in range(20)]
        after = datetime.datetime.now(datetime.UTC)
    finally:
        monkeypatch.delenv("TZ")
        time.tzset()
    assert len(set(ids)) == 20
    for sweep in ids:
        m = re.fullmatch(r"CartPole-v1-random-(\d{8}-\d{6})-[0-9a-f]{4}", sweep)
        assert m, sweep
        stamp = datetime.datetime.strptime(m[1], "%Y%m%d-%H%M%S").replace(tzinfo=datetime.UTC)
        assert before <= stamp <= after


def test_two_sweeps_started_together_get_their_own_ids_and_rm_sweep_deletes_one(tmp_path: Path, cli) -> None:
    db = tmp_path / "two.db"
    _ok(cli("run", "CartPole-v1", "random", "--episodes", "1", "--seed", "0", "-q", "--db", str(db)))  # the file
    procs = [subprocess.Popen([sys.executable, "-m", "rltool", "run", "CartPole-v1", "random", "--episodes", "1",
                               "--set", f"max_episode_steps={m}", "--seeds", "0-1", "--json", "--db", str(db)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for m in (10, 500)]  # fmt: skip
    outs = [p.communicate(timeout=120) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs
    sweeps = [json.loads(out)["sweep"] for out, _ in outs]
    assert sweeps[0] != sweeps[1]
    store = open_store(str(db))
    assert [len(read.runs(store, sweep=s)) for s in sweeps] == [2, 2]
    _ok(cli("rm", "--sweep", sweeps[0], "--yes", "--db", str(db)))
    assert [len(read.runs(store, sweep=s)) for s in sweeps] == [0, 2]


# ------------------------------------------------------------------------------------- repeated seeds, grid, sweep
def test_repeated_seeds_and_grid_values_are_said(capsys: pytest.CaptureFixture[str]) -> None:
    from rltool.cli.sweep import parse_grid, parse_seeds

    assert parse_seeds("1,1") == [1]
    assert capsys.readouterr().err == "note: --seeds '1,1' gives seed 1 more than once; each seed runs once\n"
    assert parse_seeds("0-3,2-5,0") == [0, 1, 2, 3, 4, 5]
    assert capsys.readouterr().err == ("note: --seeds '0-3,2-5,0' gives seeds 2, 3, 0 more than once; each seed "
                                       "runs once\n")  # fmt: skip
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4] and capsys.readouterr().err == ""
    assert parse_grid(["beta=0.1,0.1,0.2"]) == [("beta", ["0.1", "0.2"])]
    assert capsys.readouterr().err == ("note: --grid 'beta=0.1,0.1,0.2' gives beta=0.1 more than once; each value "
                                       "runs once\n")  # fmt: skip


def test_a_sweep_id_holding_another_env_or_algo_is_said(cli) -> None:
    _ok(cli("run", "hallway", "facl", "--episodes", "1", "--seeds", "0", "--sweep", "hsw", "-q"))
    res = _ok(cli("run", "CartPole-v1", "random", "--episodes", "1", "--seeds", "1-2", "--sweep", "hsw", "--json"))
    assert res.stderr == ("note: sweep hsw already holds 1 run of hallway × facl; these CartPole-v1 × random runs "
                          "join them, and compare --sweep takes all (--sweep ID gives these a sweep of their own)\n")
    res = _ok(cli("run", "CartPole-v1", "random", "--episodes", "1", "--seeds", "3", "--sweep", "hsw", "-q"))
    assert res.stderr == ("note: sweep hsw already holds 3 runs (2 of CartPole-v1 × random; 1 of hallway × facl); "
                          "these CartPole-v1 × random runs join them, and compare --sweep takes all (--sweep ID "
                          "gives these a sweep of their own)\n")  # fmt: skip
    res = _ok(cli("run", "hallway", "facl", "--episodes", "1", "--seeds", "4", "--sweep", "only"))
    assert res.stderr == "" and "already holds" not in res.stdout


# ------------------------------------------------------------------------------------------------------ runs
def _ids(cli, *args: str) -> tuple[list[int], list[int]]:
    """The ids ``runs ARGS`` lists in its table and in its JSON, in their order."""
    lines = _ok(cli("runs", *args)).stdout.splitlines()
    rows = lines[next(i for i, line in enumerate(lines) if line.startswith("───")) + 1:]
    table = [int(line.split()[0]) for line in rows if line.split() and line.split()[0].isdigit()]
    return table, [r["id"] for r in json.loads(_ok(cli("runs", *args, "--json")).stdout)]


def _title(cli, *args: str) -> str:
    """The title of the ``runs ARGS`` table, its wrapped lines joined."""
    lines = _ok(cli("runs", *args)).stdout.splitlines()
    return " ".join(line.strip() for line in lines[: next(i for i, ln in enumerate(lines) if ln.startswith("id "))])


def test_runs_filters_apply_in_a_lineage_and_repeat(cli) -> None:
    _random(cli, "--name", "root", "--tag", "a")  # 1
    _ok(cli("run", "--from", "root", "--episodes", "2", "-q", "--tag", "b"))  # 2: tags a, b
    _ok(cli("run", "--from", "2", "--episodes", "2", "-q"))  # 3: tags a, b
    _ok(cli("run", "hallway", "facl", "--episodes", "1", "--seed", "0", "-q", "--tag", "b"))  # 4, no lineage
    assert _ids(cli, "--lineage", "root") == ([1, 2, 3], [1, 2, 3])
    assert _ids(cli, "--lineage", "root", "--limit", "1") == ([3], [3])  # the newest, as without --lineage
    assert _ids(cli, "--lineage", "root", "--env", "hallway") == ([], [])
    assert _ids(cli, "--lineage", "root", "--tag", "b") == ([2, 3], [2, 3])
    assert _ids(cli, "--lineage", "root", "--status", "failed") == ([], [])
    assert _title(cli, "--lineage", "root", "--tag", "b", "--limit", "1") == (
        "lineage of run 1: its ancestors and descendants, all CartPole-v1 × random; 2 of 3 match the filters; the "
        "newest 1 of 2 (--limit to see more)")  # fmt: skip
    # Repeated: a run with every --tag given, and with any --status, --env, --algo or --sweep given.
    assert _ids(cli, "--tag", "a", "--tag", "b") == ([3, 2], [3, 2])
    assert _ids(cli, "--tag", "b") == ([4, 3, 2], [4, 3, 2])
    _ok(cli("rm", "2", "--yes"))
    assert _ids(cli, "--status", "completed", "--status", "deleted") == ([4, 3, 2, 1], [4, 3, 2, 1])
    assert _ids(cli, "--status", "deleted") == ([2], [2])
    assert _ids(cli, "--env", "hallway", "--env", "CartPole-v1", "--algo", "facl") == ([4], [4])
    res = cli("runs", "--status", "completed", "--status", "done")
    assert res.exit_code == 2 and res.output == ("error: unknown status 'done'; valid: running, completed, failed, "
                                                 "interrupted, crashed, deleted\n")  # fmt: skip
    res = _ok(cli("runs", "--tag", "a", "--tag", "bb"))  # no such tag: each value missing is named
    assert res.stdout.splitlines()[-1] == "no run has tag 'bb' (stored: a, b; did you mean 'b'?)"


def test_runs_json_cut_by_the_limit_says_so_on_stderr(cli) -> None:
    for _ in range(3):
        _random(cli)
    res = _ok(cli("runs", "--limit", "2", "--json"))
    assert [r["id"] for r in json.loads(res.stdout)] == [3, 2]
    assert res.stderr == "note: 2 of 3 runs (the newest); --limit 3 lists them all\n"
    assert _ok(cli("runs", "--limit", "3", "--json")).stderr == ""
    assert _ok(cli("runs", "--json")).stderr == ""


# ------------------------------------------------------------------------------------------------------ eval
def test_eval_json_names_the_run_as_run_json_does_and_latest_skips_evaluations(cli, db_path) -> None:
    run = json.loads(_ok(cli(*PPO[:-1], "--eval-episodes", "2", "--eval-mode", "both", "--json")).stdout)
    out = json.loads(_ok(cli("eval", "--episodes", "2", "--mode", "both", "--json")).stdout)
    assert list(out) == ["id", "name", "env", "algo", "seed", "status", "n_episodes", "n_steps", "wall_s",
                         "parent_id", "checkpoint", "episodes_per_mode", "env_regime", "eval_deterministic",
                         "eval_stochastic", "modes"]  # fmt: skip
    assert (out["id"], out["parent_id"], out["status"], out["seed"], out["checkpoint"], out["episodes_per_mode"]) == (
        2, 1, "completed", 3, "final", 2)
    # The same games as the run's own final evaluation, in the same shape as run --json gives them.
    for mode in ("deterministic", "stochastic"):
        assert out[f"eval_{mode}"] == run[f"eval_{mode}"]
    assert [(m["mode"], m["games"]) for m in out["modes"]] == [("deterministic", 2), ("stochastic", 2)]
    assert out["modes"][0]["mean"] == run["eval_deterministic"]["mean_return"]
    # 'latest' is now the evaluation run 2, which cannot be evaluated: eval plays the newest training run.
    store = open_store(str(db_path))
    assert (read.resolve_run(store, "latest"), read.resolve_run(store, "latest", training=True)) == (2, 1)
    again = json.loads(_ok(cli("eval", "--episodes", "1", "--mode", "deterministic", "--json")).stdout)
    assert (again["id"], again["parent_id"]) == (3, 1)
    # and run --from latest repeats the newest training run, not the evaluation (run 3)
    stage = json.loads(_ok(cli("run", "--from", "latest", "--steps", "64", "--json")).stdout)
    assert (stage["id"], read.run(store, stage["id"])["parent_id"]) == (4, 1)


def test_latest_training_run_when_there_is_none(cli, db_path) -> None:
    from rltool.errors import RunNotFound

    _random(cli)
    store = open_store(str(db_path))
    with store.engine.begin() as conn:  # run 1 as an evaluation's row says it
        conn.exec_driver_sql("""UPDATE runs SET config = json_set(config, '$.evaluation', json('{"of_run": 9}'))""")
    with pytest.raises(RunNotFound, match="^no training run stored yet in this database, only evaluations; start "
                                          "one with 'rltool run ENV ALGO'$"):  # fmt: skip
        read.resolve_run(store, "latest", training=True)
    assert read.resolve_run(store, "latest") == 1


def test_an_interrupted_eval_json_still_prints_its_summary(tmp_path: Path, cli) -> None:
    db = tmp_path / "i.db"
    _ok(cli(*PPO, "--db", str(db)))
    proc = subprocess.Popen([sys.executable, "-m", "rltool", "eval", "1", "--episodes", "1000000", "--mode", "both",
                             "--json", "--db", str(db)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 90
    stored = 0
    while stored < 5:
        assert time.monotonic() < deadline and proc.poll() is None, proc.communicate()
        time.sleep(0.3)
        try:
            with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as conn:
                stored = conn.execute("SELECT count(*) FROM episodes WHERE run_id = 2").fetchone()[0]
        except sqlite3.OperationalError:
            continue
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    summary = json.loads(out)
    row = read.run(open_store(str(db)), 2)
    assert (summary["id"], summary["parent_id"], summary["status"]) == (2, 1, "interrupted") == (
        2, row["parent_id"], row["status"])
    games = len(read.episodes(open_store(str(db)), 2, mode="deterministic"))
    assert summary["modes"][0]["games"] == summary["eval_deterministic"]["episodes"] == games > 0
    assert err.splitlines()[-1].startswith("interrupted: run 2 stopped after ")


# ------------------------------------------------------------------------------------------------------ diff
def test_diff_json_types_grid_values_as_their_params(cli) -> None:
    _ok(cli("run", "CartPole-v1", "random", "--episodes", "1", "--seed", "0", "--grid", "max_episode_steps=10,20",
            "-q"))  # fmt: skip
    keys = json.loads(_ok(cli("diff", "1", "2", "--json")).stdout)["keys"]
    assert keys["grid.max_episode_steps"] == {"1": 10, "2": 20} == keys["env.max_episode_steps"]
    from rltool.cli.diff import _grid_value

    row = {"algo_params": {"beta": 0.1}, "env_params": {"m": 1.0}}
    assert [_grid_value(row, k, v) for k, v in (("beta", "0.1"), ("env.m", "1"), ("algo.m", "1"), ("gone", "3"))] \
        == [0.1, 1.0, "1", "3"]  # fmt: skip


# ------------------------------------------------------------------------------------------------------ tag
def test_tag_and_rename_change_the_stored_config_too(cli, db_path) -> None:
    _random(cli, "--name", "old", "--tag", "t1")
    _ok(cli("tag", "1", "--name", "new", "--add", "t2", "--remove", "t1"))
    shown = json.loads(_ok(cli("show", "1", "--json")).stdout)
    assert (shown["name"], shown["tags"], shown["config"]["name"], shown["config"]["tags"]) == ("new", ["t2"], "new",
                                                                                                ["t2"])
    _ok(cli("tag", "1", "--unname"))
    row = read.run(open_store(str(db_path)), 1)
    assert (row["name"], row["config"]["name"]) == (None, None)
    exported = _ok(cli("export", "runs", "1")).stdout
    assert '""name"": null' in exported and '""tags"": [""t2""]' in exported and '""t1""' not in exported


# ------------------------------------------------------------------------------------------------------ show
def test_show_config_round_trips_through_run_config(cli, tmp_path: Path, db_path) -> None:
    _ok(cli(*PPO, "--name", "old", "--tag", 'a"b', "--tag", "x", "--eval-episodes", "2"))  # None and {} params
    _ok(cli("run", "hallway", "facl", "--episodes", "2", "--seed", "1", "--set", "alpha=0.2", "-q"))
    for rid in (1, 2):
        text = _ok(cli("show", str(rid), "--config")).stdout
        (tmp_path / f"r{rid}.toml").write_text(text)
        _ok(cli("run", "--config", str(tmp_path / f"r{rid}.toml"), "-q"))
    first = tomllib.loads((tmp_path / "r1.toml").read_text())
    assert {k: first[k] for k in ("env", "algo", "seed", "steps", "eval_episodes", "tags")} == {
        "env": "CartPole-v1", "algo": "ppo", "seed": 3, "steps": 64, "eval_episodes": 2, "tags": ['a"b', "x"]}
    assert first["params"]["algo"]["target_kl"] == "none" and first["params"]["env"]["kwargs"] == {}
    assert '# name = "old"  (run 1\'s name: a new run given it takes it over)' in (tmp_path / "r1.toml").read_text()
    for old, new in ((1, 3), (2, 4)):  # same env, algo, seed, budget, evaluation and every param: only the name
        keys = json.loads(_ok(cli("diff", str(old), str(new), "--json")).stdout)["keys"]
        assert set(keys) == ({"name"} if old == 1 else set()), keys
    store = open_store(str(db_path))
    assert read.episodes(store, 4)["return"].tolist() == read.episodes(store, 2)["return"].tolist()


def test_show_config_refuses_an_evaluation_and_json(cli) -> None:
    _ok(cli(*PPO))
    _ok(cli("eval", "1", "--episodes", "1", "--mode", "deterministic", "-q"))
    res = cli("show", "2", "--config")
    assert res.exit_code == 2 and res.output == ("error: run 2 is an evaluation (rltool eval) of run 1; its settings "
                                                 "are run 1's: rltool show 1 --config\n")  # fmt: skip
    res = cli("show", "1", "--config", "--json")
    assert res.exit_code == 2 and res.output == ("error: --config prints the run's settings as TOML, --json all of it "
                                                 "as JSON: give one of them\n")  # fmt: skip


def test_toml_values_read_back_as_written() -> None:
    from rltool.cli.runs import toml_key, toml_value

    values = {"s": 'q"b\\n\n\t\x01\x7f é', "f": 1e-05, "g": 100.0, "i": 2**40, "b": False, "inf": float("inf"),
              "l": [1, 2.5, "s", [True]], "t": {"k": {"n": 1}, "a key": []}, "e": {}}  # fmt: skip
    text = "\n".join(f"{toml_key(k)} = {toml_value(v)}" for k, v in values.items())
    assert tomllib.loads(text) == values
    with pytest.raises(ValueError, match="TOML cannot hold None"):
        toml_value([None])


def test_show_marks_a_checkpoint_whose_file_is_gone(cli, db_path) -> None:
    _ok(cli(*PPO))
    line = next(ln for ln in _ok(cli("show", "1")).stdout.splitlines() if ln.startswith("checkpoints:"))
    assert line == "checkpoints: final (step 64)"
    path = Path(read.artifacts(open_store(str(db_path)), 1, kind="checkpoint")["path"].iloc[0])
    os.remove(path)
    line = next(ln for ln in _ok(cli("show", "1")).stdout.splitlines() if ln.startswith("checkpoints:"))
    assert line == "checkpoints: final (step 64, file missing)"
