"""`rltool run` end to end on real SB3 and real SQLite files, with tiny budgets."""

from __future__ import annotations

import json
import re

import numpy as np
import pandas as pd
import pytest

from rltool.store import read
from rltool.store.db import open_store

PPO_TINY = ["--set", "n_steps=64", "--set", "batch_size=32", "--set", "n_epochs=2"]


def _episodes(db_path) -> pd.DataFrame:
    store = open_store(str(db_path))
    return read.episodes(store, read.resolve_run(store, "latest"))


def test_ppo_run_fills_every_td_column_and_repeats_exactly(cli, db_path) -> None:
    args = ["run", "CartPole-v1", "ppo", "--steps", "256", "--seed", "1", "-q", *PPO_TINY]
    assert cli(*args).exit_code == 0
    first = _episodes(db_path)
    assert len(first) >= 5
    for col in ("return", "length", "td_n", "td_mean", "td_std", "td_min", "td_max"):
        assert first[col].notna().all(), col
    # one TD error per step, and CartPole pays 1 per step
    assert (first["td_n"] == first["length"]).all()
    assert (first["return"] == first["length"]).all()
    assert cli(*args).exit_code == 0
    second = _episodes(db_path)
    np.testing.assert_array_equal(first["return"].to_numpy(), second["return"].to_numpy())
    np.testing.assert_allclose(first["td_mean"].to_numpy(), second["td_mean"].to_numpy())


def test_json_summary_and_evaluation_in_both_modes(cli, db_path) -> None:
    res = cli("run", "CartPole-v1", "ppo", "--steps", "128", "--seed", "3", "--json", "--eval-episodes", "2",
              "--eval-mode", "both", "--name", "tiny", "--tag", "smoke", *PPO_TINY)  # fmt: skip
    assert res.exit_code == 0, res.output
    summary = json.loads(res.output)
    assert summary["name"] == "tiny" and summary["status"] == "completed" and summary["n_steps"] == 128
    assert summary["eval_deterministic"]["episodes"] == 2 and summary["eval_stochastic"]["episodes"] == 2
    store = open_store(str(db_path))
    eps = read.episodes(store, read.resolve_run(store, "tiny"))
    assert eps[eps["mode"] == "deterministic"]["td_n"].gt(0).all()
    train = eps[eps["mode"] == "train"].sort_values("episode").tail(100)
    assert "return_last100" not in summary and summary["window"] == len(train)  # the key names no fixed window
    assert summary["return_last"] == pytest.approx(train["return"].mean())
    assert summary["td_std_last"] == pytest.approx(train["td_std"].mean())
    arts = read.artifacts(store, summary["id"])
    assert arts["kind"].tolist() == ["checkpoint"] and len(arts["sha256"].iloc[0]) == 64


def test_td3_td_errors_are_nonzero_and_move_with_training(cli, db_path) -> None:
    res = cli("run", "Pendulum-v1", "td3", "--steps", "800", "--seed", "0", "-q", "--set", "learning_starts=200",
              "--set", "env.max_episode_steps=100")  # fmt: skip
    assert res.exit_code == 0, res.output
    eps = _episodes(db_path)
    assert len(eps) == 8 and (eps["td_n"] == 100).all()
    assert (eps["td_abs_mean"] > 0).all()
    assert eps["td_mean"].nunique() == len(eps)


def test_run_record_holds_the_resolved_config(cli, db_path) -> None:
    assert cli("run", "CartPole-v1", "a2c", "--steps", "50", "--seed", "5", "-q", "--set", "gamma=0.9",
               "--set", "env.max_episode_steps=40").exit_code == 0
    store = open_store(str(db_path))
    row = read.run(store, read.resolve_run(store, "latest"))
    assert row["algo_params"]["gamma"] == 0.9 and row["algo_params"]["n_steps"] == 5  # SB3's A2C default
    # stored as the values they resolved to, not as the strings typed
    assert row["config"]["overrides"] == {"gamma": 0.9, "env.max_episode_steps": 40} and row["seed"] == 5
    assert {"python", "torch", "gymnasium", "stable-baselines3", "rltool"} <= set(row["versions"])
    assert row["status"] == "completed" and row["n_steps"] == 50


def test_from_repeats_a_run_with_overrides(cli, db_path) -> None:
    assert cli("run", "CartPole-v1", "ppo", "--steps", "128", "--seed", "2", "-q", *PPO_TINY).exit_code == 0
    assert cli("run", "--from", "latest", "-q").exit_code == 0
    store = open_store(str(db_path))
    runs = read.runs(store).sort_values("id")
    parent, child = runs.iloc[0], runs.iloc[1]
    assert child["parent_id"] == parent["id"] and child["seed"] == parent["seed"]
    a = read.episodes(store, int(parent["id"]))["return"].tolist()
    b = read.episodes(store, int(child["id"]))["return"].tolist()
    assert a == b
    assert cli("run", "--from", str(parent["id"]), "-q", "--set", "gamma=0.5").exit_code == 0
    assert read.run(store, read.resolve_run(store, "latest"))["algo_params"]["gamma"] == 0.5


def test_config_file(cli, db_path, tmp_path) -> None:
    cfg = tmp_path / "run.toml"
    cfg.write_text('env = "CartPole-v1"\nalgo = "random"\nepisodes = 7\nseed = 4\ntags = ["cfg"]\n')
    assert cli("run", "--config", str(cfg), "-q").exit_code == 0
    eps = _episodes(db_path)
    assert len(eps) == 7 and eps["td_n"].eq(0).all()


def test_a_dotted_key_in_a_config_set_table_is_a_prefixed_parameter(cli, db_path, tmp_path) -> None:
    """TOML reads `env.dt = 0.05` as a table `env`: [set] takes it as the key env.dt, as --set env.dt=0.05."""
    cfg = tmp_path / "run.toml"
    cfg.write_text('env = "hallway"\nalgo = "facl"\nepisodes = 2\n[set]\nenv.dt = 0.05\nalgo.beta = 0.2\nsigma = 0.5\n')
    res = cli("run", "--config", str(cfg), "-q")
    assert res.exit_code == 0, res.output
    row = read.run(open_store(str(db_path)), 1)
    assert (row["env_params"]["dt"], row["algo_params"]["beta"], row["algo_params"]["sigma"]) == (0.05, 0.2, 0.5)


def test_the_readme_config_example_runs_as_documented(cli, db_path, tmp_path) -> None:
    """Every key of README.md's config example is accepted and lands where the comments say."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    start = text.index("```toml\n") + len("```toml\n")
    cfg = tmp_path / "run.toml"
    cfg.write_text(text[start : text.index("```", start)].replace("episodes = 500", "episodes = 3"))
    assert cli("run", "--config", str(cfg), "-q", "--seed", "2").exit_code == 0
    store = open_store(str(db_path))
    row = read.run(store, read.resolve_run(store, "hallway-pretrain"))
    assert (row["seed"], row["sweep_id"], row["tags"]) == (2, "hallway-lr", ["fuzzy", "pretrain"])
    assert row["algo_params"]["beta"] == 0.1 and row["algo_params"]["sigma"] == 0.5
    assert row["env_params"]["first_input"] == "position" and row["env_params"]["schedule"] == {"301": {"m": 0.5}}
    assert len(_episodes(db_path)) == 6  # 3 episodes × 2 agents


def test_runs_and_show_list_what_was_stored(cli) -> None:
    assert cli("run", "CartPole-v1", "random", "--episodes", "3", "--seed", "0", "-q", "--name", "r0").exit_code == 0
    res = cli("runs", "--json")
    rows = json.loads(res.output)
    assert rows[0]["name"] == "r0" and rows[0]["status"] == "completed" and rows[0]["n_episodes"] == 3
    res = cli("show", "r0")
    assert res.exit_code == 0 and "CartPole-v1 × random" in res.output and "last 3 episodes" in res.output


def test_tables_in_an_80_column_pipe_keep_every_id_and_number_whole(cli) -> None:
    """A narrow output (the test runner's 80 columns) widens the table instead of cropping its cells."""
    name = "a-run-name-long-enough-to-push-the-table-past-eighty-columns"
    res = cli("run", "CartPole-v1", "random", "--episodes", "12", "--seed", "123456", "-q", "--name", name,
              "--tag", "some-tag")  # fmt: skip
    assert res.exit_code == 0
    row = json.loads(cli("runs", "--json").output)[0]
    listing = cli("runs").output
    line = next(ln for ln in listing.splitlines() if name in ln)
    assert len(line) > 80 and f" {row['id']} " in line and " 123456 " in line and f" {row['n_steps']} " in line
    shown = cli("show", name, "--last", "12").output
    assert "…" not in shown and " 12 " in shown


def test_the_summary_reports_each_agent_and_each_evaluation_mode(cli) -> None:
    res = cli("run", "territory", "facl", "--episodes", "3", "--seed", "1")
    line = next(ln for ln in res.output.splitlines() if ln.startswith("run 1 completed"))
    assert "3 episodes" in line and "mean return (last 3) defender " in line and ", invader " in line
    res = cli("run", "territory", "facl", "--episodes", "2", "--seed", "1", "--eval-episodes", "4")
    assert any(ln.startswith("eval deterministic: 4 games, mean return defender ") for ln in res.output.splitlines())
    res = cli("run", "CartPole-v1", "random", "--episodes", "4", "--seed", "0", "--eval-episodes", "2",
              "--eval-mode", "both")  # fmt: skip
    lines = res.output.splitlines()
    assert any(ln.startswith("eval deterministic: 2 games, mean return ") for ln in lines), res.output
    assert any(ln.startswith("eval stochastic: 2 games, mean return ") for ln in lines), res.output


def test_a_step_budget_inside_one_rollout_is_announced_and_overrun(cli, db_path) -> None:
    res = cli("run", "CartPole-v1", "ppo", "--steps", "40", "--seed", "0", "--set", "n_steps=32",
              "--set", "batch_size=32", "--set", "n_epochs=1")  # fmt: skip
    assert "note: ppo learns in whole rollouts of n_steps × n_envs = 32 steps" in res.output
    store = open_store(str(db_path))
    assert read.run(store, read.resolve_run(store, "latest"))["n_steps"] == 64


def test_a_reused_name_is_announced(cli) -> None:
    assert cli("run", "CartPole-v1", "random", "--episodes", "1", "--name", "again", "-q").exit_code == 0
    res = cli("run", "CartPole-v1", "random", "--episodes", "1", "--name", "again")
    assert "note: run 1 is also named 'again'; 'again' will mean this new run (the newest)" in res.output


def test_a_stochastic_evaluation_of_a_deterministic_actor_is_announced(cli, db_path) -> None:
    note = "note: td3's actor is deterministic and action_noise_sigma is 0"
    tiny = ["--steps", "60", "--seed", "0", "--set", "learning_starts=50"]
    res = cli("run", "Pendulum-v1", "td3", *tiny, "--eval-episodes", "1", "--eval-mode", "both")
    assert res.exit_code == 0 and note in res.output
    res = cli("run", "Pendulum-v1", "td3", *tiny, "--eval-episodes", "1", "--eval-mode", "deterministic")
    assert res.exit_code == 0 and note not in res.output
    res = cli("run", "Pendulum-v1", "td3", *tiny, "--set", "eval_freq=50")  # periodic: deterministic by default
    assert res.exit_code == 0 and note not in res.output
    res = cli("run", "Pendulum-v1", "td3", *tiny, "--set", "eval_freq=50", "--set", "eval_modes=both")
    assert res.exit_code == 0 and note in res.output
    res = cli("run", "Pendulum-v1", "td3", *tiny, "--set", "action_noise_sigma=0.3", "--eval-episodes", "1",
              "--eval-mode", "both")  # fmt: skip
    assert res.exit_code == 0 and note not in res.output


def test_from_a_parent_without_a_final_checkpoint_is_a_fresh_stage_and_says_so(cli, db_path) -> None:
    tiny = ["--set", "n_steps=64", "--set", "batch_size=32", "--set", "n_epochs=1"]
    assert cli("run", "CartPole-v1", "ppo", "--steps", "64", "-q", "--name", "nock", "--set", "save_checkpoint=false",
               *tiny).exit_code == 0  # fmt: skip
    res = cli("run", "--from", "nock", "--set", "learning_rate=1e-3", "-q")
    assert res.exit_code == 0 and "note: run 1 kept no final checkpoint" in res.output
    store = open_store(str(db_path))
    assert read.run(store, 2)["config"]["lineage"]["kind"] == "fresh"


def test_command_line_eval_episodes_0_and_config_settings_with_from_win(cli, db_path, tmp_path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text('env = "CartPole-v1"\nalgo = "random"\nepisodes = 2\neval_episodes = 3\nname = "fromfile"\n'
                   'sweep = "s1"\n')  # fmt: skip
    assert cli("run", "--config", str(cfg), "--eval-episodes", "0", "-q").exit_code == 0
    store = open_store(str(db_path))
    assert set(read.episodes(store, 1)["mode"]) == {"train"}  # the command line's 0 beat the file's 3
    assert cli("run", "--from", "1", "--config", str(cfg), "--name", "cli", "-q").exit_code == 0
    row = read.run(store, 2)
    assert (row["name"], row["sweep_id"], row["n_episodes"]) == ("cli", "s1", 2)  # file over parent, CLI over file
    assert len(read.episodes(store, 2, mode="deterministic")) == 3


def test_both_budgets_stop_at_whichever_runs_out_first_and_say_which(cli) -> None:
    res = cli("run", "CartPole-v1", "random", "--episodes", "50", "--steps", "30", "--seed", "0")
    assert res.exit_code == 0, res.output
    assert "(the step budget, 30, ran out before the episode budget, 50)" in res.output
    res = cli("run", "CartPole-v1", "random", "--episodes", "2", "--steps", "100000", "--seed", "0", "--json")
    summary = json.loads(res.output)
    assert summary["n_episodes"] == 2 and summary["stopped_by"] == "episodes"
    assert summary["budget"] == {"episodes": 2, "steps": 100000}
    res = cli("run", "CartPole-v1", "random", "--episodes", "2", "--seed", "0", "--json")
    assert json.loads(res.output)["budget"] == {"episodes": 2, "steps": None}  # one budget: no stopped_by
    assert "stopped_by" not in json.loads(res.output)
    res = cli("run", "CartPole-v1", "random", "--episodes", "2", "--seed", "0")
    assert "ran out before" not in res.output
    res = cli("run", "CartPole-v1", "random", "--steps", "5", "--seed", "0")  # no episode finishes in 5 steps
    assert res.exit_code == 0 and "0 episodes, 5 steps" in res.output and "mean return" not in res.output


def test_a_step_budget_passed_at_an_episode_end_is_said(cli) -> None:
    """FACL plays whole episodes: a step budget ends with the episode that reaches it, and the last line says so."""
    res = cli("run", "hallway", "facl", "--steps", "100", "--seed", "0")
    assert res.exit_code == 0, res.output
    assert ("1 episode, 217 steps in" in res.output
            and "(a step budget of 100 ends with the episode or rollout that reaches it)" in res.output)  # fmt: skip
    res = cli("run", "hallway", "facl", "--steps", "100", "--episodes", "3", "--seed", "0")
    assert ("(the step budget, 100, ran out before the episode budget, 3, at the end of the episode or rollout that "
            "reached it)") in res.output  # fmt: skip
    res = cli("run", "hallway", "facl", "--steps", "217", "--seed", "0")  # reached exactly: nothing to say
    assert "217 steps in" in res.output and "step budget" not in res.output


def test_the_bar_of_a_multi_agent_run_names_the_agent_whose_return_it_shows(cli) -> None:
    res = cli("run", "hallway", "facl", "--episodes", "3", "--seed", "0")
    assert res.exit_code == 0, res.output
    bar = next(line for line in res.output.splitlines() if "3/3 eps" in line)
    assert "(agent_0)" in bar and "agent_1" not in bar
    res = cli("run", "CartPole-v1", "random", "--episodes", "3", "--seed", "0")
    assert "(agent)" not in next(line for line in res.output.splitlines() if "3/3 eps" in line)


def test_the_bar_fits_an_80_column_terminal_whole(cli, monkeypatch) -> None:
    """Count, return, TD std and time all readable at 80 columns (they were cut to '0:0…'); the bar takes the rest."""
    monkeypatch.setenv("COLUMNS", "80")
    res = cli("run", "territory", "facl", "--episodes", "30", "--seed", "0")
    assert res.exit_code == 0, res.output
    bar = next(line for line in res.output.splitlines() if "30/30 eps" in line)
    assert len(bar) <= 80 and "…" not in bar, bar
    assert re.fullmatch(r"train ━+ 30/30 eps return -?[\d.]+ \((invader|defender)\) td_std [\d.e-]+ \d+:\d\d:\d\d",
                        bar.rstrip()), bar
    res = cli("run", "territory", "facl", "--episodes", "3", "--seed", "0", "--eval-episodes", "3", "--eval-mode",
              "both")  # the evaluation bars, whose label is longer: their time was cut  # fmt: skip
    bars = [line for line in res.output.splitlines() if line.startswith("eval ") and "━" in line]
    assert len(bars) == 2 and all(len(b) <= 80 and "…" not in b and re.search(r" \d+:\d\d:\d\d$", b.rstrip())
                                  for b in bars), bars  # fmt: skip


def test_start_notes_are_printed_with_quiet_and_the_name_note_only_for_a_run_that_starts(cli) -> None:
    sched = '{"501": {"m": 0.5}}'
    first = cli("run", "hallway", "facl", "--episodes", "2", "-q", "--name", "x", "--set", f"schedule={sched}")
    assert first.exit_code == 0
    assert first.stderr.strip() == ("note: schedule change at episode 501 lies beyond the budget of 2 episodes: it "
                                    "will not happen")  # fmt: skip
    refused = cli("run", "hallway", "facl", "--episodes", "2", "--name", "x", "--set", "foo=1")
    assert refused.exit_code == 2 and "is also named" not in refused.output  # no run took the name
    second = cli("run", "hallway", "facl", "--episodes", "2", "-q", "--name", "x")
    assert second.stderr.strip() == "note: run 1 is also named 'x'; 'x' will mean this new run (the newest)"


def test_budgets_may_be_written_as_in_papers(cli, tmp_path) -> None:
    """1e3 and 1_000 are 1000 (RL Zoo configs and papers write budgets so); 2.5 is refused naming the option."""
    for text, want in (("1e3", 1000), ("1_000", 1000), ("2E1", 20)):
        res = cli("run", "CartPole-v1", "random", "--steps", text, "--seed", "0", "--json")
        assert res.exit_code == 0 and json.loads(res.output)["budget"]["steps"] == want, res.output
    res = cli("run", "CartPole-v1", "random", "--episodes", "2.5")
    assert res.exit_code == 2 and res.output.strip() == (
        "error: Invalid value for '--episodes' / '-e': '2.5' is not a whole number (e.g. 20000, 20_000 or 2e4) (see "
        "'rltool run --help')")
    cfg = tmp_path / "c.toml"
    cfg.write_text('env = "CartPole-v1"\nalgo = "random"\nsteps = 3e1\n')
    res = cli("run", "--config", str(cfg), "--seed", "0", "--json")
    assert res.exit_code == 0 and json.loads(res.output)["budget"]["steps"] == 30
    cfg.write_text('env = "CartPole-v1"\nalgo = "random"\nsteps = 30.5\n')
    res = cli("run", "--config", str(cfg))
    assert res.exit_code == 2 and "steps = 30.5 should be an integer" in res.output


def test_a_bar_whose_run_ended_shows_the_time_taken_not_a_time_left() -> None:
    """Interrupted, or stopped by the other budget: the bar is short of its total, and says how long it ran."""
    from rich.progress import Progress

    from rltool.cli.run import _time_column

    column = _time_column()
    progress = Progress(column, auto_refresh=False)
    task_id = progress.add_task("train", total=100, completed=0)
    task = progress.tasks[task_id]
    task.start_time = task.stop_time = None
    progress.start_task(task_id)
    task.start_time -= 75.0  # it has run 75 s
    progress.update(task_id, completed=40)
    assert str(column.render(task)) != "0:01:15"  # still running: a time left
    progress.update(task_id, ended=True)
    progress.stop_task(task_id)
    assert str(column.render(task)) == "0:01:15"
