"""TrackingProblem: everything the horizon cost needs except U, x0 and the reference.

A frozen dataclass registered as a pytree. `horizon` and `integral` change the compiled
program and are static; the vehicle, the sample time, the weights, the bounds and the
predictor's current are leaves, so new values never recompile and can be differentiated.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from nmpc_jax.cost import Bounds, Weights, check_bounds, check_spd
from nmpc_jax.error_model import state_dim as _state_dim
from nmpc_jax.vehicle import Vehicle, validate_vehicle

INPUT_DIM = 2

# Bryson-style scales (the largest acceptable excursion of each error), for the default Q, R.
# State order: ν_e [u, v, r], η_e [x, y, ψ], x_i [x, y] (integral only), x_n [n_c, n_d].
_DEFAULT_SCALES = dict(nu=(0.5, 0.5, 0.2), eta=(1.0, 1.0, 0.5), integral=(10.0, 10.0),
                       delay=(40.0, 40.0), input=(40.0, 40.0))  # fmt: skip
_DEFAULT_TERMINAL_FACTOR = 10.0


def default_weights(integral: bool = True) -> Weights:
    """Diagonal Q, R from Bryson's rule (Q_jj = 1/x_j,max²) with the scales above, and P = 10 Q.

    These are a documented starting point, not the paper's (unpublished) weights.
    """
    s = _DEFAULT_SCALES
    scales = [*s["nu"], *s["eta"], *(s["integral"] if integral else ()), *s["delay"]]
    Q = jnp.diag(1.0 / jnp.asarray(scales) ** 2)
    R = jnp.diag(1.0 / jnp.asarray(s["input"]) ** 2)
    return Weights(Q=Q, R=R, P=_DEFAULT_TERMINAL_FACTOR * Q)


def _is_concrete(tree) -> bool:
    return not any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree_util.tree_leaves(tree))


@dataclasses.dataclass(frozen=True)
class TrackingProblem:
    """The finite-horizon tracking problem of paper §III.

    vehicle: the predictor's model; horizon N ≥ 1 (static); sample_time T_s > 0 [s];
    integral: integral action on the position error (static; state_dim 10, else 8);
    weights: Weights(Q, R, P) (default `default_weights`); bounds: Bounds or None (no F_S);
    current: (3,) the current ν̂_f the predictor is told, zero for the paper's blind predictor.
    """

    vehicle: Vehicle
    horizon: int = 30
    sample_time: float = 0.2
    integral: bool = True
    weights: Weights | None = None
    bounds: Bounds | None = None
    current: jax.Array | None = None

    def __post_init__(self):
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, (int, np.integer)):
            raise ValueError(f"horizon: must be an integer ≥ 1, got {self.horizon!r}")
        if self.horizon < 1:
            raise ValueError(f"horizon: must be an integer ≥ 1, got {self.horizon}")
        object.__setattr__(self, "horizon", int(self.horizon))
        if not isinstance(self.integral, (bool, np.bool_)):
            raise ValueError(f"integral: must be True or False, got {self.integral!r}")
        object.__setattr__(self, "integral", bool(self.integral))
        if not isinstance(self.vehicle, Vehicle):
            raise ValueError(f"vehicle: expected a nmpc_jax.Vehicle, got {type(self.vehicle)}")
        nx = self.state_dim
        if self.weights is None:
            object.__setattr__(self, "weights", default_weights(self.integral))
        if self.current is None:
            object.__setattr__(self, "current", jnp.zeros(3))
        if not _is_concrete(self):
            return
        validate_vehicle(self.vehicle)
        ts = self.sample_time
        if not (np.ndim(ts) == 0 and math.isfinite(float(ts)) and float(ts) > 0.0):
            raise ValueError(f"sample_time: must be a finite number > 0 s, got {ts!r}")
        if not isinstance(self.weights, Weights):
            raise ValueError(f"weights: expected nmpc_jax.Weights(Q, R, P), got {self.weights!r}")
        check_spd("weights.Q", self.weights.Q, nx)
        check_spd("weights.R", self.weights.R, INPUT_DIM)
        check_spd("weights.P", self.weights.P, nx)
        object.__setattr__(self, "weights", Weights(*(jnp.asarray(w) for w in self.weights)))
        if self.bounds is not None:
            if not isinstance(self.bounds, Bounds):
                raise ValueError(f"bounds: expected nmpc_jax.Bounds or None, got {self.bounds!r}")
            check_bounds(self.bounds, nx)
            object.__setattr__(self, "bounds", Bounds(*(jnp.asarray(b) for b in self.bounds)))
        current = np.asarray(self.current, dtype=float)
        if current.shape != (3,) or not np.all(np.isfinite(current)):
            raise ValueError(
                f"current: expected a finite (3,) vector [V_fx, V_fy, 0], got {current}"
            )
        object.__setattr__(self, "current", jnp.asarray(self.current))

    @property
    def state_dim(self) -> int:
        return _state_dim(self.integral)

    @property
    def input_dim(self) -> int:
        return INPUT_DIM

    def replace(self, **changes) -> TrackingProblem:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


_DATA = ("vehicle", "sample_time", "weights", "bounds", "current")
_META = ("horizon", "integral")


def _flatten(p: TrackingProblem):
    return tuple(getattr(p, f) for f in _DATA), tuple(getattr(p, f) for f in _META)


def _unflatten(meta, data) -> TrackingProblem:
    # Bypass __init__: JAX rebuilds pytrees with tracers or placeholders as leaves.
    p = object.__new__(TrackingProblem)
    for name, value in zip(_DATA, data):
        object.__setattr__(p, name, value)
    for name, value in zip(_META, meta):
        object.__setattr__(p, name, value)
    return p


jax.tree_util.register_pytree_node(TrackingProblem, _flatten, _unflatten)
