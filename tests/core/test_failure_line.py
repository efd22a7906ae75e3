"""A failed run's one-line reason: the exception's first line, and the line after it when the first ends in ':'."""

from __future__ import annotations

import pytest

from rltool.runner import _one_line


def _mismatch() -> RuntimeError:
    """torch's own error for a checkpoint whose weights do not fit the model (the size mismatch is on line 2)."""
    import torch

    try:
        torch.nn.Linear(4, 64).load_state_dict(torch.nn.Linear(8, 64).state_dict())
    except RuntimeError as exc:
        return exc
    raise AssertionError("the mismatched state_dict was loaded")


def test_a_first_line_ending_in_a_colon_keeps_the_line_that_says_what_failed() -> None:
    assert _one_line(_mismatch()) == (
        "RuntimeError: Error(s) in loading state_dict for Linear: size mismatch for weight: copying a param with "
        "shape torch.Size([64, 8]) from checkpoint, the shape in current model is torch.Size([64, 4]).")


@pytest.mark.parametrize(("message", "expected"), [
    ("(sqlite3.IntegrityError) UNIQUE constraint failed\n[SQL: INSERT INTO runs ...]",
     "IntegrityError: (sqlite3.IntegrityError) UNIQUE constraint failed"),  # later lines left out
    ("bad things:\n\n   \n\tthe detail\nand more", "IntegrityError: bad things: the detail"),  # blank lines skipped
    ("nothing follows:\n  \n", "IntegrityError: nothing follows:"),
    ("", "IntegrityError: "),
])  # fmt: skip
def test_only_a_heading_line_takes_the_next_one(message: str, expected: str) -> None:
    class IntegrityError(Exception):
        pass

    assert _one_line(IntegrityError(message)) == expected


def test_the_message_is_cut_at_300_characters() -> None:
    line = _one_line(ValueError("x" * 290 + ":\n" + "y" * 50))
    assert line == "ValueError: " + "x" * 290 + ": " + "y" * 8
