"""The solvers' options check their own fields at construction, keyed as the config names them
("solver.c2: must be a finite number in (c1 = 0.0001, 1) (strong Wolfe: 0 < c1 < c2 < 1),
got 2.0").

The options are NamedTuples, and JAX rebuilds them with other leaves than numbers: tracers
(`jit`, `vmap`), arrays (the solvers cast every field to an array, `device_put`), None and
placeholder objects (`vmap`'s axis trees, `tree_map`). Only what a user or a config writes is
checked, a *concrete* value: a Python or NumPy scalar (a number, a bool) or a string; anything
else passes unchecked, so traced use keeps working.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from nmpc_jax._util.checks import is_int, is_number, require

__all__ = ["CheckedOptions", "concrete", "integer", "number"]


def concrete(value: Any) -> bool:
    """A Python or NumPy scalar or a string (module docstring): the values that are checked."""
    return isinstance(value, (bool, int, float, str, np.generic))


def integer(key: str, value: Any, low: int) -> None:
    """A concrete `value` must be an integer ≥ low (a bool is not one)."""
    if concrete(value):
        require(is_int(value) and value >= low, key, f"must be an integer ≥ {low}", value)


def number(key: str, value: Any, rule: str, ok=lambda v: True) -> None:
    """A concrete `value` must be a finite real number with ok(value) (a bool is not one)."""
    if concrete(value):
        require(is_number(value) and ok(value), key, f"must be a finite number {rule}", value)


class CheckedOptions:
    """A base of an options NamedTuple whose `_check()` runs at every construction:
    `Options(...)`, `_replace`, `_make` and JAX's rebuilds (which check nothing that is not
    concrete). Use as `class Options(CheckedOptions, _OptionsFields)` with `__slots__ = ()`."""

    __slots__ = ()

    def __new__(cls, *args, **kwargs):
        self = super().__new__(cls, *args, **kwargs)
        self._check()
        return self

    @classmethod
    def _make(cls, iterable):
        return cls(*iterable)

    def _check(self) -> None:
        raise NotImplementedError
