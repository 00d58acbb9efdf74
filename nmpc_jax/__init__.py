"""nmpc_jax: trajectory-tracking nonlinear MPC for autonomous surface craft, in JAX.

A reproduction of Guerreiro, Silvestre, Cunha and Pascoal, "Trajectory Tracking Nonlinear
Model Predictive Control for Autonomous Surface Craft". The default vehicle `delfimx()` is a
documented surrogate, not identified DELFIMx data.
"""

from nmpc_jax.adjoint import adjoint_gradient, adjoint_value_and_gradient
from nmpc_jax.cost import Bounds, Weights, box_penalty, stage_cost, terminal_cost, unbounded
from nmpc_jax.error_model import (
    StageReference,
    error_step,
    error_step_jacobian,
    state_dim,
    tracking_error,
    wrap_angle,
)
from nmpc_jax.problem import TrackingProblem, default_weights
from nmpc_jax.reference import constant_reference
from nmpc_jax.rollout import ad_gradient, ad_value_and_gradient, horizon_cost, rollout
from nmpc_jax.saturation import saturate, saturate_with_jacobian, smooth_saturation
from nmpc_jax.trim import InfeasibleTrimError, Trim, trim, trim_unchecked
from nmpc_jax.vehicle import (
    Vehicle,
    body_acceleration,
    delfimx,
    load_vehicle,
    plant_vector_field,
    propeller_modes,
    propeller_speeds,
    rotation,
    vehicle_from_mapping,
)

__all__ = [
    "Bounds",
    "InfeasibleTrimError",
    "StageReference",
    "TrackingProblem",
    "Trim",
    "Vehicle",
    "Weights",
    "ad_gradient",
    "ad_value_and_gradient",
    "adjoint_gradient",
    "adjoint_value_and_gradient",
    "body_acceleration",
    "box_penalty",
    "constant_reference",
    "default_weights",
    "delfimx",
    "error_step",
    "error_step_jacobian",
    "horizon_cost",
    "load_vehicle",
    "plant_vector_field",
    "propeller_modes",
    "propeller_speeds",
    "rollout",
    "rotation",
    "saturate",
    "saturate_with_jacobian",
    "smooth_saturation",
    "stage_cost",
    "state_dim",
    "terminal_cost",
    "tracking_error",
    "trim",
    "trim_unchecked",
    "unbounded",
    "vehicle_from_mapping",
    "wrap_angle",
]
