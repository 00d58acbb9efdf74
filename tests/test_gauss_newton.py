"""Gauss–Newton with a Riccati step (`nj.gauss_newton_solve`, `nj.GaussNewtonOptions`) against
references: a tight BFGS solve of the same cost, the dense Gauss–Newton system, the exact
Hessians of the outer terms and of the dynamics, a linear-quadratic problem solved in one
step, vmap against a loop, the NMPC closed loop against BFGS's, and the implicit derivative.

Shapes are shared (N = 8, the two state sizes) so that each jitted function compiles a few
times, not once per test.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import active_bounds, compile_count, random_case

import nmpc_jax as nj
from nmpc_jax.learning.differentiable import DifferentiableNMPC, implicit_solution
from nmpc_jax.ocp.linearisation import input_curvature, psd_part_2x2, tracking_model
from nmpc_jax.ocp.objective import value_objective
from nmpc_jax.ocp.rollout import stage_pairs, step_fn
from nmpc_jax.ocp.stage_model import StageModel
from nmpc_jax.solvers.gauss_newton import gauss_newton_init, gauss_newton_run, gauss_newton_solution
from nmpc_jax.solvers.riccati import riccati_direction

N = 8
GN_TIGHT = nj.GaussNewtonOptions(cost_tol=0.0, grad_tol=1e-10, max_iterations=200)
BFGS_TIGHT = nj.BFGSOptions(cost_tol=0.0, grad_tol=1e-10, max_iterations=500, max_evaluations=5000)


def penalties(nx):
    """Bounds that the random U and x0 violate: F_S is active (tests/helpers.py)."""
    return active_bounds(nx, lateral=0.5)


def paper_case(integral, k=356):
    """The paper's trajectory at sample k (k = 356: a trim change inside the window), an error
    that the penalties price (surge, lateral and delay bounds active), a told current, U0 = 0."""
    nx = nj.state_dim(integral)
    vehicle = nj.delfimx()
    current = jnp.asarray([0.1, -0.2, 0.0])
    prob = nj.TrackingProblem(vehicle=vehicle, horizon=N, sample_time=0.2, integral=integral,
                              bounds=penalties(nx), current=current)  # fmt: skip
    ref = nj.piecewise_reference(vehicle, nj.paper_sections(), 0.2, horizon=N)
    window = nj.horizon_window(ref, k, N, 0.2, False)
    x0 = jnp.zeros(nx).at[:6].set(jnp.asarray([0.4, 0.0, 0.0, 0.0, 1.0, 0.5])).at[nx - 2].set(3.0)
    return prob, jnp.zeros((N, 2)), x0, window


def make_case(kind, integral, seed):
    if kind == "paper":
        return paper_case(integral, seed)
    return random_case(
        seed, N, integral, bounds=penalties(nj.state_dim(integral)) if kind == "bounded" else None
    )


# (kind, integral, seed): random cases where BFGS and an independent Newton-type optimiser
# find the same local minimum (tests/test_nmpc.py), and the paper's window with active
# penalties. (Random inputs with penalties, e.g. ("bounded", True, 3), can put the optimum on
# the saturation's kink at n̄_c = n_max − ε, where J̄ is not differentiable: Gauss–Newton
# then stalls there with LINE_SEARCH_FAILED, see docs/design.md.)
CASES = [("random", True, 3), ("random", False, 0), ("paper", True, 356)]


@pytest.fixture(scope="module", params=CASES, ids=lambda c: "{}-integral={}-{}".format(*c))
def solved(request):
    prob, U0, x0, ref = make_case(*request.param)
    gn = nj.gauss_newton_solve(prob, U0, x0, ref, GN_TIGHT)
    bfgs = nj.bfgs_solve(prob, U0, x0, ref, BFGS_TIGHT)
    return prob, x0, ref, gn, bfgs


@pytest.mark.slow
def test_reaches_the_tight_bfgs_minimiser_from_a_cold_start(solved):
    prob, x0, ref, gn, bfgs = solved
    assert int(gn.result) == nj.Result.CONVERGED, nj.result_name(gn.result)
    assert int(bfgs.result) == nj.Result.CONVERGED, nj.result_name(bfgs.result)
    assert float(gn.cost) == pytest.approx(float(bfgs.cost), rel=1e-10)
    np.testing.assert_allclose(gn.x, bfgs.x, rtol=0, atol=1e-5)
    assert float(jnp.max(jnp.abs(gn.grad))) < 1e-10
    # the solution's cost and gradient are those of the iterate
    np.testing.assert_allclose(gn.cost, nj.horizon_cost(prob, gn.x, x0, ref), rtol=1e-13)
    np.testing.assert_allclose(gn.grad, nj.adjoint_gradient(prob, gn.x, x0, ref), atol=1e-14)
    assert gn.x.shape == (N, 2) and gn.inverse_hessian.shape == (2 * N, 2 * N)
    assert int(gn.iterations) < int(bfgs.iterations)
    assert int(gn.stats.evaluations) >= int(gn.iterations) + 1


def dense_direction(prob, U, x0, ref, model, damping=0.0):
    """−(Jᵀ𝓗J + H^uu + μI)⁻¹ g with J = ∂X/∂U by `jax.jacfwd` of the rollout, built densely."""
    nx = prob.state_dim
    J = jax.jacfwd(lambda u: nj.rollout(prob, u, x0, ref))(U).reshape(N + 1, nx, 2 * N)
    H = sum(J[i].T @ model.Hxx[i] @ J[i] for i in range(1, N)) + J[N].T @ model.HN @ J[N]
    H = H + jax.scipy.linalg.block_diag(*model.Huu) + damping * jnp.eye(2 * N)
    g = nj.adjoint_gradient(prob, U, x0, ref).reshape(-1)
    return -jnp.linalg.solve(H, g).reshape(N, 2)


@pytest.mark.parametrize("kappa", [0.0, 1.0])
@pytest.mark.slow
def test_riccati_direction_is_the_dense_gauss_newton_direction(kappa):
    prob, U, x0, ref = random_case(1, N, True, bounds=penalties(10))
    cost, grad, model = tracking_model(prob, U, x0, ref, kappa)
    np.testing.assert_allclose(cost, nj.horizon_cost(prob, U, x0, ref), rtol=1e-14)
    np.testing.assert_allclose(grad, nj.adjoint_gradient(prob, U, x0, ref), rtol=0, atol=1e-13)
    for damping in (0.0, 1e-3):
        ref_dir = dense_direction(prob, U, x0, ref, model, damping)
        d = riccati_direction(model, damping)
        scale = float(jnp.max(jnp.abs(ref_dir)))
        assert float(jnp.max(jnp.abs(d - ref_dir))) <= 1e-10 * scale
        assert float(jnp.sum(d * grad)) < 0  # a descent direction


@pytest.mark.slow
def test_model_hessians_are_the_exact_outer_hessians_and_curvature():
    """κ = 0: H^xx, H^uu, H^N are ∇² of L̄ and F̄ by AD (the penalties active); κ = 1 adds
    the PSD part of the exact x_n block of ∇²_xx [λ_{i+1}ᵀ f] (AD of `error_step`)."""
    prob, U, x0, ref = random_case(1, N, True, bounds=penalties(10))
    X = nj.rollout(prob, U, x0, ref)
    _, _, gn = tracking_model(prob, U, x0, ref, 0.0)
    w, b = prob.weights, prob.bounds

    def stage(z):
        return nj.stage_cost(w, b, z[:-2], z[-2:])[0]

    for i in range(1, N):
        H = jax.hessian(stage)(jnp.concatenate([X[i], U[i]]))
        np.testing.assert_allclose(gn.Hxx[i], H[:-2, :-2], atol=1e-12)
        np.testing.assert_allclose(gn.Huu[i], H[-2:, -2:], atol=1e-12)
        np.testing.assert_allclose(H[:-2, -2:], 0.0, atol=1e-12)  # no x–u coupling
    HN = jax.hessian(lambda x: nj.terminal_cost(w, b, x)[0])(X[-1])
    np.testing.assert_allclose(gn.HN, HN, atol=1e-12)
    assert float(jnp.max(jnp.abs(gn.Hxx - w.Q))) > 1.0  # the state penalties were active

    _, _, full = tracking_model(prob, U, x0, ref, 1.0)
    f = step_fn(prob)
    now, nxt = stage_pairs(ref)
    lam = gn.gN
    for i in reversed(range(N)):  # λ_{i+1} by the costate recursion
        r_i, r_n = (jax.tree_util.tree_map(lambda a: a[i], r) for r in (now, nxt))
        exact = jax.hessian(lambda x: lam @ f(x, U[i], r_i, r_n))(X[i])[-2:, -2:]
        C = input_curvature(prob, X[i], r_i, lam)
        np.testing.assert_allclose(C, exact, rtol=1e-9, atol=1e-14)
        if i > 0:
            np.testing.assert_allclose(
                full.Hxx[i] - gn.Hxx[i], np.pad(psd_part_2x2(C), ((8, 0), (8, 0))), atol=1e-14
            )
        lam = gn.gx[i] + gn.A[i].T @ lam


def test_psd_part_is_the_eigenvalue_clip():
    rng = np.random.default_rng(0)
    mats = [rng.normal(size=(2, 2)) for _ in range(20)]
    mats = [m + m.T for m in mats] + [np.eye(2), -np.eye(2), np.diag([1.0, -2.0]), np.zeros((2, 2))]
    for m in mats:
        lam, V = np.linalg.eigh(m)
        want = (V * np.maximum(lam, 0.0)) @ V.T
        np.testing.assert_allclose(psd_part_2x2(jnp.asarray(m)), want, atol=1e-13)


# ---- a linear-quadratic problem: one Gauss–Newton step is the exact minimiser ----
NX, NU = 3, 2


def lq_model(U, args):
    """(J̄, ∂J̄/∂U, StageModel) of x_{i+1} = A x_i + B u_i, J̄ = Σ ½(xᵀQx + uᵀRu) + ½ x_NᵀPx_N."""
    x0, A, B, Q, R, P = args

    def cost(U):
        def stage(x, u):
            return A @ x + B @ u, (x, 0.5 * (x @ Q @ x + u @ R @ u))

        xN, (xs, costs) = jax.lax.scan(stage, x0, U)
        return jnp.sum(costs) + 0.5 * xN @ P @ xN, (xs, xN)

    (f, (xs, xN)), g = jax.value_and_grad(cost, has_aux=True)(U)
    rep = lambda M: jnp.broadcast_to(M, (U.shape[0], *M.shape))
    model = StageModel(rep(A), rep(B), rep(Q), rep(R), xs @ Q, U @ R, P, P @ xN)
    return f, g, model


def lq_value(U, args):
    return lq_model(U, args)[0]


def test_linear_quadratic_problem_is_solved_in_one_step():
    rng = np.random.default_rng(0)
    A = jnp.asarray([[1.0, 0.2, 0.0], [0.0, 1.0, 0.2], [0.0, -0.3, 0.9]])
    B = jnp.asarray(rng.normal(size=(NX, NU)) * 0.5)
    Q, R, P = (
        jnp.diag(jnp.asarray([1.0, 0.5, 0.2])),
        jnp.diag(jnp.asarray([0.1, 0.2])),
        5.0 * jnp.eye(NX),
    )
    x0 = jnp.asarray(rng.normal(size=NX) * 2.0)
    args = (x0, A, B, Q, R, P)
    U0 = jnp.zeros((10, NU))
    # dense normal equations
    H = jax.hessian(lambda u: lq_value(u, args))(U0).reshape(20, 20)
    g = lq_model(U0, args)[1].reshape(-1)
    U_star = -jnp.linalg.solve(H, g).reshape(10, NU)
    state = gauss_newton_init(lq_model, U0, args)
    one = gauss_newton_run(lq_model, lq_value, state, args, GN_TIGHT, max_iterations=1)
    np.testing.assert_allclose(one.x, U_star, rtol=1e-12, atol=1e-13)
    assert float(one.step) == 1.0
    sol = gauss_newton_solution(gauss_newton_run(lq_model, lq_value, one, args, GN_TIGHT))
    assert int(sol.result) == nj.Result.CONVERGED and int(sol.iterations) <= 2


@pytest.mark.slow
def test_vmap_over_two_problems_equals_a_loop():
    cases = [random_case(3, N, True, current=(0.0, 0.0, 0.0)),
             random_case(5, N, True, current=(0.1, -0.2, 0.0))]  # fmt: skip
    stack = lambda *trees: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *trees)
    probs, U0s, x0s, refs = (stack(*c) for c in zip(*cases))
    batched = jax.vmap(nj.gauss_newton_solve, in_axes=(0, 0, 0, 0, None))(
        probs, U0s, x0s, refs, GN_TIGHT
    )
    loop = [nj.gauss_newton_solve(*c, GN_TIGHT) for c in cases]
    for i, one in enumerate(loop):
        np.testing.assert_allclose(batched.x[i], one.x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(batched.cost[i], one.cost, rtol=1e-13)
        assert int(batched.iterations[i]) == int(one.iterations)
        assert int(batched.result[i]) == int(one.result) == nj.Result.CONVERGED
    assert int(loop[0].iterations) != int(loop[1].iterations)  # each lane its own count


@pytest.mark.slow
def test_resume_budget_nonfinite_and_no_recompile():
    prob, U0, x0, ref = make_case("random", True, 3)
    args = (prob, x0, ref)
    model = GN_TIGHT.model()
    run = jax.jit(lambda s, k: GN_TIGHT.run(None, s, args, k))
    state = GN_TIGHT.init(None, U0, args)
    half = run(run(state, 3), 3)
    whole = run(state, 6)
    np.testing.assert_array_equal(half.x, whole.x)
    assert int(half.iteration) == 6 and not bool(half.done)
    # the same iterations run eagerly, op by op: another program, which may round differently
    # where XLA fuses (by one ulp on an AVX2 CPU)
    eager = gauss_newton_run(model, value_objective, state, args, GN_TIGHT, 6)
    np.testing.assert_allclose(eager.x, whole.x, rtol=1e-13, atol=0)
    # the real-time iteration: exactly k iterations, a budget hit
    rti = nj.gauss_newton_solve(prob, U0, x0, ref, nj.GaussNewtonOptions.real_time(2))
    assert int(rti.iterations) == 2 and int(rti.result) == nj.Result.MAX_ITERATIONS
    np.testing.assert_allclose(rti.x, run(state, 2).x, rtol=1e-13)  # another program
    # a NaN start is NONFINITE, with a finite iterate
    bad = nj.gauss_newton_solve(prob, U0, x0.at[0].set(jnp.nan), ref, GN_TIGHT)
    assert int(bad.result) == nj.Result.NONFINITE and bool(jnp.all(jnp.isfinite(bad.x)))
    # new numbers (options, x0) do not recompile
    x1 = x0 * 0.5
    options = GN_TIGHT._replace(grad_tol=1e-6, damping=1e-4)
    before = compile_count()
    nj.gauss_newton_solve(prob, U0, x1, ref, options)
    assert compile_count() == before


@pytest.mark.slow
def test_padded_problem_gives_the_short_solution():
    prob, U0, x0, ref = paper_case(True)
    active = 5
    short_prob = nj.TrackingProblem(vehicle=prob.vehicle, horizon=active, sample_time=0.2,
                                    integral=True, weights=prob.weights, bounds=prob.bounds,
                                    current=prob.current)  # fmt: skip
    short_ref = jax.tree_util.tree_map(lambda a: a[: active + 1], ref)
    short = nj.gauss_newton_solve(short_prob, U0[:active], x0, short_ref, GN_TIGHT)
    padded = nj.gauss_newton_solve(
        prob.replace(active_horizon=jnp.asarray(active)), U0, x0, ref, GN_TIGHT
    )
    assert int(padded.result) == int(short.result) == nj.Result.CONVERGED
    np.testing.assert_allclose(padded.cost, short.cost, rtol=1e-12)
    np.testing.assert_allclose(padded.x[:active], short.x, rtol=0, atol=1e-8)
    np.testing.assert_array_equal(padded.x[active:], U0[active:])  # padded entries never move


# ---- the NMPC with Gauss–Newton ----


def short_loop(options, horizon=4):
    vehicle = nj.delfimx()
    sections = [nj.Section(1.0, 0.0, 4.0), nj.Section(1.0, math.radians(1.6), 4.0)]
    ref = nj.piecewise_reference(vehicle, sections, 0.2, horizon)
    prob = nj.TrackingProblem(vehicle, horizon=horizon, sample_time=0.2, integral=True)
    nmpc = nj.NMPC(prob, options, integral_limit=10.0, integral_gate=2.0)
    plant = nj.Plant(vehicle)
    s0 = nj.plant_initial_state(plant, jnp.array([0.0, -1.0, -0.3]), jnp.array([0.8, 0, 0]),
                                ref.n[0])  # fmt: skip
    return nmpc, plant, ref, s0


@pytest.mark.slow
def test_closed_loop_tracks_as_bfgs_when_both_solve_tight():
    steps = 12
    gn_loop, plant, ref, s0 = short_loop(GN_TIGHT._replace(grad_tol=1e-9))
    bfgs_loop, *_ = short_loop(BFGS_TIGHT._replace(grad_tol=1e-9))
    gn = nj.closed_loop(gn_loop, plant, ref, s0, steps=steps)
    bfgs = nj.closed_loop(bfgs_loop, plant, ref, s0, steps=steps)
    assert np.all(np.asarray(gn.result) == nj.Result.CONVERGED)
    np.testing.assert_allclose(gn.command, bfgs.command, rtol=0, atol=1e-6)
    np.testing.assert_allclose(gn.cost, bfgs.cost, rtol=1e-8)
    assert np.all(np.asarray(gn.iterations) < np.asarray(bfgs.iterations))
    # the real-time iteration: one iteration a sample, warm started by the shift
    rti_loop, *_ = short_loop(nj.GaussNewtonOptions.real_time(1))
    rti = nj.closed_loop(rti_loop, plant, ref, s0, steps=steps)
    assert np.all(np.asarray(rti.iterations) == 1)
    assert np.all(np.asarray(rti.result) == nj.Result.MAX_ITERATIONS)
    assert np.all(np.isfinite(np.asarray(rti.command)))
    # from a cold start (trims) its iterates lag the optimum; the path stays within 0.1 m
    # (measured 0.06 m) of the tight solver's over these 12 samples
    np.testing.assert_allclose(rti.state[:, :2], gn.state[:, :2], rtol=0, atol=0.1)


@pytest.mark.slow
def test_real_time_iteration_solver_skips_only_the_last_linearisation():
    """`RealTimeIteration(k)` gives the iterate of `GaussNewtonOptions.real_time(k)` with one
    linearisation fewer, alone and under vmap (lane by lane)."""
    prob, U0, x0, ref = make_case("random", True, 3)
    k = 2
    rti = nj.RealTimeIteration(iterations_per_sample=k)

    def solve(U, x):
        args = (prob, x, ref)
        return rti.solution(rti.run(None, rti.init(None, U, args), args))

    plain = nj.gauss_newton_solve(prob, U0, x0, ref, nj.GaussNewtonOptions.real_time(k))
    sol = jax.jit(solve)(U0, x0)
    np.testing.assert_allclose(sol.x, plain.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sol.cost, plain.cost, rtol=1e-12)
    assert int(sol.iterations) == k and int(sol.result) == int(plain.result)
    assert int(sol.stats.evaluations) == int(plain.stats.evaluations) - 1
    xs = jnp.stack([x0, 0.5 * x0])
    lanes = jax.jit(jax.vmap(solve, in_axes=(None, 0)))(U0, xs)
    np.testing.assert_allclose(lanes.x[0], sol.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lanes.x[1], jax.jit(solve)(U0, xs[1]).x, rtol=1e-12, atol=1e-12)
    with pytest.raises(ValueError, match="^solver.iterations_per_sample: must be an integer"):
        nj.RealTimeIteration(iterations_per_sample=0)


@pytest.mark.slow
def test_implicit_derivative_works_with_the_gauss_newton_solution():
    """d(c·U*)/d(Q scale) by the IFT at the Gauss–Newton solution equals that at BFGS's."""
    prob, U0, x0, ref = make_case("random", True, 3)
    c = jax.random.normal(jax.random.PRNGKey(3), U0.shape)

    def scaled(scale):
        return prob.replace(weights=prob.weights._replace(Q=prob.weights.Q * scale))

    def loss(solve, options):
        @jax.jit
        def f(scale):
            p = scaled(scale)
            sol = solve(*jax.lax.stop_gradient((p, U0, x0, ref)), options)
            return jnp.sum(c * implicit_solution((p, x0, ref), sol.x))

        return f

    g_gn = jax.grad(loss(nj.gauss_newton_solve, GN_TIGHT))(1.0)
    g_bfgs = jax.grad(loss(nj.bfgs_solve, BFGS_TIGHT))(1.0)
    assert abs(float(g_bfgs)) > 1e-3
    np.testing.assert_allclose(g_gn, g_bfgs, rtol=1e-5)
    # the differentiable NMPC's implicit mode takes the Gauss–Newton NMPC; unrolled does not
    nmpc, plant, ref_loop, s0 = short_loop(GN_TIGHT)
    a = nj.closed_loop(nmpc, plant, ref_loop, s0, steps=3)
    b = nj.closed_loop(DifferentiableNMPC(nmpc, "implicit"), plant, ref_loop, s0, steps=3)
    np.testing.assert_array_equal(a.command, b.command)
    with pytest.raises(ValueError, match="mode: 'unrolled' .*BFGSOptions, got GaussNewtonOptions"):
        DifferentiableNMPC(nmpc, "unrolled")


def test_bad_options_are_named():
    prob, *_ = make_case("random", True, 3)
    with pytest.raises(ValueError, match="solver.max_iterations"):
        nj.NMPC(prob, nj.GaussNewtonOptions(max_iterations=0))
    assert isinstance(nj.GaussNewtonOptions(), nj.Solver)
