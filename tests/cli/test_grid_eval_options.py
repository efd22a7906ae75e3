"""Grid values holding commas (JSON, tuples), eval's run spellings --eval-mode/--eval-episodes, what an evaluation
run's config says of its checkpoint and budget (show, diff), and a single run joining a sweep of another algo."""

from __future__ import annotations

import json

import pytest

from rltool.store import read
from rltool.store.db import open_store

PPO = ("run", "CartPole-v1", "ppo", "--steps", "128", "--set", "n_steps=32", "--set", "batch_size=32", "--set",
       "n_epochs=1", "--seed", "3", "-q")  # fmt: skip


def _ok(res):
    assert res.exit_code == 0, res.output
    return res


# ------------------------------------------------------------------------------------------------- grid commas
def test_split_top_cuts_only_at_top_level_commas() -> None:
    from rltool.cli.sweep import split_top

    assert split_top('{"net_arch":[64,64]},{"net_arch":[32]}') == ['{"net_arch":[64,64]}', '{"net_arch":[32]}']
    assert split_top('[4,"step"],[1,"episode"]') == ['[4,"step"]', '[1,"episode"]']
    assert split_top('"a,b",(1,2),c') == ['"a,b"', "(1,2)", "c"]
    assert split_top(r'"a\",b",c') == [r'"a\",b"', "c"]  # an escaped quote does not end the string
    assert split_top("0.1,0.2") == ["0.1", "0.2"]


@pytest.mark.parametrize("item", ["lr=1,,2", "lr=[1,2],", "lr=", "foo"])
def test_empty_grid_pieces_keep_their_message(item: str) -> None:
    from rltool.cli.sweep import parse_grid
    from rltool.errors import UsageError

    with pytest.raises(UsageError) as err:
        parse_grid([item])
    assert str(err.value) == f"--grid {item!r}: give KEY=V1,V2,... (values without commas)"


def test_a_grid_of_json_values_stores_each_value(cli, db_path) -> None:
    _ok(cli("run", "CartPole-v1", "ppo", "--steps", "64", "--set", "n_steps=32", "--set", "batch_size=32", "--set",
            "n_epochs=1", "--grid", 'policy_kwargs={"net_arch":[64,64]},{"net_arch":[32]}', "--seeds", "0",
            "--sweep", "g1", "-q"))  # fmt: skip
    store = open_store(str(db_path))
    rows = [read.run(store, i) for i in (1, 2)]
    assert [r["algo_params"]["policy_kwargs"] for r in rows] == [{"net_arch": [64, 64]}, {"net_arch": [32]}]
    assert [r["config"]["grid"] for r in rows] == [{"policy_kwargs": '{"net_arch":[64,64]}'},
                                                   {"policy_kwargs": '{"net_arch":[32]}'}]  # fmt: skip
    assert [r["sweep_id"] for r in rows] == ["g1", "g1"] and len(read.runs(store)) == 2


def test_a_grid_of_train_freq_tuples_stores_each_value(cli, db_path) -> None:
    _ok(cli("run", "CartPole-v1", "dqn", "--steps", "16", "--grid", 'train_freq=[2,"step"],[1,"episode"]', "--seed",
            "0", "-q"))  # fmt: skip
    store = open_store(str(db_path))
    rows = [read.run(store, i) for i in (1, 2)]
    assert [r["algo_params"]["train_freq"] for r in rows] == [2, [1, "episode"]]
    assert [r["config"]["grid"]["train_freq"] for r in rows] == ['[2,"step"]', '[1,"episode"]']


# ------------------------------------------------------------------------------------------------ eval spellings
def test_eval_takes_run_s_spellings_of_mode_and_episodes(cli, db_path) -> None:
    _ok(cli(*PPO))
    out = json.loads(_ok(cli("eval", "1", "--eval-mode", "deterministic", "--eval-episodes", "2", "--json")).stdout)
    assert (out["id"], out["episodes_per_mode"], [(m["mode"], m["games"]) for m in out["modes"]]) == (
        2, 2, [("deterministic", 2)])
    res = cli("eval", "1", "--eval-mode", "sometimes")
    assert res.exit_code == 2
    help_text = _ok(cli("eval", "--help")).stdout
    assert "--eval-mode" in help_text and "--eval-episodes" in help_text


# ------------------------------------------------------------------------------------- an evaluation's config
def test_an_evaluation_stores_its_checkpoint_and_no_budget_and_show_and_diff_say_so(cli, db_path) -> None:
    _ok(cli(*PPO, "--set", "save_freq=64"))
    _ok(cli("eval", "1", "--eval-mode", "both", "--eval-episodes", "3", "-q"))  # run 2: final
    _ok(cli("eval", "1", "--checkpoint", "step-64", "--episodes", "3", "-q"))  # run 3: step-64
    store = open_store(str(db_path))
    cfg = read.run(store, 2)["config"]
    assert cfg["budget"] is None and cfg["eval"] == {"episodes": 3, "mode": "both"}
    assert {k: cfg["evaluation"][k] for k in ("of_run", "checkpoint", "step", "env_regime")} == {
        "of_run": 1, "checkpoint": "final", "step": 128, "env_regime": "start"}
    shown = _ok(cli("show", "2")).stdout
    assert "evaluation of run 1: checkpoint final (step 128), 3 games per mode (both)\n" in shown
    shown = _ok(cli("show", "3")).stdout
    assert "evaluation of run 1: checkpoint step-64 (step 64), 3 games per mode (both)\n" in shown
    keys = json.loads(_ok(cli("diff", "1", "2", "--all", "--json")).stdout)["keys"]
    assert (keys["budget.steps"], keys["budget.episodes"]) == ({"1": 128, "2": None}, {"1": None, "2": None})
    assert (keys["eval.episodes"], keys["evaluation.checkpoint"]) == ({"1": 0, "2": 3}, {"1": None, "2": "final"})
    keys = json.loads(_ok(cli("diff", "2", "3", "--json")).stdout)["keys"]
    assert keys["evaluation.checkpoint"] == {"2": "final", "3": "step-64"}
    assert keys["evaluation.step"] == {"2": 128, "3": 64}
    assert "budget.steps" not in json.loads(_ok(cli("diff", "2", "3", "--all", "--json")).stdout)["keys"]


# ---------------------------------------------------------------------------------------- a run joins a sweep
def test_a_single_run_joining_a_sweep_of_another_algo_gets_the_note(cli) -> None:
    _ok(cli("run", "hallway", "facl", "--episodes", "1", "--seed", "0", "--sweep", "hsw", "-q"))
    res = _ok(cli("run", "CartPole-v1", "random", "--episodes", "1", "--seed", "1", "--sweep", "hsw", "--json"))
    assert res.stderr == ("note: sweep hsw already holds 1 run of hallway × facl; this CartPole-v1 × random run "
                          "joins them, and compare --sweep takes all (--sweep ID gives it a sweep of its own)\n")
    res = _ok(cli("run", "CartPole-v1", "random", "--episodes", "1", "--seed", "2", "--sweep", "hsw", "-q"))
    assert res.stderr == ("note: sweep hsw already holds 2 runs (1 of CartPole-v1 × random; 1 of hallway × facl); "
                          "this CartPole-v1 × random run joins them, and compare --sweep takes all (--sweep ID gives "
                          "it a sweep of its own)\n")  # fmt: skip
    res = _ok(cli("run", "hallway", "facl", "--episodes", "1", "--seed", "3", "--sweep", "only", "-q"))
    assert res.stderr == ""
    res = _ok(cli("run", "hallway", "facl", "--episodes", "1", "--seed", "4", "--sweep", "only", "-q"))
    assert res.stderr == ""  # the same env and algo: said only without --quiet
    res = _ok(cli("run", "hallway", "facl", "--episodes", "1", "--seed", "5", "--sweep", "only"))
    assert "note: sweep only already holds 2 runs; this run joins them (compare --sweep takes all)\n" in res.stderr
