"""nmpc_jax: trajectory-tracking nonlinear MPC for autonomous surface craft, in JAX.

A reproduction of Guerreiro, Silvestre, Cunha and Pascoal, "Trajectory Tracking Nonlinear
Model Predictive Control for Autonomous Surface Craft". The default vehicle `delfimx()` is a
documented surrogate, not identified DELFIMx data.
"""

from nmpc_jax.analysis.metrics import tracking_metrics
from nmpc_jax.control.baseline import LQRState, LQRSwitching
from nmpc_jax.control.controller import Abort, Controller, ControlOutput, Fallback
from nmpc_jax.control.nmpc import NMPC, NMPCState, bfgs_solve
from nmpc_jax.control.supervisor import Mode, RecoverySupervisor, SupervisorState
from nmpc_jax.estimation.estimator import CurrentEKF, EKFState
from nmpc_jax.estimation.online_reference import (
    AwareStages,
    current_aware_reference,
    current_aware_stages,
)
from nmpc_jax.estimation.sensors import SUITES, Sensors, measurement_model
from nmpc_jax.model.catamaran import (
    Vehicle,
    body_acceleration,
    delfimx,
    delfimx_v1,
    load_vehicle,
    perturb_vehicle,
    plant_vector_field,
    propeller_modes,
    propeller_speeds,
    rotation,
    vehicle_from_mapping,
)
from nmpc_jax.model.craft import Craft, actuator_command, is_craft
from nmpc_jax.model.otter import (
    Otter,
    otter,
    otter_acceleration,
    otter_forces,
    otter_mass_matrix,
    otter_propeller_rate,
    otter_saturate,
    otter_trim_surge,
)
from nmpc_jax.model.otter_trim import otter_project_trim, otter_trim, otter_trim_unchecked
from nmpc_jax.model.saturation import saturate, saturate_with_jacobian, smooth_saturation
from nmpc_jax.model.trim import InfeasibleTrimError, Trim, trim, trim_unchecked
from nmpc_jax.ocp.adjoint import adjoint_gradient, adjoint_value_and_gradient
from nmpc_jax.ocp.cost import Bounds, Weights, box_penalty, stage_cost, terminal_cost, unbounded
from nmpc_jax.ocp.error_model import (
    StageReference,
    error_step,
    error_step_jacobian,
    state_dim,
    tracking_error,
    wrap_angle,
)
from nmpc_jax.ocp.linearisation import tracking_model
from nmpc_jax.ocp.lqr import linearize, lqr_gain, solve_dare, trim_gain
from nmpc_jax.ocp.problem import TrackingProblem, bryson_weights, default_weights
from nmpc_jax.ocp.reference import (
    Reference,
    Section,
    constant_reference,
    horizon_window,
    paper_sections,
    piecewise_reference,
    section_trims,
)
from nmpc_jax.ocp.rollout import ad_gradient, ad_value_and_gradient, horizon_cost, rollout
from nmpc_jax.ocp.stage_model import StageModel
from nmpc_jax.sim.batch import Batched, batched_closed_loop, broadcast, stack_pytrees
from nmpc_jax.sim.closed_loop import Trajectory, closed_loop
from nmpc_jax.sim.host import HostController, HostOutput, HostSolution, HostSolver
from nmpc_jax.sim.plant import Plant, plant_step
from nmpc_jax.sim.plant import initial_state as plant_initial_state
from nmpc_jax.sim.realtime import ABORT_POLICIES, run_realtime, slowed_clock
from nmpc_jax.solvers.bfgs import BFGSOptions, Result, Solution, result_name
from nmpc_jax.solvers.gauss_newton import GaussNewtonOptions, gauss_newton_solve
from nmpc_jax.solvers.protocol import Solver
from nmpc_jax.solvers.riccati import riccati_direction
from nmpc_jax.solvers.rti import RealTimeIteration

__all__ = [
    "ABORT_POLICIES",
    "NMPC",
    "SUITES",
    "Abort",
    "AwareStages",
    "BFGSOptions",
    "Batched",
    "Bounds",
    "ControlOutput",
    "Controller",
    "Craft",
    "CurrentEKF",
    "EKFState",
    "Fallback",
    "GaussNewtonOptions",
    "HostController",
    "HostOutput",
    "HostSolution",
    "HostSolver",
    "InfeasibleTrimError",
    "LQRState",
    "LQRSwitching",
    "Mode",
    "NMPCState",
    "Otter",
    "Plant",
    "RealTimeIteration",
    "RecoverySupervisor",
    "Reference",
    "Result",
    "Section",
    "Sensors",
    "Solution",
    "Solver",
    "StageModel",
    "StageReference",
    "SupervisorState",
    "TrackingProblem",
    "Trajectory",
    "Trim",
    "Vehicle",
    "Weights",
    "actuator_command",
    "ad_gradient",
    "ad_value_and_gradient",
    "adjoint_gradient",
    "adjoint_value_and_gradient",
    "batched_closed_loop",
    "bfgs_solve",
    "body_acceleration",
    "box_penalty",
    "broadcast",
    "bryson_weights",
    "closed_loop",
    "constant_reference",
    "current_aware_reference",
    "current_aware_stages",
    "default_weights",
    "delfimx",
    "delfimx_v1",
    "error_step",
    "error_step_jacobian",
    "gauss_newton_solve",
    "horizon_cost",
    "horizon_window",
    "is_craft",
    "linearize",
    "load_vehicle",
    "lqr_gain",
    "measurement_model",
    "otter",
    "otter_acceleration",
    "otter_forces",
    "otter_mass_matrix",
    "otter_project_trim",
    "otter_propeller_rate",
    "otter_saturate",
    "otter_trim",
    "otter_trim_surge",
    "otter_trim_unchecked",
    "paper_sections",
    "perturb_vehicle",
    "piecewise_reference",
    "plant_initial_state",
    "plant_step",
    "plant_vector_field",
    "propeller_modes",
    "propeller_speeds",
    "result_name",
    "riccati_direction",
    "rollout",
    "rotation",
    "run_realtime",
    "saturate",
    "saturate_with_jacobian",
    "section_trims",
    "slowed_clock",
    "smooth_saturation",
    "solve_dare",
    "stack_pytrees",
    "stage_cost",
    "state_dim",
    "terminal_cost",
    "tracking_error",
    "tracking_metrics",
    "tracking_model",
    "trim",
    "trim_gain",
    "trim_unchecked",
    "unbounded",
    "vehicle_from_mapping",
    "wrap_angle",
]

# Differentiable solves, weight tuning and identification (issue 5).
from nmpc_jax.learning.differentiable import (
    DifferentiableNMPC,
    ImplicitOptions,
    UnrolledOptions,
    implicit_solution,
    unrolled_run,
)
from nmpc_jax.learning.identification import fit, model_controller, model_plant, prediction_error
from nmpc_jax.learning.tuning import (
    LossWeights,
    Scenarios,
    WeightBasis,
    WeightParams,
    check_weights,
    closed_loop_objective,
    tracking_loss,
    weight_params,
    weights_from_params,
    with_weights,
)

# Waves (spec §10): sea states, the spectrum, a realisation, the WF motion and the drift force.
from nmpc_jax.model.waves import (
    SEA_STATES,
    SeaState,
    WaveComponents,
    jonswap,
    sea_state,
    wave_components,
    wave_drift,
    wave_elevation,
    wave_motion,
)

__all__ += [
    "DifferentiableNMPC",
    "ImplicitOptions",
    "LossWeights",
    "Scenarios",
    "UnrolledOptions",
    "WeightBasis",
    "WeightParams",
    "check_weights",
    "closed_loop_objective",
    "fit",
    "implicit_solution",
    "model_controller",
    "model_plant",
    "prediction_error",
    "tracking_loss",
    "unrolled_run",
    "weight_params",
    "weights_from_params",
    "with_weights",
]

__all__ += [
    "SEA_STATES",
    "SeaState",
    "WaveComponents",
    "jonswap",
    "sea_state",
    "wave_components",
    "wave_drift",
    "wave_elevation",
    "wave_motion",
]
