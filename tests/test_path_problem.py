"""The path-following horizon problem: its checks, its window (trims through the water), its
hand-derived Jacobians and adjoint gradient against AD (lines, arcs, across joins), its
Gauss–Newton model, both solvers on it, its equality with the tracking problem on a line on
schedule, the slow-down under an unflyable current, vmap, padding, no recompilation, and the
implicit derivative of its solution against finite differences (float64)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import path_bounds

import nmpc_jax as nj
from nmpc_jax.estimation.online_reference import current_aware_stages
from nmpc_jax.learning.differentiable import implicit_solution
from nmpc_jax.ocp.linearisation import horizon_model, input_curvature, psd_part_2x2
from nmpc_jax.ocp.objective import adjoint_objective
from nmpc_jax.ocp.rollout import stage_pairs
from nmpc_jax.solvers.bfgs import bfgs_minimize

V = nj.delfimx()
N = 10
TS = 0.2
CURRENT = jnp.asarray([-0.1, 0.2])
GN_TIGHT = nj.GaussNewtonOptions(cost_tol=0.0, grad_tol=1e-10, max_iterations=200)
BFGS_TIGHT = nj.BFGSOptions(cost_tol=0.0, grad_tol=1e-10, max_iterations=1000,
                            max_evaluations=10000)  # fmt: skip
# The paper's path: a 72 m line, a 45 m quarter circle to port (join at s = 72, tangent turn
# +1.398°), a 225 m circle to starboard (join at s = 117, −2.161°).
PAPER = nj.path_from_sections(nj.paper_sections(), V)
PLACES = dict(line=20.0, arc=85.0, line_arc_join=70.5, arc_circle_join=115.4)

evaluate = jax.jit(lambda p, U, x0, w: (nj.ad_value_and_gradient(p, U, x0, w),
                                        nj.adjoint_value_and_gradient(p, U, x0, w)))  # fmt: skip
window = jax.jit(nj.path_window)
solve_gn = jax.jit(nj.gauss_newton_solve)
solve_bfgs = jax.jit(nj.bfgs_solve, static_argnames="gradient")


def problem(integral=True, bounds=None, path=PAPER, horizon=N, **kw):
    return nj.PathFollowingProblem(vehicle=V, path=path, horizon=horizon, sample_time=TS,
                                   integral=integral, bounds=bounds, **kw)  # fmt: skip


def plan(s0, speed, horizon=N):
    """The planned progress s̄_i = s0 + T_s v̄ i: (N + 1,)."""
    return s0 + TS * speed * jnp.arange(horizon + 1, dtype=float)


def random_inputs(seed, nx, horizon=N):
    """U: (N, 3) (n_e ~ 8 rad/s, a_s ~ 30 cm/s²) and x0: (n_x,) with path states."""
    k1, k2, k3 = jax.random.split(jax.random.PRNGKey(seed), 3)
    U = jnp.concatenate([8.0 * jax.random.normal(k1, (horizon, 2)),
                         30.0 * jax.random.normal(k2, (horizon, 1))], axis=1)  # fmt: skip
    scale = [0.3, 0.1, 0.05, 1.0, 1.0, 0.2, *([3.0, 3.0] if nx == 12 else []), 10.0, 10.0,
             0.5, 0.2]  # fmt: skip
    return U, jax.random.normal(k3, (nx,)) * jnp.asarray(scale)


def case_bounds(nx):
    """Bounds that the random cases violate: the lateral error within ±0.3 m, the path speed
    v_s in [0.95, 1] m/s and the progress s ≤ 200 m (absolute), the inputs within ±[8, 3, 20]."""
    return path_bounds(nx, 0.3, (0.95, 1.0), 200.0)


def case(place, integral=True, bounds=False, seed=0, speed=1.2):
    """(problem, U, x0, window) on the paper's path at PLACES[place], with the current."""
    nx = nj.path_state_dim(integral)
    prob = problem(integral, case_bounds(nx) if bounds else None)
    win, _ = window(prob, plan(PLACES[place], speed), speed, CURRENT)
    U, x0 = random_inputs(seed, nx)
    return prob, U, x0, win


def rel(a, b):
    return float(jnp.linalg.norm(a - b) / jnp.linalg.norm(b))


# ---- construction -----------------------------------------------------------------------


def test_defaults_and_the_interface():
    p = problem()
    assert (p.state_dim, p.input_dim, p.delay_index, p.horizon) == (12, 3, 8, N)
    assert problem(False).state_dim == 10 and problem(False).delay_index == 6
    assert p.weights.Q.shape == (12, 12) and p.weights.R.shape == (3, 3)
    for m in p.weights:
        assert np.all(np.linalg.eigvalsh(np.asarray(m)) > 0)
    scales = nj.PATH_SCALES
    assert float(p.weights.Q[11, 11]) == pytest.approx(1.0 / scales["speed"] ** 2)
    assert float(p.weights.R[2, 2]) == pytest.approx(1.0 / scales["acceleration"] ** 2)
    craft = nj.bryson_weights(True, terminal="scaled")  # the craft's block: tracking's
    np.testing.assert_array_equal(p.weights.Q[:10, :10], craft.Q)
    np.testing.assert_array_equal(p.weights.R[:2, :2], craft.R)
    assert isinstance(p, nj.HorizonProblem) and isinstance(nj.TrackingProblem(V), nj.HorizonProblem)


NO_SPEEDS = nj.line_arc_path([50.0], [0.0])


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(horizon=0), "horizon: must be an integer ≥ 1, got 0"),
        (dict(horizon=2.5), "horizon"),
        (dict(integral="yes"), "integral"),
        (dict(sample_time=-0.2), "sample_time: must be a finite number > 0"),
        (dict(path=nj.paper_sections()), "path: expected a nmpc_jax.Path"),
        (dict(path=NO_SPEEDS), "assigned_speed: the path has no speed assignment"),
        (dict(path=NO_SPEEDS, assigned_speed=-1.0), "assigned_speed: must be a finite number > 0"),
        (dict(assigned_speed=float("nan")), "assigned_speed"),
        (dict(weights=nj.Weights(jnp.eye(12).at[11, 11].set(-1.0), jnp.eye(3), jnp.eye(12))),
         "weights.Q: must be positive definite"),
        (dict(weights=nj.Weights(jnp.eye(12), jnp.eye(2), jnp.eye(12))),
         r"weights.R: expected shape \(3, 3\)"),
        (dict(weights=nj.Weights(jnp.eye(10), jnp.eye(3), jnp.eye(10))),
         r"weights.Q: expected shape \(12, 12\)"),
        (dict(bounds=nj.unbounded(12)), r"bounds.input_lower: expected shape \(3,\)"),
        (dict(bounds=nj.unbounded(12, 3)._replace(state_weight=-jnp.ones(12))),
         "bounds.state_weight"),
        (dict(active_horizon=N + 1), "active_horizon: must be in"),
        (dict(vehicle=V._replace(m=-1.0)), r"vehicle\.m: must be > 0"),
    ],
)  # fmt: skip
def test_bad_options_are_refused_naming_the_key(kw, match):
    args = dict(vehicle=V, path=PAPER, horizon=N)
    with pytest.raises(ValueError, match=match):
        nj.PathFollowingProblem(**{**args, **kw})


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(speed=-0.5), "speed: must be a finite scale > 0 m/s"),
        (dict(progress=0.0), "progress: must be a finite scale > 0 m"),
        (dict(acceleration=float("inf")), "acceleration"),
        (dict(terminal="lqr", vehicle=V), "weights.terminal: unknown option"),
        (dict(terminal="riccati"), "weights.terminal: 'riccati' needs the vehicle"),
        (dict(gain=1.0), r"weights: unknown scale\(s\) \['gain'\]"),
    ],
)
def test_bad_weight_scales_are_refused_naming_the_key(kw, match):
    with pytest.raises(ValueError, match=match):
        nj.path_weights(True, **kw)


def test_wrong_argument_shapes_are_named():
    prob, U, x0, win = case("line")
    with pytest.raises(ValueError, match=r"U: expected shape \(horizon, 3\) = \(10, 3\)"):
        nj.horizon_cost(prob, U[:, :2], x0, win)
    with pytest.raises(ValueError, match=r"x0: expected shape \(state_dim,\) = \(12,\)"):
        nj.adjoint_gradient(prob, U, x0[:10], win)
    short = jax.tree_util.tree_map(lambda a: a[:-1], win)
    with pytest.raises(ValueError, match=r"window.nu: expected shape \(11, 3\)"):
        nj.horizon_cost(prob, U, x0, short)
    with pytest.raises(ValueError, match="window: expected nmpc_jax.PathStages"):
        nj.horizon_cost(prob, U, x0, nj.StageReference(win.nu, win.n, win.crab))


# ---- the window -------------------------------------------------------------------------


def test_window_without_current_holds_the_sections_trims():
    """On the paper's path at its speed assignment the trims are the sections' (spec §5), the
    crab is each trim's sideslip and the speed assignment is each section's speed."""
    progress = jnp.asarray([10.0, 71.9, 72.0, 100.0, 117.0, 300.0])
    speeds = jnp.asarray([1.0, 1.0, 1.5, 1.5, 1.0, 1.0])
    win, feasible = window(problem(), progress, speeds, None)
    for i, sec in enumerate([0, 0, 1, 1, 2, 2]):
        s = nj.paper_sections()[sec]
        t = nj.trim(V, s.speed, s.yaw_rate)
        np.testing.assert_allclose(win.nu[i], t.nu, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(win.n[i], t.n, rtol=1e-12)
        assert float(win.crab[i]) == pytest.approx(math.atan2(t.nu[1], t.nu[0]), abs=1e-13)
        assert float(win.speed[i]) == s.speed
    assert bool(jnp.all(feasible))
    np.testing.assert_array_equal(win.current, 0.0)
    one = problem(assigned_speed=0.8)
    assert np.all(np.asarray(window(one, progress, speeds, None)[0].speed) == 0.8)


@pytest.mark.parametrize("k", [100, 380, 600])  # on the line, the quarter circle, the circle
def test_window_on_schedule_is_the_online_current_aware_window(k):
    """At the timed reference's own progress and speed, the path window's trims, crab heading
    and feasibility are those of the tracking problem's online current-aware window."""
    ref = nj.piecewise_reference(V, nj.paper_sections(), TS, N)
    take = lambda a: a[k : k + N + 1]
    aware = current_aware_stages(V, take(ref.eta), take(ref.nu), CURRENT)
    t = take(ref.time)
    s = jnp.where(t < 72.0, t, jnp.where(t < 102.0, 72.0 + 1.5 * (t - 72.0), 117.0 + t - 102.0))
    speed = jnp.where((t >= 72.0) & (t < 102.0), 1.5, 1.0)
    win, feasible = window(problem(), s, speed, CURRENT)
    np.testing.assert_allclose(win.nu, aware.nu, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(win.n, aware.n, rtol=1e-10)
    heading = jax.vmap(PAPER.course)(s) - win.crab
    np.testing.assert_allclose(nj.wrap_angle(heading - aware.eta[:, 2]), 0.0, atol=1e-10)
    np.testing.assert_array_equal(feasible, aware.feasible)


# ---- gradients --------------------------------------------------------------------------


@pytest.mark.parametrize("place", list(PLACES))
@pytest.mark.parametrize("integral", [True, False])
@pytest.mark.parametrize("bounds", [False, True])
def test_adjoint_equals_ad(place, integral, bounds):
    """AD through the rollout and the Hamiltonian sweep on hand-derived Jacobians agree to
    1e-12 on a line, an arc and across both joins of the paper's path (a tangent kink each)."""
    for seed in range(2):
        prob, U, x0, win = case(place, integral, bounds, seed)
        (J_ad, g_ad), (J_adj, g_adj) = evaluate(prob, U, x0, win)
        assert float(J_adj) == pytest.approx(float(J_ad), rel=1e-14)
        assert rel(g_adj, g_ad) < 1e-12
        X = nj.rollout(prob, U, x0, win)
        s = X[:, -2] + win.progress
        if place.endswith("join"):  # the prediction crosses the join
            join = {"line_arc_join": 72.0, "arc_circle_join": 117.0}[place]
            assert float(s[0]) < join < float(s[-1])
        if bounds:  # the path-speed bound is violated somewhere
            v_s = X[:, -1] + win.speed
            assert float(jnp.max(v_s)) > 1.0 or float(jnp.min(v_s)) < 0.95


@pytest.mark.parametrize("place", ["line", "arc"])
def test_gradient_against_central_differences(place):
    prob, U, x0, win = case(place, True, True, seed=3)
    g = evaluate(prob, U, x0, win)[1][1]
    h = 1e-6
    basis = jnp.eye(U.size).reshape(U.size, *U.shape)
    cost = jax.jit(jax.vmap(nj.horizon_cost, in_axes=(None, 0, None, None)))
    fd = (cost(prob, U + h * basis, x0, win) - cost(prob, U - h * basis, x0, win)) / (2 * h)
    assert rel(g, fd.reshape(U.shape)) < 1e-6


@pytest.mark.parametrize("integral", [True, False])
def test_hand_derived_jacobians_equal_forward_mode_ad(integral):
    """A_i, B_i of every stage across a join against `jax.jacfwd` of the step."""
    prob, U, x0, win = case("arc_circle_join", integral, seed=1)
    X = nj.rollout(prob, U, x0, win)
    now, nxt = stage_pairs(win)
    A = prob.state_jacobians(X, now)
    B = prob.input_jacobians(X.dtype)
    jac = jax.jit(jax.vmap(jax.jacfwd(prob.step, argnums=(0, 1))))
    A_ad, B_ad = jac(X[:-1], U, now, nxt)
    np.testing.assert_allclose(A, A_ad, rtol=0, atol=1e-12)
    np.testing.assert_allclose(B, B_ad, rtol=0, atol=1e-15)
    assert float(jnp.max(jnp.abs(A[:, :, -2:]))) > 0.0  # the path states couple


# ---- the Gauss–Newton model -------------------------------------------------------------


@pytest.mark.slow
def test_stage_model_direction_hessians_and_curvature():
    """The model's gradient is the adjoint's; its Riccati direction is the dense Gauss–Newton
    direction with B_i = ∂f/∂u (a_s included); its outer Hessians are ∇² of the costs with the
    bounds on z (AD); κ = 1 adds the PSD part of the exact x_n curvature at `delay_index`."""
    prob, U, x0, win = case("arc", True, True, seed=2)
    nx, nu = prob.state_dim, prob.input_dim
    model_at = jax.jit(horizon_model)
    cost, grad, gn = model_at(prob, U, x0, win, 0.0)
    np.testing.assert_allclose(grad, nj.adjoint_gradient(prob, U, x0, win), rtol=0, atol=1e-12)
    assert float(cost) == pytest.approx(float(nj.horizon_cost(prob, U, x0, win)), rel=1e-14)

    J = jax.jacfwd(lambda u: nj.rollout(prob, u, x0, win))(U).reshape(N + 1, nx, N * nu)
    H = sum(J[i].T @ gn.Hxx[i] @ J[i] for i in range(1, N)) + J[N].T @ gn.HN @ J[N]
    H = H + jax.scipy.linalg.block_diag(*gn.Huu)
    dense = -jnp.linalg.solve(H, grad.reshape(-1)).reshape(N, nu)
    d = nj.riccati_direction(gn)
    assert float(jnp.max(jnp.abs(d - dense))) <= 1e-10 * float(jnp.max(jnp.abs(dense)))

    X = nj.rollout(prob, U, x0, win)
    for i in (1, 5):

        def stage(z, i=i):
            XU = X.at[i].set(z[:nx])
            return prob.stage_costs(XU, U.at[i].set(z[nx:]), win)[0][i]

        Hz = jax.hessian(stage)(jnp.concatenate([X[i], U[i]]))
        np.testing.assert_allclose(gn.Hxx[i], Hz[:nx, :nx], atol=1e-12)
        np.testing.assert_allclose(gn.Huu[i], Hz[nx:, nx:], atol=1e-12)
    HN = jax.hessian(lambda x: prob.terminal_cost(x, win)[0])(X[-1])
    np.testing.assert_allclose(gn.HN, HN, atol=1e-12)
    assert float(jnp.max(jnp.abs(gn.Hxx[:, -1, -1] - prob.weights.Q[-1, -1]))) > 1.0  # v_s

    _, _, full = model_at(prob, U, x0, win, 1.0)
    now, nxt = stage_pairs(win)
    j = prob.delay_index
    lam = gn.gN
    for i in reversed(range(N)):  # λ_{i+1} by the costate recursion
        w_i, w_n = (jax.tree_util.tree_map(lambda a: a[i], w) for w in (now, nxt))
        exact = jax.hessian(lambda x: lam @ prob.step(x, U[i], w_i, w_n))(X[i])
        exact = exact[j : j + 2, j : j + 2]
        C = input_curvature(prob, X[i], w_i, lam)
        np.testing.assert_allclose(C, exact, rtol=1e-9, atol=1e-14)
        if i > 0:
            added = np.zeros((nx, nx))
            added[j : j + 2, j : j + 2] = psd_part_2x2(C)
            np.testing.assert_allclose(full.Hxx[i] - gn.Hxx[i], added, atol=1e-14)
        lam = gn.gx[i] + gn.A[i].T @ lam


# ---- the solvers ------------------------------------------------------------------------


@pytest.mark.slow
def test_bfgs_gauss_newton_and_rti_solve_it():
    """From a disturbed state on the arc, under the current, with the path-speed bound: BFGS
    and Gauss–Newton converge to the same minimiser; the real-time iteration decreases J̄."""
    prob, _, x0, win = case("arc", True, True, seed=4)
    U0 = jnp.zeros((N, 3))
    gn = solve_gn(prob, U0, x0, win, GN_TIGHT)
    bfgs = solve_bfgs(prob, U0, x0, win, BFGS_TIGHT)
    assert int(gn.result) == int(bfgs.result) == nj.Result.CONVERGED
    assert float(bfgs.cost) == pytest.approx(float(gn.cost), rel=1e-10)
    np.testing.assert_allclose(bfgs.x, gn.x, rtol=0, atol=1e-5 * float(jnp.max(jnp.abs(gn.x))))
    assert float(jnp.max(jnp.abs(gn.grad))) < 1e-10
    rti = nj.RealTimeIteration(iterations_per_sample=2)
    args = (prob, x0, win)
    sol = jax.jit(lambda r, U, a: r.solution(r.run(None, r.init(None, U, a), a)))(rti, U0, args)
    assert float(gn.cost) < float(sol.cost) < float(nj.horizon_cost(prob, U0, x0, win))
    assert int(sol.iterations) == 2


@pytest.mark.slow
def test_on_a_line_on_schedule_it_is_the_tracking_problem():
    """A line, the target on schedule (v_s = V, a_s = 0, s_e = v_e = 0), with and without
    current: the path step is the tracking step on the craft's states (the trims are the same
    data), and the path problem with its timing pinned has the tracking problem's solution:
    exactly so (to rounding) when a_s is held at 0, within 1e-7 when only a weight of 1e10 on
    a_s pins it."""
    n = 12
    line = nj.line_arc_path([200.0], [0.0], course=0.3, speeds=[1.0])
    track = nj.TrackingProblem(vehicle=V, horizon=n, sample_time=TS)
    W = track.weights
    pad = lambda M, q: jax.scipy.linalg.block_diag(M, jnp.diag(jnp.asarray(q)))
    weights = nj.Weights(pad(W.Q, [1e-4, 4.0]), pad(W.R, [1e10]), pad(W.P, [1e-4, 4.0]))
    path = nj.PathFollowingProblem(vehicle=V, path=line, horizon=n, sample_time=TS,
                                   weights=weights)  # fmt: skip
    x0 = jnp.asarray([0.2, 0.05, 0.02, 0.8, -0.5, 0.2, 1.0, -1.0, 5.0, -3.0])
    x0_path = jnp.concatenate([x0, jnp.zeros(2)])
    for current in (jnp.zeros(2), jnp.asarray([-0.2, 0.3])):
        win, _ = window(path, plan(5.0, 1.0, n), 1.0, current)
        ref = nj.StageReference(nu=win.nu, n=win.n, psi=0.3 - win.crab)
        now, nxt = stage_pairs(win)
        rnow, rnxt = stage_pairs(ref)
        U = jnp.asarray(np.random.default_rng(0).normal(size=(n, 2)) * 8.0)
        U_path = jnp.concatenate([U, jnp.zeros((n, 1))], axis=1)
        step = jax.vmap(path.step)(jnp.broadcast_to(x0_path, (n, 12)), U_path, now, nxt)
        tracked = jax.vmap(track.step)(jnp.broadcast_to(x0, (n, 10)), U, rnow, rnxt)
        np.testing.assert_allclose(step[:, :10], tracked, rtol=0, atol=1e-15)
        np.testing.assert_allclose(step[:, 10:], 0.0, atol=1e-13)

        want = solve_bfgs(track, jnp.zeros((n, 2)), x0, ref, BFGS_TIGHT)
        pinned = jax.jit(bfgs_minimize, static_argnames="fun")(
            _timing_held, jnp.zeros((n, 2)), (path, x0_path, win), BFGS_TIGHT
        )
        assert int(want.result) == int(pinned.result) == nj.Result.CONVERGED
        scale = float(jnp.max(jnp.abs(want.x)))
        np.testing.assert_allclose(pinned.x, want.x, rtol=0, atol=1e-12 * scale)

        want = solve_gn(track, jnp.zeros((n, 2)), x0, ref, GN_TIGHT)
        free = solve_gn(path, jnp.zeros((n, 3)), x0_path, win, GN_TIGHT)
        assert int(free.result) == nj.Result.CONVERGED
        assert float(jnp.max(jnp.abs(free.x[:, 2]))) < 1e-8
        np.testing.assert_allclose(free.x[:, :2], want.x, rtol=0, atol=1e-7 * scale)


def _timing_held(U, args):
    """The path objective with a_s = 0: (J̄, ∂J̄/∂n_e) over the craft's inputs U: (N, 2)."""
    J, g = adjoint_objective(jnp.concatenate([U, jnp.zeros((U.shape[0], 1))], axis=1), args)
    return J, g[:, :2]


@pytest.mark.slow
def test_an_unflyable_assignment_slows_the_target_instead_of_losing_the_path():
    """A head current of 1.6 m/s on a line assigned 1 m/s: over ground the craft makes at most
    ~0.78 m/s (top speed ~2.38 m/s through the water). From on the path at the plan's 0.7 m/s,
    with a speed scale of 0.5 m/s the solution keeps the target within 0.35 m of the craft and
    slows it below 0.9 m/s (at the default 0.25 m/s, which holds the target closer to its
    assignment: within 0.55 m, below 0.95 m/s); with the timing pinned to the assignment the
    target runs away and the cost is far higher (3× at 0.5 m/s, 2× at 0.25 m/s)."""
    n = 20
    line = nj.line_arc_path([300.0], [0.0], speeds=[1.0])
    head = jnp.asarray([-1.6, 0.0])
    x0 = jnp.zeros(10).at[-1].set(0.7 - 1.0)
    for scale, top, gap, ratio in ((0.5, 0.9, 0.35, 3.0), (None, 0.95, 0.55, 2.0)):
        weights = None if scale is None else nj.path_weights(False, speed=scale, vehicle=V,
                                                             sample_time=TS)  # fmt: skip
        prob = nj.PathFollowingProblem(vehicle=V, path=line, horizon=n, sample_time=TS,
                                       integral=False, weights=weights)  # fmt: skip
        win, feasible = window(prob, plan(10.0, 0.7, n), 0.7, head)
        assert bool(jnp.all(feasible))
        sol = solve_gn(prob, jnp.zeros((n, 3)), x0, win, GN_TIGHT)
        assert int(sol.result) == nj.Result.CONVERGED
        X = nj.rollout(prob, sol.x, x0, win)
        v_s = X[:, -1] + win.speed
        assert float(jnp.max(v_s)) < top, scale
        assert float(jnp.max(jnp.linalg.norm(X[:, 3:5], axis=1))) < gap, scale
        W = prob.weights
        pinned = prob.replace(weights=W._replace(R=W.R.at[2, 2].set(1e10)))
        on_time = solve_gn(pinned, jnp.zeros((n, 3)), x0.at[-1].set(0.0), win, GN_TIGHT)
        late = nj.rollout(pinned, on_time.x, x0.at[-1].set(0.0), win)
        assert float(jnp.max(jnp.linalg.norm(late[:, 3:5], axis=1))) > 1.0, scale
        assert float(on_time.cost) > ratio * float(sol.cost), scale


# ---- batches, padding, recompilation ----------------------------------------------------


@pytest.mark.slow
def test_vmap_over_problems_and_windows_equals_a_loop():
    speeds = (0.9, 1.3)
    cases = []
    for seed, (place, assigned) in enumerate(zip(("line", "arc_circle_join"), speeds)):
        prob, _, x0, _ = case(place, seed=seed)
        prob = prob.replace(assigned_speed=assigned)
        win, _ = window(prob, plan(PLACES[place], 1.0), 1.0, CURRENT * seed)
        cases.append((prob, jnp.zeros((N, 3)), 0.5 * x0, win))
    stack = lambda *trees: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *trees)
    batch = tuple(stack(*c) for c in zip(*cases))
    for solver, opts in ((nj.gauss_newton_solve, GN_TIGHT), (nj.bfgs_solve, BFGS_TIGHT)):
        batched = jax.jit(jax.vmap(solver, in_axes=(0, 0, 0, 0, None)))(*batch, opts)
        for i, one in enumerate(solver(*c, opts) for c in cases):
            np.testing.assert_allclose(batched.x[i], one.x, rtol=0, atol=1e-9)
            assert int(batched.iterations[i]) == int(one.iterations)
    windows = jax.vmap(nj.path_window, in_axes=(None, 0, None, None))(
        cases[0][0], jnp.stack([plan(20.0, 1.0), plan(80.0, 1.0)]), 1.0, CURRENT
    )[0]
    np.testing.assert_allclose(windows.nu[1], window(cases[0][0], plan(80.0, 1.0), 1.0,
                                                     CURRENT)[0].nu, rtol=1e-14)  # fmt: skip


@pytest.mark.slow
def test_padded_horizon_is_the_short_problem():
    active = 6
    prob, U, x0, win = case("line_arc_join", True, True, seed=5)
    short = prob.replace(horizon=active)
    short_win = jax.tree_util.tree_map(lambda a: a[: active + 1], win)
    (J0, g0), _ = evaluate(short, U[:active], x0, short_win)
    (J_ad, g_ad), (J, g) = evaluate(prob.replace(active_horizon=active), U, x0, win)
    assert float(J) == pytest.approx(float(J0), rel=1e-13)
    assert float(J_ad) == pytest.approx(float(J0), rel=1e-13)
    np.testing.assert_allclose(g[:active], g0, rtol=1e-11, atol=1e-12)
    assert np.all(np.asarray(g[active:]) == 0.0) and np.all(np.asarray(g_ad[active:]) == 0.0)


def test_a_new_path_and_new_weights_do_not_recompile():
    prob, U, x0, win = case("line")
    nj.adjoint_value_and_gradient(prob, U, x0, win)
    size = nj.adjoint_value_and_gradient._cache_size()
    other = nj.line_arc_path([30.0, 20.0, 300.0], [0.0, 0.05, -0.01], course=1.0,
                             speeds=[1.0, 0.8, 1.2])  # fmt: skip
    W = prob.weights
    new = prob.replace(path=other, weights=nj.Weights(2.0 * W.Q, W.R, W.P))
    J = nj.adjoint_value_and_gradient(new, U, x0, win)[0]
    assert nj.adjoint_value_and_gradient._cache_size() == size
    assert float(J) != pytest.approx(float(nj.adjoint_value_and_gradient(prob, U, x0, win)[0]))


# ---- the implicit derivative ------------------------------------------------------------


@pytest.mark.slow
def test_implicit_gradient_matches_finite_differences():
    """d(c·U*)/d(current estimate), /d(speed weight) and /d(s_e,0) by the IFT against central
    differences of Gauss–Newton solves to ‖g‖ < 1e-10 (step 1e-5)."""
    n = 6
    prob = problem(horizon=n)
    _, x0 = random_inputs(7, 12, n)
    x0 = 0.3 * x0
    c = jax.random.normal(jax.random.PRNGKey(8), (n, 3))
    W = prob.weights

    @jax.jit
    def f(current, speed_weight, s_e):
        p = prob.replace(weights=W._replace(Q=W.Q.at[11, 11].set(speed_weight)))
        win, _ = nj.path_window(p, plan(PLACES["arc"], 1.2, n), 1.2, current)
        x = x0.at[10].set(s_e)
        start = jax.lax.stop_gradient((p, jnp.zeros((n, 3)), x, win))
        sol = nj.gauss_newton_solve(*start, GN_TIGHT._replace(grad_tol=1e-12))
        return jnp.sum(c * implicit_solution((p, x, win), sol.x))

    args = (CURRENT, jnp.asarray(4.0), jnp.asarray(0.2))
    grads = jax.grad(f, argnums=(0, 1, 2))(*args)
    h = 1e-5
    for k, g in enumerate(grads):
        for e in np.eye(np.size(args[k])).reshape(-1, *np.shape(args[k])):
            up = [a + h * e if j == k else a for j, a in enumerate(args)]
            down = [a - h * e if j == k else a for j, a in enumerate(args)]
            fd = (f(*up) - f(*down)) / (2 * h)
            np.testing.assert_allclose(jnp.sum(g * e), fd, rtol=1e-5, atol=1e-9)


def test_the_default_speed_scale_follows_the_horizon():
    """min(0.25 m/s, 1.8 m / (N T_s)): 0.25 up to N = 36 at T_s = 0.2 s, then the lag rule; the
    problem's default weights use its own horizon."""
    assert nj.path_speed_scale(30, 0.2) == 0.25 and nj.path_speed_scale(36, 0.2) == 0.25
    assert nj.path_speed_scale(50, 0.2) == pytest.approx(1.8 / 10.0, rel=1e-15)
    assert nj.path_speed_scale(100, 0.1) == pytest.approx(0.18, rel=1e-15)
    long = nj.PathFollowingProblem(vehicle=V, path=nj.line_arc_path([50.0], [0.0], speeds=[1.0]),
                                   horizon=60, sample_time=0.2)  # fmt: skip
    assert float(long.weights.Q[11, 11]) == pytest.approx(1.0 / 0.15**2, rel=1e-12)
    for bad, key in ((0, "horizon"), (2.5, "horizon"), (True, "horizon")):
        with pytest.raises(ValueError, match=f"^{key}: must be an integer ≥ 1"):
            nj.path_speed_scale(bad, 0.2)
    with pytest.raises(ValueError, match="^sample_time: must be a finite number > 0 s"):
        nj.path_speed_scale(30, -0.2)
