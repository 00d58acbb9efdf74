"""Property-based bad-input campaign (hypothesis), bounded in examples and time.

- the intrinsic saturation never leaves its bounds, for any finite input and vehicle limits;
- the horizon cost and both gradients (AD and adjoint) are finite, and agree, for finite
  inputs in the domain stated in `test_cost_and_gradients_are_finite_and_agree`;
- every invalid config value raises one ValueError, one line, that starts with its key;
  invalid weights (non-SPD, asymmetric, wrong shape, NaN) are named by the library;
- results are written atomically: an interrupted write leaves the old file and no temporary
  file, and a run folder gets its `complete.json` only at a clean end.

Shapes are fixed (N = 6, the two state sizes) and only values are drawn, so the jitted
functions compile a few times, not once per example.
"""

import copy
import importlib
import json
import math
import pathlib
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import nmpc_jax as nj

ROOT = pathlib.Path(__file__).resolve().parents[1]
N = 6
FINITE = st.floats(allow_nan=False, allow_infinity=False)
SETTINGS = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)


# ------------------------------------------------------------------------------ saturation

_saturate = jax.jit(nj.saturate)


@st.composite
def vehicles(draw):
    """The default craft with random actuator limits satisfying `validate_vehicle`."""
    n_max = draw(st.floats(20.0, 300.0))
    n_c_max = draw(st.floats(0.3 * n_max, n_max))
    # no subnormal limits: XLA on the CPU flushes them to zero
    n_c_min = draw(st.one_of(st.just(0.0), st.floats(1e-300, 0.5 * n_c_max)))
    eps = draw(st.floats(1e-3, 0.5 * (n_c_max - n_c_min)))
    return nj.delfimx()._replace(n_max=n_max, n_c_min=n_c_min, n_c_max=n_c_max, eps=eps)


@SETTINGS
@given(vehicle=vehicles(), n_c=FINITE, n_d=FINITE)
def test_saturation_never_leaves_its_bounds(vehicle, n_c, n_d):
    nc, nd = (float(v) for v in _saturate(vehicle, jnp.asarray([n_c, n_d])))
    assert vehicle.n_c_min <= nc <= vehicle.n_c_max
    assert abs(nd) <= nc
    assert 0.0 <= nc - nd and nc + nd <= vehicle.n_max
    assert 0.0 <= nc + nd and nc - nd <= vehicle.n_max


# --------------------------------------------------------------------- cost and gradients


@jax.jit
def _value_and_gradients(prob, U, x0, ref):
    J, g_adj = nj.adjoint_value_and_gradient(prob, U, x0, ref)
    J_ad, g_ad = nj.ad_value_and_gradient(prob, U, x0, ref)
    return J, J_ad, g_adj, g_ad


VEHICLE = nj.delfimx()
TRIMS = (nj.trim(VEHICLE, 1.0, 0.0), nj.trim(VEHICLE, 1.5, math.radians(-3.0)))
# the domain: |ν_e| ≤ [1.5 m/s, 0.5 m/s, 0.3 rad/s], |x_e|, |y_e| ≤ 50 m, ψ_e ∈ [−π, π],
# |x_i| ≤ 50 m s, |x_n| ≤ 100 rad/s; any finite U with |U| ≤ 1e4 rad/s; weights' diagonals
# in [1e-3, 1e3] × the default Bryson weights; a change of trim anywhere in the horizon.
OFF_KINK = np.asarray([[math.pi / 7, math.e / 11]] * N) * (1.0 + np.arange(N))[:, None]
STATE_BOUNDS = [1.5, 0.5, 0.3, 50.0, 50.0, math.pi, 50.0, 50.0, 100.0, 100.0]


def _vector(bounds):
    return st.tuples(*(st.floats(-b, b) for b in bounds)).map(np.asarray)


@SETTINGS
@given(
    integral=st.booleans(),
    data=st.data(),
    U=st.lists(st.floats(-1e4, 1e4), min_size=2 * N, max_size=2 * N).map(np.asarray),
    cut=st.integers(0, N + 1),
    q_scale=st.lists(st.floats(-3, 3), min_size=10, max_size=10).map(np.asarray),
    r_scale=st.tuples(st.floats(-3, 3), st.floats(-3, 3)).map(np.asarray),
)
def test_cost_and_gradients_are_finite_and_agree(integral, data, U, cut, q_scale, r_scale):
    nx = nj.state_dim(integral)
    bounds = STATE_BOUNDS if integral else STATE_BOUNDS[:6] + STATE_BOUNDS[8:]
    x0 = data.draw(_vector(bounds), label="x0")
    base = nj.default_weights(integral)
    Q = base.Q * jnp.diag(10.0 ** jnp.asarray(q_scale[:nx]))
    weights = nj.Weights(Q, base.R * jnp.diag(10.0 ** jnp.asarray(r_scale)), 10.0 * Q)
    prob = nj.TrackingProblem(VEHICLE, horizon=N, integral=integral, weights=weights)
    first, second = (nj.constant_reference(prob, t) for t in TRIMS)
    mask = jnp.arange(N + 1) < cut
    ref = jax.tree_util.tree_map(
        lambda a, b: jnp.where(mask.reshape((-1,) + (1,) * (a.ndim - 1)), a, b), first, second
    )
    U = jnp.asarray(U).reshape(N, 2)
    for shift in (0.0, OFF_KINK):
        J, J_ad, g_adj, g_ad = _value_and_gradients(prob, U + shift, jnp.asarray(x0), ref)
        assert np.isfinite(float(J)) and np.all(np.isfinite(np.asarray(g_adj)))
        assert np.all(np.isfinite(np.asarray(g_ad)))
        assert float(J_ad) == pytest.approx(float(J), rel=1e-12)
    # agreement off the kinks (measure zero) of min(n̄_c, n_max − n̄_c) and |·|, where the
    # derivative is not defined and AD and the hand-derived Jacobians may pick different sides
    scale = float(jnp.max(jnp.abs(g_ad))) + 1e-300
    np.testing.assert_allclose(g_adj, g_ad, rtol=0, atol=1e-8 * scale)


# ----------------------------------------------------------------------- invalid configs


@pytest.fixture(scope="module")
def config():
    return importlib.import_module("experiments.config")


@pytest.fixture(scope="module")
def base_cfg(config):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = config.to_object(compose(config_name="track"))
    config.validate(cfg)  # the default is valid
    return cfg


NOT_A_NUMBER = st.one_of(st.text(max_size=3), st.none(), st.booleans(), st.just([1.0]))
NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
NEGATIVE = st.floats(max_value=-1e-9, allow_infinity=False, allow_nan=False)
NON_POSITIVE = st.one_of(NEGATIVE, st.just(0.0), st.just(0))
BAD_INT = st.one_of(st.integers(max_value=0), st.floats(0.5, 10.5).filter(lambda v: v % 1),
                    st.booleans(), st.text(max_size=2))  # fmt: skip
UNKNOWN = st.text(min_size=1, max_size=6).filter(lambda s: s not in ("nmpc", "lqr"))


def bad_number(rule=NON_POSITIVE):
    return st.one_of(rule, NON_FINITE, NOT_A_NUMBER)


def bad_vector(size, rule=NON_POSITIVE):
    wrong_size = st.lists(st.floats(0.1, 1.0), max_size=5).filter(lambda v: len(v) != size)
    one_bad = st.tuples(st.integers(0, size - 1), st.one_of(rule, NON_FINITE, NOT_A_NUMBER))
    broken = one_bad.map(lambda p: [p[1] if j == p[0] else 1.0 for j in range(size)])
    return st.one_of(wrong_size, broken, NOT_A_NUMBER)


# (path to corrupt, strategy of bad values, the key the error must start with)
CASES = [
    ("sample_time", bad_number(), "sample_time"),
    ("seed", st.one_of(st.integers(max_value=-1), st.floats(0.5, 2.5), st.text()), "seed"),
    ("plots", st.one_of(st.integers(), st.text()), "plots"),
    ("vehicle.m", bad_number(), "vehicle.m"),
    ("vehicle.k_T", bad_number(), "vehicle.k_T"),
    ("vehicle.X_uu", bad_number(st.floats(1e-6, 1e3)), "vehicle.X_uu"),
    ("vehicle.eps", bad_number(st.one_of(NON_POSITIVE, st.floats(56, 1e3))), "vehicle.eps"),
    ("controller.kind", UNKNOWN, "controller.kind"),
    ("controller.horizon", BAD_INT, "controller.horizon"),
    ("controller.integral", st.one_of(st.integers(), st.text()), "controller.integral"),
    ("controller.gradient", UNKNOWN, "controller.gradient"),
    ("controller.tail", UNKNOWN, "controller.tail"),
    ("controller.integral_limit", bad_number(), "controller.integral_limit"),
    ("controller.integral_gate", st.one_of(NON_POSITIVE, NOT_A_NUMBER), "controller.integral_gate"),
    ("controller.budget", st.one_of(NEGATIVE, NON_FINITE, st.text()), "controller.budget"),
    ("controller.chunk", BAD_INT, "controller.chunk"),
    ("solver.max_iterations", BAD_INT, "solver.max_iterations"),
    (
        "solver.max_evaluations",
        st.one_of(st.integers(max_value=1), st.floats(2.5, 3.5)),
        "solver.max_evaluations",
    ),
    ("solver.cost_tol", bad_number(NEGATIVE), "solver.cost_tol"),
    ("solver.grad_tol", bad_number(NEGATIVE), "solver.grad_tol"),
    ("solver.c1", bad_number(st.one_of(NON_POSITIVE, st.floats(1.0, 10.0))), "solver.c1"),
    ("solver.c2", bad_number(st.one_of(st.floats(0.0, 1e-4), st.floats(1.0, 9.0))), "solver.c2"),
    ("solver.max_linesearch_steps", BAD_INT, "solver.max_linesearch_steps"),
    ("weights.nu", bad_vector(3), "weights.nu"),
    ("weights.integral", bad_vector(2), "weights.integral"),
    ("weights.terminal", st.text(max_size=5), "weights.terminal"),
    ("weights.terminal_factor", bad_number(), "weights.terminal_factor"),
    ("scenario.sections", st.just([]), "scenario.sections"),
    ("scenario.sections[0].speed", bad_number(), "scenario.sections[0].speed"),
    ("scenario.sections[1].duration", bad_number(), "scenario.sections[1].duration"),
    (
        "scenario.sections[2].yaw_rate_deg",
        st.one_of(st.floats(20, 1e3), st.floats(-1e3, -20)),
        "scenario.sections[2]",
    ),  # a turn too tight to fly: an infeasible trim
    ("scenario.sections[0].speed", st.floats(2.5, 50.0), "scenario.sections[0]"),  # too fast
    (
        "scenario.sections[1].start",
        bad_vector(3, NON_FINITE).filter(lambda v: v is not None),  # None: no start given
        "scenario.sections[1].start",
    ),
    ("scenario.initial.eta", bad_vector(3, NON_FINITE), "scenario.initial.eta"),
    ("scenario.plant.substeps", BAD_INT, "scenario.plant.substeps"),
    (
        "scenario.plant.motor_time_constant",
        bad_number(NEGATIVE).filter(lambda v: v is not None),  # None: the craft's own lag
        "scenario.plant.motor_time_constant",
    ),
    (
        "scenario.plant.mismatch",
        bad_number(st.one_of(NEGATIVE, st.floats(1.0, 10.0))),
        "scenario.plant.mismatch",
    ),
    ("scenario.plant.pose_noise", bad_vector(3, NEGATIVE), "scenario.plant.pose_noise"),
    (
        "scenario.duration",
        st.one_of(st.floats(-10, 0.19), NON_FINITE, st.text()),
        "scenario.duration",
    ),
    (
        "current.modes",
        st.one_of(st.just([]), st.lists(st.text(max_size=4), min_size=1)),
        "current.modes",
    ),
    ("current.grid_speeds", st.lists(NEGATIVE, min_size=1, max_size=3), "current.grid_speeds"),
    ("current.cases.current", bad_vector(3, NON_FINITE), "current.cases.current"),
]


def set_path(cfg, path, value):
    *parents, last = re.findall(r"[^.\[\]]+", path)
    node = cfg
    for part in parents:
        node = node[int(part)] if part.isdigit() else getattr(node, part)
    if isinstance(node, dict):
        node[last] = value
    elif last.isdigit():
        node[int(last)] = value
    else:
        setattr(node, last, value)


@SETTINGS
@given(data=st.data())
def test_every_invalid_config_value_is_named(config, base_cfg, data):
    path, values, key = data.draw(st.sampled_from(CASES), label="case")
    value = data.draw(values, label="value")
    if path == "current.modes" and value and all(m in config.MODES for m in value):
        return  # a valid list drawn by chance
    cfg = copy.deepcopy(base_cfg)
    set_path(cfg, path, value)
    with pytest.raises(ValueError) as info:
        config.validate(cfg)
    message = str(info.value)
    assert re.match(re.escape(key) + r"[:.]", message), message
    assert "\n" not in message, message


@st.composite
def bad_matrices(draw, size):
    """A (size, size) matrix that is not SPD: an eigenvalue ≤ 0, asymmetric, NaN or the
    wrong shape. Returns (matrix, what the message must say)."""
    kind = draw(st.sampled_from(["eigenvalue", "asymmetric", "nan", "shape"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    q, _ = np.linalg.qr(rng.normal(size=(size, size)))
    eig = 10.0 ** rng.uniform(-3, 3, size)
    if kind == "eigenvalue":
        eig[draw(st.integers(0, size - 1))] = draw(st.floats(-1e3, 0.0))
        return (q * eig) @ q.T, "positive definite"
    a = (q * eig) @ q.T
    if kind == "asymmetric":
        i, j = draw(st.integers(0, size - 2)), size - 1
        a[i, j] += draw(st.floats(1e-3, 1e3)) * np.max(np.abs(a))
        return a, "symmetric"
    if kind == "nan":
        a[draw(st.integers(0, size - 1)), draw(st.integers(0, size - 1))] = math.nan
        return a, "finite"
    return np.eye(size + draw(st.sampled_from([-1, 1]))), "shape"


@SETTINGS
@given(data=st.data(), which=st.sampled_from(["Q", "R", "P"]), integral=st.booleans())
def test_invalid_weights_are_named_by_the_problem(data, which, integral):
    good = nj.default_weights(integral)
    size = 2 if which == "R" else nj.state_dim(integral)
    matrix, says = data.draw(bad_matrices(size), label="matrix")
    weights = good._replace(**{which: jnp.asarray(matrix)})
    with pytest.raises(ValueError, match=rf"^weights\.{which}: .*{says}"):
        nj.TrackingProblem(VEHICLE, horizon=N, integral=integral, weights=weights)


def test_empty_trajectories_are_named():
    with pytest.raises(ValueError, match="^sections: "):
        nj.piecewise_reference(VEHICLE, [], 0.2, N)
    with pytest.raises(ValueError, match=r"^sections\[0\]\.duration: "):
        nj.piecewise_reference(VEHICLE, [nj.Section(1.0, 0.0, 0.0)], 0.2, N)
    prob = nj.TrackingProblem(VEHICLE, horizon=N)
    ref = nj.piecewise_reference(VEHICLE, [nj.Section(1.0, 0.0, 1.0)], 0.2, N)
    with pytest.raises(ValueError, match=r"^steps: must be in \[1, 5\]"):
        nj.closed_loop(nj.NMPC(prob), nj.Plant(VEHICLE), ref, jnp.zeros(8), steps=0)


# ------------------------------------------------------------------- atomic run folders


@pytest.fixture(scope="module")
def common():
    return importlib.import_module("experiments.common")


class Interrupted(Exception):
    pass


class HalfWrittenFigure:
    """A figure whose savefig writes `size` bytes, then fails as a crash or Ctrl-C would."""

    def __init__(self, size, error):
        self.size, self.error = size, error

    def savefig(self, f, format=None, **kwargs):
        f.write(b"x" * self.size)
        raise self.error("interrupted in the middle of writing")


@settings(max_examples=25, deadline=None)
@given(size=st.integers(0, 100_000), error=st.sampled_from([Interrupted, KeyboardInterrupt]))
def test_an_interrupted_write_keeps_the_old_file_and_leaves_no_temporary(
    common, tmp_path_factory, size, error
):
    folder = tmp_path_factory.mktemp("run")
    common.write_json(folder / "metrics.json", {"old": 1})
    (folder / "figure.png").write_bytes(b"old figure")
    with pytest.raises(error):
        common.write_figure(folder / "figure.png", HalfWrittenFigure(size, error))
    with pytest.raises(TypeError):  # not JSON: fails before a byte is written
        common.write_json(folder / "metrics.json", {"new": object()})

    class Unpicklable:
        def __reduce__(self):
            raise Interrupted("fails half-way through the npz")

    common.write_npz(folder / "chunk.npz", a=np.arange(3))
    with pytest.raises(Interrupted):
        common.write_npz(folder / "chunk.npz", a=np.ones(size), b=np.asarray([Unpicklable()]))
    assert (folder / "figure.png").read_bytes() == b"old figure"
    assert (folder / "metrics.json").read_text() == '{\n  "old": 1\n}\n'
    np.testing.assert_array_equal(np.load(folder / "chunk.npz")["a"], np.arange(3))
    assert sorted(p.name for p in folder.iterdir()) == ["chunk.npz", "figure.png", "metrics.json"]


def test_a_failed_replace_keeps_the_old_file(common, tmp_path, monkeypatch):
    common.write_text(tmp_path / "summary.md", "old")

    def fail(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(common.os, "replace", fail)
    with pytest.raises(OSError, match="disk full"):
        common.write_text(tmp_path / "summary.md", "new")
    assert (tmp_path / "summary.md").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["summary.md"]


def test_a_run_folder_is_marked_complete_only_at_a_clean_end(common, tmp_path):
    with common.run_folder(tmp_path) as out:
        common.write_json(out / "metrics.json", {"a": 1})
        assert not common.is_complete(out)
    assert common.is_complete(tmp_path)
    marker = json.loads((tmp_path / "complete.json").read_text())
    assert marker == {"complete": True, "files": {"metrics.json": 13}}
    with pytest.raises(Interrupted), common.run_folder(tmp_path) as out:
        assert not common.is_complete(out)  # a rerun is unfinished until it ends
        common.write_json(out / "metrics.json", {"a": 2})
        raise Interrupted
    assert not common.is_complete(tmp_path)
    assert (tmp_path / "metrics.json").read_text() == '{\n  "a": 2\n}\n'
