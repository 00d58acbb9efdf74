"""Model mismatch of any craft: the coefficients a plant may perturb (a craft's optional
`model_coefficients`, in a fixed order, and its `mismatch_signs`; `nmpc_jax.model.craft`), scaled
by given factors or by (1 ± mismatch). Used by the Monte Carlo campaign
(experiments/monte_carlo.py) and by identification (`nmpc_jax.learning.identification`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

from nmpc_jax._util.checks import is_concrete, is_real, require

__all__ = ["model_coefficients", "perturb_vehicle", "replace_fields", "scale_coefficients"]


def model_coefficients(craft) -> tuple[str, ...]:
    """The names of the craft's coefficients a plant may perturb (`craft.model_coefficients`);
    ValueError for a craft that declares none."""
    names = getattr(craft, "model_coefficients", None)
    if names is None:
        raise ValueError(
            f"vehicle: a {type(craft).__name__} declares no `model_coefficients`, so a plant "
            "that differs from the model (mismatch) cannot be built for it"
        )
    return tuple(names)


def replace_fields(craft, **changes):
    """A copy of the craft with some fields changed: `_replace` of a NamedTuple,
    `dataclasses.replace` of a dataclass (its `__post_init__` validates concrete values)."""
    if hasattr(craft, "_replace"):
        return craft._replace(**changes)
    if dataclasses.is_dataclass(craft):
        return dataclasses.replace(craft, **changes)
    raise ValueError(
        f"vehicle: cannot change the fields of a {type(craft).__name__} (neither a NamedTuple "
        "nor a dataclass)"
    )


def scale_coefficients(craft, factors: Mapping):
    """The craft with c_j × f_j for each (name j → factor f_j) of `factors`; every name must be
    one of its `model_coefficients` (ValueError naming the others)."""
    allowed = model_coefficients(craft)
    unknown = sorted(set(factors) - set(allowed))
    if unknown:
        raise ValueError(f"factors: unknown field(s) {unknown}; allowed: {list(allowed)}")
    return replace_fields(craft, **{name: getattr(craft, name) * f for name, f in factors.items()})


def perturb_vehicle(craft, mismatch: float, signs=None):
    """A plant that differs from the model: every one of the craft's `model_coefficients`
    c_j scaled by (1 + s_j · mismatch).

    signs: a mapping of field → ±1; by default the craft's `mismatch_signs` (the pessimistic
    case), +1 for a field it does not list. The catamaran: +1 for its added masses and damping
    (heavier and more damped than the model), −1 for k_T (weaker propellers); the Otter the
    same with C_d +1 and k_pos, k_neg −1. mismatch: in [0, 1) (checked when concrete).
    """
    if is_concrete(mismatch):
        ok = is_real(mismatch) and 0 <= float(mismatch) < 1
        require(ok, "mismatch", "must be a finite number in [0, 1)", mismatch)
    names = model_coefficients(craft)
    signs = {} if signs is None else dict(signs)
    unknown = sorted(set(signs) - set(names))
    if unknown:
        raise ValueError(f"signs: unknown field(s) {unknown}; allowed: {list(names)}")
    bad = {k: v for k, v in signs.items() if v not in (-1, 1)}
    if bad:
        raise ValueError(f"signs: each sign must be +1 or −1, got {bad}")
    default = dict(getattr(craft, "mismatch_signs", {}))
    return replace_fields(
        craft,
        **{
            name: getattr(craft, name) * (1.0 + signs.get(name, default.get(name, 1.0)) * mismatch)
            for name in names
        },
    )
