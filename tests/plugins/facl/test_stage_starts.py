"""Where a ``--from`` stage of a FACL run starts: the parent's final consequents unless the stage gives init_from,
its final switch unless the stage gives switch_from, each on its own and whatever the text given; and a source run
of another game is named as such whatever the shapes of its consequents."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rltool.plugins.algos.facl.policy import FINAL_KIND, FACLPolicy, load_consequents
from rltool.store import read

SCHED = json.dumps({"every": 8, "seed": 3})


def _numbers(store, run_id: int):  # noqa: ANN001, ANN202
    eps = read.episodes(store, run_id).sort_values(["episode", "agent"])
    return eps[["agent", "episode", "return", "length", "td_mean", "td_std", "learning"]].reset_index(drop=True)


def _loaded(store, run_id: int) -> list[tuple[str, str, str]]:  # noqa: ANN001
    """(param, ref, the run folder of the file) of each ``loaded`` event."""
    data = read.events(store, run_id, kind="loaded")["data"]
    return [(d["param"], d["ref"], d["path"].split("/")[-2]) for d in data]


def _final(store, run_id: int) -> FACLPolicy:  # noqa: ANN001
    return load_consequents(read.artifacts(store, run_id, kind=FINAL_KIND)["path"].iloc[-1])


def _note_lines(output: str) -> list[str]:
    return [line for line in output.splitlines() if line.startswith("note: this run")]


@pytest.fixture
def three_runs(cli):  # noqa: ANN001, ANN201
    """Run 1 'pre' (facl), run 2 'sw' (a switch trained from pre), run 3 'ad' (from pre with sw's switch)."""
    assert cli("run", "hallway", "facl", "--episodes", "12", "--seed", "1", "-q", "--name", "pre").exit_code == 0
    assert cli("run", "hallway", "facl-adaptive", "--episodes", "16", "--seed", "2", "-q", "--name", "sw",
               "--set", "init_from=pre", "--set", f"schedule={SCHED}").exit_code == 0  # fmt: skip
    assert cli("run", "hallway", "facl-adaptive", "--episodes", "16", "--seed", "5", "-q", "--name", "ad", "--set",
               "init_from=pre", "--set", "switch_from=sw", "--set", f"schedule={SCHED}").exit_code == 0  # fmt: skip


def test_a_stage_giving_init_from_sets_it_whatever_its_text(cli, store, three_runs) -> None:  # noqa: ANN001
    """init_from=pre, the parent's own text, was taken for 'not set by the stage': the stage went on from the
    parent's consequents, while init_from=1 (the same run by id) loaded run 1."""
    by_name = cli("run", "--from", "ad", "--episodes", "6", "--seed", "7", "--set", "init_from=pre")  # run 4
    assert by_name.exit_code == 0, by_name.output
    by_id = cli("run", "--from", "ad", "--episodes", "6", "--seed", "7", "--set", "init_from=1")  # run 5
    assert by_id.exit_code == 0, by_id.output
    assert _loaded(store, 4) == [("init_from", "pre", "run-1"), ("--from", "3", "run-3")]
    assert _loaded(store, 5) == [("init_from", "1", "run-1"), ("--from", "3", "run-3")]
    switch_note = ("note: this run starts from the consequents of init_from={!r} and continues with run 3's final "
                   "learning switch (set switch_from to load another switch)")  # fmt: skip
    assert _note_lines(by_name.output) == [switch_note.format("pre")]
    assert _note_lines(by_id.output) == [switch_note.format("1")]
    assert _numbers(store, 4).equals(_numbers(store, 5))
    # recorded as the source the stage gave, before it started (what diff and compare show), either way
    for run_id in (4, 5):
        sources = read.run(store, run_id)["config"]["sources"]
        assert sources["init_from"]["run"] == 1 and "switch_from" not in sources, sources
    # the same for switch_from: its parent's text is the stage's own choice, so the switch is sw's, not ad's
    same_switch = cli("run", "--from", "ad", "--episodes", "6", "--seed", "7", "--set", "switch_from=sw")  # run 6
    assert same_switch.exit_code == 0, same_switch.output
    assert _loaded(store, 6) == [("--from", "3", "run-3"), ("switch_from", "sw", "run-2")]
    assert _note_lines(same_switch.output) == [
        "note: this run continues from run 3's final consequents, with the learning switch of switch_from='sw' (set "
        "init_from to start from another policy)"]  # fmt: skip


def test_a_stage_setting_one_source_takes_the_other_from_its_parent(cli, store, three_runs) -> None:  # noqa: ANN001
    """A stage that set init_from only threw the parent's trained switch away and loaded the switch_from it
    inherited (sw's); it must play exactly as a run started by hand from run 1 with the parent's final switch."""
    frozen = ("--set", "switch_train=false")  # the final switch is then the one the run started with
    staged = cli("run", "--from", "ad", "--episodes", "10", "--seed", "7", "--set", "init_from=1", *frozen)  # run 4
    assert staged.exit_code == 0, staged.output
    assert _loaded(store, 4) == [("init_from", "1", "run-1"), ("--from", "3", "run-3")]
    assert set(read.run(store, 4)["config"]["sources"]) == {"init_from"}
    assert cli("run", "hallway", "facl-adaptive", "--episodes", "10", "--seed", "7", "-q", "--set", "init_from=1",
               "--set", "switch_from=ad", "--set", f"schedule={SCHED}", *frozen).exit_code == 0  # run 5, fmt: skip
    assert _numbers(store, 4).equals(_numbers(store, 5))
    switch = {run: _final(store, run).switch_actor for run in (2, 3, 4)}
    np.testing.assert_array_equal(switch[4], switch[3])
    assert not np.array_equal(switch[4], switch[2])
    # and the other way round: switch_from given, the consequents are the parent's
    other = cli("run", "--from", "ad", "--episodes", "10", "--seed", "7", "-q", "--set", "switch_from=2")  # run 6
    assert other.exit_code == 0, other.output
    assert _loaded(store, 6) == [("--from", "3", "run-3"), ("switch_from", "2", "run-2")]
    assert cli("run", "hallway", "facl-adaptive", "--episodes", "10", "--seed", "7", "-q", "--set", "init_from=ad",
               "--set", "switch_from=sw", "--set", f"schedule={SCHED}").exit_code == 0  # run 7, fmt: skip
    assert _numbers(store, 6).equals(_numbers(store, 7))


def test_a_parent_that_saved_no_switch_leaves_the_stage_its_switch_from(cli, store, three_runs) -> None:  # noqa: ANN001
    assert cli("run", "hallway", "facl-adaptive", "--episodes", "4", "--seed", "1", "-q", "--name", "fixed", "--set",
               "init_from=pre", "--set", "switch_from=sw", "--set", "learning=always").exit_code == 0  # fmt: skip
    staged = cli("run", "--from", "fixed", "--episodes", "3", "--seed", "7", "--set", "learning=switch")  # run 5
    assert staged.exit_code == 0, staged.output
    assert _loaded(store, 5) == [("--from", "4", "run-4"), ("switch_from", "sw", "run-2")]
    assert read.run(store, 5)["config"]["sources"]["switch_from"]["run"] == 2
    assert _note_lines(staged.output) == [
        "note: this run continues from run 4's final consequents, with the learning switch of switch_from='sw', as "
        "run 4 saved none (set init_from to start from another policy)"]  # fmt: skip


@pytest.mark.parametrize("key", ["init_from", "switch_from"])
def test_a_source_run_of_another_game_is_named_whatever_its_shapes(cli, store, key: str) -> None:  # noqa: ANN001
    """A ball-balance run's consequents (2, 225) given to hallway (2, 2401) were refused by their shape, or, for
    switch_from, as a run that saved no switch; the game is what is wrong."""
    assert cli("run", "ball-balance", "facl", "--episodes", "2", "--seed", "1", "-q", "--name", "ball").exit_code == 0
    final = read.artifacts(store, 1, kind="checkpoint")["path"].iloc[-1]
    for ref in ("ball", final):
        res = cli("run", "hallway", "facl-adaptive", "--episodes", "2", "--set", f"{key}={ref}")
        assert res.exit_code == 2, res.output
        assert res.output.strip() == (f"error: {key}={ref!r}: run 1 was trained on ball-balance, this run plays "
                                      "hallway; give a run of hallway")  # fmt: skip
    assert len(read.runs(store)) == 1


def test_a_stage_does_not_look_up_again_the_sources_it_does_not_load(cli, store, three_runs) -> None:  # noqa: ANN001
    """Run 3 inherits init_from=pre and switch_from=sw; a stage of it starts from run 3's consequents and switch, so
    deleting pre and sw does not stop it, while a stage that gives init_from=pre is still refused."""
    assert cli("rm", "pre", "sw", "--yes").exit_code == 0
    res = cli("run", "--from", "ad", "--episodes", "4", "--seed", "7")
    assert res.exit_code == 0, res.output
    assert _loaded(store, 4) == [("--from", "3", "run-3")]
    assert read.run(store, 4)["config"].get("sources") is None  # it loaded none of them
    res = cli("run", "--from", "ad", "--episodes", "4", "--seed", "7", "--set", "init_from=pre")
    assert res.exit_code == 2
    assert res.output.strip().splitlines()[-1].startswith("error: init_from='pre': no run 'pre'")
