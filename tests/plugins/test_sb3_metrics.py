"""SB3's logged scalars reach the metrics table, the last update's included."""

from __future__ import annotations

from rltool.store import read
from rltool.store.db import open_store


def test_the_last_updates_losses_are_stored(cli, db_path) -> None:  # noqa: ANN001
    """SB3 writes a rollout's losses when the next one starts: the last update's were never stored."""
    res = cli("run", "CartPole-v1", "ppo", "--steps", "128", "-q", "--set", "n_steps=64", "--set", "batch_size=32")
    assert res.exit_code == 0, res.output
    metrics = read.metrics(open_store(str(db_path)), [1])
    updates = metrics[metrics["key"] == "train/n_updates"]["value"].tolist()
    assert updates == [10.0, 20.0]  # n_epochs 10 per rollout, two rollouts
    assert (metrics["key"] == "train/value_loss").sum() == 2
