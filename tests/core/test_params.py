"""Params: typed parsing of --set values, and errors that name the field and what is allowed."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from rltool.api import Params, check_params, param
from rltool.errors import ParamError


@dataclass
class Demo(Params):
    lr: float = param(3e-4, "learning rate", range=(0.0, 1.0))
    n: int = param(8, "count", range=(1, None))
    flag: bool = param(False, "a switch")
    mode: str = param("a", "mode", choices=("a", "b"))
    limit: int | None = param(None, "optional limit")
    table: dict = param({}, "a mapping")
    ids: list[int] = param([1, 2], "a list")


def test_strings_are_parsed_to_the_declared_types() -> None:
    p = Demo.from_dict({"lr": "1e-3", "n": "16", "flag": "true", "limit": "none", "table": '{"a": 1}', "ids": "3,4"})
    assert (p.lr, p.n, p.flag, p.limit, p.table, p.ids) == (1e-3, 16, True, None, {"a": 1}, [3, 4])
    assert Demo.from_dict({"limit": "7"}).limit == 7
    assert Demo.from_dict({"ids": "3"}).ids == [3]  # one item without a comma is a list of one
    assert Demo.from_dict({"ids": "[5]"}).ids == [5] and Demo.from_dict({"ids": "[]"}).ids == []
    with pytest.raises(ParamError, match=r"ids='x'.*expected an integer"):
        Demo.from_dict({"ids": "x"})


def test_unknown_key_names_the_closest_and_the_valid_keys() -> None:
    with pytest.raises(ParamError, match=r"unknown parameter 'lrr'.*did you mean 'lr'.*valid keys: lr, n, flag"):
        Demo.from_dict({"lrr": 1})


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"lr": "abc"}, r"lr='abc'.*expected a number"),
        ({"n": "2.5"}, r"n='2.5'.*expected an integer"),
        ({"flag": "maybe"}, r"expected a boolean"),
        ({"lr": "2"}, r"lr=2.0 is out of range; it must be in \[0.0, 1.0\]"),
        ({"n": "0"}, r"n=0 is out of range; it must be ≥ 1$"),
        ({"mode": "c"}, r"mode='c' is not allowed; choose one of a, b"),
    ],
)
def test_bad_values_are_rejected_with_what_is_allowed(values: dict, message: str) -> None:
    with pytest.raises(ParamError, match=message):
        Demo.from_dict(values)


def test_to_dict_records_every_default() -> None:
    assert Demo().to_dict() == {
        "lr": 3e-4,
        "n": 8,
        "flag": False,
        "mode": "a",
        "limit": None,
        "table": {},
        "ids": [1, 2],
    }


def test_check_params_rejects_an_undefaulted_field() -> None:
    @dataclass
    class Bad(Params):
        x: int

    with pytest.raises(ParamError, match="Bad.x has no default"):
        check_params(Bad)
    check_params(Demo)


@dataclass
class Divisor(Params):
    scale: float = param(1.0, "divides the input", range=(0.0, None), exclusive_lo=True)
    share: float = param(0.5, "a share above 0", range=(0.0, 1.0), exclusive_lo=True)


def test_an_exclusive_lower_bound_refuses_the_bound_and_says_so() -> None:
    with pytest.raises(ParamError, match=r"scale=0.0 is out of range; it must be > 0.0$"):
        Divisor.from_dict({"scale": "0"})
    with pytest.raises(ParamError, match=r"share=0.0 is out of range; it must be in \(0.0, 1.0\]$"):
        Divisor.from_dict({"share": 0})
    assert Divisor.from_dict({"scale": "1e-9", "share": "1"}).share == 1.0
    described = {f["name"]: f for f in Divisor.describe()}
    assert described["scale"]["exclusive_lo"] and not {f["name"]: f for f in Demo.describe()}["lr"]["exclusive_lo"]
