"""A killed run keeps its flushed episodes and shows as crashed; Ctrl-C gives interrupted and 130."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

from rltool.store import read
from rltool.store.db import open_store


def _start(db: Path, *budget: str, flags: tuple[str, ...] = ("-q",)) -> subprocess.Popen:
    code = "from rltool.cli.main import main; main()"
    budget = budget or ("--episodes", "100000000")
    args = ["run", "CartPole-v1", "random", *budget, "--seed", "0", *flags, "--db", str(db)]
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
    return proc.communicate(timeout=60)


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
    assert (summary["run_id"], summary["status"]) == (1, "interrupted")
    assert (summary["episodes"], summary["steps"]) == (row["n_episodes"], row["n_steps"]) and summary["episodes"] > 0
    assert err.decode().strip().splitlines()[-1].startswith("interrupted: run 1 stopped after "), err


def test_ctrl_c_during_the_final_evaluation_leaves_the_train_bar_at_its_final_count(tmp_path: Path) -> None:
    db = tmp_path / "b.db"
    proc = _start(db, "--steps", "128", "--eval-episodes", "100000000", flags=())
    out_b, err = _interrupt_and_read(proc, db, 30)
    out = out_b.decode()
    assert proc.returncode == 130, err
    train = [line for line in out.splitlines() if line.startswith("train")]
    assert train and "128/128 steps" in train[-1], out
