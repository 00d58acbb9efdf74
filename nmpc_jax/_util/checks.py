"""The one way this package and its entry points reject a bad value: a ValueError whose message
starts with the key and says the allowed range, "<key>: <rule>, got <value>"."""

from __future__ import annotations

import math
from typing import Any

import jax
import numpy as np


def require(ok: bool, key: str, rule: str, got: Any) -> None:
    """Raise ValueError("<key>: <rule>, got <got!r>") unless `ok`."""
    if not ok:
        raise ValueError(f"{key}: {rule}, got {got!r}")


def is_int(value) -> bool:
    """A Python or numpy integer, not a bool."""
    return isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_))


def is_number(value, finite: bool = True) -> bool:
    """A Python or numpy real number, not a bool (finite unless `finite=False`)."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )
    return ok and (not finite or math.isfinite(value))


def is_concrete(tree) -> bool:
    """No leaf of `tree` is a tracer: its values can be checked (outside `jit`, `vmap`, `grad`).
    A frozen pytree rebuilt by JAX skips its checks (`nmpc_jax._util.pytree`); one constructed
    under a transformation checks only what is concrete."""
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(tree))


def is_vector(value, size: int) -> bool:
    """A sequence or array of `size` finite real numbers (no bool)."""
    if isinstance(value, (list, tuple)) and any(isinstance(v, (bool, np.bool_)) for v in value):
        return False
    try:
        a = np.asarray(value)
    except (TypeError, ValueError):
        return False
    kind = a.dtype.kind
    return a.shape == (size,) and kind in "iuf" and bool(np.all(np.isfinite(a)))


def is_real(value, finite: bool = True) -> bool:
    """A real number: a Python or numpy number or a 0-d array (no bool), finite unless
    `finite=False` (then ±inf pass, NaN does not)."""
    try:
        a = np.asarray(value)
    except (TypeError, ValueError):
        return False
    if a.shape != () or a.dtype.kind not in "iuf":
        return False
    return bool(np.isfinite(a)) if finite else not bool(np.isnan(a))


def shown(value):
    """`value` as a message shows it: an array as a (nested) list of numbers."""
    if isinstance(value, (np.ndarray, jax.Array)):
        return np.asarray(value).tolist()
    return value
