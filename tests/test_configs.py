"""Every option of every config group composes, validates and builds its objects."""

import dataclasses
import importlib
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest
from hydra import compose, initialize_config_dir

import nmpc_jax as nj
from experiments import builders
from nmpc_jax.model.catamaran.parameters import VEHICLES

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"
GROUPS = ["vehicle", "scenario", "controller", "solver", "weights", "current", "experiment"]
# the files of conf/<group>/, and the built-in vehicles that experiments/config.py registers
OPTIONS = [(g, p.stem) for g in GROUPS for p in sorted((CONF / g).glob("*.yaml"))] + [
    ("vehicle", name) for name in [*VEHICLES, "otter"]
]
# options made for one craft, composed with it
NEEDS = {("scenario", "otter"): ["vehicle=otter"]}


@pytest.fixture
def config():
    return importlib.import_module("experiments.config")


def test_every_group_has_options():
    for group in GROUPS:
        assert any(g == group for g, _ in OPTIONS), group


def _weights_file(path, weights, **changes):
    """A weights JSON as experiments/tune.py writes it (Q, R, P nested lists), with entries
    replaced or (value None) removed."""
    data = {k: np.asarray(v).tolist() for k, v in zip("QRP", weights)} | {"spd": {}}
    for key, value in changes.items():
        if value is None:
            data.pop(key)
        else:
            data[key] = value
    path.write_text(json.dumps(data))
    return path


@pytest.fixture(scope="module")
def default_weights():
    return nj.default_weights(True, nj.delfimx())


@pytest.mark.parametrize("group, option", OPTIONS)
def test_option_composes_and_builds(config, group, option, tmp_path, default_weights):
    overrides = [f"{group}={option}", "controller.horizon=5", *NEEDS.get((group, option), [])]
    if (group, option) == ("weights", "from_file"):  # needs its file
        overrides.append(f"weights.file={_weights_file(tmp_path / 'w.json', default_weights)}")
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        cfg = compose(config_name="track", overrides=overrides)
    typed = config.to_object(cfg)
    config.validate(typed)
    vehicle = builders.build_vehicle(typed.vehicle)
    cases = config.cases(typed)
    assert cases
    case = cases[-1]
    ref = builders.build_reference(typed, vehicle, case)
    controllers = builders.build_controllers(typed, vehicle, case)
    assert set(controllers) <= {"nmpc", "lqr"} and controllers
    plant = builders.build_plant(typed, vehicle, case)
    s0 = builders.build_initial_state(typed, plant, ref)
    assert s0.shape == (8,)
    assert 1 <= config.steps(typed, ref) <= ref.time.shape[0]


@pytest.mark.parametrize("name", list(VEHICLES))
def test_vehicle_options_are_the_library_builtins(config, name):
    """`vehicle=<name>` is `nmpc_jax.load_vehicle(name)`, number for number; a key changed on
    the command line changes that number only."""
    assert builders.build_vehicle(typed_track(config, [f"vehicle={name}"]).vehicle) == (
        nj.load_vehicle(name)
    )
    vcfg = typed_track(config, [f"vehicle={name}", "vehicle.N_r=-400"]).vehicle
    assert vcfg.name == name
    want = nj.load_vehicle(name)._asdict() | {"N_r": -400.0}
    assert builders.build_vehicle(vcfg) == nj.vehicle_from_mapping(want)


def test_a_vehicle_file_can_start_from_a_builtin(config, tmp_path):
    """The docs/extending.md recipe: conf/vehicle/<name>.yaml with `defaults: [delfimx]` and
    only the numbers that differ (here in a search-path folder of its own)."""
    (tmp_path / "vehicle").mkdir()
    (tmp_path / "vehicle" / "sister.yaml").write_text(
        "defaults:\n  - delfimx\nname: sister\nm: 520.0\nI_z: 450.0\nl: 1.2\n"
    )
    cfg = typed_track(config, [f"hydra.searchpath=[file://{tmp_path}]", "vehicle=sister"])
    assert cfg.vehicle.name == "sister"
    want = nj.delfimx()._asdict() | {"m": 520.0, "I_z": 450.0, "l": 1.2}
    assert builders.build_vehicle(cfg.vehicle) == nj.vehicle_from_mapping(want)


def test_grid_current_expands_speed_by_direction(config):
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        cfg = config.to_object(compose(config_name="track", overrides=["current=grid"]))
    cases = config.cases(cfg)
    speeds, directions = cfg.current.grid_speeds, cfg.current.grid_directions_deg
    assert len(cases) == len(speeds) * len(directions)
    east = next(c for c in cases if c.name == "v0.20_d090")
    assert east.current == pytest.approx((0.0, 0.2, 0.0), abs=1e-12)


def test_paper_pair_gives_the_four_documented_cases(config):
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        cfg = config.to_object(compose(config_name="track"))
    names = [c.name for c in config.cases(cfg)]
    assert names == ["no_current", "current", "current_aware", "current_told"]


@pytest.mark.parametrize("plus", ["", "+"])
def test_a_new_current_case_is_one_override(config, plus):
    """`current.cases.<name>=[vx, vy, 0]` adds a case beside the group's own, with or without
    Hydra's `+`, in every schema that holds a current; the entry keeps its type (a list of
    numbers) and the key's name stays checked (a misspelt `current.casez.*` fails)."""
    from hydra.errors import ConfigCompositionException

    new = f"{plus}current.cases.across=[0.0,0.3,0.0]"
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        typed = config.to_object(compose(config_name="track", overrides=["current=paper", new]))
        for bad in ("current.cases.across=fast", "current.casez.across=[0.0,0.3,0.0]"):
            with pytest.raises(ConfigCompositionException):
                compose(config_name="track", overrides=[bad])
        importlib.import_module("experiments.sweep")
        swept = compose(config_name="sweep", overrides=["current=none", new])
    config.validate(typed)
    assert typed.current.cases == {"current": [-0.1, 0.2, 0.0], "across": [0.0, 0.3, 0.0]}
    assert [c.name for c in config.cases(typed)] == ["current", "across"]
    assert dict(swept.current.cases) == {"no_current": [0.0] * 3, "across": [0.0, 0.3, 0.0]}


def typed_track(config, overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base=None):
        return config.to_object(compose(config_name="track", overrides=overrides))


def test_every_solver_key_reaches_the_solver(config):
    """The solver group is `BFGSOptions` field by field: each key, set to a value of its own,
    arrives in the NMPC's options; `solver=tight` is what its file says, not the default."""
    import nmpc_jax as nj

    names = [f.name for f in dataclasses.fields(config.SolverConfig)]
    extra = [k for k in nj.GaussNewtonOptions._fields if k not in nj.BFGSOptions._fields]
    assert names == [*nj.BFGSOptions._fields, *extra, "iterations_per_sample"]
    values = dict(cost_tol=0.5, grad_tol=1e-3, max_iterations=7, max_evaluations=70, c1=1e-3,
                  c2=0.8, max_linesearch_steps=9, first_step=0.25, approx_wolfe=10.0)  # fmt: skip
    cfg = typed_track(config, [f"solver.{k}={v}" for k, v in values.items()])
    vehicle = builders.build_vehicle(cfg.vehicle)
    nmpc = builders.build_controllers(cfg, vehicle, config.cases(cfg)[0])["nmpc"]
    assert nmpc.options == nj.BFGSOptions(**values)
    tight = builders.build_options(typed_track(config, ["solver=tight"]))
    assert (tight.cost_tol, tight.max_iterations, tight.max_evaluations) == (0.0, 500, 5000)
    assert builders.build_options(typed_track(config, [])) == nj.BFGSOptions()


def test_gauss_newton_solver_and_real_time_iteration(config):
    """controller.solver=gauss_newton reads the `solver` fields GaussNewtonOptions has;
    solver.iterations_per_sample = k is the real-time iteration (k iterations, no tolerance),
    for either solver; a bad name or value is named with the allowed values."""
    import nmpc_jax as nj

    values = dict(cost_tol=0.5, grad_tol=1e-3, max_iterations=7, max_evaluations=70, c1=1e-3,
                  shrink=0.3, max_linesearch_steps=9, damping=1e-4, first_step=0.25,
                  approx_armijo=10.0, input_curvature=0.5)  # fmt: skip
    cfg = typed_track(config, ["controller.solver=gauss_newton"]
                      + [f"solver.{k}={v}" for k, v in values.items()])  # fmt: skip
    config.validate(cfg)
    vehicle = builders.build_vehicle(cfg.vehicle)
    nmpc = builders.build_controllers(cfg, vehicle, config.cases(cfg)[0])["nmpc"]
    assert nmpc.options == nj.GaussNewtonOptions(**values)
    gn = builders.build_options(typed_track(config, ["controller.solver=gauss_newton",
                                                   "solver=gauss_newton"]))  # fmt: skip
    assert gn == nj.GaussNewtonOptions()
    rti = builders.build_options(typed_track(config, ["controller.solver=gauss_newton",
                                                    "solver=rti"]))  # fmt: skip
    assert rti == nj.RealTimeIteration(nj.GaussNewtonOptions.real_time(1), 1)
    assert rti.real_time_options() == nj.GaussNewtonOptions.real_time(1)
    bfgs_rti = builders.build_options(typed_track(config, ["solver.iterations_per_sample=3"]))
    assert bfgs_rti == nj.BFGSOptions(max_iterations=3, cost_tol=0.0, grad_tol=0.0)
    for override, match in [
        ("controller.solver=newton",
         r"^controller.solver: unknown option, allowed: \['bfgs', 'gauss_newton', 'rti'\], "
         r"got 'newton'"),
        ("solver.iterations_per_sample=0", "^solver.iterations_per_sample: must be an integer"),
        ("solver.shrink=1.0", r"^solver.shrink: must be a finite number in \(0, 1\)"),
        ("solver.damping=-1", "^solver.damping:"),
        ("solver.input_curvature=-1", "^solver.input_curvature:"),
    ]:  # fmt: skip
        with pytest.raises(ValueError, match=match):
            config.validate(typed_track(config, [override]))
    cfg = typed_track(config, [])
    cfg.controller.solver = "newton"
    with pytest.raises(ValueError, match="^controller.solver: unknown option 'newton'"):
        builders.build_options(cfg)


@pytest.mark.parametrize(
    "mode, predictor_current, current_aware",
    [("blind", (0.0, 0.0), False), ("aware", (0.0, 0.0), True), ("told", (-0.1, 0.2), False)],
)
def test_each_current_mode_builds_what_it_claims(config, mode, predictor_current, current_aware):
    """blind: the predictor knows no current; aware: the trims are recomputed for the current
    (the heading reference crabs into it), the error model still blind; told: the error model
    is told the current, the trims stay those of no current."""
    import numpy as np

    cfg = typed_track(config, ["current=paper", f"current.modes=[{mode}]"])
    vehicle = builders.build_vehicle(cfg.vehicle)
    (case,) = config.cases(cfg)
    nmpc = builders.build_controllers(cfg, vehicle, case)["nmpc"]
    np.testing.assert_allclose(np.asarray(nmpc.problem.current)[:2], predictor_current)
    ref = builders.build_reference(cfg, vehicle, case)
    crab = float(ref.eta[0, 2])  # the first line points north: ψ_c = 0 without the crab angle
    assert (abs(crab) > 0.1) == current_aware


def test_bounds_reach_the_predictor_as_the_papers_penalty(config):
    """`+bounds.state.<name>` / `+bounds.input.<name>` = [lower, upper, weight] set F_S of the
    NMPC's problem component by component (the rest unbounded); with no entry the problem has
    no bounds at all. The penalty adds ½ w (excess)² at a state outside the box."""
    import jax.numpy as jnp

    cfg = typed_track(config, ["+bounds.state.y=[-0.5,0.5,10.0]", "+bounds.input.n_d=[-3,3,2]"])
    vehicle = builders.build_vehicle(cfg.vehicle)
    (case, *_) = config.cases(cfg)
    prob = builders.build_controllers(cfg, vehicle, case)["nmpc"].problem
    b = prob.bounds
    assert np.asarray(b.state_weight).tolist() == [0, 0, 0, 0, 10.0, 0, 0, 0, 0, 0]
    assert (float(b.state_lower[4]), float(b.state_upper[4])) == (-0.5, 0.5)
    assert np.isinf(np.asarray(b.state_upper)[[0, 1, 2, 3, 5, 6, 7, 8, 9]]).all()
    assert np.asarray(b.input_upper).tolist() == [np.inf, 3.0]
    x = jnp.zeros(prob.state_dim).at[4].set(1.5)
    value, _, _ = nj.stage_cost(prob.weights, b, x, jnp.asarray([0.0, 4.0]))
    plain, _, _ = nj.stage_cost(prob.weights, None, x, jnp.asarray([0.0, 4.0]))
    np.testing.assert_allclose(float(value - plain), 0.5 * 10 * 1.0**2 + 0.5 * 2 * 1.0**2)
    plain_cfg = typed_track(config, [])
    assert builders.build_controllers(plain_cfg, vehicle, case)["nmpc"].problem.bounds is None


# ---------------------------------------------------------------------- weights from a file


def test_weights_from_file_reach_the_nmpc_and_the_lqr(config, tmp_path, default_weights):
    rng = np.random.default_rng(0)
    A = rng.normal(size=(10, 10))
    P = A @ A.T + 10 * np.eye(10)  # a full SPD matrix, nothing like the Riccati P
    path = _weights_file(tmp_path / "w.json", default_weights, P=P.tolist())
    cfg = typed_track(config, ["weights=from_file", f"weights.file={path}", "controller.horizon=5"])
    config.validate(cfg)
    vehicle = builders.build_vehicle(cfg.vehicle)
    case = config.cases(cfg)[0]
    controllers = builders.build_controllers(cfg, vehicle, case)
    np.testing.assert_array_equal(controllers["nmpc"].problem.weights.P, P)
    np.testing.assert_array_equal(controllers["nmpc"].problem.weights.Q, default_weights.Q)
    np.testing.assert_array_equal(controllers["lqr"].problem.weights.R, default_weights.R)


def _bad_files(tmp_path, w):
    asym = np.asarray(w.P).copy()
    asym[0, 1] += 1.0
    return {
        "no such file": tmp_path / "missing.json",
        "cannot read .* as JSON": _text(tmp_path / "bad.json", "{Q: 1"),
        "must hold a JSON object": _text(tmp_path / "list.json", "[1, 2]"),
        "has no key 'R'": _weights_file(tmp_path / "noR.json", w, R=None),
        r"Q has shape \[8, 8\], expected \[10, 10\]": _weights_file(
            tmp_path / "shape.json", w, Q=np.eye(8).tolist()
        ),
        "R must be a 2 × 2 list of numbers": _weights_file(tmp_path / "str.json", w, R="one"),
        "P: must be positive definite": _weights_file(
            tmp_path / "indef.json", w, P=(-np.asarray(w.P)).tolist()
        ),
        "P: must be symmetric": _weights_file(tmp_path / "asym.json", w, P=asym.tolist()),
        "Q: must be finite": _weights_file(
            tmp_path / "nan.json", w, Q=np.where(np.eye(10) > 0, np.inf, 0.0).tolist()
        ),
    }


def _text(path, text):
    path.write_text(text)
    return path


def test_weights_file_errors_name_the_key(config, tmp_path, default_weights):
    for message, path in _bad_files(tmp_path, default_weights).items():
        cfg = typed_track(config, ["weights=from_file", f"weights.file={path}"])
        with pytest.raises(ValueError, match=f"^weights.file: .*{message}"):
            config.validate(cfg)
    cfg = typed_track(config, ["weights=from_file"])  # no path given
    with pytest.raises(ValueError, match="^weights.file: needs the path"):
        config.validate(cfg)
    # the file's state dimension must match controller.integral
    path = _weights_file(tmp_path / "w.json", default_weights)
    cfg = typed_track(
        config, ["weights=from_file", f"weights.file={path}", "controller.integral=false"]
    )
    with pytest.raises(ValueError, match=r"Q has shape \[10, 10\], expected \[8, 8\]"):
        config.validate(cfg)
    cfg = typed_track(config, ["weights.source=riccati"])
    with pytest.raises(ValueError, match="weights.source: unknown option"):
        config.validate(cfg)


def test_track_main_reports_a_bad_weights_file_in_one_line(tmp_path, repo_root):
    missing = tmp_path / "missing.json"
    script = str(repo_root / "experiments" / "track.py")
    cmd = [sys.executable, script, "weights=from_file", f"weights.file={missing}",
           f"hydra.run.dir={tmp_path / 'run'}"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True)
    assert done.returncode == 1
    assert done.stderr.strip().splitlines()[-1] == (f"error: weights.file: no such file: {missing}")
