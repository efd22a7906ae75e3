"""The study scripts refuse a --report-only database that does not exist instead of creating it and a page."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _report_only(script: str, tmp_path: Path) -> subprocess.CompletedProcess:
    """``SCRIPT --report-only --db missing.db --out page.md`` run from ``tmp_path``."""
    return subprocess.run([sys.executable, str(ROOT / script), "--report-only", "--db", "missing.db", "--out",
                           "page.md"], cwd=tmp_path, capture_output=True, text=True, timeout=60)  # fmt: skip


def test_passing_report_only_refuses_a_missing_db(tmp_path: Path) -> None:
    done = _report_only("experiments/passing/run_study.py", tmp_path)
    assert done.returncode == 2
    assert done.stderr == ("error: --report-only needs an existing study database; missing.db does not exist (run the "
                           "study without --report-only first, or pass the --db it wrote)\n")  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == []


def test_curling_report_only_refuses_a_missing_db_resolved_against_the_cwd(tmp_path: Path) -> None:
    done = _report_only("experiments/run_curling_study.py", tmp_path)
    assert done.returncode == 2
    db = tmp_path.resolve() / "missing.db"
    assert done.stderr == (f"error: --report-only needs an existing study database; {db} does not exist (run the "
                           "study without --report-only first, or pass the --db it wrote)\n")  # fmt: skip
    assert sorted(p.name for p in tmp_path.iterdir()) == []
