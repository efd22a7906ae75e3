"""A detector plugin that raises, or returns indices outside the signal, is one line naming it, not a traceback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

DETECTORS = '''
import numpy as np


class Raises:
    online = False

    def fit(self, signal):
        raise ValueError("detector bug")

    def predict(self):
        return []


class OutOfRange:
    online = False

    def fit(self, signal):
        self.n = len(signal)
        return self

    def predict(self):
        return [self.n + 10]


class NotIndices:
    online = False

    def fit(self, signal):
        return self

    def predict(self):
        return [2.5]


class Fine:
    online = False

    def fit(self, signal):
        self.n = len(signal)
        return self

    def predict(self):
        return [np.int64(self.n // 2)]
'''


def _site(tmp_path: Path, plugin_site) -> Path:  # noqa: ANN001
    entry_points = ("[rltool.detectors]\ndet-raises = cpplug:Raises\ndet-oob = cpplug:OutOfRange\n"
                    "det-float = cpplug:NotIndices\ndet-fine = cpplug:Fine\n")  # fmt: skip
    return plugin_site(tmp_path / "site", "cpplug", "0.1", entry_points, {"cpplug/__init__.py": DETECTORS})


def _rltool(args: list[str], site: Path, db: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(site), "COLUMNS": "200"}
    return subprocess.run([sys.executable, "-m", "rltool", *args, "--db", str(db)], capture_output=True, text=True,
                          env=env, timeout=120)  # fmt: skip


BROKEN = {
    "det-raises": "error: detector 'det-raises' failed in fit: ValueError: detector bug",
    "det-oob": "error: detector 'det-oob': predict() returned 50, not an index of the 40-point signal (0-39; 1 such)",
    "det-float": "error: detector 'det-float': predict() returned 2.5, not an index of the 40-point signal "
                 "(0-39; 1 such)",
}


def test_a_broken_detector_plugin_is_one_line(tmp_path: Path, plugin_site) -> None:  # noqa: ANN001
    site, db = _site(tmp_path, plugin_site), tmp_path / "cp.db"
    made = _rltool(["run", "ball-balance", "facl", "--episodes", "40", "-q"], site, db)
    assert made.returncode == 0, made.stderr
    for detector, message in BROKEN.items():
        res = _rltool(["analyze", "1", "--detector", detector], site, db)
        assert (res.returncode, res.stderr.strip().splitlines()) == (2, [message]), res.stderr
    res = _rltool(["export", "changes", "1", "--detector", "det-oob"], site, db)
    assert (res.returncode, res.stderr.strip().splitlines()) == (2, [BROKEN["det-oob"]]), res.stderr
    fine = _rltool(["analyze", "1", "--detector", "det-fine", "--series", "return"], site, db)
    assert fine.returncode == 0, fine.stderr
    assert "detected: 21" in fine.stdout  # numpy integers are indices; episode 21 starts the second half
