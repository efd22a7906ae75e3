"""A sweep killed outright: its seeds stop as on one Ctrl-C, however often the notice that it died arrives."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rltool import runner
from rltool.cli.sweep import PARENT_GONE
from rltool.errors import Interrupted
from rltool.store import read
from rltool.store.db import open_store

#: PPO updating every 64 steps, so that a few seconds of training hold several updates and their metrics.
TINY_PPO = ("--set", "n_steps=64", "--set", "batch_size=32", "--set", "n_epochs=1")


def _state(pid: int) -> str:
    """``ps``'s state letter for ``pid`` ('' once gone; 'Z' for a zombie, dead but not yet reaped)."""
    return subprocess.run(["ps", "-o", "stat=", "-p", str(pid)], capture_output=True, text=True).stdout.strip()[:1]


def _wait_for_training(proc: subprocess.Popen, db: Path, n_runs: int) -> None:
    """Until ``n_runs`` runs each hold 5 episodes and a metric (one update done, so its losses are still to flush)."""
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()
        try:
            with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as conn:
                eps = dict(conn.execute("SELECT run_id, count(*) FROM episodes GROUP BY run_id").fetchall())
                metrics = dict(conn.execute("SELECT run_id, count(*) FROM metrics GROUP BY run_id").fetchall())
        except sqlite3.OperationalError:
            continue
        if len(eps) == n_runs and min(eps.values()) >= 5 and len(metrics) == n_runs:
            return
    raise AssertionError(f"{n_runs} runs with 5 episodes and a metric each did not appear")


def _final(store, run_id: int) -> Path | None:  # noqa: ANN001
    """The run's ``final`` checkpoint file, checked against its stored sha256; None when it kept none."""
    rows = read.artifacts(store, run_id, kind="checkpoint")
    rows = rows[[read.checkpoint_name(p) == "final" for p in rows["path"]]]
    return Path(read.verified_file(rows.iloc[-1])) if len(rows) else None


def test_a_killed_sweeps_seeds_keep_their_final_checkpoints_and_a_stage_goes_on(cli, tmp_path: Path) -> None:  # noqa: ANN001
    db = tmp_path / "k.db"
    cmd = [sys.executable, "-m", "rltool", "run", "CartPole-v1", "ppo", "--steps", "1000000", *TINY_PPO,
           "--seeds", "0-1", "--jobs", "2", "--sweep", "sw", "--db", str(db), "-q"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seeds: list[int] = []
    try:
        _wait_for_training(proc, db, n_runs=2)
        seeds = [int(p) for p in subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True,
                                                text=True).stdout.split()]  # fmt: skip
        assert len(seeds) == 2
        proc.kill()  # SIGKILL: the sweep cannot pass anything on; each seed hears of it from the kernel
        proc.wait(timeout=10)
        # Linux repeats the notice as a seed passes between the dying sweep's threads; here twice more, spread
        # out as under load, while the seeds stop and save (a second SIGTERM once cut the final save short).
        for _ in range(2):
            time.sleep(0.05)
            for pid in seeds:
                if _state(pid) not in ("", "Z"):
                    os.kill(pid, PARENT_GONE)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and any(_state(pid) not in ("", "Z") for pid in seeds):
            time.sleep(0.1)
        assert all(_state(pid) in ("", "Z") for pid in seeds)
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in seeds:
            if _state(pid) not in ("", "Z"):
                os.kill(pid, signal.SIGKILL)
    store = open_store(str(db))
    runs = read.runs(store).sort_values("seed")
    assert runs["seed"].tolist() == [0, 1] and runs["status"].tolist() == ["interrupted", "interrupted"]
    for run_id, n_steps in zip(runs["id"].tolist(), runs["n_steps"].tolist(), strict=True):
        final = _final(store, run_id)
        assert final is not None and final.stat().st_size > 0
        assert 5 <= len(read.episodes(store, run_id)) == read.run(store, run_id)["n_episodes"]
        # The last update's losses, which SB3 logs only at the next rollout, were flushed at the stop, keyed by the
        # step that update was made at: the end of the last whole rollout of 64 steps (the stop cut the next short).
        losses = read.metrics(store, run_id, key="train/value_loss")
        assert len(losses) >= 1 and int(losses["step"].max()) == (n_steps - 1) // 64 * 64
    # A stage of seed 1 goes on from its final weights.
    parent = int(runs["id"].iloc[1])
    res = cli("run", "--from", str(parent), "--steps", "64", "--set", "learning_rate=1e-3", "--db", str(db), "-q")
    assert res.exit_code == 0, res.output
    assert "kept no final checkpoint" not in res.output and f"from run {parent}'s final weights" in res.output
    child = read.run(store, read.resolve_run(store, "latest"))
    lineage = child["config"]["lineage"]
    assert (child["parent_id"], lineage["kind"], lineage["stage"]) == (parent, "surgical", 1)
    assert Path(lineage["checkpoint"]) == _final(store, parent)


def _tiny_ppo_spec() -> runner.RunSpec:
    """A PPO run far longer than the tests let it go on."""
    return runner.RunSpec(env="CartPole-v1", algo="ppo", steps=100_000, seed=0,
                          overrides={"n_steps": 64, "batch_size": 32, "n_epochs": 1})  # fmt: skip


def test_the_parent_gone_notice_three_times_is_one_stop_request(store) -> None:  # noqa: ANN001
    """The notice, handled three times over, stops the run at its next step with its final checkpoint saved, as
    one Ctrl-C does."""

    def notify(ep) -> None:  # noqa: ANN001
        if ep.episode == 3:
            for _ in range(3):
                os.kill(os.getpid(), PARENT_GONE)

    before = signal.getsignal(PARENT_GONE)
    with pytest.raises(Interrupted) as stopped:
        runner.execute(store, _tiny_ppo_spec(), on_episode=notify, stop_notice=PARENT_GONE)
    row = read.run(store, 1)
    assert row["status"] == "interrupted" and row["n_episodes"] == 3
    assert str(stopped.value) == "run 1 stopped after 3 episodes; episodes so far are stored"
    assert _final(store, 1) is not None
    assert signal.getsignal(PARENT_GONE) is before  # put back as it was


def test_a_second_ctrl_c_in_training_still_leaves_the_final_checkpoint(store, cli) -> None:  # noqa: ANN001
    """SIGINT twice before PPO has seen the first: the second no longer cuts the run short, so it still saves its
    final checkpoint, and a stage of it goes on from those weights."""

    def interrupt(ep) -> None:  # noqa: ANN001
        if ep.episode == 3:
            for _ in range(2):
                os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(Interrupted):
        runner.execute(store, _tiny_ppo_spec(), on_episode=interrupt, stop_notice=PARENT_GONE)
    row = read.run(store, 1)
    assert row["status"] == "interrupted" and row["n_episodes"] == 3
    assert _final(store, 1) is not None
    res = cli("run", "--from", "1", "--steps", "64", "-q")
    assert res.exit_code == 0, res.output
    assert "kept no final checkpoint" not in res.output and "from run 1's final weights" in res.output, res.output
    assert read.run(store, 2)["config"]["lineage"]["kind"] == "surgical"


def test_a_stage_of_an_interrupted_run_trained_without_checkpoints_says_so(store, cli) -> None:  # noqa: ANN001
    def interrupt(ep) -> None:  # noqa: ANN001
        if ep.episode == 2:
            os.kill(os.getpid(), signal.SIGINT)

    spec = _tiny_ppo_spec()
    spec.overrides["save_checkpoint"] = False
    with pytest.raises(Interrupted):
        runner.execute(store, spec, on_episode=interrupt)
    assert read.run(store, 1)["status"] == "interrupted" and _final(store, 1) is None
    res = cli("run", "--from", "1", "--steps", "64", "-q")
    assert res.exit_code == 0, res.output
    assert ("note: run 1 kept no final checkpoint: it was trained with save_checkpoint=false; this run repeats its "
            "config from scratch (a fresh stage)") in " ".join(res.output.split())
