"""Whether a detector plugin is online comes from its ``online`` attribute, for the report's label and for the
refusal of ``--n-changes`` alike: a class without an ``n_changes`` keyword is not thereby online."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from rltool.analysis.changepoints import make_detector
from rltool.cli.main import app
from rltool.errors import UsageError

DETECTORS = '''
class Midpoint:
    """Offline (no ``online`` attribute): one change in the middle of the signal."""

    def __init__(self, *, penalty=None):
        self.penalty = penalty

    def fit(self, signal):
        self.n = len(signal)
        return self

    def predict(self):
        return [self.n // 2]


class Watch:
    """Online, without n_changes."""

    online = True

    def __init__(self, *, threshold=3.0):
        self.threshold = threshold

    def fit(self, signal):
        self.n = len(signal)
        return self

    def predict(self):
        return [self.n - 1]


class Halves:
    """Offline, with n_changes: splits the signal into n_changes + 1 equal parts."""

    online = False

    def __init__(self, *, n_changes=None):
        self.n_changes = n_changes

    def fit(self, signal):
        self.n = len(signal)
        return self

    def predict(self):
        k = self.n_changes or 1
        return [self.n * i // (k + 1) for i in range(1, k + 1)]
'''

MIDPOINT = ("error: detector 'midpoint' takes no number of changes (its class has no n_changes keyword parameter); "
            "drop --n-changes, or use pelt, binseg or kernel")  # fmt: skip
WATCH = ("error: detector 'watch' is online and cannot be given a number of changes; use an offline one (pelt, binseg, "
         "kernel)")  # fmt: skip


@pytest.fixture
def detectors(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, plugin_site) -> None:  # noqa: ANN001
    entry_points = ("[rltool.detectors]\nmidpoint = onlineplug:Midpoint\nwatch = onlineplug:Watch\n"
                    "halves = onlineplug:Halves\n")  # fmt: skip
    root = plugin_site(tmp_path / "site", "onlineplug", "0.1", entry_points, {"onlineplug/__init__.py": DETECTORS})
    monkeypatch.syspath_prepend(str(root))


def _invoke(db: Path, *args: str):  # noqa: ANN202
    return CliRunner().invoke(app, [*args, "--db", str(db)], env={"COLUMNS": "400"})


def test_make_detector_says_offline_or_online_from_the_attribute(detectors: None) -> None:
    with pytest.raises(UsageError) as offline:
        make_detector("midpoint", n_changes=2)
    assert f"error: {offline.value}" == MIDPOINT
    with pytest.raises(UsageError) as online:
        make_detector("watch", n_changes=2)
    assert f"error: {online.value}" == WATCH
    det = make_detector("halves", n_changes=2)
    assert det.fit([0.0] * 30).predict() == [10, 20]


def test_analyze_labels_and_refuses_a_detector_alike(detectors: None, tmp_path: Path) -> None:
    db = tmp_path / "d.db"
    assert _invoke(db, "run", "CartPole-v1", "random", "--episodes", "40", "-q").exit_code == 0
    shown = _invoke(db, "analyze", "1", "--detector", "midpoint", "--series", "return")
    assert shown.exit_code == 0, shown.output
    assert "changes in return by midpoint (offline; " in shown.output and "detected: 21" in shown.output
    for detector, line in (("midpoint", MIDPOINT), ("watch", WATCH)):
        res = _invoke(db, "analyze", "1", "--detector", detector, "--series", "return", "--n-changes", "2")
        assert (res.exit_code, res.output.strip()) == (2, line)
    res = _invoke(db, "export", "changes", "1", "--detector", "midpoint", "--n-changes", "2", "--series", "return")
    assert (res.exit_code, res.output.strip()) == (2, MIDPOINT)
    watched = _invoke(db, "analyze", "1", "--detector", "watch", "--series", "return")
    assert watched.exit_code == 0 and "changes in return by watch (online: episode of the signal; " in watched.output
    halves = _invoke(db, "analyze", "1", "--detector", "halves", "--series", "return", "--n-changes", "3")
    assert halves.exit_code == 0 and "detected: 11, 21, 31" in halves.output, halves.output
