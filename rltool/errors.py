"""One error hierarchy; the CLI turns each into a one-line message and an exit code."""

from __future__ import annotations

from collections.abc import Iterable, Sequence


class RltoolError(Exception):
    """Base of every error rltool raises on purpose."""

    exit_code = 1
    #: What the CLI's one line starts with (``error: ...``).
    prefix = "error"


class UsageError(RltoolError):
    """Bad input from the user (unknown name, bad value, unwritable path): exit 2."""

    exit_code = 2


class ParamError(UsageError):
    """A plugin parameter is unknown, of the wrong type or out of range."""


class PluginNotFound(UsageError):
    """No plugin (or gymnasium id) of that name; ``kind`` says which kind was asked for ('env', 'algo', ...)."""

    def __init__(self, message: str, kind: str | None = None) -> None:
        super().__init__(message)
        self.kind = kind


class PluginBroken(UsageError):
    """The plugin exists but failed to import or does not match the contract."""


class IncompatiblePair(UsageError):
    """The algorithm cannot train on that environment (action space, agents)."""


class StoreError(UsageError):
    """The database cannot be opened, is of a newer schema, or the run does not exist."""


class RunNotFound(StoreError):
    """No run matches the given id or name."""


class RunFailed(RltoolError):
    """A plugin raised during a run; the run is stored as failed with its traceback."""

    exit_code = 1


class Interrupted(RltoolError):
    """The user stopped the run (Ctrl-C); episodes so far are stored. A deliberate stop, so not an ``error:``."""

    exit_code = 130
    prefix = "interrupted"


def did_you_mean(value: object, valid: Iterable[object]) -> str:
    """`` (did you mean 'x'?)`` naming the valid value closest to ``value``, or '' when none is close."""
    import difflib

    close = difflib.get_close_matches(str(value), [str(v) for v in valid], n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def choose(
    what: str, value: object, valid: Sequence[object], *, more: str = "", cls: type[UsageError] = UsageError
) -> UsageError:
    """The error for ``what`` given ``value`` outside ``valid``: every valid value (and ``more``), and the closest."""
    listed = ", ".join(str(v) for v in valid) + (f" {more}" if more else "")
    return cls(f"{what} '{value}' is not valid; choose {listed}{did_you_mean(value, valid)}")
