"""--set routing: a key goes to the plugin that has it; a key both have needs env./algo."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from rltool.api import Params, param
from rltool.errors import ParamError
from rltool.runner import split_overrides


@dataclass
class EnvP(Params):
    gamma: float = param(1.0, "env's own discount-like knob")
    size: int = param(5, "grid size")


@dataclass
class AlgoP(Params):
    gamma: float = param(0.99, "discount")
    lr: float = param(1e-3, "learning rate")


def test_unprefixed_keys_go_to_the_plugin_that_has_them() -> None:
    env, algo = split_overrides({"size": "7", "lr": "0.1"}, EnvP, AlgoP, "grid", "q")
    assert env == {"size": "7"} and algo == {"lr": "0.1"}


def test_a_key_of_both_needs_a_prefix() -> None:
    with pytest.raises(ParamError, match="'gamma' is a parameter of both grid and q; write env.gamma or algo.gamma"):
        split_overrides({"gamma": "0.5"}, EnvP, AlgoP, "grid", "q")
    env, algo = split_overrides({"env.gamma": "0.5", "algo.gamma": "0.9"}, EnvP, AlgoP, "grid", "q")
    assert env == {"gamma": "0.5"} and algo == {"gamma": "0.9"}


def test_an_unknown_key_lists_both_plugins_keys() -> None:
    expected = r"unknown parameter 'siz'; did you mean 'size'\? \(valid keys for q: gamma, lr; for grid: gamma, size\)"
    with pytest.raises(ParamError, match=expected):
        split_overrides({"siz": "1"}, EnvP, AlgoP, "grid", "q")
