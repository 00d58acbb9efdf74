"""Catamaran regression: a few numbers of the paper scenario pinned (rtol 1e-9 for the closed
loop, 1e-12 for the gradient), so that a refactor which changes the catamaran's computation
(the vehicle interface, the mismatch, the solvers, the plant) is caught even where every other
test still passes within its own tolerance.

The closed loop solves each step tight (`TIGHT`), not with the paper's |ΔJ̄| < 1e-2: under that
loose rule a rounding difference of 1e-13 (another CPU's vector width, another fusion) flips a
stop decision and moves the state after 40 steps by 10 % (measured on this scenario), so its
numbers pin a machine, not the code; solved tight, the same perturbation moves them by 1e-13.

The reference values below were produced on the project's CPU machine (float64, x86-64, the
jax of constraints.txt) by running this file as a script from the repository root:

    PYTHONPATH=tests python tests/test_regression.py

and pasted in. They are the code's own numbers, not physics: a change that is meant to alter
them (a new default, a fixed bug) regenerates them the same way and says so in its commit.
"""

import jax
import jax.numpy as jnp
import numpy as np

import nmpc_jax as nj

N = 5
STEPS = 40
TS = 0.2
CURRENT = (-0.1, 0.2, 0.0)
TIGHT = nj.BFGSOptions(cost_tol=0.0, grad_tol=1e-9, max_iterations=300, max_evaluations=3000)


def closed_loop_numbers() -> dict:
    """40 steps of the default NMPC (BFGS solved tight, default weights, N = 5) on
    the paper's reference, against a plant with 10 % pessimistic mismatch
    (`perturb_vehicle`), a 0.2 s motor lag and the paper's current, from the paper's start."""
    vehicle = nj.delfimx()
    ref = nj.piecewise_reference(vehicle, nj.paper_sections(), TS, N)
    nmpc = nj.NMPC(nj.TrackingProblem(vehicle=vehicle, horizon=N, sample_time=TS), TIGHT)
    plant = nj.Plant(
        nj.perturb_vehicle(vehicle, 0.1),
        current=jnp.asarray(CURRENT),
        motor_time_constant=0.2,
    )
    eta0, nu0 = jnp.array([0.0, -1.0, -jnp.pi / 4]), jnp.array([0.6, 0.0, 0.0])
    s0 = nj.plant_initial_state(plant, eta0, nu0, ref.n[0])
    traj = nj.closed_loop(nmpc, plant, ref, s0, jax.random.PRNGKey(0), steps=STEPS)
    return {
        "final_state": np.asarray(traj.state[-1]).tolist(),
        "last_command": np.asarray(traj.command[-1]).tolist(),
        "cost_sum": float(jnp.sum(traj.cost)),
        "iterations": int(jnp.sum(traj.iterations)),
    }


def gradient_numbers() -> dict:
    """The adjoint sweep's (J̄, ∂J̄/∂U) at a fixed random point (tests/helpers.random_case,
    seed 3, N = 5, integral action, the paper's current)."""
    from helpers import random_case

    prob, U, x0, ref = random_case(3, N, True, current=CURRENT)
    J, g = nj.adjoint_value_and_gradient(prob, U, x0, ref)
    return {"J": float(J), "gradient": np.asarray(g).ravel().tolist()}


# produced by `PYTHONPATH=tests python tests/test_regression.py` (module docstring)
CLOSED_LOOP = {
    "final_state": [5.635226628674088, -2.4781313807988394, 0.0038532249057138305,
                    1.1774737172282128, -0.05807562257974473, 0.11991478194746041,
                    119.54732490356892, 28.343283086436724],
    "last_command": [77.01727732889007, 42.53138579170089],
    "cost_sum": 31137.41385811429,
    "iterations": 1252,
}  # fmt: skip
GRADIENT = {
    "J": 500.7814483521235,
    "gradient": [-0.21149885650762693, -0.2369663922976144, -0.22359786759807174,
                 -0.2543970694250712, -0.28591501502885924, -0.323717759877617,
                 -0.3625455750806064, -0.3575944902713884, -0.21520803048187057,
                 -0.22084075165398218],
}  # fmt: skip


def _close(got, want, name, rtol=1e-12):
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=rtol, atol=0, err_msg=name)


def test_the_paper_closed_loop_is_unchanged():
    got = closed_loop_numbers()
    assert got["iterations"] == CLOSED_LOOP["iterations"]
    for key in ("final_state", "last_command", "cost_sum"):
        _close(got[key], CLOSED_LOOP[key], key, rtol=1e-9)


def test_the_adjoint_gradient_is_unchanged():
    got = gradient_numbers()
    _close(got["J"], GRADIENT["J"], "J")
    _close(got["gradient"], GRADIENT["gradient"], "gradient")


if __name__ == "__main__":
    jax.config.update("jax_enable_x64", True)
    print(f"CLOSED_LOOP = {closed_loop_numbers()!r}")
    print(f"GRADIENT = {gradient_numbers()!r}")
