"""Figures of runs of several envs say that their returns share one axis, as compare says it tests no such pair."""

from __future__ import annotations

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
    assert res.output.splitlines() == [
        "note: runs of 2 envs (CartPole-v1, Pendulum-v1) pooled on one score axis, though returns of different "
        "envs are not comparable; plot each env's runs apart",
        f"wrote {tmp_path / 'p.png'}",
    ]
    for kind in ("curves", "profile"):  # one env: no note
        res = cli("plot", kind, "1", "2", "-o", str(tmp_path / f"{kind}1.png"))
        assert res.output.splitlines() == [f"wrote {tmp_path / f'{kind}1.png'}"]
