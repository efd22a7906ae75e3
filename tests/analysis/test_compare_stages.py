"""``--from`` stages are not seeds: a filter leaves out a stage whose parent it selects; named, it is noted."""

from __future__ import annotations

import json

import pytest

PPO = ("CartPole-v1", "ppo", "--steps", "64", "--set", "n_steps=32", "--set", "batch_size=32", "--tag", "exp")
STAGE_NOTE = "run 3 continues run 2 (a --from stage, from its trained weights): not an independent seed, though " \
             "counted as one"  # fmt: skip
LEFT_OUT = "left out run 3, a --from stage of run 2 (continued from its trained weights, not a seed); name it to " \
           "include it"  # fmt: skip


@pytest.fixture
def staged(cli) -> None:
    """PPO seeds 0 and 1 tagged exp (runs 1, 2), run 3 continuing run 2 with its tags, and a random run 4."""
    for seed in ("0", "1"):
        assert cli("run", *PPO, "--seed", seed, "-q").exit_code == 0
    res = cli("run", "--from", "2", "-q")
    assert res.exit_code == 0, res.output
    assert cli("run", "CartPole-v1", "random", "--episodes", "3", "--seed", "1", "-q").exit_code == 0


def _compare(cli, *args: str) -> dict:
    res = cli("compare", *args, "--window", "1", "--json")
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def test_a_filter_leaves_out_a_stage_whose_parent_it_selects(cli, staged) -> None:
    data = _compare(cli, "--tag", "exp")
    assert [s["run_id"] for s in data["seeds"]] == [1, 2]
    assert data["groups"][0]["n_seeds"] == 2
    assert data["notes"][0] == LEFT_OUT
    assert not any("identical config" in n or "continues" in n for n in data["notes"])
    assert [s["run_id"] for s in _compare(cli, "--algo", "ppo")["seeds"]] == [1, 2]  # any filter, not only a tag
    assert cli("tag", "3", "--add", "cont").exit_code == 0  # a filter that does not select its parent keeps it
    alone = _compare(cli, "--tag", "cont")
    assert [s["run_id"] for s in alone["seeds"]] == [3] and not any("--from" in n for n in alone["notes"])


def test_named_with_its_parent_a_stage_counts_with_a_note_saying_it_continues_it(cli, staged) -> None:
    data = _compare(cli, "1", "2", "3")
    assert [s["run_id"] for s in data["seeds"]] == [1, 2, 3]
    assert STAGE_NOTE in data["notes"]
    assert not any("identical config" in n for n in data["notes"])  # the same seed and config: a stage, said so


def test_plots_selected_by_tag_leave_the_stage_out_and_named_ones_say_it_continues(cli, staged, tmp_path) -> None:
    for kind in ("curves", "profile"):
        res = cli("plot", kind, "--tag", "exp", "-o", str(tmp_path / f"{kind}.png"))
        assert res.exit_code == 0, res.output
        assert f"note: {LEFT_OUT}" in res.output and "continues" not in res.output.replace(LEFT_OUT, "")
        res = cli("plot", kind, "2", "3", "-o", str(tmp_path / f"{kind}2.png"))
        assert res.exit_code == 0 and f"note: {STAGE_NOTE}" in res.output, res.output


FRESH_LEFT_OUT = "left out run 2, a fresh --from stage of run 1 (it repeats run 1's seed from new weights, so it " \
                 "replays its random stream: not a seed); name it to include it"  # fmt: skip
FRESH_NOTE = "run 2 repeats run 1's seed from new weights (a fresh --from stage: it replays run 1's random stream): " \
             "not an independent seed, though counted as one"  # fmt: skip


@pytest.fixture
def fresh(cli) -> None:
    """Random seed 3 tagged r (run 1), then fresh stages of it (random keeps no weights): run 2 with its seed, run
    3 with seed 9."""
    assert cli("run", "CartPole-v1", "random", "--episodes", "4", "--seed", "3", "--tag", "r", "-q").exit_code == 0
    assert cli("run", "--from", "1", "--episodes", "2", "-q").exit_code == 0
    assert cli("run", "--from", "1", "--episodes", "2", "--seed", "9", "-q").exit_code == 0


def test_a_fresh_stage_with_its_parents_seed_replays_it_and_is_no_seed(cli, fresh, store) -> None:
    from rltool.store import read

    returns = read.episodes(store, [1, 2], columns=("run_id", "episode", "return")).sort_values("episode")
    by_run = {r: g["return"].tolist() for r, g in returns.groupby("run_id")}
    assert by_run[2] == by_run[1][:2]  # its episodes are run 1's first ones, return for return
    data = _compare(cli, "--tag", "r")
    assert [s["run_id"] for s in data["seeds"]] == [1, 3]  # run 3, another seed from new weights, stays a seed
    assert data["notes"][0] == FRESH_LEFT_OUT
    named = _compare(cli, "1", "2", "3")
    assert [s["run_id"] for s in named["seeds"]] == [1, 2, 3]
    assert FRESH_NOTE in named["notes"] and not any("run 3" in n and "seed" in n for n in named["notes"])


def test_a_fresh_stage_with_another_seed_stays_a_seed(cli, fresh) -> None:
    data = _compare(cli, "1", "3")
    assert [s["run_id"] for s in data["seeds"]] == [1, 3]
    assert not any("--from" in n for n in data["notes"])


def test_export_compare_of_all_runs_leaves_out_the_stage_as_compare_does(cli, staged) -> None:
    res = cli("export", "compare-seeds", "-f", "csv")
    assert res.exit_code == 0, res.output
    import io

    import pandas as pd

    assert pd.read_csv(io.StringIO(res.stdout))["run_id"].tolist() == [1, 2, 4]
    assert f"note: {LEFT_OUT}" in res.stderr


def test_an_evaluation_named_with_its_run_is_noted_as_a_replay_not_a_seed(cli, staged) -> None:
    """An `rltool eval` run plays its parent's weights again: named with the parent, it counts, with a note, and its
    budget (one episode, no steps) is not reported as a config the group mixes."""
    assert cli("run", *PPO, "--seed", "5", "--eval-episodes", "2", "-q").exit_code == 0  # run 5
    assert cli("eval", "5", "--episodes", "2", "--mode", "deterministic", "-q").exit_code == 0  # run 6
    data = _compare(cli, "5", "6", "--mode", "deterministic")
    assert [s["run_id"] for s in data["seeds"]] == [5, 6]
    assert ("run 6 replays run 5's final checkpoint (an rltool eval run): not an independent seed, though counted "
            "as one") in data["notes"]  # fmt: skip
    assert not any("mixes configs" in n for n in data["notes"]), data["notes"]


def test_a_named_run_the_filters_do_not_select_is_named_in_a_note(cli, staged) -> None:
    data = _compare(cli, "1", "4", "--algo", "ppo")
    assert [s["run_id"] for s in data["seeds"]] == [1]
    assert "left out run 4: not of algo 'ppo'" in data["notes"]
    res = cli("export", "summary", "1", "4", "--algo", "ppo", "-f", "json")
    assert res.exit_code == 0 and "note: left out run 4: not of algo 'ppo'" in res.stderr
    assert [r["run_id"] for r in json.loads(res.stdout)] == [1]
