"""Real runs through the CLI on tiny budgets: every game, the three plugins, snapshots, init_from."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rltool.plugins.algos.facl.policy import FINAL_KIND, SNAPSHOT_KIND, load_consequents
from rltool.store import read


@pytest.mark.parametrize(("game", "n_rules"), [("hallway", 2401), ("ball-balance", 225), ("territory", 3125)])
def test_rltool_run_game_facl_20_episodes(cli, store, game: str, n_rules: int) -> None:  # noqa: ANN001
    result = cli("run", game, "facl", "--episodes", "20", "--seed", "1", "-q")
    assert result.exit_code == 0, result.output
    eps = read.episodes(store, 1)
    assert len(eps) == 40 and sorted(eps["episode"].unique()) == list(range(1, 21))
    assert (eps["td_n"] == eps["length"]).all() and eps["td_std"].notna().all()
    assert eps["learning"].all()
    rules = read.rule_firings(store, 1)
    fuzzy = rules[rules["rule"].str.isdigit()]
    assert fuzzy["rule"].astype(int).between(1, n_rules).all()
    per_episode = fuzzy.groupby(["agent", "episode"])["strength_sum"].sum()
    lengths = eps.set_index(["agent", "episode"])["length"]
    np.testing.assert_allclose(per_episode.sort_index(), lengths.sort_index().astype(float), rtol=1e-9)
    final = read.artifacts(store, 1, kind=FINAL_KIND)
    assert load_consequents(final["path"].iloc[0]).actor.shape == (2, n_rules)
    if game == "hallway":  # learning in every episode: analyze says so instead of counting false alarms
        report = cli("analyze", "1")
        assert report.exit_code == 0, report.output
        assert report.output.count("learning on in all 20 episodes") == 2
        assert "false alarms" not in report.output


def test_adaptive_run_with_a_scripted_change(cli, store) -> None:  # noqa: ANN001
    schedule = json.dumps({"6": {"b": 0.01, "m": 0.5}})
    result = cli("run", "hallway", "facl-adaptive", "--episodes", "12", "--seed", "2", "-q",
                 "--set", f"schedule={schedule}")  # fmt: skip
    assert result.exit_code == 0, result.output
    changes = read.events(store, 1, kind="change")
    assert list(changes["episode"]) == [6]
    assert changes["data"].iloc[0] == {"b": 0.01, "m": 0.5}
    snaps = read.artifacts(store, 1, kind=SNAPSHOT_KIND)
    assert list(snaps["episode"]) == [5]  # taken after episode 5, before the first changed one
    eps = read.episodes(store, 1)
    first = eps[eps["episode"] == 1]
    assert not first["learning"].any()  # the switch starts off
    later = eps[eps["episode"] > 1]
    outputs = [e["switch_output"] for e in later["extra"]]
    assert [o > 0 for o in outputs] == [bool(x) for x in later["learning"]]
    assert later["extra"].map(lambda e: 0 < e["switch_reward"] <= 2).all()
    final = load_consequents(read.artifacts(store, 1, kind=FINAL_KIND)["path"].iloc[0])
    assert final.switch_actor is not None and final.switch_actor.shape == (1, 100)


def test_threshold_run_learns_when_td_exceeds_the_thresholds(cli, store) -> None:  # noqa: ANN001
    result = cli("run", "ball-balance", "facl-threshold", "--episodes", "10", "--seed", "3", "-q",
                 "--set", "threshold_std=1e-9")  # fmt: skip
    assert result.exit_code == 0, result.output
    eps = read.episodes(store, 1).sort_values("episode")
    assert list(eps.groupby("episode")["learning"].all()) == [False] + [True] * 9


def test_init_from_a_run_loads_its_final_consequents(cli, store) -> None:  # noqa: ANN001
    assert (
        cli("run", "ball-balance", "facl", "--episodes", "15", "--seed", "4", "-q", "--name", "pre").exit_code
        == 0
    )
    result = cli("run", "ball-balance", "facl", "--episodes", "5", "--seed", "5", "-q",
                 "--set", "init_from=pre", "--set", "learning=never")  # fmt: skip
    assert result.exit_code == 0, result.output
    pre = load_consequents(read.artifacts(store, 1, kind=FINAL_KIND)["path"].iloc[0])
    after = load_consequents(read.artifacts(store, 2, kind=FINAL_KIND)["path"].iloc[0])
    assert np.abs(pre.actor).sum() > 0
    np.testing.assert_array_equal(pre.actor, after.actor)
    np.testing.assert_array_equal(pre.critic, after.critic)
    assert not read.episodes(store, 2)["learning"].any()
    # references that cannot be loaded are refused before a run row is written
    for args, message in [
        (["ball-balance", "facl", "--set", "init_from=nosuchrun"], "init_from='nosuchrun': no run 'nosuchrun'"),
        (["ball-balance", "facl", "--set", "init_from=gone.npz"], "init file 'gone.npz' does not exist"),
        (["ball-balance", "facl-adaptive", "--set", "switch_from=pre"], "switch_from='pre': that run saved no"),
    ]:
        refused = cli("run", *args, "--episodes", "2")
        assert refused.exit_code == 2 and message in refused.output, refused.output
    assert len(read.runs(store)) == 2


def test_facl_refuses_other_envs_and_bad_values(cli) -> None:  # noqa: ANN001
    result = cli("run", "hallway", "facl", "--episodes", "2", "-q", "--set", "engine=fast")
    assert result.exit_code == 2 and "engine='fast' for facl is not allowed" in result.output
    result = cli("run", "hallway", "facl", "--episodes", "2", "-q", "--set", "init_from=nosuchrun")
    assert result.exit_code != 0 and "nosuchrun" in result.output


def test_init_from_a_directory_or_a_file_of_another_kind_says_what_it_is(cli, tmp_path) -> None:  # noqa: ANN001
    (tmp_path / "returns.csv").write_text("a,b\n1,2\n")
    for ref, message in [
        (tmp_path, f"init_from='{tmp_path}': it is a directory; give a run id or name, or an .npz file"),
        (tmp_path / "returns.csv", "not an .npz archive of consequents (a FACL run saves its own as final.npz"),
    ]:
        refused = cli("run", "hallway", "facl", "--episodes", "2", "--set", f"init_from={ref}")
        assert refused.exit_code == 2 and message in refused.output, refused.output


def test_evaluation_plays_without_learning(cli, store) -> None:  # noqa: ANN001
    result = cli("run", "ball-balance", "facl", "--episodes", "5", "--seed", "6", "-q",
                 "--eval-episodes", "3", "--eval-mode", "both")  # fmt: skip
    assert result.exit_code == 0, result.output
    eps = read.episodes(store, 1)
    for mode in ("deterministic", "stochastic"):
        ev = eps[eps["mode"] == mode]
        assert len(ev) == 6 and not ev["learning"].any() and (ev["td_n"] == ev["length"]).all()
    det, sto = (
        eps[eps["mode"] == m].sort_values(["agent", "episode"]) for m in ("deterministic", "stochastic")
    )
    assert not np.allclose(det["td_std"].to_numpy(), sto["td_std"].to_numpy())  # the noise was played
    finals = read.artifacts(store, 1, kind=FINAL_KIND)
    assert len(finals) == 1  # evaluation saves nothing


def test_switch_reward_logged_is_eq18_less_the_learning_cost(cli, store) -> None:  # noqa: ANN001
    result = cli("run", "ball-balance", "facl-adaptive", "--episodes", "30", "--seed", "4", "-q",
                 "--set", "switch_cost=0.25", "--set", "switch_sigma=1.0")  # fmt: skip
    assert result.exit_code == 0, result.output
    eps = read.episodes(store, 1)
    eps = eps[(eps["agent"] == eps["agent"].iloc[0]) & (eps["episode"] > 1)]
    eq18 = np.exp(-(eps["td_mean"] ** 2) / 0.1**2) + np.exp(-(eps["td_std"] ** 2) / 0.1**2)
    logged = eps["extra"].map(lambda e: e["switch_reward"])
    cost = np.where(eps["learning"].astype(bool), 0.25, 0.0)
    np.testing.assert_allclose(logged.to_numpy(), (eq18 - cost).to_numpy(), rtol=1e-9)
    assert eps["learning"].any() and not eps["learning"].all()


def test_export_consequents_pairs_each_change_snapshot_with_the_next(cli, store, tmp_path) -> None:  # noqa: ANN001
    """The paper's Table 3: rule MFs and consequents before a change and at the next snapshot (here the end)."""
    schedule = json.dumps({"11": {"m": 0.5}, "21": {"m": 1.4}})
    result = cli("run", "hallway", "facl", "--episodes", "30", "--seed", "3", "-q", "--set", f"schedule={schedule}")
    assert result.exit_code == 0, result.output
    out = tmp_path / "t.csv"
    result = cli("export", "consequents", "1", "--opt", "rules=2230,1830", "--opt", "agent=agent_0", "-o", str(out))
    assert result.exit_code == 0, result.output
    import pandas as pd

    df = pd.read_csv(out)
    assert df[["change_at", "next_snapshot", "rule"]].values.tolist() == [[11, 20, 2230], [11, 20, 1830],
                                                                          [21, 30, 2230], [21, 30, 1830]]  # fmt: skip
    # rule 2230 is the paper's rule 1887: MFs [12, 14, 16], [1, 2.5, 4], [-4, 0, 4], [1, 2.5, 4]
    assert df["mfs"].iloc[0] == "[12, 14, 16] [1, 2.5, 4] [-4, 0, 4] [1, 2.5, 4]"
    snaps = read.artifacts(store, 1, kind=SNAPSHOT_KIND).sort_values("episode")
    final = read.artifacts(store, 1, kind=FINAL_KIND)
    first, second = (load_consequents(p) for p in snaps["path"])
    end = load_consequents(final["path"].iloc[0])
    assert df["actor_before"].tolist() == pytest.approx([first.actor[0, 2229], first.actor[0, 1829],
                                                         second.actor[0, 2229], second.actor[0, 1829]])  # fmt: skip
    assert df["actor_after"].tolist() == pytest.approx([second.actor[0, 2229], second.actor[0, 1829],
                                                        end.actor[0, 2229], end.actor[0, 1829]])  # fmt: skip
    assert df["critic_after"].iloc[3] == pytest.approx(end.critic[0, 1829])
    # default: the rules whose actor moved most, per change and agent
    top = cli("export", "consequents", "1", "--opt", "top=3", "-f", "json")
    rows = json.loads(top.output)
    assert len(rows) == 2 * 2 * 3
    moved = np.abs(second.actor[1] - first.actor[1])
    assert [r["rule"] for r in rows if r["agent"] == "agent_1" and r["change_at"] == 11] == list(
        np.argsort(-moved, kind="stable")[:3] + 1
    )
    for args, message in (
        (["--opt", "rule=5"], "unknown option(s) rule; valid: rules, top, agent"),
        (["--opt", "agent=bob"], "agent='bob': valid: agent_0, agent_1"),
        (["--opt", "rules=0"], "out of range 1..2401"),
        (["--opt", "rules"], "expected KEY=VALUE"),
    ):
        bad = cli("export", "consequents", "1", *args)
        assert bad.exit_code == 2 and message in bad.output, bad.output
    typo = cli("export", "consequent", "1")
    assert typo.exit_code == 2 and "did you mean 'consequents'" in typo.output


def test_export_consequents_of_a_run_without_changes_says_why(cli, store) -> None:  # noqa: ANN001
    assert cli("run", "ball-balance", "facl", "--episodes", "3", "--seed", "1", "-q").exit_code == 0
    result = cli("export", "consequents", "1")
    assert result.exit_code == 2 and "no consequents snapshots" in result.output


def test_a_frozen_agent_never_learns_while_the_other_does(cli, store) -> None:  # noqa: ANN001
    result = cli("run", "territory", "facl", "--episodes", "10", "--seed", "3", "-q", "--set", "frozen=invader")
    assert result.exit_code == 0, result.output
    eps = read.episodes(store, 1)
    learned = eps.groupby("agent")["learning"].agg(list).to_dict()
    assert learned == {"defender": [True] * 10, "invader": [False] * 10}
    policy = load_consequents(read.artifacts(store, 1, kind=FINAL_KIND)["path"].iloc[0])
    invader, defender = policy.agents.index("invader"), policy.agents.index("defender")
    assert not policy.actor[invader].any() and not policy.critic[invader].any()  # still the zero start
    assert policy.critic[defender].any()


def test_frozen_must_name_an_agent_of_the_game(cli, store) -> None:  # noqa: ANN001
    result = cli("run", "territory", "facl", "--episodes", "3", "--set", "frozen=attacker")
    assert result.exit_code == 2
    assert "no agent attacker in this game; its agents are invader, defender" in result.output
    assert read.runs(store).empty  # refused before a run row was written


def test_rltool_eval_replays_a_facl_runs_final_consequents(cli, store) -> None:  # noqa: ANN001
    assert cli("run", "ball-balance", "facl", "--episodes", "5", "--seed", "4", "-q").exit_code == 0
    res = cli("eval", "1", "--episodes", "2", "--mode", "both", "--json")
    assert res.exit_code == 0, res.output
    rows = json.loads(res.output)["modes"]
    assert [(r["mode"], r["agent"], r["games"]) for r in rows] == [
        ("deterministic", "agent_0", 2), ("deterministic", "agent_1", 2),
        ("stochastic", "agent_0", 2), ("stochastic", "agent_1", 2),
    ]
    child = read.episodes(store, 2)
    assert not child["learning"].any() and set(child["mode"]) == {"deterministic", "stochastic"}
    assert read.run(store, 2)["config"]["evaluation"]["of_run"] == 1


def test_consequents_table_prints_whole_mf_feet_and_keeps_float_columns(cli, store) -> None:  # noqa: ANN001
    schedule = json.dumps({"3": {"goal_x": 40.0}})
    assert cli("run", "territory", "facl", "--episodes", "4", "--seed", "1", "-q",
               "--set", f"schedule={schedule}").exit_code == 0  # fmt: skip
    md = cli("export", "consequents", "1", "--opt", "top=40", "-f", "md")
    assert md.exit_code == 0, md.output
    assert "e-16" not in md.output and "e-15" not in md.output and "-1.0472, 0]" in md.output
    from rltool.plugins.algos.facl.plugin import FACL

    run = read.run(store, 1)
    table = FACL().table("consequents", run, read.artifacts(store, 1), {"rules": "1"})
    arts = read.artifacts(store, 1)
    empty = FACL().table("consequents", run, arts[arts["kind"] != FINAL_KIND], {})  # one snapshot: nothing to pair
    assert empty.empty
    for df in (table, empty):
        assert df[["actor_before", "actor_after", "critic_after"]].dtypes.tolist() == [np.float64] * 3
        assert df["rule"].dtype == np.int64


def _episode_numbers(store, run_id: int):  # noqa: ANN001, ANN202
    eps = read.episodes(store, run_id).sort_values(["episode", "agent"])
    return eps[["agent", "episode", "return", "length", "td_mean", "td_std", "learning"]].reset_index(drop=True)


def test_a_from_stage_goes_on_from_the_parents_final_consequents_and_switch(cli, store) -> None:  # noqa: ANN001
    """--from of a FACL run started from zero consequents (the inherited init_from at best) and was labelled
    'surgical'; it must play exactly as a run started by hand from the parent's final consequents and switch."""
    sched = json.dumps({"every": 10, "seed": 3})
    assert cli("run", "hallway", "facl", "--episodes", "30", "--seed", "1", "-q", "--name", "pre").exit_code == 0
    assert cli("run", "hallway", "facl-adaptive", "--episodes", "30", "--seed", "2", "-q", "--name", "sw",
               "--set", "init_from=pre", "--set", f"schedule={sched}").exit_code == 0  # fmt: skip
    staged = cli("run", "--from", "sw", "--episodes", "12", "--seed", "7", "-q")  # run 3
    assert staged.exit_code == 0, staged.output
    by_hand = cli("run", "hallway", "facl-adaptive", "--episodes", "12", "--seed", "7", "-q",  # run 4
                  "--set", "init_from=sw", "--set", "switch_from=sw", "--set", f"schedule={sched}")  # fmt: skip
    assert by_hand.exit_code == 0, by_hand.output
    assert _episode_numbers(store, 3).equals(_episode_numbers(store, 4))
    assert _episode_numbers(store, 3)["learning"].nunique() == 2  # the loaded switch decides, both ways
    child = read.run(store, 3)
    assert child["config"]["lineage"]["kind"] == "surgical" and "sources" not in child["config"]
    loaded = read.events(store, 3, kind="loaded")
    assert loaded["data"].map(lambda d: d["param"]).tolist() == ["--from"]
    assert loaded["data"].iloc[0]["path"].endswith("run-2/final.npz")
    # an init_from the stage changes (the parent had 'pre') wins over the parent's state
    assert cli("run", "--from", "sw", "--episodes", "3", "--seed", "7", "-q", "--set", "init_from=1",
               "--set", "learning=never").exit_code == 0  # fmt: skip
    pre = load_consequents(read.artifacts(store, 1, kind=FINAL_KIND)["path"].iloc[0])
    np.testing.assert_array_equal(load_consequents(read.artifacts(store, 5, kind=FINAL_KIND)["path"].iloc[0]).actor,
                                  pre.actor)  # fmt: skip
    assert read.run(store, 5)["config"]["lineage"]["kind"] == "rebuild"


def test_two_switch_costs_for_one_switch_are_refused(cli, store) -> None:  # noqa: ANN001
    res = cli("run", "hallway", "facl-adaptive", "--episodes", "2", "--set", "switch_cost=[0.1,0.5]")
    assert res.exit_code == 2
    assert res.output.strip() == ("error: switch_cost=[0.1, 0.5] gives two costs, but with switch_source=first "
                                  "there is one switch (for both agents); give one cost, or switch_source=own for "
                                  "one switch each")  # fmt: skip
    assert cli("run", "hallway", "facl-adaptive", "--episodes", "2", "-q", "--set", "switch_cost=[0.1,0.5]",
               "--set", "switch_source=own").exit_code == 0  # fmt: skip
    assert len(read.runs(store)) == 1


def test_a_frozen_untrained_switch_is_noted(cli) -> None:  # noqa: ANN001
    res = cli("run", "hallway", "facl-adaptive", "--episodes", "2", "--set", "switch_train=false")
    assert res.exit_code == 0
    assert ("note: switch_train=false without switch_from: the switch starts untrained (output 0, learning off) "
            "and stays so") in res.output  # fmt: skip
    assert "note: switch_train" not in cli("run", "hallway", "facl-adaptive", "--episodes", "2").output


def test_export_consequents_of_a_run_that_never_learned_says_nothing_changed(cli, store) -> None:  # noqa: ANN001
    sched = json.dumps({"3": {"b": 0.01}})
    assert cli("run", "hallway", "facl", "--episodes", "6", "--seed", "1", "-q", "--set", "learning=never",
               "--set", f"schedule={sched}").exit_code == 0  # fmt: skip
    result = cli("export", "consequents", "1")
    assert result.exit_code == 2
    assert result.output.strip() == ("error: no consequent of any agent changed across the stored snapshots of run 1 "
                                     "(learning was off, or the agent is frozen); name rules with --opt rules=... to "
                                     "list them anyway")  # fmt: skip
    listed = cli("export", "consequents", "1", "--opt", "rules=1200", "-f", "csv")
    assert listed.exit_code == 0 and listed.output.count(",1200,") == 2  # both agents
    for top in ("0", "-1"):
        refused = cli("export", "consequents", "1", "--opt", f"top={top}")
        assert refused.exit_code == 2 and f"consequents: top={top}: must be ≥ 1" in refused.output
    both = cli("export", "consequents", "1", "--opt", "rules=1200", "--opt", "top=3")  # top was silently ignored
    assert both.exit_code == 2 and both.output.strip() == (
        "error: consequents: --opt rules=... and --opt top=... do not go together: top picks how many of the rules "
        "that moved most to list, rules names the rules to list")


@pytest.mark.parametrize(
    ("sets", "message"),
    [
        (["first_input=position"], "error: --from run 1: a stage cannot change first_input"),
        (["mfs=5"], "error: --from run 1: its consequents have shape (2, 2401), this configuration's FIS needs "
                    "(2, 625)"),
        (["switch_mfs=5"], "error: --from run 1: its switch has shape (1, 100), this configuration needs (1, 25)"),
    ],
)
def test_a_from_stage_that_changes_the_layout_is_refused_before_its_run_row(cli, store, sets, message) -> None:  # noqa: ANN001
    assert cli("run", "hallway", "facl-adaptive", "--episodes", "3", "-q").exit_code == 0
    res = cli("run", "--from", "1", "--episodes", "2", *[a for s in sets for a in ("--set", s)])
    assert res.exit_code == 2 and res.output.startswith(message), res.output
    grid = cli("run", "--from", "1", "--episodes", "2", "-q", "--grid", f"{sets[0].split('=')[0]}="
               f"{sets[0].split('=')[1]},{sets[0].split('=')[1]}")  # a sweep checks every stage before any starts
    assert grid.exit_code == 2 and message.removeprefix("error: ") in grid.output
    assert len(read.runs(store, status=None)) == 1
