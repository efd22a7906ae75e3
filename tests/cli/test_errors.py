"""Bad input: one line naming what was wrong and what is valid, exit code 2, no traceback."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from rltool.cli.main import app


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["run", "CartPoel-v1", "ppo"], "did you mean 'CartPole-v1'?"),
        (["run", "ALE/Pong-v5", "ppo"], "no gymnasium id under 'ALE/' is registered here: they are registered when "
         "the package that provides them (ale-py) is imported"),
        (["run", "CartPole-v1", "ppo", "--set", "learning_rat=1e-3"], "valid keys for ppo: batch_size"),
        (["run", "CartPole-v1", "ppo", "--set", "learning_rate=abc"], "learning_rate='abc' for ppo: expected a number"),
        (["run", "CartPole-v1", "ppo", "--set", "nokey"], "--set expects key=value"),
        (["run", "Pendulum-v1", "dqn"], "dqn supports Discrete action spaces; Pendulum-v1 has Box"),
        (["run", "CartPole-v1", "pp0"], "did you mean 'ppo'?"),
        (["run", "CartPole-v1", "ppo", "--eval-mode", "sometimes"], "--eval-mode 'sometimes' is not valid"),
        (["show", "nosuchrun"], "no run 'nosuchrun'"),
        (["show", "lates"], "no run 'lates'; did you mean 'latest'?"),
        (["run", "CartPole-v1", "ppo", "--eval-mode", "determinstic"],
         "--eval-mode 'determinstic' is not valid; choose deterministic, stochastic, both (did you mean "
         "'deterministic'?)"),
        (["eval", "latest", "--checkpoint", "bset"],
         "--checkpoint 'bset' is not valid; choose final, best or step-N (did you mean 'best'?)"),
        (["compare", "1", "--mode", "trian"],
         "unknown --mode 'trian'; valid: train, deterministic, stochastic, both (did you mean 'train'?)"),
        (["runs", "--status", "donee"], "unknown status 'donee'"),
        (["plugins", "show", "ppoo"], "unknown plugin 'ppoo'; did you mean 'ppo'?"),
        (["plugins", "show", "fcl"], "unknown plugin 'fcl'; did you mean 'facl'?"),
        (["plugins", "show", "CartPol-v1"], "unknown plugin 'CartPol-v1'; did you mean 'CartPole-v1'?"),
        (["plugins", "--kind", "algos"], "unknown kind 'algos'; did you mean 'algo'? (valid: env, algo, detector)"),
        (["run", "hallway", "facl", "--set", "learning=Always"], "never (did you mean 'always'?)"),
        (["eval", "latest", "--mode", "determ"], "--mode 'determ' is not valid; choose deterministic, stochastic"),
        (["rn"], "No such command 'rn'. Did you mean 'run', 'runs'? (see 'rltool --help')"),
        (["plugins", "list"], "No such command 'list'. Valid: show. (see 'rltool plugins --help')"),
        (["run", "CartPole-v1", "ppo", "--xyzzy"], "No such option: --xyzzy (see 'rltool run --help')"),
        (["run", "CartPole-v1", "ppo", "--steps", "abc"], "Invalid value for '--steps'"),
        (["export"], "Missing argument 'table'"),
        (["run", "CartPole-v1", "ppo", "--set", 'policy_kwargs={"activation_fn": "tanh"}'], "did you mean 'Tanh'?"),
        (["run", "hallway", "facl-adaptive", "--set", "switch_a=0"],
         "switch_a=0 for facl-adaptive is out of range; it must be > 0"),
        (["run", "hallway", "facl-threshold", "--set", "threshold_std=0"],
         "threshold_std=0 for facl-threshold is out of range"),
        (["run", "hallway", "facl", "--set", "duration=0.1", "--set", "dt=0.5"], "leaves no step per episode"),
        (["run", "hallway", "facl", "--set", 'schedule={"2": {"m": -2}}'],
         "schedule[2].m=-2.0 for hallway is out of range; m must be ≥ 0.001"),
        (["run", "hallway", "facl", "--set", 'schedule={"every": 10, "ranges": {"b": [-1, 1]}}'],
         "schedule range b=-1.0 for hallway is out of range; b must be ≥ 0.0"),
        (["run", "CartPole-v1", "random", "--name", "42"], "--name '42' could never be looked up"),
        (["run", "CartPole-v1", "random", "--name", "latest"], "--name 'latest' could never be looked up"),
        (["run", "CartPole-v1", "random", "--seed", "99999999999999999999"], "--seed must be in [0, 4294967295]"),
        (["run", "CartPole-v1", "random", "--seed", "-1"], "--seed must be in [0, 4294967295], got -1"),
        (["run", "CartPole-v1", "ppo", "--set", 'kwargs={"foo": 1}'], "CartPole-v1 cannot be made with these"),
        (["run", "hallway", "facl", "--set", "m=nan"], "m='nan' for hallway: expected a finite number"),
        (["run", "CartPole-v1", "random", "--set", "x=1"], "(valid keys for random: none; for CartPole-v1: kwargs"),
        (["run", "CartPole-v1", "ppo", "--set", "gamma=1.5"],
         "gamma=1.5 for ppo is out of range; it must be in [0.0, 1.0]"),
        (["run", "CartPole-v1", "ppo", "--set", "n_steps=0"], "n_steps=0 for ppo is out of range; it must be ≥ 1"),
        (["run", "CartPole-v1", "ppo", "--set", "policy=FooPolicy"],
         "policy='FooPolicy' for ppo is not allowed; choose"),
        (["run", "CartPole-v1", "ppo", "--set", "device=tpu"], "device='tpu' is not a torch device"),
        (["export", "runs", "-o", "/proc/no/such/dir/x.csv"], "folder /proc/no/such/dir does not exist"),
        (["export", "runs", "-o", "/proc/x.csv"], "error: cannot use '/proc/x.csv': No such file or directory"),
    ],
)
def test_bad_input_exits_2_with_one_line(args: list[str], expected: str, store) -> None:
    """``store``: the database exists (empty), so that the read commands reach the input they refuse."""
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln]
    assert len(lines) == 1 and expected in lines[0], res.output
    assert "Traceback" not in res.output


def test_unwritable_db_path_names_the_path(tmp_path) -> None:
    (tmp_path / "file").write_text("")
    bad = tmp_path / "file" / "x.db"
    res = CliRunner().invoke(app, ["run", "CartPole-v1", "ppo", "--db", str(bad)])
    assert res.exit_code == 2 and str(bad) in res.output and "Traceback" not in res.output


def test_a_file_that_is_not_a_database_is_named(tmp_path) -> None:
    bad = tmp_path / "notes.db"
    bad.write_text("these are my notes, not a database\n")
    res = CliRunner().invoke(app, ["runs", "--db", str(bad)])
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert res.output.strip() == f"error: cannot open database 'sqlite:///{bad}': file is not a database"


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["runs", "--db", "{d}"], "error: cannot open database '{d}': it is a directory; give an SQLite file in it"),
        (["runs", "--db", "sqlite:///{d}"], "error: cannot open database '{d}': it is a directory"),
        (["run", "--config", "{d}"], "error: config file '{d}' is a directory; give a TOML file"),
    ],
)
def test_a_directory_given_for_a_file_is_named_as_one(tmp_path, args: list[str], expected: str) -> None:
    res = CliRunner().invoke(app, [a.format(d=tmp_path) for a in args])
    assert res.exit_code == 2 and "Traceback" not in res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(expected.format(d=tmp_path)), res.output


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ('steps = "300"', "steps = '300' should be an integer"),
        ('tags = "single"', "tags = 'single' should be a list of strings"),
        ("[params.agl]\nn_steps = 128", "[params] holds only the tables [params.env] and [params.algo]; found agl"),
        ("[params]\nn_epochs = 2", "found n_epochs"),
        ("colour = 1", "unknown key colour; valid: algo, env"),
        ("episode = 10", "unknown key episode; valid: algo, env, episodes, eval_episodes, eval_mode, name, params, "
                         "seed, set, steps, sweep, tags (did you mean 'episodes'?)"),
        ('eval_mode = "xx"', "eval_mode = 'xx' is not valid; choose deterministic, stochastic, both"),
        ('tags = ["ok", "p,q"]', "tags holds 'p,q', which contains a comma (listings use it between tags); give each "
                                 'tag as its own string: tags = ["p", "q"]'),
        ('tags = [" a"]', "tags holds ' a'; give a word without surrounding spaces"),
    ],
)
def test_bad_config_files_are_usage_errors(tmp_path, line: str, expected: str) -> None:
    cfg = tmp_path / "run.toml"
    cfg.write_text(f'env = "CartPole-v1"\nalgo = "random"\n{line}\n')
    res = CliRunner().invoke(app, ["run", "--config", str(cfg), "-q"])
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.output.strip().splitlines() if ln]
    assert len(lines) == 1 and expected in lines[0], res.output


def test_an_unusable_artifacts_directory_is_refused_before_the_run(tmp_path) -> None:
    (tmp_path / "file").write_text("")
    bad = tmp_path / "file" / "artifacts"
    res = CliRunner().invoke(app, ["run", "CartPole-v1", "random", "--episodes", "2", "--db", str(tmp_path / "a.db")],
                             env={"RLTOOL_ARTIFACTS": str(bad)})  # fmt: skip
    assert res.exit_code == 2 and res.output.startswith(f"error: cannot write checkpoints to '{bad}/"), res.output
    assert f"': '{tmp_path / 'file'}' is a file, not a directory; move it away or set RLTOOL_ARTIFACTS" in res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]  # no database file was made for the refused run
    db = str(tmp_path / "b.db")
    assert CliRunner().invoke(app, ["run", "CartPole-v1", "random", "--episodes", "1", "-q", "--db", db]).exit_code == 0
    res = CliRunner().invoke(app, ["run", "CartPole-v1", "random", "--episodes", "2", "--db", db],
                             env={"RLTOOL_ARTIFACTS": str(bad)})  # fmt: skip
    assert res.exit_code == 2 and res.output.startswith(f"error: cannot write checkpoints to '{bad}/"), res.output
    listing = CliRunner().invoke(app, ["runs", "--json", "--db", db])
    assert [r["id"] for r in json.loads(listing.output)] == [1]  # the refused run left no row


def test_version() -> None:
    from importlib.metadata import version

    res = CliRunner().invoke(app, ["--version"])
    assert res.exit_code == 0 and res.output.strip() == f"rltool {version('rltool')}"


def test_a_database_error_is_one_line_and_exit_1(tmp_path) -> None:
    """A damaged database (a table dropped by hand) fails the command in one line, without a traceback."""
    import sqlite3

    db = str(tmp_path / "broken.db")
    assert CliRunner().invoke(app, ["run", "CartPole-v1", "random", "--episodes", "2", "-q", "--db", db]).exit_code == 0
    with sqlite3.connect(db) as conn:
        conn.execute("DROP TABLE episode_rules")
        conn.execute("DROP TABLE episodes")
    res = CliRunner().invoke(app, ["show", "1", "--db", db])
    assert res.exit_code == 1 and res.output.strip() == "error: database error: no such table: episodes"


def test_init_from_a_policy_of_another_game_is_refused_before_the_run(tmp_path) -> None:
    db = str(tmp_path / "f.db")
    ok = CliRunner().invoke(app, ["run", "ball-balance", "facl", "--episodes", "2", "-q", "--name", "bb", "--db", db])
    assert ok.exit_code == 0
    res = CliRunner().invoke(app, ["run", "hallway", "facl", "--episodes", "2", "--set", "init_from=bb", "--db", db])
    assert res.exit_code == 2
    assert res.output.strip() == ("error: init_from='bb': run 1 was trained on ball-balance, this run plays hallway; "
                                  "give a run of hallway")  # fmt: skip
    res = CliRunner().invoke(app, ["run", "ball-balance", "facl", "--episodes", "2", "--set", "init_from=bb", "--set",
                                   "mfs=5", "--db", db])  # fmt: skip
    assert res.exit_code == 2
    assert res.output.strip() == "error: consequents from 'bb' have shape (2, 225); this game's FIS needs (2, 25)"
    assert CliRunner().invoke(app, ["runs", "--json", "--db", db]).output.count('"status": "failed"') == 0


def test_init_from_a_name_whose_newest_run_did_not_complete_is_refused(tmp_path) -> None:
    """A re-run stopped with Ctrl-C must not hand its half-trained policy to the next stage unnoticed."""
    import sqlite3

    db = str(tmp_path / "f.db")
    assert CliRunner().invoke(app, ["run", "hallway", "facl", "--episodes", "2", "-q", "--name", "pre",
                                    "--db", db]).exit_code == 0  # fmt: skip
    with sqlite3.connect(db) as conn:
        conn.execute("UPDATE runs SET status = 'interrupted'")
    res = CliRunner().invoke(app, ["run", "hallway", "facl", "--episodes", "2", "--set", "init_from=pre", "--db", db])
    assert res.exit_code == 2 and "the newest run named 'pre' (run 1) is interrupted; give its id" in res.output
    by_id = CliRunner().invoke(app, ["run", "hallway", "facl", "--episodes", "2", "--set", "init_from=1", "-q",
                                     "--db", db])  # fmt: skip
    assert by_id.exit_code == 0, by_id.output


def test_a_library_warning_is_one_line_naming_its_package(tmp_path) -> None:
    """SB3's batch-size warning spans three lines and quotes its own source line; the CLI shows one line."""
    import warnings

    before = warnings.showwarning
    res = CliRunner().invoke(app, ["run", "CartPole-v1", "ppo", "--steps", "20", "--set", "n_steps=10", "-q",
                                   "--db", str(tmp_path / "w.db")])  # fmt: skip
    assert res.exit_code == 0, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("warning:")]
    assert len(lines) == 1 and lines[0].startswith("warning: You have specified a mini-batch size of 64")
    assert lines[0].endswith("n_envs=1) [stable_baselines3]") and "warnings.warn(" not in res.stderr
    assert warnings.showwarning is before  # restored when the command ends


@pytest.mark.parametrize(
    "args",
    [
        ["run", "hallwy", "facl", "-e", "3"],
        ["run", "hallway", "facl", "--set", "bta=1"],
        ["run", "hallway", "facl", "-e", "0"],
        ["run", "hallway", "facl", "--seeds", "0-1", "--set", "bta=1"],
        ["eval", "1"],
        ["run", "--from", "1"],
    ],
)
def test_refused_input_leaves_no_database_file(tmp_path, args: list[str]) -> None:
    """A typo must not leave an empty database behind, which later reads would show as 'no runs' instead of saying
    there is no database there; eval and --from need a stored run, so they never create one."""
    db = tmp_path / "new.db"
    res = CliRunner().invoke(app, [*args, "--db", str(db)])
    assert res.exit_code == 2 and "Traceback" not in res.output, res.output
    assert not db.exists(), args
    if args[0] == "eval" or "--from" in args:
        assert res.output.startswith(f"error: no database at '{db}'"), res.output


def test_a_disabled_plugin_is_named_as_disabled_not_unknown(monkeypatch, cli) -> None:
    monkeypatch.setenv("RLTOOL_DISABLE_PLUGINS", "facl,fcal")
    line = ("error: algo plugin 'facl' is installed but disabled by RLTOOL_DISABLE_PLUGINS=facl,fcal (take it out of "
            "that list to use it)")
    for args in (["run", "hallway", "facl", "-e", "1"], ["plugins", "show", "facl"],
                 ["plugins", "show", "facl", "--kind", "algo"]):  # fmt: skip
        res = cli(*args)
        assert res.exit_code == 2 and res.output.strip() == line, args
    res = cli("plugins", "--kind", "detector")
    assert res.exit_code == 0
    assert res.stderr.splitlines() == [
        "note: not listed, disabled by RLTOOL_DISABLE_PLUGINS: facl",
        "note: RLTOOL_DISABLE_PLUGINS names 'fcal', which no installed plugin has; did you mean 'facl'?",
    ]


def test_help_shows_no_value_type_beside_a_flag() -> None:
    """A flag takes no value ('--json true' is refused), so the help shows none beside it; options that take one keep
    their type."""
    for args in (["show", "--help"], ["run", "--help"], ["--help"], ["plugins", "show", "--help"]):
        res = CliRunner().invoke(app, args, terminal_width=100)
        assert res.exit_code == 0
        lines = {ln.split()[1]: ln for ln in res.output.splitlines() if ln.startswith("│ --")}
        assert "<bool>" not in res.output and lines["--help"].split()[2] == "Show", args
    res = CliRunner().invoke(app, ["show", "--help"], terminal_width=100)
    lines = {ln.split()[1]: ln.split()[2] for ln in res.output.splitlines() if ln.startswith("│ --")}
    assert (lines["--last"], lines["--json"], lines["--db"]) == ("<int>", "Print", "<str>")


def test_eval_mode_without_an_evaluation_is_refused_and_counts_take_1e1(tmp_path) -> None:
    db = str(tmp_path / "m.db")
    res = CliRunner().invoke(app, ["run", "CartPole-v1", "random", "-e", "2", "--eval-mode", "both", "--db", db])
    assert res.exit_code == 2 and res.output.strip() == (
        "error: --eval-mode says how the final evaluation plays, but there is none: give --eval-episodes N too")
    res = CliRunner().invoke(app, ["run", "CartPole-v1", "random", "--episodes", "2", "--eval-episodes", "1e0",
                                   "--seed", "1e1", "--json", "--db", db])  # fmt: skip
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["seed"] == 10 and summary["eval_deterministic"]["episodes"] == 1
    res = CliRunner().invoke(app, ["run", "CartPole-v1", "random", "--episodes", "2", "--seed", "1.5", "--db", db])
    assert res.exit_code == 2 and "'1.5' is not a whole number" in res.output


def test_a_config_file_without_env_or_algo_says_what_it_lacks(tmp_path) -> None:
    empty, half = tmp_path / "e.toml", tmp_path / "h.toml"
    empty.write_text("")
    half.write_text('env = "hallway"\n')
    db = str(tmp_path / "c.db")
    res = CliRunner().invoke(app, ["run", "--config", str(empty), "--db", db])
    assert res.exit_code == 2 and res.output.strip() == (
        f'error: {empty} gives no env and algo: add env = "..." and algo = "..." to it, or give ENV ALGO on the '
        "command line")  # fmt: skip
    res = CliRunner().invoke(app, ["run", "--config", str(half), "--db", db])
    assert res.exit_code == 2 and f'{half} gives no algo: add algo = "..." to it' in res.output
    assert CliRunner().invoke(app, ["run", "--config", str(half), "hallway", "facl", "-e", "1", "-q", "--db",
                                    db]).exit_code == 0  # fmt: skip


@pytest.mark.parametrize(
    "args",
    [
        ["CartPole-v1", "sac", "--steps", "256"],  # the pairing
        ["CartPole-v1", "sac", "--steps", "256", "--seeds", "0-1"],  # a sweep's
        ["hallway", "facl", "-e", "2", "--set", "init_from=nonexistent"],  # a source the store must hold
    ],
)
def test_a_first_run_refused_by_a_check_that_needs_the_store_leaves_no_database(tmp_path, args) -> None:
    db = tmp_path / "first.db"
    res = CliRunner().invoke(app, ["run", *args, "--db", str(db)])
    assert res.exit_code == 2 and res.output.startswith("error: "), res.output
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no file, no -wal/-shm, no artifacts folder
    assert CliRunner().invoke(app, ["run", "CartPole-v1", "random", "-e", "1", "-q", "--db", str(db)]).exit_code == 0
    res = CliRunner().invoke(app, ["run", *args, "--db", str(db)])  # into an existing file: refused, the file stays
    assert res.exit_code == 2 and db.exists()


@pytest.mark.parametrize(("key", "hint"), [
    ("normalize", "rltool has no VecNormalize (the Zoo's normalize)"),
    ("n_timesteps", "the budget is --steps N (the Zoo's n_timesteps), or --episodes N"),
])  # fmt: skip
def test_a_zoo_key_says_what_to_do_instead_of_a_near_name(cli, key: str, hint: str) -> None:
    res = cli("run", "CartPole-v1", "ppo", "--set", f"{key}=1")
    assert res.exit_code == 2
    assert res.output.startswith(f"error: unknown parameter '{key}'; {hint}"), res.output
    assert "did you mean" not in res.output


def test_a_key_set_twice_takes_the_last_value_with_a_note(cli) -> None:  # noqa: ANN001
    res = cli("run", "hallway", "facl", "--episodes", "2", "--seed", "0", "-q", "--set", "alpha=0.5",
              "--set", "alpha=0.6", "--set", "beta=0.2", "--set", "beta=0.2", "--json")  # fmt: skip
    assert res.exit_code == 0, res.output
    assert res.stderr.splitlines() == ["note: --set alpha is given twice (0.5, then 0.6): alpha=0.6 is used"]
    from rltool.store import read
    from rltool.store.db import open_store

    run = read.run(open_store(None, create=False), 1)
    assert (run["algo_params"]["alpha"], run["algo_params"]["beta"]) == (0.6, 0.2)  # the same value twice: no note
    res = cli("run", "hallway", "facl", "--episodes", "2", "--seeds", "0,1", "-q", "--set", "alpha=0.5",
              "--set", "alpha=0.6")  # fmt: skip
    assert res.exit_code == 0, res.output
    assert [ln for ln in res.stderr.splitlines() if "given twice" in ln] == [
        "note: --set alpha is given twice (0.5, then 0.6): alpha=0.6 is used"]  # once for the sweep, not per seed


def test_a_config_file_not_in_utf8_is_one_line(cli, tmp_path) -> None:  # noqa: ANN001
    cfg = tmp_path / "latin1.toml"
    cfg.write_bytes('env = "hallway"\nalgo = "facl"\nepisodes = 5\nname = "café"\n'.encode("latin-1"))
    res = cli("run", "--config", str(cfg))
    assert res.exit_code == 2
    assert res.output.strip() == (f"error: config file '{cfg}' is not UTF-8 text (TOML is UTF-8): byte 0xe9 on line 4 "
                                  "cannot be read; save it as UTF-8")  # fmt: skip
    cfg.write_text('env = "hallway"\nalgo = "facl"\nepisodes = 2\nname = "café"\n', encoding="utf-8")
    assert cli("run", "--config", str(cfg), "-q").exit_code == 0  # the same in UTF-8 runs
