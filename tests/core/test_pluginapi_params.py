"""The Params contract a plugin author relies on: param()'s keywords, check_params on defaults and undecorated
subclasses, and the RunContext protocol's members."""

from __future__ import annotations

import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Literal

import pytest

from rltool.api import Budget, EnvPlugin, NoParams, Params, RunContext, check_params, param
from rltool.context import Context
from rltool.errors import ParamError
from rltool.recorder import EpisodeRecorder
from rltool.store.writer import StoreWriter


def test_param_refuses_a_misspelt_keyword_naming_the_valid_ones() -> None:
    with pytest.raises(TypeError, match=r"^param\(\) got an unknown keyword 'rnage'; did you mean 'range'\? "
                                        r"\(valid: range, choices, exclusive_lo\)$"):  # fmt: skip
        param(5, "c", rnage=(0, 10))
    with pytest.raises(TypeError, match=r"unknown keyword 'doc_string' \(valid: range, choices, exclusive_lo\)$"):
        param(5, "c", doc_string="x")

    @dataclass
    class Spelt(Params):
        x: int = param(5, "c", range=(0, 10))

    with pytest.raises(ParamError, match=r"^x=99 is out of range; it must be in \[0, 10\]$"):
        Spelt.from_dict({"x": "99"})


@dataclass
class WrongInt(Params):
    n: int = param(0.5, "an int with a float default")


@dataclass
class WrongBool(Params):
    flag: bool = param("yes", "a bool with a str default")


@dataclass
class WrongItems(Params):
    ids: list[int] = param(["a"], "ints")


@dataclass
class NotFinite(Params):
    scale: float = param(float("inf"), "a float --set could not give")


@dataclass
class OutOfRange(Params):
    size: int = param(1, "cells", range=(3, 100))


@dataclass
class NotAChoice(Params):
    mode: str = param("c", "mode", choices=("a", "b"))


@pytest.mark.parametrize(
    ("cls", "message"),
    [
        (WrongInt, "WrongInt.n: the default 0.5 is not of its annotated type int"),
        (WrongBool, "WrongBool.flag: the default 'yes' is not of its annotated type bool"),
        (WrongItems, "WrongItems.ids: the default ['a'] is not of its annotated type list"),
        (NotFinite, "NotFinite.scale: the default inf is not a finite number"),
        (OutOfRange, "OutOfRange.size: the default 1 is out of range; it must be in [3, 100]"),
        (NotAChoice, "NotAChoice.mode: the default 'c' is not one of its choices (a, b)"),
    ],
)  # fmt: skip
def test_check_params_refuses_a_default_the_user_could_not_give(cls: type[Params], message: str) -> None:
    with pytest.raises(ParamError) as err:
        check_params(cls)
    assert str(err.value) == message
    # where: this file's line declaring the field
    path, line, source = err.value.where.split(":", 2)  # type: ignore[attr-defined]
    assert Path(path) == Path(__file__)
    assert Path(__file__).read_text().splitlines()[int(line) - 1].strip() == source.strip()


@dataclass
class Fine(Params):
    lr: float = param(1, "an int is a float")
    limit: int | None = param(None, "optional")
    kind: Literal["a", "b"] = param("a", "literal")
    pair: tuple[int, ...] = param((1, 2), "a tuple")
    table: dict[str, float] = param({"m": 1.0}, "a mapping")
    CONSTANT: ClassVar[int] = 3


class Mixin:
    """Not a Params: its annotated class attributes are constants, not fields (as the games' schedule mixin)."""

    CHANGEABLE: dict[str, tuple[float, float]] = {}


@dataclass
class WithMixin(Mixin, Params):
    m: float = param(1.0, "mass")


def test_check_params_accepts_well_typed_defaults_and_class_constants() -> None:
    check_params(Fine)
    check_params(WithMixin)


class NotDataclassParams(Params):
    n: int = 3


@dataclass
class Base(Params):
    a: int = param(1, "a")


class Undecorated(Base):
    b: int = param(2, "b")
    LIMIT: ClassVar[int] = 9


def test_check_params_names_an_annotated_attribute_that_is_not_a_field() -> None:
    with pytest.raises(ParamError, match=r"^NotDataclassParams.n is annotated but not a field: decorate "
                                         r"NotDataclassParams with @dataclass$"):  # fmt: skip
        check_params(NotDataclassParams)
    with pytest.raises(ParamError, match=r"^Undecorated.b is annotated but not a field: decorate Undecorated with "
                                         r"@dataclass$"):  # fmt: skip
        check_params(Undecorated)


def test_run_context_declares_lineage_and_the_real_context_meets_the_protocol(store) -> None:  # noqa: ANN001
    hints = typing.get_type_hints(RunContext)
    assert hints["lineage"] == dict[str, Any] | None and hints["parent_id"] == int | None
    assert {"wall_s", "count_steps"} <= set(typing.get_type_hints(RunContext.record_episode))  # FACL counts steps once
    writer = StoreWriter(store, background=False)
    recorder = EpisodeRecorder(writer, 1, wait_for_algo=False)
    ctx = Context(store=store, writer=writer, recorder=recorder, run_id=1, seed=0, budget=Budget(episodes=1),
                  env_plugin=EnvPlugin(), env_params=NoParams())  # fmt: skip
    assert isinstance(ctx, RunContext)  # every member the protocol declares, lineage included, is there
    assert ctx.lineage is None and ctx.parent_id is None  # not a --from stage
