"""Fixed-step integrators as functions that return steps (as trajax's `integrators.py`).

`rk4(f, dt, substeps)` returns `step(x, u) -> x_next` that advances ẋ = f(x, u) by dt with
the input held, in `substeps` classical Runge-Kutta steps (global error O(h⁴), h = dt/substeps).
"""

from __future__ import annotations

from collections.abc import Callable

import jax


def rk4(f: Callable, dt, substeps: int = 1) -> Callable:
    """Classical RK4 over dt in `substeps` equal sub-steps, u held constant."""
    if substeps < 1:
        raise ValueError(f"substeps: must be an integer ≥ 1, got {substeps}")
    h = dt / substeps

    def one(x, u):
        k1 = f(x, u)
        k2 = f(x + 0.5 * h * k1, u)
        k3 = f(x + 0.5 * h * k2, u)
        k4 = f(x + h * k3, u)
        return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)

    def step(x, u):
        if substeps == 1:
            return one(x, u)
        return jax.lax.fori_loop(0, substeps, lambda _, z: one(z, u), x)

    return step
