"""The one way this package and its entry points reject a bad value: a ValueError whose message
starts with the key and says the allowed range, "<key>: <rule>, got <value>"."""

from __future__ import annotations

import math
from typing import Any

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
