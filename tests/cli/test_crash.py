"""A killed run keeps its flushed episodes and shows as crashed; Ctrl-C gives interrupted and 130."""

from __future__ import annotations

import contextlib
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rltool import runner
from rltool.errors import Interrupted
from rltool.store import read
from rltool.store.db import open_store


def _start(db: Path, *budget: str, flags: tuple[str, ...] = ("-q",),
           target: tuple[str, ...] = ("CartPole-v1", "random")) -> subprocess.Popen:  # fmt: skip
    code = "from rltool.cli.main import main; main()"
    budget = budget or ("--episodes", "100000000")
    args = ["run", *target, *budget, "--seed", "0", *flags, "--db", str(db)]
    env = {**os.environ, "PYTHONFAULTHANDLER": "1"}
    return subprocess.Popen(
        [sys.executable, "-c", code, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env
    )


def _wait_for_episodes(proc: subprocess.Popen, db: Path, n: int, timeout: float = 30.0) -> int:
    deadline = time.monotonic() + timeout
    count = 0
    while time.monotonic() < deadline:
        time.sleep(0.2)
        if proc.poll() is not None:
            _out, err = proc.communicate()
            raise AssertionError(f"the run ended early with {proc.returncode}: {err.decode()[-2000:]}")
        if not db.exists():
            continue
        conn = sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)
        try:
            count = conn.execute("SELECT count(*) FROM episodes").fetchone()[0]
        except sqlite3.OperationalError:
            continue
        finally:
            conn.close()
        if count >= n:
            return count
    proc.send_signal(signal.SIGABRT)  # faulthandler prints every thread's stack
    _out, err = proc.communicate(timeout=30)
    raise AssertionError(f"the run wrote {count} episodes in {timeout} s; its stacks: {err.decode()[-6000:]}")


def test_kill_9_leaves_a_sound_db_and_a_crashed_run(tmp_path: Path) -> None:
    db = tmp_path / "k.db"
    proc = _start(db)
    try:
        seen = _wait_for_episodes(proc, db, 50)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    with sqlite3.connect(db) as conn:
        assert conn.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
    store = open_store(str(db))
    runs = read.runs(store)
    assert runs["status"].tolist() == ["crashed"]
    eps = read.episodes(store, int(runs["id"].iloc[0]))
    assert len(eps) >= seen
    assert eps["episode"].tolist() == list(range(1, len(eps) + 1))
    # the counts come from the stored rows, not from the last heartbeat (up to 2 s old)
    assert (runs["n_episodes"].iloc[0], runs["n_steps"].iloc[0]) == (len(eps), eps["step"].max())
    from typer.testing import CliRunner

    from rltool.cli.main import app

    shown = CliRunner().invoke(app, ["show", "--db", str(db)]).output.splitlines()
    assert shown[1].startswith("created ") and " UTC  no end recorded  host " in shown[1], shown  # not 'finished -'


def _interrupt_after(proc: subprocess.Popen, db: Path, n: int) -> bytes:
    """Ctrl-C once ``n`` episodes are stored; the process's stderr once it has ended."""
    return _interrupt_and_read(proc, db, n)[1]


def _interrupt_and_read(proc: subprocess.Popen, db: Path, n: int) -> tuple[bytes, bytes]:
    """Ctrl-C once ``n`` episodes are stored; the process's stdout and stderr once it has ended."""
    try:
        _wait_for_episodes(proc, db, n)
    except AssertionError:
        proc.kill()
        raise
    proc.send_signal(signal.SIGINT)
    return _ended(proc)


def _ended(proc: subprocess.Popen, timeout: float = 60.0) -> tuple[bytes, bytes]:
    """The process's stdout and stderr once it has ended; one still running after ``timeout`` s is made to print
    every thread's stack (faulthandler, on SIGABRT), which the failure shows."""
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGABRT)
        _out, err = proc.communicate(timeout=30)
        raise AssertionError(f"the run had not ended {timeout} s after the signals; its stacks: "
                             f"{err.decode()[-6000:]}") from None


def test_ctrl_c_marks_the_run_interrupted_and_exits_130(tmp_path: Path) -> None:
    db = tmp_path / "i.db"
    proc = _start(db)
    err = _interrupt_after(proc, db, 20)
    assert proc.returncode == 130, err
    assert b"Traceback" not in err and b"error:" not in err, err  # a deliberate stop, not an error
    store = open_store(str(db))
    row = read.runs(store).iloc[0]
    assert row["status"] == "interrupted"
    assert len(read.episodes(store, int(row["id"]))) == row["n_episodes"] > 0
    assert err.decode().strip().splitlines()[-1] == (
        f"interrupted: run 1 stopped after {row['n_episodes']} episodes; episodes so far are stored")


def test_ctrl_c_during_the_final_evaluation_stops_it(tmp_path: Path) -> None:
    """The evaluation loop of a plugin plays its N games regardless; Ctrl-C must still end it at the next game."""
    db = tmp_path / "e.db"
    proc = _start(db, "--episodes", "2", "--eval-episodes", "100000000")
    err = _interrupt_after(proc, db, 30)
    assert proc.returncode == 130 and b"Traceback" not in err, err
    store = open_store(str(db))
    row = read.runs(store).iloc[0]
    eps = read.episodes(store, int(row["id"]))
    assert row["status"] == "interrupted" and (eps["mode"] == "train").sum() == 2
    games = int((eps["mode"] == "deterministic").sum())
    assert 28 <= games < 100000000
    assert err.decode().strip().splitlines()[-1] == (
        f"interrupted: run 1 stopped after 2 training episodes and {games} evaluation games; both so far are stored")


def test_ctrl_c_with_json_still_prints_the_summary(tmp_path: Path) -> None:
    """A script reading ``run --json`` gets the run's summary (status interrupted, its counts so far) on stdout."""
    import json

    db = tmp_path / "j.db"
    proc = _start(db, flags=("--json",))
    out, err = _interrupt_and_read(proc, db, 20)
    assert proc.returncode == 130, err
    summary = json.loads(out)
    row = read.runs(open_store(str(db))).iloc[0]
    assert (summary["id"], summary["status"]) == (1, "interrupted")
    assert (summary["n_episodes"], summary["n_steps"]) == (row["n_episodes"], row["n_steps"])
    assert summary["n_episodes"] > 0
    assert err.decode().strip().splitlines()[-1].startswith("interrupted: run 1 stopped after "), err


def test_ctrl_c_during_the_final_evaluation_leaves_the_train_bar_at_its_final_count(tmp_path: Path) -> None:
    db = tmp_path / "b.db"
    proc = _start(db, "--steps", "128", "--eval-episodes", "100000000", flags=())
    out_b, err = _interrupt_and_read(proc, db, 30)
    out = out_b.decode()
    assert proc.returncode == 130, err
    train = [line for line in out.splitlines() if line.startswith("train")]
    assert train and "128/128 steps" in train[-1], out


# ---------------------------------------------------------------------------------------------
# Ctrl-C several times: the final checkpoint is still saved and registered
# ---------------------------------------------------------------------------------------------
#: DQN learning from its 64th step on a small buffer, so that its first episodes come within seconds.
TINY_DQN = ("--set", "buffer_size=10000", "--set", "learning_starts=64")


def _final(store, run_id: int) -> Path | None:  # noqa: ANN001
    """The run's registered ``final`` checkpoint file, checked against its stored sha256; None when it has none."""
    rows = read.artifacts(store, run_id, kind="checkpoint")
    rows = rows[[read.checkpoint_name(p) == "final" for p in rows["path"]]]
    return Path(read.verified_file(rows.iloc[-1])) if len(rows) else None


def _running(db: Path) -> bool:
    """Whether run 1's row is still open (its status ``running``)."""
    with contextlib.closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)) as conn:
        return conn.execute("SELECT status FROM runs WHERE id = 1").fetchone()[0] == "running"


def _interrupt_repeatedly(proc: subprocess.Popen, db: Path, n: int, signums: tuple[int, ...]) -> bytes:
    """Once ``n`` episode rows are stored, send ``signums`` 0.01 s apart (Ctrl-C pressed again and again while the
    run stops and saves), each while the run's row is still open; the process's stderr once it has ended. (One
    that came after the row's close would reach the command's exit, not the run.)"""
    try:
        _wait_for_episodes(proc, db, n)
    except AssertionError:
        proc.kill()
        raise
    sent = 0
    for signum in signums:
        if sent and not _running(db):
            break
        proc.send_signal(signum)
        sent += 1
        time.sleep(0.01)
    assert sent >= 2, "the run ended before a second signal"
    return _ended(proc)[1]


def _assert_interrupted_with_final(db: Path, proc: subprocess.Popen, err: bytes, *, train_episodes: int | None = None
                                   ) -> None:  # fmt: skip
    """Exit 130, run 1 interrupted with its episodes, and a registered ``final`` checkpoint that ``eval`` plays."""
    from typer.testing import CliRunner

    from rltool.cli.main import app

    text = err.decode()
    assert proc.returncode == 130, text
    assert "Traceback" not in text and "error:" not in text, text
    assert text.count("note: still stopping") <= 1, text
    store = open_store(str(db))
    row = read.run(store, 1)
    eps = read.episodes(store, 1)
    train = eps[eps["mode"] == "train"]
    assert row["status"] == "interrupted" and row["n_episodes"] == train["episode"].max() > 0
    assert sorted(set(train["episode"])) == list(range(1, row["n_episodes"] + 1))
    if train_episodes is not None:
        assert row["n_episodes"] == train_episodes
    assert text.strip().splitlines()[-1].startswith(f"interrupted: run 1 stopped after {row['n_episodes']} "), text
    final = _final(store, 1)
    assert final is not None and final.stat().st_size > 0
    shown = CliRunner().invoke(app, ["show", "1", "--db", str(db)]).output
    assert "checkpoints: final" in shown, shown
    res = CliRunner().invoke(app, ["eval", "1", "--episodes", "1", "--db", str(db), "-q"])
    assert res.exit_code == 0, res.output
    assert read.run(store, 2)["config"]["evaluation"]["path"] == str(final)


def test_ctrl_c_three_times_still_saves_facls_final_checkpoint(tmp_path: Path) -> None:
    """A further Ctrl-C once cut the final save short: the file was written but never registered."""
    db = tmp_path / "f.db"
    proc = _start(db, target=("hallway", "facl"))
    err = _interrupt_repeatedly(proc, db, 200, (signal.SIGINT,) * 3)
    _assert_interrupted_with_final(db, proc, err)


def test_ctrl_c_and_sigterm_again_and_again_still_save_dqns_final_checkpoint(tmp_path: Path) -> None:
    db = tmp_path / "d.db"
    proc = _start(db, "--steps", "100000000", *TINY_DQN, target=("CartPole-v1", "dqn"))
    err = _interrupt_repeatedly(proc, db, 20, (signal.SIGINT, signal.SIGTERM, signal.SIGINT, signal.SIGINT))
    _assert_interrupted_with_final(db, proc, err)


def test_ctrl_c_again_and_again_in_the_final_evaluation_keeps_the_final_checkpoint(tmp_path: Path) -> None:
    """The first Ctrl-C comes in the final evaluation, after the checkpoint was saved: it stays registered."""
    db = tmp_path / "e.db"
    proc = _start(db, "--episodes", "20", "--eval-episodes", "100000000", target=("hallway", "facl"))
    err = _interrupt_repeatedly(proc, db, 2 * 20 + 2 * 30, (signal.SIGINT,) * 3)  # two agents' rows per game
    _assert_interrupted_with_final(db, proc, err, train_episodes=20)
    assert " training episodes and " in err.decode().strip().splitlines()[-1], err


def _tiny_ppo_spec() -> runner.RunSpec:
    """A PPO run far longer than the tests let it go on."""
    return runner.RunSpec(env="CartPole-v1", algo="ppo", steps=100_000, seed=0,
                          overrides={"n_steps": 64, "batch_size": 32, "n_epochs": 1})  # fmt: skip


def test_ctrl_c_again_before_the_algorithm_stops_is_ignored_with_one_note(store, capfd) -> None:  # noqa: ANN001
    """Three Ctrl-Cs before PPO has seen the first: it stops at its next step all the same, and saves ``final``."""

    def interrupt(ep) -> None:  # noqa: ANN001
        if ep.episode == 3:
            for _ in range(3):
                os.kill(os.getpid(), signal.SIGINT)

    before = signal.getsignal(signal.SIGINT)
    with pytest.raises(Interrupted) as stopped:
        runner.execute(store, _tiny_ppo_spec(), on_episode=interrupt)
    assert str(stopped.value) == "run 1 stopped after 3 episodes; episodes so far are stored"
    row = read.run(store, 1)
    assert row["status"] == "interrupted" and row["n_episodes"] == len(read.episodes(store, 1)) == 3
    assert _final(store, 1) is not None
    assert capfd.readouterr().err.count(runner.STILL_STOPPING) == 1
    assert signal.getsignal(signal.SIGINT) is before  # put back as it was


def test_ctrl_c_while_the_final_checkpoint_is_registered_does_not_cut_it_short(store, monkeypatch) -> None:  # noqa: ANN001
    """A stop asked at episode 3; two more Ctrl-Cs and a SIGTERM land as each checkpoint row is written."""
    from rltool.store import runs as store_runs

    real = store_runs.add_artifact

    def add_artifact(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGINT):
            os.kill(os.getpid(), signum)
        return real(*args, **kwargs)

    def interrupt(ep) -> None:  # noqa: ANN001
        if ep.episode == 3:
            os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(store_runs, "add_artifact", add_artifact)
    spec = runner.RunSpec(env="hallway", algo="facl", episodes=100_000, seed=0)
    with pytest.raises(Interrupted):
        runner.execute(store, spec, on_episode=interrupt)
    row = read.run(store, 1)
    assert row["status"] == "interrupted" and row["n_episodes"] == 3
    names = sorted(read.checkpoint_name(p) for p in read.artifacts(store, 1, kind="checkpoint")["path"])
    assert names == ["final"] and _final(store, 1) is not None


def test_ctrl_c_again_interrupts_at_once_an_algorithm_that_never_read_the_first(store, monkeypatch) -> None:  # noqa: ANN001
    """A training loop that never checks should_stop() is not unstoppable: a Ctrl-C past UNHEEDED_AFTER_S after the
    first, which the algorithm has not read, interrupts at once (here the loop is held inside episode 3's report)."""
    import time

    monkeypatch.setattr(runner, "UNHEEDED_AFTER_S", 0.2)

    def stuck(ep) -> None:  # noqa: ANN001
        if ep.episode == 3:
            os.kill(os.getpid(), signal.SIGINT)
            os.kill(os.getpid(), signal.SIGINT)  # too soon: ignored, with the note
            time.sleep(0.3)
            os.kill(os.getpid(), signal.SIGINT)  # the first is still unread: this one stops the run here
            raise AssertionError("not interrupted")

    spec = runner.RunSpec(env="CartPole-v1", algo="random", episodes=100_000, seed=0)
    with pytest.raises(Interrupted):
        runner.execute(store, spec, on_episode=stuck)
    row = read.run(store, 1)
    assert row["status"] == "interrupted" and row["n_episodes"] == 3
