"""Run and store follow-ups: in-memory URLs for reading, older read-only stores, run names, config-file values,
step-budget overruns, one vocabulary across the --json outputs."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest

from rltool.store import db as store_db


@pytest.mark.parametrize("args", [["eval", "1"], ["show", "1"], ["runs"], ["run", "--from", "1"]])
def test_a_read_of_an_in_memory_database_is_refused_not_told_there_is_no_run(cli, args) -> None:
    res = cli(*args, "--db", "sqlite://")
    assert res.exit_code == 2
    assert res.output == ("error: 'sqlite://' is an in-memory database: it holds no runs (nothing in one outlives the "
                          "command that made it); give an SQLite file or a server URL with --db\n")


def _first_schema_file(path: Path) -> Path:
    """An SQLite file at the first schema revision (0001: one rule_firings row per rule), with one run whose first
    episode fired rules 7 and 12."""
    from alembic import command
    from sqlalchemy import create_engine, text

    engine = create_engine(f"sqlite:///{path}")
    command.upgrade(store_db._alembic_config(engine), "0001_initial")
    with engine.begin() as conn:
        conn.execute(text("INSERT INTO runs (id, name, env, algo, seed, status, config, env_params, algo_params, "
                          "versions, tags, host, pid, created_at, n_episodes, n_steps) VALUES (1, 'old', 'e', 'a', 3, "
                          "'completed', '{}', '{}', '{}', '{}', '[]', 'h', 1, '2026-01-01', 2, 20)"))  # fmt: skip
        conn.execute(text("INSERT INTO episodes (run_id, mode, agent, episode, step, return, length, td_n) VALUES "
                          "(1, 'train', 'agent', 1, 10, 1.5, 10, 0), (1, 'train', 'agent', 2, 20, 2.5, 10, 0)"))
        conn.execute(text("INSERT INTO rule_firings (run_id, mode, agent, episode, rule, n_fired, strength_sum) VALUES "
                          "(1, 'train', 'agent', 1, '7', 3, 0.5), (1, 'train', 'agent', 1, '12', 1, 0.25), "
                          "(1, 'train', 'agent', 2, '7', 2, 1.0)"))  # fmt: skip
    engine.dispose()
    return path


def test_every_read_command_reads_a_read_only_store_of_the_first_schema_as_it_is(cli, tmp_path) -> None:
    path = _first_schema_file(tmp_path / "old.db")
    url = f"sqlite:///{path}?mode=ro"
    res = cli("runs", "--json", "--db", url)
    assert res.exit_code == 0, res.output
    assert [(r["name"], r["seed"], r["status"]) for r in json.loads(res.stdout)] == [("old", 3, "completed")]
    res = cli("show", "old", "--json", "--db", url)
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["counts"] == {"episodes": 2, "episode_rules": 2, "events": 0, "metrics": 0,
                                                "artifacts": 0}  # fmt: skip
    from rltool.store import read

    rules = read.rule_firings(store_db.open_store(url, create=False), 1)
    assert rules[["episode", "rule", "n_fired", "strength_sum"]].values.tolist() == [
        [1, "12", 1, 0.25], [1, "7", 3, 0.5], [2, "7", 2, 1.0]]  # fmt: skip
    store_db.close_all()
    with sqlite3.connect(path) as raw:  # read as it is: not migrated
        assert raw.execute("SELECT version_num FROM alembic_version").fetchall() == [("0001_initial",)]


def test_a_read_only_store_of_a_newer_rltool_says_to_upgrade_rltool(cli, tmp_path) -> None:
    path = _first_schema_file(tmp_path / "new.db")
    with sqlite3.connect(path) as raw:
        raw.execute("UPDATE alembic_version SET version_num = '0099_future'")
    url = f"sqlite:///{path}?mode=ro"
    res = cli("runs", "--db", url)
    assert res.exit_code == 2
    assert res.output == (f"error: database '{url}' is read-only and was written by a newer rltool (schema revision "
                          "'0099_future'; this rltool knows up to '0002_episode_rules'): upgrade rltool to read it\n")


@pytest.mark.parametrize(("name", "what"), [("a\nb", "a newline"), ("a\tb", "a tab"), ("a\rb", "a carriage return"),
                                            ("a\x07b", "the control character U+0007"),
                                            ("a\u2028b", "the line separator U+2028")])  # fmt: skip
def test_a_run_name_of_more_than_one_printable_line_is_refused(cli, tmp_path, name, what) -> None:
    db = tmp_path / "names.db"
    res = cli("run", "CartPole-v1", "random", "-e", "1", "-q", "--name", name, "--db", str(db))
    assert res.exit_code == 2
    assert res.output == (f"error: --name {name!r} contains {what}; give one line of printable characters (inner "
                          "spaces are fine)\n")
    assert not db.exists()  # refused before the file is made


def test_a_run_name_with_inner_spaces_is_kept_and_finds_the_run_and_tag_refuses_a_newline(cli, tmp_path) -> None:
    db = str(tmp_path / "names.db")
    assert cli("run", "CartPole-v1", "random", "-e", "1", "-q", "--seed", "0", "--name", "two words", "--db",
               db).exit_code == 0  # fmt: skip
    res = cli("show", "two words", "--json", "--db", db)
    assert res.exit_code == 0 and json.loads(res.stdout)["name"] == "two words"
    res = cli("tag", "two words", "--name", "x\ny", "--db", db)
    assert res.exit_code == 2
    assert res.output == ("error: --name 'x\\ny' contains a newline; give one line of printable characters (inner "
                          "spaces are fine)\n")


@pytest.mark.parametrize(("line", "error"), [
    ("seed = -1", "seed in {f} must be in [0, 4294967295], got -1"),
    ('name = "12"', "name '12' in {f} could never be looked up (it reads as an id or 'latest'); use a word"),
    ('sweep = " s"', "sweep ' s' in {f}: give a word without surrounding spaces (it is matched exactly)"),
    ("steps = -5", "the steps budget (steps in {f}) must be >= 1, got -5"),
    ("eval_episodes = -1", "eval_episodes in {f} must be >= 0, got -1"),
])  # fmt: skip
def test_a_refused_config_value_is_named_by_its_key_and_file_not_by_a_flag(cli, tmp_path, line, error) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'env = "CartPole-v1"\nalgo = "random"\n{line}\n')
    db = tmp_path / "cfg.db"
    res = cli("run", "--config", str(cfg), "-q", "--db", str(db))
    assert res.exit_code == 2
    assert res.output == f"error: {error.format(f=cfg)}\n"
    assert not db.exists()


def test_a_config_value_the_command_line_replaces_is_not_blamed_and_seeds_replace_its_seed(cli, tmp_path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text('env = "CartPole-v1"\nalgo = "random"\nepisodes = 1\nseed = -1\nname = "12"\n')
    db = str(tmp_path / "cfg.db")
    res = cli("run", "--config", str(cfg), "-q", "--name", "13", "--seed", "2", "--db", db)
    assert res.exit_code == 2
    assert res.output == "error: --name '13' could never be looked up (it reads as an id or 'latest'); use a word\n"
    res = cli("run", "--config", str(cfg), "--name", "ok", "--seeds", "0-1", "--json", "--db", db)
    assert res.exit_code == 0, res.output
    assert [r["seed"] for r in json.loads(res.stdout)["runs"]] == [0, 1]


@pytest.mark.parametrize(
    ("extra", "calls"), [(["--seed", "0"], 1), (["--seeds", "0-1", "--grid", "max_episode_steps=20,30"], 2)]
)
def test_a_first_run_into_a_new_file_makes_prepares_checks_once(cli, tmp_path, monkeypatch, extra, calls) -> None:
    """Once before the new file is kept (a refused run removes it), not again when the run (or sweep) starts: one
    call per grid combination in this process (each seed's own process makes its run's)."""
    from rltool import runner

    made: list[str] = []
    real = runner.prepare

    def counted(store, spec, **kwargs):  # noqa: ANN001, ANN202
        made.append(spec.name)
        return real(store, spec, **kwargs)

    monkeypatch.setattr(runner, "prepare", counted)
    db = tmp_path / "first.db"
    res = cli("run", "CartPole-v1", "random", "-e", "1", "-q", "--db", str(db), *extra)
    assert res.exit_code == 0, res.output
    assert len(made) == calls
    assert len(json.loads(cli("runs", "--json", "--db", str(db)).stdout)) == (1 if calls == 1 else 4)


def test_run_runs_show_and_eval_json_name_a_run_with_one_vocabulary(cli, tmp_path) -> None:
    db = str(tmp_path / "vocab.db")
    res = cli("run", "CartPole-v1", "ppo", "--steps", "64", "--seed", "0", "--set", "n_steps=64", "--set",
              "batch_size=32", "--set", "n_epochs=1", "--name", "v", "--json", "--db", db)  # fmt: skip
    assert res.exit_code == 0, res.output
    ran = json.loads(res.stdout)
    shared = ("id", "name", "env", "algo", "seed", "status", "n_episodes", "n_steps")
    (listed,) = json.loads(cli("runs", "--json", "--db", db).stdout)
    shown = json.loads(cli("show", "v", "--json", "--db", db).stdout)
    assert [ran[k] for k in shared] == [listed[k] for k in shared] == [shown[k] for k in shared]
    assert (ran["id"], ran["n_steps"]) == (1, 64)
    assert not {"run_id", "episodes", "steps"} & set(ran)  # one name for each thing
    res = cli("eval", "v", "-e", "2", "--mode", "deterministic", "--json", "--db", db)
    assert res.exit_code == 0, res.output
    evaluated = json.loads(res.stdout)
    assert (evaluated["id"], evaluated["parent_id"]) == (2, 1) and "run_id" not in evaluated
    (child,) = [r for r in json.loads(cli("runs", "--json", "--db", db).stdout) if r["id"] == evaluated["id"]]
    assert (child["parent_id"], child["n_episodes"]) == (1, 2) and [m["games"] for m in evaluated["modes"]] == [2]
    res = cli("run", "CartPole-v1", "random", "-e", "1", "--seeds", "0-1", "--json", "--db", db)
    assert res.exit_code == 0, res.output
    assert [(r["id"], r["n_episodes"], r["seed"]) for r in json.loads(res.stdout)["runs"]] == [(3, 1, 0), (4, 1, 1)]
