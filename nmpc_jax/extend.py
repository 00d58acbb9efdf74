"""What a new craft, controller, solver or experiment is built from: the library's extension
helpers, public under one name so that no extension imports a module path
(docs/extending.md shows each in a worked example).

    from nmpc_jax.extend import frozen_pytree, static, smooth_saturation, Trim, ...

- parameters: `frozen_pytree`, `static` (typed frozen pytrees), `require`, `is_number`,
  `is_int` (the named check "<key>: <rule>, got <value>");
- a craft: `smooth_saturation` (the C¹ saturation of spec §4), `Trim`, `TrimDiagnostics`,
  `InfeasibleTrimError`, `solve_sideslip` (the trim's Newton solve of the sway equation),
  `trim_arguments`, `check_converged` (the checked trim's shared steps);
- a controller: `measured_error_state`, `integrate_position_error` (the tracking
  controllers' error state and integral rule);
- a solver: `SolverStats` (the statistics of a `Solution`).
"""

from nmpc_jax._util.checks import is_int, is_number, require
from nmpc_jax._util.pytree import frozen_pytree, pytree_fields, static
from nmpc_jax.control.controller import integrate_position_error, measured_error_state
from nmpc_jax.model.saturation import smooth_saturation
from nmpc_jax.model.trim import (
    InfeasibleTrimError,
    Trim,
    TrimDiagnostics,
    check_converged,
    solve_sideslip,
    trim_arguments,
)
from nmpc_jax.solvers.solution import SolverStats

__all__ = [
    "InfeasibleTrimError",
    "SolverStats",
    "Trim",
    "TrimDiagnostics",
    "check_converged",
    "frozen_pytree",
    "integrate_position_error",
    "is_int",
    "is_number",
    "measured_error_state",
    "pytree_fields",
    "require",
    "smooth_saturation",
    "solve_sideslip",
    "static",
    "trim_arguments",
]
