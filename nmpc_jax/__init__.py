"""nmpc_jax: trajectory-tracking nonlinear MPC for autonomous surface craft, in JAX.

A reproduction of Guerreiro, Silvestre, Cunha and Pascoal, "Trajectory Tracking Nonlinear
Model Predictive Control for Autonomous Surface Craft". The default vehicle `delfimx()` is a
documented surrogate, not identified DELFIMx data.

The one public API (`import nmpc_jax as nj`): every name a user needs, re-exported from the
layers that define them, bottom up `_util` < `model` (the crafts, waves) < `ocp` (the horizon
problems, references, paths) < `solvers` < `estimation` < `control` < `sim` < `learning` <
`analysis` (the README's map). What an extension is built from is in `nmpc_jax.extend`.
"""

from nmpc_jax.analysis.metrics import heading_error, position_error, tracking_metrics
from nmpc_jax.analysis.path_metrics import path_metrics, path_records
from nmpc_jax.control.baseline import LQRState, LQRSwitching
from nmpc_jax.control.controller import (
    Abort,
    Controller,
    ControlOutput,
    Fallback,
    PhasedController,
    Target,
)
from nmpc_jax.control.los import LOS_MODES, LOSGuidance, LOSState
from nmpc_jax.control.nmpc import NMPC, NMPCState
from nmpc_jax.control.path_nmpc import PathNMPC, PathNMPCState
from nmpc_jax.control.supervisor import Mode, RecoverySupervisor, SupervisorState
from nmpc_jax.estimation.estimator import CurrentEKF, EKFState
from nmpc_jax.estimation.online_reference import (
    AwareStages,
    current_aware_reference,
    current_aware_stages,
)
from nmpc_jax.estimation.sensors import SUITES, SensorFaults, Sensors, measurement_model
from nmpc_jax.estimation.wave_model import WaveModel
from nmpc_jax.learning.differentiable import (
    DifferentiableNMPC,
    ImplicitOptions,
    UnrolledOptions,
    implicit_solution,
    unrolled_run,
)
from nmpc_jax.learning.identification import fit, model_controller, model_plant, prediction_error
from nmpc_jax.learning.losses import LossWeights, path_loss, tracking_loss
from nmpc_jax.learning.tuning import (
    Scenarios,
    WeightBasis,
    WeightParams,
    check_weights,
    closed_loop_objective,
    weight_params,
    weights_from_params,
    with_path,
    with_weights,
)
from nmpc_jax.model.catamaran.dynamics import propeller_modes, propeller_speeds
from nmpc_jax.model.catamaran.parameters import (
    Vehicle,
    delfimx,
    delfimx_v1,
    load_vehicle,
    vehicle_from_mapping,
)
from nmpc_jax.model.craft import (
    Craft,
    actuator_command,
    is_craft,
    saturate,
    saturate_with_jacobian,
    trim,
    trim_unchecked,
)
from nmpc_jax.model.craft import acceleration as body_acceleration
from nmpc_jax.model.mismatch import perturb_vehicle
from nmpc_jax.model.otter.forces import (
    otter_forces,
    otter_mass_matrix,
    otter_propeller_rate,
    otter_trim_surge,
)
from nmpc_jax.model.otter.parameters import Otter, otter
from nmpc_jax.model.saturation import smooth_saturation
from nmpc_jax.model.trim import InfeasibleTrimError, Trim
from nmpc_jax.model.vector_field import plant_vector_field, rotation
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
from nmpc_jax.ocp.horizon import HorizonProblem
from nmpc_jax.ocp.linearisation import horizon_model, tracking_model
from nmpc_jax.ocp.lqr import linearize, lqr_gain, solve_dare, trim_gain
from nmpc_jax.ocp.path import (
    Path,
    PathPoint,
    Projection,
    cross_track_error,
    line_arc_path,
    nearest_point,
    path_from_sections,
    progress,
    progress_step,
    waypoint_path,
)
from nmpc_jax.ocp.path_model import (
    PathStages,
    path_error,
    path_input_jacobian,
    path_state_dim,
    path_step,
    path_step_jacobian,
)
from nmpc_jax.ocp.path_problem import (
    PATH_SCALES,
    PathFollowingProblem,
    default_path_weights,
    path_speed_scale,
    path_weights,
)
from nmpc_jax.ocp.path_task import PathTask, path_task, schedule_progress, scheduled_time
from nmpc_jax.ocp.path_window import WaterTrims, path_window, water_trims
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
from nmpc_jax.solvers.bfgs import BFGSOptions, bfgs_solve
from nmpc_jax.solvers.gauss_newton import GaussNewtonOptions, gauss_newton_solve
from nmpc_jax.solvers.protocol import Solver
from nmpc_jax.solvers.registry import SOLVERS, build_solver
from nmpc_jax.solvers.riccati import riccati_direction
from nmpc_jax.solvers.rti import RealTimeIteration
from nmpc_jax.solvers.solution import Result, Solution, SolverStats, result_name

__all__ = [
    "ABORT_POLICIES",
    "LOS_MODES",
    "NMPC",
    "PATH_SCALES",
    "SEA_STATES",
    "SOLVERS",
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
    "DifferentiableNMPC",
    "EKFState",
    "Fallback",
    "GaussNewtonOptions",
    "HorizonProblem",
    "HostController",
    "HostOutput",
    "HostSolution",
    "HostSolver",
    "ImplicitOptions",
    "InfeasibleTrimError",
    "LOSGuidance",
    "LOSState",
    "LQRState",
    "LQRSwitching",
    "LossWeights",
    "Mode",
    "NMPCState",
    "Otter",
    "Path",
    "PathFollowingProblem",
    "PathNMPC",
    "PathNMPCState",
    "PathPoint",
    "PathStages",
    "PathTask",
    "PhasedController",
    "Plant",
    "Projection",
    "RealTimeIteration",
    "RecoverySupervisor",
    "Reference",
    "Result",
    "Scenarios",
    "SeaState",
    "Section",
    "SensorFaults",
    "Sensors",
    "Solution",
    "Solver",
    "SolverStats",
    "StageModel",
    "StageReference",
    "SupervisorState",
    "Target",
    "TrackingProblem",
    "Trajectory",
    "Trim",
    "UnrolledOptions",
    "Vehicle",
    "WaterTrims",
    "WaveComponents",
    "WaveModel",
    "WeightBasis",
    "WeightParams",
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
    "build_solver",
    "check_weights",
    "closed_loop",
    "closed_loop_objective",
    "constant_reference",
    "cross_track_error",
    "current_aware_reference",
    "current_aware_stages",
    "default_path_weights",
    "default_weights",
    "delfimx",
    "delfimx_v1",
    "error_step",
    "error_step_jacobian",
    "fit",
    "gauss_newton_solve",
    "heading_error",
    "horizon_cost",
    "horizon_model",
    "horizon_window",
    "implicit_solution",
    "is_craft",
    "jonswap",
    "line_arc_path",
    "linearize",
    "load_vehicle",
    "lqr_gain",
    "measurement_model",
    "model_controller",
    "model_plant",
    "nearest_point",
    "otter",
    "otter_forces",
    "otter_mass_matrix",
    "otter_propeller_rate",
    "otter_trim_surge",
    "paper_sections",
    "path_error",
    "path_from_sections",
    "path_input_jacobian",
    "path_loss",
    "path_metrics",
    "path_records",
    "path_speed_scale",
    "path_state_dim",
    "path_step",
    "path_step_jacobian",
    "path_task",
    "path_weights",
    "path_window",
    "perturb_vehicle",
    "piecewise_reference",
    "plant_initial_state",
    "plant_step",
    "plant_vector_field",
    "position_error",
    "prediction_error",
    "progress",
    "progress_step",
    "propeller_modes",
    "propeller_speeds",
    "result_name",
    "riccati_direction",
    "rollout",
    "rotation",
    "run_realtime",
    "saturate",
    "saturate_with_jacobian",
    "schedule_progress",
    "scheduled_time",
    "sea_state",
    "section_trims",
    "slowed_clock",
    "smooth_saturation",
    "solve_dare",
    "stack_pytrees",
    "stage_cost",
    "state_dim",
    "terminal_cost",
    "tracking_error",
    "tracking_loss",
    "tracking_metrics",
    "tracking_model",
    "trim",
    "trim_gain",
    "trim_unchecked",
    "unbounded",
    "unrolled_run",
    "vehicle_from_mapping",
    "water_trims",
    "wave_components",
    "wave_drift",
    "wave_elevation",
    "wave_motion",
    "waypoint_path",
    "weight_params",
    "weights_from_params",
    "with_path",
    "with_weights",
    "wrap_angle",
]
