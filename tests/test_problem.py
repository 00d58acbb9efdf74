import jax.numpy as jnp
import numpy as np
import pytest

import nmpc_jax as nj

V = nj.delfimx()


def make(**kw):
    return nj.TrackingProblem(vehicle=V, **kw)


def test_defaults():
    p = make()
    assert (p.horizon, p.integral, p.state_dim, p.input_dim) == (30, True, 10, 2)
    assert p.weights.Q.shape == (10, 10) and p.weights.R.shape == (2, 2)
    assert make(integral=False).weights.P.shape == (8, 8)


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(sample_time=-0.2), "sample_time: must be a finite number > 0"),
        (dict(sample_time=0.0), "sample_time"),
        (dict(sample_time=float("nan")), "sample_time"),
        (dict(sample_time="0.2"), "^sample_time: must be a finite number > 0"),
        (dict(current=[0.1, 0.2]), r"^current: must be 3 finite numbers"),
        (dict(horizon=0), "horizon: must be an integer ≥ 1, got 0"),
        (dict(horizon=2.5), "horizon"),
        (dict(horizon=True), "horizon"),
        (dict(integral="yes"), "integral"),
        (
            dict(weights=nj.Weights(-jnp.eye(10), jnp.eye(2), jnp.eye(10))),
            "weights.Q: must be positive definite",
        ),
        (
            dict(weights=nj.Weights(jnp.eye(10), jnp.eye(2), jnp.eye(10).at[0, 1].set(0.5))),
            "weights.P: must be symmetric",
        ),
        (
            dict(weights=nj.Weights(jnp.eye(10), jnp.eye(3), jnp.eye(10))),
            r"weights.R: expected shape \(2, 2\)",
        ),
        (
            dict(weights=nj.Weights(jnp.eye(8), jnp.eye(2), jnp.eye(8))),
            r"weights.Q: expected shape \(10, 10\)",
        ),
        (
            dict(weights=nj.Weights(jnp.eye(10), jnp.diag(jnp.array([1.0, 0.0])), jnp.eye(10))),
            "weights.R: must be positive definite",
        ),
        (dict(current=jnp.zeros(2)), "current"),
        (dict(bounds=nj.unbounded(8)), r"bounds.state_lower: expected shape \(10,\)"),
        (
            dict(bounds=nj.unbounded(10)._replace(input_weight=jnp.array([-1.0, 0.0]))),
            "bounds.input_weight",
        ),
        (
            dict(
                bounds=nj.unbounded(10)._replace(
                    input_lower=jnp.array([2.0, 0.0]), input_upper=jnp.array([1.0, 1.0])
                )
            ),
            r"bounds.input_lower\[0\]",
        ),
    ],
)
def test_bad_input_names_the_field(kw, match):
    with pytest.raises(ValueError, match=match):
        make(**kw)


def test_bad_vehicle_is_named():
    with pytest.raises(ValueError, match=r"vehicle\.m: must be > 0"):
        nj.TrackingProblem(vehicle=V._replace(m=-1.0))


def test_wrong_argument_shapes_are_named():
    p = make(horizon=5)
    t = nj.trim(V, 1.0, 0.0)
    ref = nj.constant_reference(p, t)
    with pytest.raises(ValueError, match=r"U: expected shape \(horizon, 2\) = \(5, 2\)"):
        nj.horizon_cost(p, jnp.zeros((4, 2)), jnp.zeros(10), ref)
    with pytest.raises(ValueError, match=r"x0: expected shape"):
        nj.adjoint_gradient(p, jnp.zeros((5, 2)), jnp.zeros(8), ref)
    with pytest.raises(ValueError, match=r"ref.nu"):
        nj.horizon_cost(
            p, jnp.zeros((5, 2)), jnp.zeros(10), nj.constant_reference(make(horizon=6), t)
        )


def test_default_weights_are_spd_and_documented_scales():
    w = nj.default_weights(True)
    for m in w:
        assert np.all(np.linalg.eigvalsh(np.asarray(m)) > 0)
    assert float(w.Q[3, 3]) == pytest.approx(1.0)  # 1 m position error ↔ unit weight


@pytest.mark.parametrize(
    "kw, match",
    [
        (dict(nu=(0.5, 0.5)), r"^weights\.nu: must be 3 finite scales > 0"),
        (dict(eta=(1.0, -1.0, 0.5)), r"^weights\.eta: "),
        (dict(integral_scale=(10.0, float("inf"))), r"^weights\.integral_scale: "),
        (dict(delay=(40.0, True)), r"^weights\.delay: "),
        (dict(input_scale="40"), r"^weights\.input_scale: "),
        (dict(terminal="dare"), r"^weights\.terminal: unknown option"),
        (dict(terminal_factor=0.0), r"^weights\.terminal_factor: must be a finite number > 0"),
        (dict(terminal_factor=float("nan")), r"^weights\.terminal_factor: "),
    ],
)
def test_bad_bryson_arguments_are_named(kw, match):
    """Every argument is checked, also those the terminal weight does not use (a riccati P
    ignores terminal_factor)."""
    with pytest.raises(ValueError, match=match):
        nj.bryson_weights(True, **{"terminal": "scaled", **kw})
    if "terminal" not in kw:
        with pytest.raises(ValueError, match=match):
            nj.bryson_weights(True, vehicle=V, **kw)
