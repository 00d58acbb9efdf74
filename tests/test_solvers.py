"""What the solvers share: the options' checks (Gauss–Newton's, the real-time iteration's),
the one real-time rule, `fixed_iterations`, and the table of solvers by name."""

import pytest

import nmpc_jax as nj


@pytest.mark.parametrize(
    "fields, key",
    [
        (dict(c1=1.0), "solver.c1"),
        (dict(shrink=0.0), "solver.shrink"),
        (dict(shrink=1.0), "solver.shrink"),
        (dict(damping=-1e-6), "solver.damping"),
        (dict(first_step=-1.0), "solver.first_step"),
        (dict(approx_armijo=float("inf")), "solver.approx_armijo"),
        (dict(input_curvature=-0.5), "solver.input_curvature"),
        (dict(max_evaluations=0), "solver.max_evaluations"),
        (dict(max_iterations=False), "solver.max_iterations"),
        (dict(grad_tol="tight"), "solver.grad_tol"),
    ],
)
def test_gauss_newton_options_check_their_fields(fields, key):
    with pytest.raises(ValueError, match=f"^{key}: .*, got "):
        nj.GaussNewtonOptions(**fields)


def test_one_real_time_rule():
    """k iterations, no convergence test, for either solver; k an integer ≥ 1."""
    gn = nj.GaussNewtonOptions.real_time(3, damping=1e-4)
    assert gn == nj.GaussNewtonOptions(max_iterations=3, cost_tol=0.0, grad_tol=0.0, damping=1e-4)
    rti = nj.RealTimeIteration(nj.GaussNewtonOptions(shrink=0.3), 2)
    assert rti.real_time_options() == nj.GaussNewtonOptions.real_time(2, shrink=0.3)
    assert rti.max_iterations == 2
    for k in (0, 1.5, None, True):
        with pytest.raises(ValueError, match="^solver.iterations_per_sample: must be an integer"):
            nj.GaussNewtonOptions.real_time(k)
        with pytest.raises(ValueError, match="^solver.iterations_per_sample: must be an integer"):
            nj.RealTimeIteration(nj.GaussNewtonOptions(), k)


def test_fixed_iterations_is_the_solvers_own():
    assert not nj.BFGSOptions().fixed_iterations
    assert not nj.GaussNewtonOptions(cost_tol=0.0).fixed_iterations
    assert nj.GaussNewtonOptions.real_time(1).fixed_iterations
    assert nj.BFGSOptions(cost_tol=0.0, grad_tol=0.0).fixed_iterations
    assert nj.RealTimeIteration(nj.GaussNewtonOptions(), 1).fixed_iterations


def test_the_table_of_solvers():
    assert list(nj.SOLVERS) == ["bfgs", "gauss_newton", "rti"]
    assert nj.build_solver("bfgs") == nj.BFGSOptions()
    assert nj.build_solver("bfgs", 3, c2=0.5) == nj.BFGSOptions(
        max_iterations=3, cost_tol=0.0, grad_tol=0.0, c2=0.5
    )
    assert nj.build_solver("gauss_newton", damping=1e-3) == nj.GaussNewtonOptions(damping=1e-3)
    rti = nj.RealTimeIteration(nj.GaussNewtonOptions.real_time(1), 1)
    assert nj.build_solver("rti") == rti == nj.build_solver("gauss_newton", 1)
    assert nj.build_solver("rti", 2).iterations_per_sample == 2
    for name, kind in nj.SOLVERS.items():
        assert isinstance(nj.build_solver(name), nj.Solver)
        assert nj.build_solver(name).fixed_iterations == (kind.iterations_per_sample is not None)
    with pytest.raises(ValueError, match=r"^controller.solver: unknown option 'lbfgs', allowed"):
        nj.build_solver("lbfgs")
    with pytest.raises(ValueError, match=r"^solver.c2: must be a finite number in \(c1"):
        nj.build_solver("bfgs", c2=2.0)
    for value in (None, [0.9]):  # a config's value that is no number
        with pytest.raises(ValueError, match="^solver.c2: must be a number"):
            nj.build_solver("bfgs", c2=value)
    with pytest.raises(TypeError):
        nj.build_solver("bfgs", shrink=0.5)  # not a field of BFGSOptions
