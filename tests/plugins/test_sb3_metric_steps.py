"""Each SB3 update's train/* values are stored once, at the step the update was made (SB3 dumps them a rollout late)."""

from __future__ import annotations

from rltool.store import read
from rltool.store.db import open_store


def _metrics(cli, db_path, *args: str):  # noqa: ANN001, ANN202
    res = cli("run", *args, "-q", "--seed", "1", "--db", str(db_path))
    assert res.exit_code == 0, res.output
    return read.metrics(open_store(str(db_path)), [1])


def test_ppo_updates_are_keyed_by_their_rollouts_end(cli, db_path) -> None:  # noqa: ANN001
    """Four rollouts of 64 steps, one epoch each: update k at step 64k, no step twice (the dump at step 1024 once
    held update 15's losses and the final flush update 16's, two rows at one step)."""
    metrics = _metrics(cli, db_path, "CartPole-v1", "ppo", "--steps", "256", "--set", "n_steps=64",
                       "--set", "batch_size=32", "--set", "n_epochs=1")  # fmt: skip
    updates = metrics[metrics["key"] == "train/n_updates"].sort_values("step")
    assert updates["step"].tolist() == [64, 128, 192, 256]
    assert updates["value"].tolist() == [1.0, 2.0, 3.0, 4.0]
    train = metrics[metrics["key"].str.startswith("train/")]
    assert not train.duplicated(["key", "step"]).any()
    assert set(train.groupby("key")["step"].apply(lambda s: tuple(sorted(s)))) == {(64, 128, 192, 256)}
    ep_len = metrics[metrics["key"] == "rollout/ep_len_mean"]  # dumped at each rollout's end, as it was
    assert sorted(ep_len["step"]) == [64, 128, 192, 256]


def test_dqn_updates_are_keyed_by_the_step_of_the_last_update_dumped(cli, db_path) -> None:  # noqa: ANN001
    """DQN trains every 4 steps past learning_starts=100, one gradient step each: at step s it has made (s - 100) / 4
    updates; SB3 dumps every 4 episodes, so a dump's step is not its update's."""
    metrics = _metrics(cli, db_path, "CartPole-v1", "dqn", "--steps", "600", "--set", "learning_starts=100")
    updates = metrics[metrics["key"] == "train/n_updates"].sort_values("step")
    assert len(updates) >= 3 and updates["step"].is_unique
    assert ((updates["step"] - 100) / 4).tolist() == updates["value"].tolist()
    assert int(updates["step"].iloc[-1]) == 600  # the last update, flushed after learn
