"""``rltool runs`` and ``rltool show``: limits, the last episodes of each mode and agent, hints, valid JSON."""

from __future__ import annotations

import json

import pytest


def _strict(text: str):
    """JSON that refuses NaN and Infinity (which json.loads accepts by default)."""

    def refuse(constant: str):
        raise ValueError(f"not valid JSON: {constant}")

    return json.loads(text, parse_constant=refuse)


def _table_rows(output: str) -> list[tuple[str, str, int]]:
    """(mode, agent, episode) of each row of show's episode table."""
    rows = []
    for line in output.splitlines():
        cells = [c.strip() for c in line.split("│")[1:-1]]
        if cells and cells[2].isdigit():
            rows.append((cells[0], cells[1], int(cells[2])))
    return rows


def _cartpole(cli, *extra: str) -> None:
    res = cli("run", "CartPole-v1", "random", "--episodes", "5", "--seed", "0", "-q", *extra)
    assert res.exit_code == 0, res.output


def test_show_last_lists_the_last_episodes_of_every_agent(cli) -> None:
    assert cli("run", "hallway", "facl", "--episodes", "5", "--seed", "0", "-q").exit_code == 0
    want = [("train", agent, ep) for ep in (2, 3, 4, 5) for agent in ("agent_0", "agent_1")]
    res = cli("show", "latest", "--last", "4")
    assert res.exit_code == 0
    assert "last 4 episodes (train); 2 agents each: agent_0, agent_1" in res.output
    assert _table_rows(res.output) == want
    shown = _strict(cli("show", "latest", "--last", "4", "--json").output)["last_episodes"]
    assert [(r["mode"], r["agent"], r["episode"]) for r in shown] == want


def test_show_last_lists_the_evaluation_episodes_after_the_training_ones(cli) -> None:
    _cartpole(cli, "--eval-episodes", "3")
    want = [("train", "agent", 4), ("train", "agent", 5), ("deterministic", "agent", 2), ("deterministic", "agent", 3)]
    res = cli("show", "latest", "--last", "2")
    assert res.exit_code == 0 and "last 2 episodes (train), last 2 episodes (deterministic)" in res.output
    assert _table_rows(res.output) == want
    res = cli("show", "latest")  # fewer episodes than --last: all of them, and the title says how many
    assert "last 5 episodes (train), last 3 episodes (deterministic)" in res.output
    assert len(_table_rows(res.output)) == 8
    res = cli("show", "latest", "--last", "1")  # not 'last 1 episodes'
    assert "last episode (train), last episode (deterministic)" in res.output


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["show", "--last", "-38"], "error: --last must be ≥ 1, got -38"),
        (["show", "--last", "0"], "error: --last must be ≥ 1, got 0"),
        (["runs", "--limit", "-1"], "error: --limit must be ≥ 1, got -1"),
        (["runs", "--limit", "0", "--json"], "error: --limit must be ≥ 1, got 0"),
    ],
)
def test_last_and_limit_below_one_are_usage_errors(cli, args: list[str], message: str) -> None:
    _cartpole(cli)
    res = cli(*args)
    assert res.exit_code == 2 and res.output.strip() == message


def test_runs_title_says_when_the_limit_cut_the_listing(cli) -> None:
    for _ in range(3):
        _cartpole(cli)
    res = cli("runs", "--limit", "2")
    assert res.exit_code == 0 and "2 of 3 runs (newest first; --limit to see more)" in res.output
    assert [r["id"] for r in _strict(cli("runs", "--limit", "2", "--json").stdout)] == [3, 2]  # the cut: on stderr
    assert " 3 runs " in cli("runs").output and " 3 runs " in cli("runs", "--limit", "3").output


def test_a_filter_matching_nothing_names_the_closest_stored_value(cli) -> None:
    _cartpole(cli)
    assert cli("run", "hallway", "facl", "--episodes", "2", "--seed", "0", "-q").exit_code == 0
    res = cli("runs", "--env", "CartPol-v1")
    assert res.exit_code == 0 and " 0 runs " in res.output
    assert res.output.splitlines()[-1] == (
        "no run has env 'CartPol-v1' (stored: CartPole-v1, hallway; did you mean 'CartPole-v1'?)"
    )
    res = cli("runs", "--algo", "ppoo", "--json")  # the note goes to stderr: stdout stays JSON
    assert res.exit_code == 0 and _strict(res.stdout) == []
    assert res.stderr == "no run has algo 'ppoo' (stored: facl, random)\n"
    res = cli("runs", "--algo", "rndom", "--env", "hallway")  # hallway is stored: only the algo gets a note
    note = "no run has algo 'rndom' (stored: facl, random; did you mean 'random'?)"
    assert res.output.splitlines()[-1] == note
    res = cli("runs", "--env", "hallway", "--algo", "random")  # both stored, no such pair: no note
    assert res.exit_code == 0 and " 0 runs " in res.output and "no run has" not in res.output
    assert " 1 run " in cli("runs", "--env", "hallway").output
    assert cli("runs", "--sweep", "sw").output.splitlines()[-1] == "no run has a sweep"
    assert cli("tag", "1", "--add", "base").exit_code == 0
    assert cli("runs", "--tag", "bse").output.splitlines()[-1] == "no run has tag 'bse' (stored: base; did you mean " \
                                                                    "'base'?)"  # fmt: skip


def test_runs_and_show_json_have_null_for_missing_values(cli) -> None:
    _cartpole(cli, "--eval-episodes", "2", "--name", "parent")
    assert cli("run", "--from", "parent", "--episodes", "2", "-q").exit_code == 0
    rows = _strict(cli("runs", "--json").output)
    assert [(r["id"], r["name"], r["parent_id"]) for r in rows] == [(2, None, 1), (1, "parent", None)]
    child = _strict(cli("show", "2", "--json").output)
    assert child["parent_id"] == 1 and child["finished_at"] is not None
    parent = _strict(cli("show", "parent", "--json").output)
    assert parent["parent_id"] is None and parent["name"] == "parent"
    ep = parent["last_episodes"][-1]
    assert (ep["mode"], ep["episode"], ep["td_mean"], ep["success"]) == ("deterministic", 2, None, None)


def test_rm_deletes_a_runs_data_and_files_and_keeps_its_id_taken(cli, db_path) -> None:
    from pathlib import Path

    from rltool.store import read
    from rltool.store.db import open_store

    tiny = ["--set", "n_steps=64", "--set", "batch_size=32", "--set", "n_epochs=1"]
    assert cli("run", "CartPole-v1", "ppo", "--steps", "64", "--seed", "0", "--name", "p", "-q", *tiny).exit_code == 0
    assert cli("run", "--from", "p", "-q").exit_code == 0  # run 2, a child of run 1
    store = open_store(str(db_path))
    (final,) = read.artifacts(store, 1)["path"]
    n = len(read.episodes(store, 1))
    assert Path(final).is_file() and n >= 1

    res = cli("rm", "p")  # not a terminal: it will not delete without --yes
    assert res.exit_code == 2 and "add --yes to delete without asking" in res.output
    res = cli("rm", "p", "--yes")
    assert res.exit_code == 0, res.output
    assert res.stdout.startswith(f"deleted run 1: {n} episode row{'s' if n != 1 else ''}, 1 file (")
    assert "note: run 2 was started from deleted run 1" in res.output
    assert not Path(final).exists() and not Path(final).parent.exists()
    assert read.episodes(store, 1).empty and read.artifacts(store, 1).empty
    assert read.runs(store)["id"].tolist() == [2]  # listed only when asked for
    assert read.runs(store, status="deleted")["id"].tolist() == [1]
    for ref in ("1", "p"):
        res = cli("show", ref)
        assert res.exit_code == 2 and ("run 1 was deleted ('rltool rm'): its episodes are gone, and the files in its "
                                       "database's own folders; its row is kept so that the id is not reused "
                                       "('rltool runs --status deleted')"
                                       in " ".join(res.output.split()) or "no run 'p'" in res.output)  # fmt: skip
    assert cli("run", "CartPole-v1", "random", "--episodes", "1", "-q").exit_code == 0
    assert read.resolve_run(store, "latest") == 3  # the deleted id is not given again
    assert cli("rm", "2", "3", "--yes").exit_code == 0 and read.runs(store).empty


def test_tag_adds_and_removes_tags_and_renames_one_run(cli, db_path) -> None:
    from rltool.store import read
    from rltool.store.db import open_store

    for extra in (["-t", "old"], []):
        assert cli("run", "CartPole-v1", "random", "--episodes", "1", "-q", *extra).exit_code == 0
    res = cli("tag", "1", "2", "--add", "base", "--add", "base", "--remove", "old")
    assert res.exit_code == 0 and res.stdout.splitlines() == ["run 1: tags base", "run 2: tags base"]
    assert "note: run 2 had no tag old" in res.output
    assert cli("tag", "1", "--name", "first").stdout.strip() == "run 1 'first': tags base"
    store = open_store(str(db_path))
    assert read.resolve_run(store, "first") == 1 and read.runs(store, tag="base")["id"].tolist() == [2, 1]
    for args, message in ((["1", "2", "--name", "x"], "--name changes one run; 2 were named"),
                          (["1", "--name", "7"], "reads as an id or 'latest'"),
                          (["1", "--name", ""], "--name '' is empty; give a word"),  # as run --name ''
                          (["1", "--name", "-x"], "--name '-x' starts with '-', so commands would read it as an "
                                                  "option; use a word"),
                          (["1", "--add", "x", "--remove", "x"], "tag 'x' is both added and removed; give it to "
                                                                 "--add or to --remove"),
                          (["1"], "say what to change")):  # fmt: skip
        res = cli("tag", *args)
        assert res.exit_code == 2 and message in res.output
    assert read.run(store, 1)["name"] == "first"


def test_show_names_tags_sweep_and_checkpoints(cli) -> None:
    tiny = ["--set", "n_steps=64", "--set", "batch_size=32", "--set", "n_epochs=1", "--set", "eval_freq=64",
            "--set", "eval_games=2"]  # fmt: skip
    assert cli("run", "CartPole-v1", "ppo", "--steps", "128", "--seed", "0", "-t", "a", "-t", "b", "--sweep", "s",
               "-q", *tiny).exit_code == 0  # fmt: skip
    lines = cli("show", "latest").stdout.splitlines()
    assert "tags a, b; sweep s" in lines
    (files,) = [ln for ln in lines if ln.startswith("checkpoints: ")]
    assert files.startswith("checkpoints: final (step 128); best (step ") and " stochastic return " in files
    # policy=auto and device=auto as the model was built
    assert "built with: policy MlpPolicy (ActorCriticPolicy), device cpu" in lines
    assert _strict(cli("show", "latest", "--json").stdout)["resolved"] == {
        "policy": "MlpPolicy", "policy_class": "ActorCriticPolicy", "device": "cpu"}
    _cartpole(cli)  # an algorithm that builds no model says nothing of it
    shown = cli("show", "latest")
    assert "built with" not in shown.stdout and _strict(cli("show", "latest", "--json").stdout)["resolved"] is None


def test_diff_shows_only_what_differs(cli) -> None:
    for lr in ("1e-3", "3e-4"):
        assert cli("run", "CartPole-v1", "ppo", "--steps", "64", "--seed", "2", "-q", "--set", f"learning_rate={lr}",
                   "--set", "n_steps=64", "--set", "batch_size=32", "--set", "n_epochs=1").exit_code == 0  # fmt: skip
    res = cli("diff", "1", "2", "--json")
    assert res.exit_code == 0, res.output
    keys = json.loads(res.stdout)["keys"]
    assert keys == {"algo.learning_rate": {"1": 0.001, "2": 0.0003}}  # same seed, same episodes: nothing else
    out = cli("diff", "1", "2").stdout.splitlines()
    assert out[0].startswith("runs 1, 2: 1 differ, ") and any("algo.learning_rate" in ln for ln in out)
    everything = json.loads(cli("diff", "1", "2", "--all", "--json").stdout)["keys"]
    assert everything["seed"] == {"1": 2, "2": 2} and "versions.stable-baselines3" in everything
    assert everything["tags"] == {"1": [], "2": []}
    assert cli("diff", "1").exit_code == 2 and cli("diff", "1", "latest", "2").exit_code == 0


def test_renaming_to_a_name_a_newer_run_holds_says_so(cli) -> None:
    for name in ("old", "kept"):
        assert cli("run", "CartPole-v1", "random", "--episodes", "1", "-q", "--name", name).exit_code == 0
    res = cli("tag", "old", "--name", "kept")
    assert res.exit_code == 0 and "note: run 2 is also named 'kept' and is newer" in res.output


def test_rm_a_whole_sweep(cli, db_path) -> None:
    from rltool.store import read
    from rltool.store.db import open_store

    for sweep in ("keep", "drop", "drop"):
        assert cli("run", "CartPole-v1", "random", "--episodes", "1", "-q", "--sweep", sweep).exit_code == 0
    res = cli("rm", "--sweep", "drop", "--yes")
    assert res.exit_code == 0 and res.stdout.startswith("deleted run 2: ") and "deleted run 3: " in res.stdout
    assert read.runs(open_store(str(db_path)))["sweep_id"].tolist() == ["keep"]
    for args, message in ((["--sweep", "drop"], "no runs of sweep 'drop'"), ([], "name the runs to delete"),
                          (["1", "--sweep", "keep"], "not both")):  # fmt: skip
        res = cli("rm", *args, "--yes")
        assert res.exit_code == 2 and message in res.output


def test_lineage_lists_ancestors_and_descendants_with_their_stage(cli) -> None:
    tiny = ["--set", "n_steps=64", "--set", "batch_size=32", "--set", "n_epochs=1", "-q"]
    assert cli("run", "CartPole-v1", "ppo", "--steps", "64", "--seed", "0", *tiny).exit_code == 0  # 1
    assert cli("run", "--from", "1", "--set", "learning_rate=1e-3", "-q").exit_code == 0  # 2: surgical
    assert cli("run", "--from", "2", "--set", "n_steps=32", "-q").exit_code == 0  # 3: rebuild
    assert cli("eval", "1", "--episodes", "1", "--mode", "deterministic").exit_code == 0  # 4: eval of 1
    _cartpole(cli)  # 5: unrelated
    stages = {r["id"]: r["stage"] for r in _strict(cli("runs", "--lineage", "2", "--json").output)}
    assert stages == {1: {"stage": 0, "kind": "root"}, 2: {"stage": 1, "kind": "surgical"},
                      3: {"stage": 2, "kind": "rebuild"}}  # fmt: skip
    assert sorted(r["id"] for r in _strict(cli("runs", "--lineage", "1", "--json").output)) == [1, 2, 3, 4]
    res = cli("runs", "--lineage", "1")
    assert "lineage of run 1: its ancestors and descendants" in res.output
    rows = {line.split()[0]: line for line in res.output.splitlines() if line.strip()[:1].isdigit()}
    assert rows["2"].rstrip().endswith("1 surgical") and rows["3"].rstrip().endswith("2 rebuild")
    assert rows["4"].rstrip().endswith("eval") and rows["1"].rstrip().endswith("0 root") and "5" not in rows


def test_rm_takes_a_piped_answer(db_path) -> None:
    from typer.testing import CliRunner

    from rltool.cli.main import app
    from rltool.store import read
    from rltool.store.db import open_store

    runner = CliRunner()
    for _ in range(2):
        assert runner.invoke(app, ["run", "CartPole-v1", "random", "--episodes", "1", "-q"]).exit_code == 0
    res = runner.invoke(app, ["rm", "1"], input="n\n")
    assert res.exit_code == 1 and "aborted" in res.output
    res = runner.invoke(app, ["rm", "1"], input="")
    assert res.exit_code == 2 and "stdin gave no answer: add --yes to delete without asking" in res.output
    assert read.runs(open_store(str(db_path)))["id"].tolist() == [2, 1]
    res = runner.invoke(app, ["rm", "1"], input="y\n")
    assert res.exit_code == 0 and "deleted run 1: 1 episode row" in res.output
    assert read.runs(open_store(str(db_path)))["id"].tolist() == [2]


def test_a_tag_with_a_comma_is_refused(cli, db_path) -> None:
    from rltool.store import read
    from rltool.store.db import open_store

    res = cli("run", "CartPole-v1", "random", "--episodes", "1", "-q", "--tag", "a,b")
    assert res.exit_code == 2 and "--tag 'a,b' contains a comma" in res.output
    _cartpole(cli, "--tag", "good")
    res = cli("tag", "1", "--add", "a,b")
    assert res.exit_code == 2 and res.output.strip() == (
        "error: tag 'a,b' contains a comma, which listings use between tags; give one tag per --add (--add a --add b)")
    res = cli("tag", "1", "--add", " x")  # refused by run --tag too: tags are matched exactly
    assert res.exit_code == 2 and res.output.strip() == (
        "error: tag ' x': give a word without surrounding spaces (it is matched exactly)")
    assert read.run(open_store(str(db_path)), 1)["tags"] == ["good"]


def test_show_counts_the_episode_rows_of_several_agents_as_episodes_times_agents(cli) -> None:
    assert cli("run", "hallway", "facl", "--episodes", "4", "--seed", "0", "-q").exit_code == 0
    res = cli("show", "1", "--last", "1")
    assert "rows: episode rows 8 (4 episodes × 2 agents), episode_rules" in res.output
    _cartpole(cli)
    assert "rows: episodes 5, episode_rules" in cli("show", "2", "--last", "1").output


def test_names_and_tags_that_look_like_markup_are_shown_as_typed(cli) -> None:
    for seed in ("0", "1"):
        _cartpole(cli, "--seed", seed, "--tag", "sp ace")
    assert cli("tag", "1", "--add", "[red]", "--add", "[x]", "--name", "[bold]nm").exit_code == 0
    assert cli("tag", "2", "--name", "[b]z").exit_code == 0
    for args in (("runs",), ("runs", "--lineage", "1")):
        res = cli(*args)
        assert res.exit_code == 0 and "[bold]nm [sp ace,[red],[x]]" in res.output, res.output
    res = cli("show", "1")
    assert res.exit_code == 0 and "run 1 [bold]nm  CartPole-v1" in res.output, res.output
    res = cli("diff", "1", "2")
    assert res.exit_code == 0 and "[bold]nm" in res.output and "[b]z" in res.output, res.output
    res = cli("compare", "1", "2", "--by", "name")
    assert res.exit_code == 0, res.output
    group_cells = {c.strip() for line in res.output.splitlines() for c in line.split("│")[2:3]}
    assert {"[bold]nm", "[b]z"} <= group_cells, res.output


def test_rm_asks_about_one_runs_files_or_several_runs_files(db_path) -> None:
    from typer.testing import CliRunner

    from rltool.cli.main import app

    runner = CliRunner()
    for _ in range(2):
        assert runner.invoke(app, ["run", "CartPole-v1", "random", "--episodes", "1", "-q"]).exit_code == 0
    res = runner.invoke(app, ["rm", "1"], input="n\n")
    assert "delete run 1 (1 episode) and its files? [y/N]" in res.output, res.output
    res = runner.invoke(app, ["rm", "1", "2"], input="n\n")
    assert "delete runs 1 (1 episode), 2 (1 episode) and their files? [y/N]" in res.output, res.output
    res = runner.invoke(app, ["rm", "1", "2"], input="")
    assert res.exit_code == 2 and "rm asks before deleting runs 1 (1 episode), 2 (1 episode) and stdin" in res.output
