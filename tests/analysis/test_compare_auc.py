"""Runs of several envs: a group's AUC comes from its env's runs only (curves are aligned and cut per env), and
figures that put them on one axis say that their returns are not comparable."""

from __future__ import annotations

import json

import pytest

from rltool.store import runs as store_runs
from rltool.store.writer import StoreWriter


def _run(store, *, algo: str, env: str, seed: int, returns: list[float]) -> int:
    """A completed run written through the store writer, one training episode per return."""
    rid = store_runs.create_run(
        store, name=None, env=env, algo=algo, seed=seed, config={}, env_params={}, algo_params={"lr": 0.001},
        versions={}, tags=[],
    )  # fmt: skip
    w = StoreWriter(store, run_id=rid, background=False)
    w.add_many("episodes", [
        (rid, "train", "agent", i, 10 * i, r, 10, 10, 0.0, 0.5, -1.0, 1.0, 0.3, None, None, True, 0.01, None)
        for i, r in enumerate(returns, start=1)
    ])  # fmt: skip
    w.close()
    store_runs.finish_run(store, rid, status="completed", n_episodes=len(returns), n_steps=10 * len(returns))
    return rid


def _groups(cli, *ids: str) -> dict[str, dict]:
    res = cli("compare", *ids, "--window", "2", "--json")
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    return {g["group"]: g for g in data["groups"]} | {"_alignment": data["alignment"], "_notes": data["notes"]}


def test_another_envs_short_run_leaves_a_groups_auc_unchanged(cli, store) -> None:
    _run(store, algo="ppo", env="CartPole-v1", seed=0, returns=[1.0, 2.0, 3.0, 4.0])  # area over 1-4: 2.5
    _run(store, algo="ppo", env="CartPole-v1", seed=1, returns=[2.0, 4.0, 6.0, 8.0])  # 5.0
    _run(store, algo="sac", env="Pendulum-v1", seed=1, returns=[-10.0, -20.0])  # 2 episodes: cut all to 1-2 before
    alone = _groups(cli, "1", "2")
    assert alone["ppo"]["auc"] == pytest.approx(3.75) and alone["ppo"]["auc_sd"] == pytest.approx(1.7677669529663687)
    both = _groups(cli, "1", "2", "3")
    assert both["ppo"]["auc"] == pytest.approx(3.75) and both["ppo"]["auc_sd"] == pytest.approx(1.7677669529663687)
    assert both["sac"]["auc"] == pytest.approx(-15.0)
    assert both["_alignment"].startswith("aligned per env: CartPole-v1: 2 runs aligned on 200 points of 'episode' "
                                         "from 1 to 4")  # fmt: skip
    assert "Pendulum-v1: 1 run aligned on 200 points of 'episode' from 1 to 2" in both["_alignment"]
    assert not any(n.startswith(("curves cut", "CartPole-v1: curves cut")) for n in both["_notes"])


def test_a_short_run_cuts_the_curves_of_its_own_env_with_a_note_naming_the_env(cli, store) -> None:
    _run(store, algo="ppo", env="CartPole-v1", seed=0, returns=[float(i) for i in range(1, 41)])
    _run(store, algo="ppo", env="CartPole-v1", seed=1, returns=[1.0, 2.0, 3.0])
    _run(store, algo="sac", env="Pendulum-v1", seed=1, returns=[-1.0] * 40)
    groups = _groups(cli, "1", "2", "3")
    assert groups["ppo"]["auc"] == pytest.approx(2.0)  # both cut to 1-3, where each rises 1 to 3
    assert groups["sac"]["auc"] == pytest.approx(-1.0)
    assert "CartPole-v1: curves cut to the common range 1–3 of 'episode', 5% of the longest run (run 1: 1–40): " \
           "run 2 ends at episode 3; leave it out for longer curves" in groups["_notes"]  # fmt: skip


def test_curves_and_profile_of_two_envs_say_their_returns_are_not_comparable(cli, store, tmp_path) -> None:
    _run(store, algo="ppo", env="CartPole-v1", seed=0, returns=[10.0, 20.0, 30.0])
    _run(store, algo="ppo", env="CartPole-v1", seed=1, returns=[12.0, 22.0, 32.0])
    _run(store, algo="sac", env="Pendulum-v1", seed=1, returns=[-900.0, -800.0, -700.0])
    res = cli("plot", "curves", "1", "3", "-o", str(tmp_path / "c.png"))
    assert res.exit_code == 0, res.output
    assert res.output.splitlines() == [
        "note: runs of 2 envs (CartPole-v1, Pendulum-v1) drawn on one return axis and cut to one common range, "
        "though returns of different envs are not comparable; plot each env's runs apart",
        f"wrote {tmp_path / 'c.png'}",
    ]
    res = cli("plot", "profile", "1", "2", "3", "-o", str(tmp_path / "p.png"))
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert lines[0] == ("note: runs of 2 envs (CartPole-v1, Pendulum-v1) pooled on one score axis, though returns of "
                        "different envs are not comparable; plot each env's runs apart")  # fmt: skip
    assert lines[-1] == f"wrote {tmp_path / 'p.png'}"
    assert not any("spans" in line for line in lines)  # compare's per-group envs note: said once, above
    for kind in ("curves", "profile"):  # one env: no envs note (the profile keeps compare's other notes)
        res = cli("plot", kind, "1", "2", "-o", str(tmp_path / f"{kind}1.png"))
        lines = res.output.splitlines()
        assert lines[-1] == f"wrote {tmp_path / f'{kind}1.png'}" and not any("envs" in line for line in lines)
